//! A spinning fork-join team for the solver's short parallel passes.
//!
//! A solver step is a handful of parallel passes of 0.1–1 ms each at 1.5k–10k particles.
//! Rayon's idle workers sleep in the kernel between passes and are woken for the next one;
//! on the 2-core machine the project is measured on that hand-off cost most of the second
//! core (measured, `isotrack bench`'s `sph` and `solver` sections and design.md §11: a 10k
//! WCSPH step ran as fast on two threads as on one). Here the helpers spin (yielding to
//! other runnable threads) for [`SPIN`] after a pass before they park, so back-to-back
//! passes start on both cores at once — the policy of OpenMP runtimes and game job systems.
//!
//! The passes keep their rayon iterator chains (`zip`, `par_chunks_mut`, `enumerate`): the
//! chain's producer is split into pieces of a fixed number of items, and the caller and the
//! helpers take the pieces one at a time. Every item is computed by the same closure as
//! before and results go back in item order, so the results are bit-identical for any
//! number of threads and any assignment of pieces to threads.
//!
//! The thread count is rayon's (`rayon::current_num_threads()`: `RAYON_NUM_THREADS`, or the
//! pool a caller installed), so a pool of one runs every pass inline on the calling thread.
//! A pass started while another thread's pass holds the team, or from inside a pass, runs
//! on rayon instead.

use rayon::iter::plumbing::{Producer, ProducerCallback};
use rayon::prelude::*;
use std::cell::UnsafeCell;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering::*};
use std::sync::{Mutex, OnceLock};
use std::thread::Thread;
use std::time::{Duration, Instant};

/// How long an idle helper keeps looking for the next pass before it parks. Longer than the
/// gaps between a step's passes (the serial counting sort: tens of µs at 10k particles) and
/// between the steps of a frame; short next to a displayed frame, so a helper does not hold
/// a core between frames.
pub const SPIN: Duration = Duration::from_micros(500);

type Job = dyn Fn(usize) + Sync;

/// One parallel pass, on the caller's stack while it runs.
struct Region {
    job: *const Job,
    /// The pieces not yet taken, `lo | hi << 32`: the caller takes them from the front, the
    /// helpers from the back, so each thread walks memory in order (rayon's halves do too;
    /// interleaved pieces were slower at 100k particles).
    span: AtomicU64,
    done: AtomicUsize,
    /// Helpers that may still join (the caller's thread count minus one).
    seats: AtomicUsize,
    panic: Mutex<Option<Box<dyn std::any::Any + Send>>>,
}

impl Region {
    /// The next piece from the front (or the back), if any is left.
    fn take(&self, front: bool) -> Option<usize> {
        let mut cur = self.span.load(Acquire);
        loop {
            let (lo, hi) = (cur & 0xffff_ffff, cur >> 32);
            if lo >= hi {
                return None;
            }
            let (next, c) = if front {
                (cur + 1, lo)
            } else {
                (cur - (1 << 32), hi - 1)
            };
            match self.span.compare_exchange_weak(cur, next, AcqRel, Acquire) {
                Ok(_) => return Some(c as usize),
                Err(now) => cur = now,
            }
        }
    }

    /// Take pieces until none are left.
    fn work(&self, front: bool) {
        // SAFETY: `job` outlives the region: the caller returns only after every piece is
        // done and no helper is inside it (`Team::run`).
        let job = unsafe { &*self.job };
        while let Some(c) = self.take(front) {
            if let Err(e) = catch_unwind(AssertUnwindSafe(|| job(c))) {
                self.panic.lock().unwrap_or_else(|p| p.into_inner()).get_or_insert(e);
            }
            self.done.fetch_add(1, Release);
        }
    }
}

struct Shared {
    epoch: AtomicU64,
    region: AtomicPtr<Region>,
    /// Helpers between reading `region` and leaving it.
    inside: AtomicUsize,
    sleepers: AtomicUsize,
}

struct Team {
    shared: &'static Shared,
    helpers: Vec<Thread>,
    busy: AtomicBool,
}

static TEAM: OnceLock<Option<Team>> = OnceLock::new();

thread_local! {
    static IN_PASS: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn team() -> Option<&'static Team> {
    TEAM.get_or_init(|| {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let want = rayon::current_num_threads().max(cores).saturating_sub(1);
        if want == 0 {
            return None;
        }
        let shared: &'static Shared = Box::leak(Box::new(Shared {
            epoch: AtomicU64::new(0),
            region: AtomicPtr::new(std::ptr::null_mut()),
            inside: AtomicUsize::new(0),
            sleepers: AtomicUsize::new(0),
        }));
        let mut helpers = Vec::with_capacity(want);
        for k in 0..want {
            let spawned = std::thread::Builder::new()
                .name(format!("isotrack-team-{k}"))
                .spawn(move || helper(shared));
            match spawned {
                Ok(h) => helpers.push(h.thread().clone()),
                Err(_) => break,
            }
        }
        (!helpers.is_empty()).then_some(Team {
            shared,
            helpers,
            busy: AtomicBool::new(false),
        })
    })
    .as_ref()
}

