//! C ABI of isotrack-core (issue 9): load a model file, run per-particle inference, build
//! the Zhu–Bridson or reconstructed level set on a grid and extract its isolines, all with
//! caller-owned arrays. `build.rs` turns this file into `include/isotrack.h` (cbindgen), so
//! the doc comments below are the header's documentation.
//!
//! Every entry point runs its body inside `std::panic::catch_unwind`; failures set a
//! thread-local message readable through `isotrack_last_error_message`.

use isotrack_core::levelset::{self, GridSpec, Method, Radius};
use isotrack_core::tracker::{FrameParticles, Stages, TrackedFrame, Tracker, TrackerSettings, Values};
use isotrack_core::{contour, Error, Model};
use std::cell::RefCell;
use std::ffi::{c_char, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};

/// Largest grid (ny * nx nodes) the grid functions accept; larger grids return
/// ISOTRACK_ERR_INVALID_ARGUMENT. Equal to the engine's memory guard.
pub const ISOTRACK_MAX_GRID_NODES: u64 = 100_000_000;

/// Status code returned by the isotrack functions.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IsotrackStatus {
    /// Success.
    IsotrackOk = 0,
    /// A required pointer argument was NULL.
    IsotrackErrNullPointer = 1,
    /// An argument has an unusable value: zero or oversized grid, non-finite number,
    /// size whose byte count overflows, misaligned or overlapping arrays.
    IsotrackErrInvalidArgument = 2,
    /// The model file is corrupt, of an unsupported version or architecture.
    IsotrackErrModel = 3,
    /// An output buffer is too small; the required sizes are still reported.
    IsotrackErrBufferTooSmall = 4,
    /// A file could not be read.
    IsotrackErrIo = 5,
    /// An internal error (a Rust panic) was caught at the boundary.
    IsotrackErrPanic = 6,
}

use IsotrackStatus as S;

/// A loaded model (opaque). Immutable after loading; share it freely between threads.
pub struct IsotrackModel {
    model: Model,
    feature_names: Vec<CString>,
}

// The header promises that one model can be shared across threads.
const _: () = {
    const fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<IsotrackModel>();
};

struct Fail(IsotrackStatus, String);

type Res<T = ()> = Result<T, Fail>;

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn set_error(msg: &str) {
    let c = CString::new(msg.replace('\0', " ")).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = c);
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic".to_string()
    }
}

/// Runs `f`, turning errors and panics into a status code and the thread's error message.
fn guard(f: impl FnOnce() -> Res) -> IsotrackStatus {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => S::IsotrackOk,
        Ok(Err(Fail(code, msg))) => {
            set_error(&msg);
            code
        }
        Err(payload) => {
            set_error(&format!("internal error (panic): {}", panic_message(payload.as_ref())));
            S::IsotrackErrPanic
        }
    }
}

/// For accessors that return a value: a panic yields `default`.
fn guard_value<T>(default: T, f: impl FnOnce() -> T) -> T {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(v) => v,
        Err(payload) => {
            set_error(&format!("internal error (panic): {}", panic_message(payload.as_ref())));
            default
        }
    }
}

fn null(name: &str) -> Fail {
    Fail(S::IsotrackErrNullPointer, format!("{name} must not be NULL"))
}

fn invalid(msg: impl Into<String>) -> Fail {
    Fail(S::IsotrackErrInvalidArgument, msg.into())
}

fn core_err(e: Error) -> Fail {
    let code = match &e {
        Error::Model(_) => S::IsotrackErrModel,
        _ => S::IsotrackErrInvalidArgument,
    };
    Fail(code, e.to_string())
}

fn checked_bytes<T>(len: usize, name: &str) -> Res<usize> {
    match len.checked_mul(std::mem::size_of::<T>()) {
        Some(b) if b <= isize::MAX as usize => Ok(b),
        _ => Err(invalid(format!(
            "{name}: {len} elements of {} bytes overflow the address space",
            std::mem::size_of::<T>()
        ))),
    }
}

fn check_ptr<T>(ptr: *const T, len: usize, name: &str) -> Res {
    checked_bytes::<T>(len, name)?;
    if len == 0 {
        return Ok(());
    }
    if ptr.is_null() {
        return Err(null(name));
    }
    if !ptr.is_aligned() {
        return Err(invalid(format!(
            "{name} is not aligned to {} bytes",
            std::mem::align_of::<T>()
        )));
    }
    Ok(())
}

/// A caller array as a slice (empty when `len == 0`, whatever `ptr` is).
///
/// # Safety
/// `ptr` must point to `len` readable elements that stay valid and unmodified for `'a`.
unsafe fn slice<'a, T>(ptr: *const T, len: usize, name: &str) -> Res<&'a [T]> {
    check_ptr(ptr, len, name)?;
    Ok(if len == 0 {
        &[]
    } else {
        std::slice::from_raw_parts(ptr, len)
    })
}

