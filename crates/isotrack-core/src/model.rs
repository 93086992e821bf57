//! The model file (design.md §5): safetensors with one weight and bias tensor per layer and JSON
//! metadata (format, version, arch, layers, activation, features, standardisation, offset).
//! Reading it needs no PyTorch. [`ModelFile::parse`] is the schema, the one validator every
//! reader (Rust, C, Python) uses; [`Model`] is a parsed MLP ready for inference.

use crate::error::{Error, Result};
use crate::mlp::{Activation, Mlp};
use safetensors::SafeTensors;
use std::collections::HashMap;

/// The newest model-file version this build reads (and the Python package writes). Version 2
/// added `target`, `feature_set` and `units`; a version-1 file is the paper's pipeline
/// (`phi_zb`, `paper`, `m`).
pub const MODEL_FORMAT_VERSION: u32 = 2;
/// What a model predicts: the paper's φ_i (metres) or the learned surface's `s_i / d`.
pub const TARGETS: [(&str, &str); 2] = [("phi_zb", "m"), ("surface_distance", "d")];
/// The feature sets: the paper's five, or the invariant neighbourhood features.
pub const FEATURE_SETS: [&str; 2] = ["paper", "invariant"];
/// Feature names a model may use, in their canonical order.
pub const FEATURE_NAMES: [&str; 5] = ["x", "y", "p", "rho", "N"];

/// A loaded per-particle model: the network plus the standardisation around it.
#[derive(Clone, Debug)]
pub struct Model {
    pub arch: String,
    /// `phi_zb` or `surface_distance` (see [`ModelFile`]).
    pub target: String,
    /// `paper` or `invariant`.
    pub feature_set: String,
    pub features: Vec<String>,
    pub feature_mean: Vec<f32>,
    pub feature_std: Vec<f32>,
    pub target_mean: f32,
    pub target_std: f32,
    /// Calibration offset c added before the reconstruction, metres.
    pub offset_c: f64,
    pub mlp: Mlp,
    /// Every metadata entry, as stored (JSON strings).
    pub metadata: HashMap<String, String>,
}

fn merr(msg: impl Into<String>) -> Error {
    Error::Model(msg.into())
}

fn json<T: serde::de::DeserializeOwned>(meta: &HashMap<String, String>, key: &str) -> Result<T> {
    let raw = meta
        .get(key)
        .ok_or_else(|| merr(format!("metadata entry `{key}` is missing")))?;
    serde_json::from_str(raw).map_err(|e| merr(format!("metadata entry `{key}` is not valid: {e}")))
}

/// Architectures a model file may hold; the MLPs run natively, the LSTM in PyTorch only.
pub const ARCHS: [&str; 5] = ["linear", "one_layer", "proposed", "deep", "lstm"];
/// Activations between MLP layers (never after the last one).
pub const ACTIVATIONS: [&str; 2] = ["leaky_relu", "none"];
/// Metadata every model file carries (each a string; lists are JSON).
pub const REQUIRED_KEYS: [&str; 12] = [
    "format",
    "version",
    "arch",
    "layers",
    "activation",
    "negative_slope",
    "features",
    "feature_mean",
    "feature_std",
    "target_mean",
    "target_std",
    "offset_c",
];

/// The validated metadata of a model file: **the schema, defined once**. Every reader goes
/// through [`ModelFile::parse`] — native inference ([`Model::from_bytes`]), the C ABI, and
/// the Python package (`isotrack.modelfile.load_model_file` and `model_bytes` call it through
/// `_core.parse_model_file`), so they accept and refuse exactly the same files
/// (`tests/model_corpus/`, checked from both sides).
#[derive(Clone, Debug)]
pub struct ModelFile {
    pub version: u32,
    pub arch: String,
    pub layers: Vec<usize>,
    pub activation: String,
    pub negative_slope: f32,
    pub features: Vec<String>,
    pub feature_mean: Vec<f32>,
    pub feature_std: Vec<f32>,
    /// Target standardisation, metres.
    pub target_mean: f32,
    pub target_std: f32,
    /// Calibration offset c added before the reconstruction, metres.
    pub offset_c: f64,
    /// LSTM only: hidden size and window (frames per input sequence).
    pub hidden_size: Option<usize>,
    pub window: Option<usize>,
    /// `phi_zb` (φ_i, metres) or `surface_distance` (`s_i / d`).
    pub target: String,
    /// `paper` (x, y, p, rho, N) or `invariant` (`features::INVARIANT_FEATURES`).
    pub feature_set: String,
    /// Unit of the output: `m` or `d`.
    pub units: String,
    /// Every metadata entry, as stored (JSON strings).
    pub metadata: HashMap<String, String>,
}