fn helper(sh: &'static Shared) {
    let mut seen = sh.epoch.load(Acquire);
    loop {
        // Wait for the next pass: spin, then yield, then park.
        let t0 = Instant::now();
        let mut spins = 0u32;
        loop {
            let e = sh.epoch.load(Acquire);
            if e != seen {
                seen = e;
                break;
            }
            spins += 1;
            if spins < 256 {
                std::hint::spin_loop();
            } else if t0.elapsed() < SPIN {
                std::thread::yield_now();
            } else {
                sh.sleepers.fetch_add(1, SeqCst);
                if sh.epoch.load(SeqCst) == seen {
                    std::thread::park();
                }
                sh.sleepers.fetch_sub(1, SeqCst);
                spins = 0;
            }
        }
        sh.inside.fetch_add(1, SeqCst);
        let r = sh.region.load(SeqCst);
        if !r.is_null() {
            // SAFETY: the caller clears `region` and then waits until `inside` is 0 before
            // the region leaves its stack; we entered `inside` before reading the pointer.
            let r = unsafe { &*r };
            if r.seats.fetch_update(AcqRel, Acquire, |s| s.checked_sub(1)).is_ok() {
                r.work(false);
            }
        }
        sh.inside.fetch_sub(1, SeqCst);
    }
}

impl Team {
    fn run(&self, n: usize, threads: usize, job: &(dyn Fn(usize) + Sync)) {
        let sh = self.shared;
        // SAFETY (lifetime erasure): the region, and with it `job`, is used by helpers only
        // until this function returns (see the waits below).
        let job: &'static Job = unsafe { std::mem::transmute::<&(dyn Fn(usize) + Sync), &'static Job>(job) };
        let region = Region {
            job,
            span: AtomicU64::new((n as u64) << 32),
            done: AtomicUsize::new(0),
            seats: AtomicUsize::new(threads - 1),
            panic: Mutex::new(None),
        };
        sh.region.store(&region as *const Region as *mut Region, SeqCst);
        sh.epoch.fetch_add(1, SeqCst);
        if sh.sleepers.load(SeqCst) > 0 {
            for t in &self.helpers {
                t.unpark();
            }
        }
        region.work(true);
        while region.done.load(Acquire) < n {
            std::hint::spin_loop();
        }
        sh.region.store(std::ptr::null_mut(), SeqCst);
        while sh.inside.load(SeqCst) != 0 {
            std::hint::spin_loop();
        }
        if let Some(e) = region.panic.into_inner().unwrap_or_else(|p| p.into_inner()) {
            resume_unwind(e);
        }
    }
}

/// The environment variable that turns the team off: `ISOTRACK_SPIN=0` runs every pass on
/// rayon's (sleeping) workers instead, e.g. where spinning threads are unwelcome; also the
/// baseline `isotrack bench` times the team against.
pub const SPIN_ENV: &str = "ISOTRACK_SPIN";

/// Whether passes go to the team (`ISOTRACK_SPIN` is not "0"; read at every pass, so the
/// bench can switch it between samples).
pub fn enabled() -> bool {
    std::env::var_os(SPIN_ENV).is_none_or(|v| v != "0")
}

/// Runs `job(0..n)`, each index once, on the team (or inline, or on rayon; see the module
/// header). Returns when every call has returned.
pub fn run(n: usize, job: &(dyn Fn(usize) + Sync)) {
    assert!(n < 1 << 32, "a pass of {n} pieces");
    let threads = rayon::current_num_threads();
    if !enabled() {
        (0..n).into_par_iter().for_each(job);
        return;
    }
    if n <= 1 || threads <= 1 {
        (0..n).for_each(job);
        return;
    }
    let Some(team) = team() else {
        (0..n).for_each(job);
        return;
    };
    let nested = IN_PASS.with(|f| f.get());
    if nested || team.busy.compare_exchange(false, true, Acquire, Relaxed).is_err() {
        (0..n).into_par_iter().for_each(job);
        return;
    }
    struct Free<'a>(&'a AtomicBool);
    impl Drop for Free<'_> {
        fn drop(&mut self) {
            IN_PASS.with(|f| f.set(false));
            self.0.store(false, Release);
        }
    }
    IN_PASS.with(|f| f.set(true));
    let _free = Free(&team.busy);
    team.run(n, threads.min(team.helpers.len() + 1), job);
}