/// # Safety
/// `ptr` must point to `len` writable elements not aliased for `'a`.
unsafe fn slice_mut<'a, T>(ptr: *mut T, len: usize, name: &str) -> Res<&'a mut [T]> {
    check_ptr(ptr, len, name)?;
    Ok(if len == 0 {
        &mut []
    } else {
        std::slice::from_raw_parts_mut(ptr, len)
    })
}

/// Output arrays must not overlap inputs (Rust's aliasing rules; also a caller bug).
fn check_disjoint<A, B>(out: &[A], out_name: &str, input: &[B], in_name: &str) -> Res {
    let (a0, a1) = (
        out.as_ptr() as usize,
        out.as_ptr() as usize + std::mem::size_of_val(out),
    );
    let (b0, b1) = (
        input.as_ptr() as usize,
        input.as_ptr() as usize + std::mem::size_of_val(input),
    );
    if a0 < b1 && b0 < a1 {
        return Err(invalid(format!("{out_name} overlaps {in_name}")));
    }
    Ok(())
}

fn grid(origin_x: f64, origin_y: f64, dx: f64, ny: usize, nx: usize) -> Res<GridSpec> {
    let g = GridSpec {
        origin: [origin_x, origin_y],
        dx,
        ny,
        nx,
    };
    g.validate().map_err(core_err)?;
    Ok(g)
}

/// # Safety
/// As for [`slice`], with `2 * n` doubles.
unsafe fn positions<'a>(ptr: *const f64, n: usize) -> Res<&'a [[f64; 2]]> {
    if n.checked_mul(2).is_none() {
        return Err(invalid(format!("positions_xy: n = {n} particles overflows n * 2")));
    }
    check_ptr(ptr, n.wrapping_mul(2), "positions_xy")?;
    slice(ptr as *const [f64; 2], n, "positions_xy")
}

/// The library version (the workspace version, e.g. "0.1.0"); a static string.
#[no_mangle]
pub extern "C" fn isotrack_version() -> *const c_char {
    static VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), "\0");
    VERSION.as_ptr() as *const c_char
}

/// The message of the last failed call on the calling thread ("" if none yet). The
/// string is owned by the library and stays valid until the next failing isotrack call
/// on the same thread; copy it to keep it.
#[no_mangle]
pub extern "C" fn isotrack_last_error_message() -> *const c_char {
    guard_value(std::ptr::null(), || LAST_ERROR.with(|e| e.borrow().as_ptr()))
}

/// The name of a status code ("ISOTRACK_OK", ...), or "ISOTRACK_UNKNOWN_STATUS".
#[no_mangle]
pub extern "C" fn isotrack_status_name(status: i32) -> *const c_char {
    let s: &'static CStr = match status {
        0 => c"ISOTRACK_OK",
        1 => c"ISOTRACK_ERR_NULL_POINTER",
        2 => c"ISOTRACK_ERR_INVALID_ARGUMENT",
        3 => c"ISOTRACK_ERR_MODEL",
        4 => c"ISOTRACK_ERR_BUFFER_TOO_SMALL",
        5 => c"ISOTRACK_ERR_IO",
        6 => c"ISOTRACK_ERR_PANIC",
        _ => c"ISOTRACK_UNKNOWN_STATUS",
    };
    s.as_ptr()
}

fn wrap_model(model: Model, out: *mut *mut IsotrackModel) {
    let feature_names = model
        .features
        .iter()
        .map(|f| CString::new(f.as_str()).unwrap_or_default())
        .collect();
    let boxed = Box::new(IsotrackModel { model, feature_names });
    // SAFETY: `out` was checked non-null by the caller of this helper.
    unsafe { *out = Box::into_raw(boxed) };
}

/// Loads a model file (safetensors + metadata) from `path` (a NUL-terminated byte string).
/// On success `*out` receives a new model to release with isotrack_model_free(); on
/// failure `*out` is set to NULL. Errors: ISOTRACK_ERR_NULL_POINTER, ISOTRACK_ERR_IO
/// (unreadable file), ISOTRACK_ERR_MODEL (not a valid model file).
///
/// # Safety
/// `path` must be a NUL-terminated string; `out` must be writable.
#[no_mangle]
pub unsafe extern "C" fn isotrack_model_load_file(path: *const c_char, out: *mut *mut IsotrackModel) -> IsotrackStatus {
    guard(|| {
        if out.is_null() {
            return Err(null("out"));
        }
        *out = std::ptr::null_mut();
        if path.is_null() {
            return Err(null("path"));
        }
        let bytes = CStr::from_ptr(path).to_bytes();
        #[cfg(unix)]
        let p = std::path::PathBuf::from(<std::ffi::OsStr as std::os::unix::ffi::OsStrExt>::from_bytes(bytes));
        #[cfg(not(unix))]
        let p = std::path::PathBuf::from(String::from_utf8_lossy(bytes).into_owned());
        let data = std::fs::read(&p)
            .map_err(|e| Fail(S::IsotrackErrIo, format!("cannot read model file {}: {e}", p.display())))?;
        let model = Model::from_bytes(&data).map_err(core_err)?;
        wrap_model(model, out);
        Ok(())
    })
}