/// Tensor name → shape an architecture with these layer sizes needs.
pub fn expected_shapes(arch: &str, layers: &[usize]) -> Result<Vec<(String, Vec<usize>)>> {
    if arch == "lstm" {
        if layers.len() != 3 || layers[2] != 1 {
            return Err(merr(format!(
                "lstm model needs layers [n_in, hidden, 1], got {layers:?}"
            )));
        }
        let (n_in, hid) = (layers[0], layers[1]);
        return Ok(vec![
            ("lstm.weight_ih_l0".into(), vec![4 * hid, n_in]),
            ("lstm.weight_hh_l0".into(), vec![4 * hid, hid]),
            ("lstm.bias_ih_l0".into(), vec![4 * hid]),
            ("lstm.bias_hh_l0".into(), vec![4 * hid]),
            ("head.weight".into(), vec![1, hid]),
            ("head.bias".into(), vec![1]),
        ]);
    }
    if layers.len() < 2 || layers.contains(&0) {
        return Err(merr(format!(
            "layers must list at least input and output sizes, all positive, got {layers:?}"
        )));
    }
    let mut out = Vec::new();
    for k in 0..layers.len() - 1 {
        out.push((format!("layers.{k}.weight"), vec![layers[k + 1], layers[k]]));
        out.push((format!("layers.{k}.bias"), vec![layers[k + 1]]));
    }
    Ok(out)
}