/// A cell each index of [`run`] touches alone.
struct Slots<T>(Vec<UnsafeCell<Option<T>>>);
// SAFETY: slot `c` is accessed only by the one call of `run`'s job with index `c`.
unsafe impl<T: Send> Sync for Slots<T> {}

impl<T> Slots<T> {
    /// # Safety
    /// Only the one call of `run`'s job with index `c` may touch slot `c`.
    #[allow(clippy::mut_from_ref)]
    unsafe fn slot(&self, c: usize) -> &mut Option<T> {
        unsafe { &mut *self.0[c].get() }
    }
}

/// Split `p` (of `len` items) into pieces of `piece` items, in order.
fn split<P: Producer>(mut p: P, len: usize, piece: usize) -> Vec<P> {
    let piece = piece.max(1);
    let mut out = Vec::with_capacity(len.div_ceil(piece));
    let mut left = len;
    while left > piece {
        let (a, b) = p.split_at(piece);
        out.push(a);
        p = b;
        left -= piece;
    }
    out.push(p);
    out
}

struct MapCb<'f, F> {
    len: usize,
    piece: usize,
    f: &'f F,
}

impl<T, R: Send, F: Fn(T) -> R + Sync> ProducerCallback<T> for MapCb<'_, F> {
    type Output = Vec<R>;
    fn callback<P: Producer<Item = T>>(self, producer: P) -> Vec<R> {
        let pieces = Slots(
            split(producer, self.len, self.piece)
                .into_iter()
                .map(|p| UnsafeCell::new(Some(p)))
                .collect(),
        );
        let outs: Slots<Vec<R>> = Slots((0..pieces.0.len()).map(|_| UnsafeCell::new(None)).collect());
        let f = self.f;
        let (ps, os) = (&pieces, &outs);
        run(pieces.0.len(), &|c| {
            // SAFETY: index `c` is this call's alone.
            let p = unsafe { ps.slot(c) }.take().expect("each piece runs once");
            let r: Vec<R> = p.into_iter().map(f).collect();
            *unsafe { os.slot(c) } = Some(r);
        });
        outs.0
            .into_iter()
            .flat_map(|s| s.into_inner().expect("every piece ran"))
            .collect()
    }
}

/// `iter.map(f).collect()`, in item order, with pieces of `piece` items on the team.
pub fn map_collect<I, R, F>(iter: I, piece: usize, f: F) -> Vec<R>
where
    I: IndexedParallelIterator,
    R: Send,
    F: Fn(I::Item) -> R + Sync,
{
    let len = iter.len();
    iter.with_producer(MapCb { len, piece, f: &f })
}

/// `iter.for_each(f)` with pieces of `piece` items on the team.
pub fn for_each<I, F>(iter: I, piece: usize, f: F)
where
    I: IndexedParallelIterator,
    F: Fn(I::Item) + Sync,
{
    map_collect(iter, piece, f);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_once_in_order_for_any_pool() {
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                for n in [0usize, 1, 5, 256, 1000, 10_007] {
                    for piece in [1usize, 7, 256, 20_000] {
                        let mut v = vec![0u64; n];
                        for_each(v.par_iter_mut().enumerate(), piece, |(i, x)| *x += i as u64 * 3 + 1);
                        assert!(v.iter().enumerate().all(|(i, &x)| x == i as u64 * 3 + 1));
                        let out = map_collect(v.par_chunks(10).enumerate(), piece, |(c, s)| (c, s.len()));
                        assert_eq!(out.len(), n.div_ceil(10));
                        assert!(out.iter().enumerate().all(|(k, &(c, _))| k == c));
                        assert_eq!(out.iter().map(|&(_, l)| l).sum::<usize>(), n);
                    }
                }
            });
        }
    }

    #[test]
    fn a_pass_inside_a_pass_and_passes_from_many_threads_complete() {
        let total = AtomicUsize::new(0);
        std::thread::scope(|s| {
            for _ in 0..4 {
                s.spawn(|| {
                    for _ in 0..50 {
                        run(8, &|_| {
                            run(4, &|_| {
                                total.fetch_add(1, Relaxed);
                            })
                        });
                    }
                });
            }
        });
        assert_eq!(total.load(Relaxed), 4 * 50 * 8 * 4);
    }

    #[test]
    fn a_panic_in_a_pass_reaches_the_caller_and_the_team_recovers() {
        let r = catch_unwind(|| {
            run(64, &|c| {
                if c == 37 {
                    panic!("piece 37");
                }
            })
        });
        let msg = r.expect_err("the panic must propagate");
        assert_eq!(msg.downcast_ref::<&str>(), Some(&"piece 37"));
        let count = AtomicUsize::new(0);
        run(64, &|_| {
            count.fetch_add(1, Relaxed);
        });
        assert_eq!(count.load(Relaxed), 64);
    }
}