/// Loads a model from `len` bytes of a model file held in memory (the bytes are copied;
/// the buffer may be freed after the call). `*out` as for isotrack_model_load_file().
/// Errors: ISOTRACK_ERR_NULL_POINTER, ISOTRACK_ERR_MODEL (corrupt or empty buffer).
///
/// # Safety
/// `data` must point to `len` readable bytes; `out` must be writable.
#[no_mangle]
pub unsafe extern "C" fn isotrack_model_load_buffer(
    data: *const u8,
    len: usize,
    out: *mut *mut IsotrackModel,
) -> IsotrackStatus {
    guard(|| {
        if out.is_null() {
            return Err(null("out"));
        }
        *out = std::ptr::null_mut();
        if data.is_null() {
            return Err(null("data"));
        }
        let bytes = slice(data, len, "data")?;
        let model = Model::from_bytes(bytes).map_err(core_err)?;
        wrap_model(model, out);
        Ok(())
    })
}

/// The built-in model file: the learned surface (invariant features → s_i / d → the splat),
/// the full study's seed-0 model, the same bytes as the Python package's `DEFAULT_MODEL`.
const DEFAULT_MODEL: &[u8] = include_bytes!("../../../python/isotrack/data/surface.safetensors");

/// Loads the built-in model: the learned surface (twelve invariant features → each
/// particle's signed distance to the surface in units of d → the splat), trained on the
/// `train` scene's WCSPH frames at d = 0.02 m and usable at any spacing; draw it with a
/// tracker from isotrack_tracker_new_for_spacing(). `*out` as for
/// isotrack_model_load_file(). Errors: ISOTRACK_ERR_NULL_POINTER.
///
/// # Safety
/// `out` must be writable.
#[no_mangle]
pub unsafe extern "C" fn isotrack_model_load_default(out: *mut *mut IsotrackModel) -> IsotrackStatus {
    guard(|| {
        if out.is_null() {
            return Err(null("out"));
        }
        *out = std::ptr::null_mut();
        let model = Model::from_bytes(DEFAULT_MODEL).map_err(core_err)?;
        wrap_model(model, out);
        Ok(())
    })
}

/// Releases a model (NULL is ignored). Do not use the model afterwards.
///
/// # Safety
/// `model` must be NULL or a pointer returned by a load function, not yet freed.
#[no_mangle]
pub unsafe extern "C" fn isotrack_model_free(model: *mut IsotrackModel) {
    guard_value((), || {
        if !model.is_null() {
            drop(Box::from_raw(model));
        }
    })
}

/// Number of input features per row (k); 0 for NULL.
///
/// # Safety
/// `model` must be NULL or a live model.
#[no_mangle]
pub unsafe extern "C" fn isotrack_model_n_features(model: *const IsotrackModel) -> usize {
    guard_value(0, || model.as_ref().map_or(0, |m| m.model.n_features()))
}

/// Name of input feature `index` ("x", "y", "p", "rho" or "N"): the column order that
/// isotrack_model_predict() expects. NULL for a NULL model or an index >= n_features. The
/// string is owned by the model.
///
/// # Safety
/// `model` must be NULL or a live model.
#[no_mangle]
pub unsafe extern "C" fn isotrack_model_feature_name(model: *const IsotrackModel, index: usize) -> *const c_char {
    guard_value(std::ptr::null(), || {
        model
            .as_ref()
            .and_then(|m| m.feature_names.get(index))
            .map_or(std::ptr::null(), |s| s.as_ptr())
    })
}

/// The model's calibration offset_c c (metres), to pass as `offset_c` to
/// isotrack_reconstruct_grid(); NaN for NULL.
///
/// # Safety
/// `model` must be NULL or a live model.
#[no_mangle]
pub unsafe extern "C" fn isotrack_model_offset(model: *const IsotrackModel) -> f64 {
    guard_value(f64::NAN, || model.as_ref().map_or(f64::NAN, |m| m.model.offset_c))
}

/// Predicts the level-set value phi_i (metres, without the offset_c) of `n_rows` particles.
/// `features` is row-major (n_rows, k) float32 raw features in the order given by
/// isotrack_model_feature_name() (usually x, y, p, rho, N; all finite); `out` receives
/// n_rows floats. n_rows = 0 is a no-op. Allocates nothing per call beyond small scratch
/// blocks. Errors: ISOTRACK_ERR_NULL_POINTER, ISOTRACK_ERR_INVALID_ARGUMENT (non-finite
/// feature, n_rows * k overflows, arrays overlap).
///
/// # Safety
/// `features` must hold n_rows * k floats and `out` n_rows floats.
#[no_mangle]
pub unsafe extern "C" fn isotrack_model_predict(
    model: *const IsotrackModel,
    features: *const f32,
    n_rows: usize,
    out: *mut f32,
) -> IsotrackStatus {
    guard(|| {
        let m = &model.as_ref().ok_or_else(|| null("model"))?.model;
        let k = m.n_features();
        let len = n_rows
            .checked_mul(k)
            .ok_or_else(|| invalid(format!("n_rows = {n_rows} times {k} features overflows")))?;
        let x = slice(features, len, "features")?;
        // Validate both arrays before creating the mutable view.
        check_ptr(out as *const f32, n_rows, "out")?;
        if n_rows == 0 {
            return Ok(());
        }
        let y = slice_mut(out, n_rows, "out")?;
        check_disjoint(y, "out", x, "features")?;
        m.predict_into(x, y).map_err(core_err)
    })
}