/// The safetensors framing, checked before the crate parses it, so a cut or damaged file
/// says "truncated" or "corrupt" rather than a parser's message.
fn check_framing(bytes: &[u8]) -> Result<()> {
    if bytes.len() < 8 {
        return Err(merr(format!(
            "file is truncated or not a safetensors file ({} bytes)",
            bytes.len()
        )));
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
    let rest = (bytes.len() - 8) as u64;
    if n > rest {
        return Err(merr(format!(
            "file is truncated or corrupt (header claims {n} bytes, file has {rest} after the length prefix)"
        )));
    }
    let header: serde_json::Value = std::str::from_utf8(&bytes[8..8 + n as usize])
        .ok()
        .and_then(|t| serde_json::from_str(t).ok())
        .ok_or_else(|| merr("corrupt safetensors header (not valid UTF-8 JSON)"))?;
    let obj = header
        .as_object()
        .ok_or_else(|| merr("corrupt safetensors header (not a JSON object)"))?;
    let data_len = rest - n;
    for (name, info) in obj {
        if name == "__metadata__" {
            continue;
        }
        let end = info
            .get("data_offsets")
            .and_then(|o| o.as_array())
            .filter(|o| o.len() == 2)
            .and_then(|o| o[1].as_u64())
            .ok_or_else(|| merr(format!("corrupt entry for tensor `{name}`")))?;
        if end > data_len {
            return Err(merr(format!(
                "file is truncated (tensor `{name}` ends at byte {end} of the data section, which has {data_len} bytes)"
            )));
        }
    }
    Ok(())
}

fn number<T: std::str::FromStr>(meta: &HashMap<String, String>, key: &str, what: &str) -> Result<T> {
    let raw = &meta[key];
    raw.trim()
        .parse()
        .map_err(|_| merr(format!("metadata `{key}` is not {what}: {raw:?}")))
}

impl ModelFile {
    /// Validate a model file held in memory: framing, metadata, tensors (names, shapes,
    /// float32, finite). Errors name the problem.
    pub fn parse(bytes: &[u8]) -> Result<ModelFile> {
        check_framing(bytes)?;
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|e| merr(format!("corrupt safetensors file ({e})")))?;
        let st = SafeTensors::deserialize(bytes).map_err(|e| merr(format!("corrupt tensor data ({e})")))?;
        let meta: HashMap<String, String> = header.metadata().clone().unwrap_or_default();
        if meta.is_empty() {
            return Err(merr("not an isotrack model file (no metadata)"));
        }
        match meta.get("format").map(String::as_str) {
            Some("isotrack-model") => {}
            other => {
                return Err(merr(format!(
                    "not an isotrack model file (format tag {other:?}, expected \"isotrack-model\")"
                )))
            }
        }
        let version: i64 = meta
            .get("version")
            .and_then(|v| v.trim().parse().ok())
            .ok_or_else(|| merr(format!("invalid model file version {:?}", meta.get("version"))))?;
        if version > i64::from(MODEL_FORMAT_VERSION) {
            return Err(merr(format!(
                "model file version {version} is newer than this isotrack supports ({MODEL_FORMAT_VERSION})"
            )));
        }
        if version < 1 {
            return Err(merr(format!("invalid model file version {version}")));
        }
        let missing: Vec<&str> = REQUIRED_KEYS
            .iter()
            .copied()
            .filter(|k| !meta.contains_key(*k))
            .collect();
        if !missing.is_empty() {
            return Err(merr(format!("model file metadata lacks {missing:?}")));
        }
        let arch = meta["arch"].clone();
        if !ARCHS.contains(&arch.as_str()) {
            return Err(merr(format!("unknown arch {arch:?}; expected one of {ARCHS:?}")));
        }
        let activation = meta["activation"].clone();
        if !ACTIVATIONS.contains(&activation.as_str()) {
            return Err(merr(format!(
                "unknown activation {activation:?}; expected {ACTIVATIONS:?}"
            )));
        }
        let layers: Vec<usize> = json(&meta, "layers")?;
        let negative_slope: f32 = number(&meta, "negative_slope", "a number")?;
        let features: Vec<String> = json(&meta, "features")?;
        let feature_mean: Vec<f32> = json(&meta, "feature_mean")?;
        let feature_std: Vec<f32> = json(&meta, "feature_std")?;
        let target_mean: f32 = number(&meta, "target_mean", "a number")?;
        let target_std: f32 = number(&meta, "target_std", "a number")?;
        let offset_c: f64 = number(&meta, "offset_c", "a number")?;
        if let Some(t) = meta.get("training") {
            serde_json::from_str::<serde_json::Value>(t).map_err(|_| merr("metadata `training` is not valid JSON"))?;
        }
        let opt = |key: &str| -> Result<Option<usize>> {
            meta.contains_key(key)
                .then(|| number(&meta, key, "an integer"))
                .transpose()
        };
        let (hidden_size, window) = (opt("hidden_size")?, opt("window")?);
        if arch == "lstm" {
            if window.is_none_or(|w| w < 1) {
                return Err(merr("lstm model file needs a positive `window`"));
            }
            if let Some(h) = hidden_size {
                if layers.len() == 3 && layers[1] != h {
                    return Err(merr(format!("hidden_size {h} does not match layers {layers:?}")));
                }
            }
        }
        let shapes = expected_shapes(&arch, &layers)?;
        let names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
        let mut missing_t: Vec<&str> = shapes
            .iter()
            .map(|(n, _)| n.as_str())
            .filter(|n| !names.iter().any(|m| m == n))
            .collect();
        missing_t.sort();
        if !missing_t.is_empty() {
            return Err(merr(format!("missing tensor(s) {missing_t:?} for arch {arch:?}")));
        }
        let mut extra: Vec<&String> = names.iter().filter(|n| !shapes.iter().any(|(m, _)| m == *n)).collect();
        extra.sort();
        if !extra.is_empty() {
            return Err(merr(format!("unexpected tensor(s) {extra:?} for arch {arch:?}")));
        }
        for (name, shape) in &shapes {
            tensor(&st, name, shape, &layers)?;
        }
        let n_in = if arch == "lstm" { layers[0] - 1 } else { layers[0] };
        let text = |key: &str, default: &str| -> Result<String> {
            match meta.get(key) {
                Some(v) => Ok(v.clone()),
                None if version == 1 => Ok(default.to_string()),
                None => Err(merr(format!("model file metadata lacks [{key:?}]"))),
            }
        };
        let (target, feature_set, units) = (
            text("target", "phi_zb")?,
            text("feature_set", "paper")?,
            text("units", "m")?,
        );
        let want_units = TARGETS
            .iter()
            .find(|(t, _)| *t == target)
            .map(|(_, u)| *u)
            .ok_or_else(|| {
                merr(format!(
                    "unknown target {target:?}; expected one of {:?}",
                    TARGETS.map(|(t, _)| t)
                ))
            })?;
        if units != want_units {
            return Err(merr(format!(
                "target {target:?} is in units {want_units:?}, the file says {units:?}"
            )));
        }
        let allowed: &[&str] = match feature_set.as_str() {
            "paper" => &FEATURE_NAMES,
            "invariant" => &crate::features::INVARIANT_FEATURES,
            other => {
                return Err(merr(format!(
                    "unknown feature_set {other:?}; expected one of {FEATURE_SETS:?}"
                )))
            }
        };
        for (i, f) in features.iter().enumerate() {
            if !allowed.contains(&f.as_str()) {
                return Err(merr(format!(
                    "unknown feature name `{f}` for feature_set {feature_set:?}; allowed: {allowed:?}"
                )));
            }
            if features[..i].contains(f) {
                return Err(merr(format!("duplicate feature names in {features:?}")));
            }
        }
        if features.len() != n_in || *layers.last().unwrap() != 1 {
            return Err(merr(format!(
                "{} features {features:?} but the network takes {n_in} inputs (layers {layers:?}, one output)",
                features.len()
            )));
        }
        for (key, v) in [("feature_mean", &feature_mean), ("feature_std", &feature_std)] {
            if v.len() != features.len() {
                return Err(merr(format!(
                    "{key} has {} values for {} features",
                    v.len(),
                    features.len()
                )));
            }
        }
        if feature_std.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(merr(format!(
                "feature_std must be finite and positive, got {feature_std:?}"
            )));
        }
        if !(target_std.is_finite() && target_std > 0.0) {
            return Err(merr(format!(
                "target_std must be finite and positive, got {target_std}"
            )));
        }
        if feature_mean.iter().chain([&target_mean]).any(|m| !m.is_finite()) || !offset_c.is_finite() {
            return Err(merr("feature_mean, target_mean and offset_c must be finite"));
        }
        if !negative_slope.is_finite() {
            return Err(merr("negative_slope must be finite"));
        }
        Ok(ModelFile {
            version: version as u32,
            arch,
            layers,
            activation,
            negative_slope,
            features,
            feature_mean,
            feature_std,
            target_mean,
            target_std,
            offset_c,
            hidden_size,
            window,
            target,
            feature_set,
            units,
            metadata: meta,
        })
    }
}