/// Zhu–Bridson level set on a node grid: for each node x, phi = |x - xbar| - rbar over the
/// particles within R (weights (1 - s^2)^3, s = |x - x_i| / R), +R where none is within R.
/// `positions_xy` holds n interleaved (x, y) pairs (n = 0 gives +R everywhere); `radius` is
/// the particle radius r >= 0 and `R` the kernel radius > 0; `out_field` receives ny * nx
/// doubles, row-major. Errors: ISOTRACK_ERR_NULL_POINTER, ISOTRACK_ERR_INVALID_ARGUMENT
/// (zero or oversized grid, dx <= 0, non-finite input, overlapping arrays).
///
/// # Safety
/// `positions_xy` must hold 2 * n doubles and `out_field` ny * nx doubles.
#[no_mangle]
#[allow(non_snake_case)]
pub unsafe extern "C" fn isotrack_zhu_bridson_grid(
    positions_xy: *const f64,
    n: usize,
    radius: f64,
    R: f64,
    origin_x: f64,
    origin_y: f64,
    dx: f64,
    ny: usize,
    nx: usize,
    out_field: *mut f64,
) -> IsotrackStatus {
    guard(|| {
        let pos = positions(positions_xy, n)?;
        let g = grid(origin_x, origin_y, dx, ny, nx)?;
        let out = slice_mut(out_field, ny * nx, "out_field")?;
        check_disjoint(out, "out_field", pos, "positions_xy")?;
        let field = levelset::zhu_bridson_grid(pos, Radius::Uniform(radius), R, g).map_err(core_err)?;
        out.copy_from_slice(&field);
        Ok(())
    })
}

/// Learned level set on a node grid (the centroid reconstruction): for each node x,
/// phi = |x - xbar(x)| + sum_i w_i(x) (phi_i + offset_c) over the particles within R, +R where
/// none is. `phi` holds n per-particle values (metres; e.g. isotrack_model_predict() output
/// widened to double) and `offset_c` the model's calibration (isotrack_model_offset()). With
/// phi_i = -radius and offset_c = 0 this is exactly isotrack_zhu_bridson_grid(). Other
/// arguments and errors as for isotrack_zhu_bridson_grid().
///
/// # Safety
/// `positions_xy` must hold 2 * n doubles, `phi` n doubles and `out_field` ny * nx doubles.
#[no_mangle]
#[allow(non_snake_case)]
pub unsafe extern "C" fn isotrack_reconstruct_grid(
    positions_xy: *const f64,
    n: usize,
    phi: *const f64,
    R: f64,
    offset_c: f64,
    origin_x: f64,
    origin_y: f64,
    dx: f64,
    ny: usize,
    nx: usize,
    out_field: *mut f64,
) -> IsotrackStatus {
    guard(|| {
        let pos = positions(positions_xy, n)?;
        let phi = slice(phi, n, "phi")?;
        let g = grid(origin_x, origin_y, dx, ny, nx)?;
        let out = slice_mut(out_field, ny * nx, "out_field")?;
        check_disjoint(out, "out_field", pos, "positions_xy")?;
        check_disjoint(out, "out_field", phi, "phi")?;
        let field = levelset::reconstruct_grid(pos, phi, R, g, offset_c, Method::Centroid).map_err(core_err)?;
        out.copy_from_slice(&field);
        Ok(())
    })
}

/// Marching-squares isolines of a node field (row-major (ny, nx); a node is inside when
/// its value is < level) as polylines in world coordinates; closed loops repeat their
/// first point at the end. Output, for n_lines polylines with n_points vertices in all:
///  - out_xy: n_points interleaved (x, y) doubles (room for out_capacity_points points,
///    i.e. 2 * out_capacity_points doubles);
///  - out_offsets: n_lines entries (room for out_capacity_lines); out_offsets[k] is the
///    index of the first point of line k, which ends where line k + 1 starts (the last
///    line at n_points).
///
/// `*n_points` and `*n_lines` always receive the required sizes (0 on argument errors).
/// Two-call use: pass out_xy = out_offsets = NULL with zero capacities to query the sizes
/// (returns ISOTRACK_OK), allocate, call again. If a capacity is too small nothing is
/// written and ISOTRACK_ERR_BUFFER_TOO_SMALL is returned (sizes reported). Each call
/// recomputes the isolines (marching squares is cheap next to the grid).
/// Errors: ISOTRACK_ERR_NULL_POINTER (field, n_points, n_lines, or a buffer NULL with a
/// non-zero capacity), ISOTRACK_ERR_INVALID_ARGUMENT (zero or oversized grid, NaN in the
/// field, non-finite level, more than 2^32 - 1 points), ISOTRACK_ERR_BUFFER_TOO_SMALL.
///
/// # Safety
/// `field` must hold ny * nx doubles, `out_xy` 2 * out_capacity_points doubles,
/// `out_offsets` out_capacity_lines entries; `n_points` and `n_lines` must be writable.
#[no_mangle]
pub unsafe extern "C" fn isotrack_isolines(
    field: *const f64,
    ny: usize,
    nx: usize,
    origin_x: f64,
    origin_y: f64,
    dx: f64,
    level: f64,
    out_xy: *mut f64,
    out_capacity_points: usize,
    out_offsets: *mut u32,
    out_capacity_lines: usize,
    n_points: *mut usize,
    n_lines: *mut usize,
) -> IsotrackStatus {
    guard(|| {
        zero_sizes(n_points, n_lines)?;
        let g = grid(origin_x, origin_y, dx, ny, nx)?;
        if field.is_null() {
            return Err(null("field"));
        }
        let f = slice(field, ny * nx, "field")?;
        let lines = contour::isolines(f, g, level).map_err(core_err)?;
        write_lines(
            &lines,
            out_xy,
            out_capacity_points,
            out_offsets,
            out_capacity_lines,
            n_points,
            n_lines,
            f,
        )
    })
}

/// The size outputs of the isoline functions: both required, 0 until the sizes are known.
///
/// # Safety
/// `n_points` and `n_lines` are NULL or writable.
unsafe fn zero_sizes(n_points: *mut usize, n_lines: *mut usize) -> Res {
    if n_points.is_null() {
        return Err(null("n_points"));
    }
    if n_lines.is_null() {
        return Err(null("n_lines"));
    }
    *n_points = 0;
    *n_lines = 0;
    Ok(())
}

/// The isoline output protocol of [`isotrack_isolines`]: sizes always reported, nothing
/// written to buffers that are too small, outputs disjoint from `input`.
///
/// # Safety
/// As for [`isotrack_isolines`]; `n_points` and `n_lines` are non-NULL (checked by callers).
#[allow(clippy::too_many_arguments)]
unsafe fn write_lines(
    lines: &[contour::Polyline],
    out_xy: *mut f64,
    out_capacity_points: usize,
    out_offsets: *mut u32,
    out_capacity_lines: usize,
    n_points: *mut usize,
    n_lines: *mut usize,
    input: &[f64],
) -> Res {
    if out_capacity_points.checked_mul(2).is_none() {
        return Err(invalid("out_capacity_points * 2 overflows"));
    }
    check_ptr(out_xy as *const [f64; 2], out_capacity_points, "out_xy")?;
    check_ptr(out_offsets as *const u32, out_capacity_lines, "out_offsets")?;
    let total: usize = lines.iter().map(Vec::len).sum();
    *n_points = total;
    *n_lines = lines.len();
    if total > u32::MAX as usize {
        return Err(invalid(format!("{total} isoline points do not fit 32-bit offsets")));
    }
    if out_xy.is_null() && out_offsets.is_null() {
        return Ok(()); // size query
    }
    if out_capacity_points < total || out_capacity_lines < lines.len() {
        return Err(Fail(
            S::IsotrackErrBufferTooSmall,
            format!(
                "isoline buffers too small: need {total} points and {} lines, have room for {out_capacity_points} and {out_capacity_lines}",
                lines.len()
            ),
        ));
    }
    let xy = slice_mut(out_xy as *mut [f64; 2], total, "out_xy")?;
    let offs = slice_mut(out_offsets, lines.len(), "out_offsets")?;
    check_disjoint(xy, "out_xy", input, "the input")?;
    check_disjoint(offs, "out_offsets", input, "the input")?;
    check_disjoint(offs, "out_offsets", xy, "out_xy")?;
    let mut at = 0usize;
    for (line, off) in lines.iter().zip(offs.iter_mut()) {
        *off = at as u32;
        xy[at..at + line.len()].copy_from_slice(line);
        at += line.len();
    }
    Ok(())
}

/// Stage bit of [`isotrack_tracker_frame`]: φ_i at every particle (into `out_phi`).
pub const ISOTRACK_STAGE_PHI: u32 = 1;
/// Stage bit: the ground-truth (Zhu–Bridson) grid and its isolines.
pub const ISOTRACK_STAGE_TRUTH: u32 = 2;
/// Stage bit: φ̂ from the tracker's model (into `out_phi_hat`), M and the learned isolines.
pub const ISOTRACK_STAGE_LEARNED: u32 = 4;
/// Number of stage times [`isotrack_tracker_times`] writes.
pub const ISOTRACK_TRACKER_TIMES: usize = 8;