impl Model {
    /// Parse a model file held in memory for native inference (MLP archs).
    pub fn from_bytes(bytes: &[u8]) -> Result<Model> {
        let f = ModelFile::parse(bytes)?;
        if f.arch == "lstm" {
            return Err(merr(
                "the LSTM model runs in PyTorch only; native inference takes MLP models",
            ));
        }
        let st = SafeTensors::deserialize(bytes).map_err(|e| merr(format!("corrupt tensor data ({e})")))?;
        let act = match f.activation.as_str() {
            "leaky_relu" => Activation::LeakyRelu(f.negative_slope),
            _ => Activation::Identity,
        };
        let mut weights = Vec::new();
        for k in 0..f.layers.len() - 1 {
            let w = tensor(
                &st,
                &format!("layers.{k}.weight"),
                &[f.layers[k + 1], f.layers[k]],
                &f.layers,
            )?;
            let b = tensor(&st, &format!("layers.{k}.bias"), &[f.layers[k + 1]], &f.layers)?;
            weights.push((w, b));
        }
        let mlp = Mlp::new(&f.layers, weights, act)?;
        Ok(Model {
            arch: f.arch,
            target: f.target,
            feature_set: f.feature_set,
            features: f.features,
            feature_mean: f.feature_mean,
            feature_std: f.feature_std,
            target_mean: f.target_mean,
            target_std: f.target_std,
            offset_c: f.offset_c,
            mlp,
            metadata: f.metadata,
        })
    }

    /// Read a model file from disk.
    pub fn load(path: &std::path::Path) -> Result<Model> {
        let bytes = std::fs::read(path).map_err(|e| merr(format!("cannot read {}: {e}", path.display())))?;
        Model::from_bytes(&bytes)
    }

    pub fn n_features(&self) -> usize {
        self.features.len()
    }

    /// Predict φ̂ (metres, without the offset) for `n` rows of raw features (row-major
    /// `(n, n_features)`, in the model's feature order) into `out`.
    pub fn predict_into(&self, features: &[f32], out: &mut [f32]) -> Result<()> {
        let k = self.n_features();
        if features.len() != out.len() * k {
            return Err(Error::InvalidInput(format!(
                "features hold {} values; expected {} rows x {k} features",
                features.len(),
                out.len()
            )));
        }
        // A branch-free scan (vectorised) first; the position only when it fails.
        let all_finite = features.iter().fold(true, |ok, v| ok & v.is_finite());
        if let Some(i) = (!all_finite)
            .then(|| features.iter().position(|v| !v.is_finite()))
            .flatten()
        {
            return Err(Error::InvalidInput(format!(
                "features must be finite; row {} has {}",
                i / k,
                features[i]
            )));
        }
        let scale: Vec<f32> = self.feature_std.iter().map(|s| 1.0 / s).collect();
        self.mlp.forward(features, &self.feature_mean, &scale, out);
        let (m, s) = (self.target_mean, self.target_std);
        out.iter_mut().for_each(|v| *v = *v * s + m);
        Ok(())
    }
}

fn tensor(st: &SafeTensors, name: &str, shape: &[usize], layers: &[usize]) -> Result<Vec<f32>> {
    let t = st
        .tensor(name)
        .map_err(|_| merr(format!("missing tensor(s) [{name:?}]")))?;
    if t.dtype() != safetensors::Dtype::F32 {
        return Err(merr(format!("tensor `{name}` is {:?}, expected float32", t.dtype())));
    }
    if t.shape() != shape {
        return Err(merr(format!(
            "tensor `{name}` has shape {:?} but layers {layers:?} need {shape:?}",
            t.shape()
        )));
    }
    let v: Vec<f32> = t
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if v.iter().any(|x| !x.is_finite()) {
        return Err(merr(format!("tensor `{name}` holds non-finite values")));
    }
    Ok(v)
}