/// The per-frame pipeline (opaque): settings, an optional model (copied in) and the last
/// frame's isolines. Not shareable between threads while a call runs; use one per thread.
pub struct IsotrackTracker {
    tracker: Tracker,
    last: TrackedFrame,
}

/// A tracker for frames drawn on the grid (origin, dx, ny × nx): particle radius `radius`
/// and Zhu–Bridson radius `R` (metres), the centroid reconstruction M, and `model` (copied;
/// NULL for a tracker without learned stages). Free it with isotrack_tracker_free().
/// Errors: ISOTRACK_ERR_NULL_POINTER (out), ISOTRACK_ERR_INVALID_ARGUMENT (radius < 0,
/// R <= 0, non-finite values, zero or oversized grid).
///
/// # Safety
/// `model` is NULL or a live model; `out` must be writable.
#[no_mangle]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub unsafe extern "C" fn isotrack_tracker_new(
    radius: f64,
    R: f64,
    origin_x: f64,
    origin_y: f64,
    dx: f64,
    ny: usize,
    nx: usize,
    model: *const IsotrackModel,
    out: *mut *mut IsotrackTracker,
) -> IsotrackStatus {
    guard(|| {
        if out.is_null() {
            return Err(null("out"));
        }
        *out = std::ptr::null_mut();
        let g = grid(origin_x, origin_y, dx, ny, nx)?;
        let m = model.as_ref().map(|m| m.model.clone());
        let settings = TrackerSettings {
            radius,
            r_big: R,
            grid: g,
            method: Method::Centroid,
            features: None,
        };
        let tracker = Tracker::new(settings, m).map_err(core_err)?;
        *out = Box::into_raw(Box::new(IsotrackTracker {
            tracker,
            last: TrackedFrame::default(),
        }));
        Ok(())
    })
}

/// A tracker as isotrack_tracker_new() that also knows the simulation's spacing `d`, SPH
/// support `h` (metres), rest density `rho0` and stiffness `k` (p = k(rho - rho0)), so it
/// runs models of either pipeline: a model of the surface distance (the default pipeline:
/// invariant features, values in units of d, the splat reconstruction) or of the paper's
/// phi_i (the centroid reconstruction M). Errors as isotrack_tracker_new(), and
/// ISOTRACK_ERR_INVALID_ARGUMENT for d, h, rho0 or k not positive and finite.
///
/// # Safety
/// `model` is NULL or a live model; `out` must be writable.
#[no_mangle]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub unsafe extern "C" fn isotrack_tracker_new_for_spacing(
    radius: f64,
    R: f64,
    origin_x: f64,
    origin_y: f64,
    dx: f64,
    ny: usize,
    nx: usize,
    d: f64,
    h: f64,
    rho0: f64,
    k: f64,
    model: *const IsotrackModel,
    out: *mut *mut IsotrackTracker,
) -> IsotrackStatus {
    guard(|| {
        if out.is_null() {
            return Err(null("out"));
        }
        *out = std::ptr::null_mut();
        for (name, v) in [("d", d), ("h", h), ("rho0", rho0), ("k", k)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(core_err(isotrack_core::Error::InvalidInput(format!(
                    "{name} must be positive and finite, got {v}"
                ))));
            }
        }
        let g = grid(origin_x, origin_y, dx, ny, nx)?;
        let m = model.as_ref().map(|m| m.model.clone());
        let surface = m.as_ref().is_some_and(|m| m.target == "surface_distance");
        let settings = TrackerSettings {
            radius,
            r_big: R,
            grid: g,
            method: if surface {
                Method::Splat(isotrack_core::surface::SplatSettings::for_spacing(d))
            } else {
                Method::Centroid
            },
            features: Some(isotrack_core::features::FeatureParams { d, h, rho0, k }),
        };
        let tracker = Tracker::new(settings, m).map_err(core_err)?;
        *out = Box::into_raw(Box::new(IsotrackTracker {
            tracker,
            last: TrackedFrame::default(),
        }));
        Ok(())
    })
}

/// Release a tracker (NULL is a no-op).
///
/// # Safety
/// `tracker` is NULL or was returned by isotrack_tracker_new() and not freed yet.
#[no_mangle]
pub unsafe extern "C" fn isotrack_tracker_free(tracker: *mut IsotrackTracker) {
    if !tracker.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(Box::from_raw(tracker))));
    }
}

/// Run the `stages` (ISOTRACK_STAGE_* bits) on one frame of n particles in id order:
/// positions_xy (2n interleaved float x, y, metres), pressure, density (n floats) and
/// neighbor counts (n int32) — what the simulation holds. The neighbor index is built once
/// and shared by every stage. Writes φ_i to `out_phi` (n doubles) with ISOTRACK_STAGE_PHI and
/// φ̂ (without the offset_c) to `out_phi_hat` (n doubles) with ISOTRACK_STAGE_LEARNED; either
/// may be NULL to skip it. The isolines stay in the tracker for isotrack_tracker_isolines().
/// For a paper model, results equal isotrack_zhu_bridson_grid / isotrack_model_predict /
/// isotrack_reconstruct_grid / isotrack_isolines called one by one; a surface model's φ̂ is
/// its prediction at the particles it is asked about, the clip −3.5 at the deep ones, and the
/// depth cap over both (docs/design.md §12), drawn by the splat.
/// Errors: ISOTRACK_ERR_NULL_POINTER, ISOTRACK_ERR_INVALID_ARGUMENT (non-finite positions
/// or features, unknown stage bits, ISOTRACK_STAGE_LEARNED without a model).
///
/// # Safety
/// Each input must hold the stated number of elements; outputs are NULL or writable.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn isotrack_tracker_frame(
    tracker: *mut IsotrackTracker,
    positions_xy: *const f32,
    pressure: *const f32,
    density: *const f32,
    neighbors: *const i32,
    n: usize,
    stages: u32,
    out_phi: *mut f64,
    out_phi_hat: *mut f64,
) -> IsotrackStatus {
    guard(|| {
        let t = tracker.as_mut().ok_or_else(|| null("tracker"))?;
        let all = ISOTRACK_STAGE_PHI | ISOTRACK_STAGE_TRUTH | ISOTRACK_STAGE_LEARNED;
        if stages & !all != 0 {
            return Err(invalid(format!("unknown stage bits {:#x}", stages & !all)));
        }
        if n.checked_mul(2).is_none() {
            return Err(invalid(format!("positions_xy: n = {n} particles overflows n * 2")));
        }
        check_ptr(positions_xy, n.wrapping_mul(2), "positions_xy")?;
        let fp = FrameParticles {
            positions: slice(positions_xy as *const [f32; 2], n, "positions_xy")?,
            pressure: slice(pressure, n, "pressure")?,
            density: slice(density, n, "density")?,
            neighbors: slice(neighbors, n, "neighbors")?,
        };
        let st = Stages {
            phi: stages & ISOTRACK_STAGE_PHI != 0,
            truth: stages & ISOTRACK_STAGE_TRUTH != 0,
            learned: stages & ISOTRACK_STAGE_LEARNED != 0,
            fields: false,
        };
        t.last = TrackedFrame::default();
        let out = t.tracker.frame(&fp, st, Values::Model).map_err(core_err)?;
        for (src, dst, name) in [
            (&out.phi, out_phi, "out_phi"),
            (&out.phi_hat, out_phi_hat, "out_phi_hat"),
        ] {
            if let (Some(v), false) = (src, dst.is_null()) {
                let o = slice_mut(dst, n, name)?;
                check_disjoint(o, name, fp.positions, "positions_xy")?;
                o.copy_from_slice(v);
            }
        }
        t.last = out;
        Ok(())
    })
}

/// The isolines of the last isotrack_tracker_frame() call: `which` is ISOTRACK_STAGE_TRUTH
/// (black) or ISOTRACK_STAGE_LEARNED (red). Output protocol and errors as for
/// isotrack_isolines() (size query with NULL buffers, ISOTRACK_ERR_BUFFER_TOO_SMALL);
/// ISOTRACK_ERR_INVALID_ARGUMENT when that stage did not run in the last frame.
///
/// # Safety
/// As for isotrack_isolines().
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn isotrack_tracker_isolines(
    tracker: *const IsotrackTracker,
    which: u32,
    out_xy: *mut f64,
    out_capacity_points: usize,
    out_offsets: *mut u32,
    out_capacity_lines: usize,
    n_points: *mut usize,
    n_lines: *mut usize,
) -> IsotrackStatus {
    guard(|| {
        zero_sizes(n_points, n_lines)?;
        let t = tracker.as_ref().ok_or_else(|| null("tracker"))?;
        let lines = match which {
            ISOTRACK_STAGE_TRUTH => t.last.truth.as_ref(),
            ISOTRACK_STAGE_LEARNED => t.last.learned.as_ref(),
            other => {
                return Err(invalid(format!(
                    "which must be ISOTRACK_STAGE_TRUTH or ISOTRACK_STAGE_LEARNED, got {other}"
                )))
            }
        }
        .ok_or_else(|| invalid("that stage did not run in the last isotrack_tracker_frame() call"))?;
        write_lines(
            lines,
            out_xy,
            out_capacity_points,
            out_offsets,
            out_capacity_lines,
            n_points,
            n_lines,
            &[],
        )
    })
}

/// Seconds each stage of the last frame took, ISOTRACK_TRACKER_TIMES doubles: neighbor
/// index, φ_i, ground-truth grid, ground-truth isolines, features, inference,
/// reconstruction M, learned isolines (0 for stages not run).
///
/// # Safety
/// `out_seconds` must hold ISOTRACK_TRACKER_TIMES doubles.
#[no_mangle]
pub unsafe extern "C" fn isotrack_tracker_times(
    tracker: *const IsotrackTracker,
    out_seconds: *mut f64,
) -> IsotrackStatus {
    guard(|| {
        let t = tracker.as_ref().ok_or_else(|| null("tracker"))?;
        if out_seconds.is_null() {
            return Err(null("out_seconds"));
        }
        let o = slice_mut(out_seconds, ISOTRACK_TRACKER_TIMES, "out_seconds")?;
        let s = t.last.times;
        o.copy_from_slice(&[
            s.index,
            s.phi,
            s.truth_grid,
            s.truth_contour,
            s.features,
            s.inference,
            s.reconstruct,
            s.learned_contour,
        ]);
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_grid_matches_core() {
        assert_eq!(ISOTRACK_MAX_GRID_NODES as usize, levelset::MAX_GRID_NODES);
    }

    #[test]
    fn panics_become_status() {
        let s = guard(|| panic!("boom"));
        assert_eq!(s, S::IsotrackErrPanic);
        let msg = unsafe { CStr::from_ptr(isotrack_last_error_message()) }
            .to_str()
            .unwrap()
            .to_string();
        assert!(msg.contains("boom"), "{msg}");
    }

    #[test]
    fn isolines_query_and_fill() {
        // A 4x4 field with one inside node in the middle-ish: one closed loop.
        let (ny, nx) = (4usize, 4usize);
        let mut f = vec![1.0f64; ny * nx];
        f[nx + 1] = -1.0;
        let (mut np, mut nl) = (0usize, 0usize);
        let s = unsafe {
            isotrack_isolines(
                f.as_ptr(),
                ny,
                nx,
                0.0,
                0.0,
                1.0,
                0.0,
                std::ptr::null_mut(),
                0,
                std::ptr::null_mut(),
                0,
                &mut np,
                &mut nl,
            )
        };
        assert_eq!(s, S::IsotrackOk);
        assert_eq!((np, nl), (5, 1));
        let mut xy = vec![0.0; 2 * np];
        let mut off = vec![7u32; nl];
        let s = unsafe {
            isotrack_isolines(
                f.as_ptr(),
                ny,
                nx,
                0.0,
                0.0,
                1.0,
                0.0,
                xy.as_mut_ptr(),
                np - 1,
                off.as_mut_ptr(),
                nl,
                &mut np,
                &mut nl,
            )
        };
        assert_eq!(s, S::IsotrackErrBufferTooSmall);
        assert_eq!((np, nl), (5, 1));
        let s = unsafe {
            isotrack_isolines(
                f.as_ptr(),
                ny,
                nx,
                0.0,
                0.0,
                1.0,
                0.0,
                xy.as_mut_ptr(),
                np,
                off.as_mut_ptr(),
                nl,
                &mut np,
                &mut nl,
            )
        };
        assert_eq!(s, S::IsotrackOk);
        assert_eq!(off, vec![0]);
        let lines = contour::isolines(
            &f,
            GridSpec {
                origin: [0.0, 0.0],
                dx: 1.0,
                ny,
                nx,
            },
            0.0,
        )
        .unwrap();
        let flat: Vec<f64> = lines[0].iter().flatten().copied().collect();
        assert_eq!(xy, flat);
    }

    #[test]
    fn bad_grids_are_invalid() {
        let mut out = [0.0f64; 4];
        let pos = [0.0f64, 0.0];
        let s = unsafe { isotrack_zhu_bridson_grid(pos.as_ptr(), 1, 0.5, 2.0, 0.0, 0.0, 1.0, 0, 2, out.as_mut_ptr()) };
        assert_eq!(s, S::IsotrackErrInvalidArgument);
        let s = unsafe {
            isotrack_zhu_bridson_grid(
                pos.as_ptr(),
                1,
                0.5,
                2.0,
                0.0,
                0.0,
                1.0,
                usize::MAX,
                2,
                out.as_mut_ptr(),
            )
        };
        assert_eq!(s, S::IsotrackErrInvalidArgument);
        let s = unsafe {
            isotrack_zhu_bridson_grid(
                pos.as_ptr(),
                usize::MAX,
                0.5,
                2.0,
                0.0,
                0.0,
                1.0,
                2,
                2,
                out.as_mut_ptr(),
            )
        };
        assert_eq!(s, S::IsotrackErrInvalidArgument);
        let s = unsafe { isotrack_zhu_bridson_grid(pos.as_ptr(), 1, 0.5, 2.0, 0.0, 0.0, 1.0, 2, 2, out.as_mut_ptr()) };
        assert_eq!(s, S::IsotrackOk);
    }

    #[test]
    fn corrupt_model_buffer() {
        let junk = [1u8, 2, 3, 4, 5, 6, 7, 8, 9];
        let mut m: *mut IsotrackModel = std::ptr::dangling_mut();
        let s = unsafe { isotrack_model_load_buffer(junk.as_ptr(), junk.len(), &mut m) };
        assert_eq!(s, S::IsotrackErrModel);
        assert!(m.is_null());
        let s = unsafe { isotrack_model_load_file(c"/nonexistent/model.safetensors".as_ptr(), &mut m) };
        assert_eq!(s, S::IsotrackErrIo);
    }
}
