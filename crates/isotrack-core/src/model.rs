//! The model file (design.md §5): safetensors with one weight and bias tensor per layer and JSON
//! metadata (format, version, arch, layers, activation, features, standardisation, offset).
//! Reading it needs no PyTorch.

use crate::error::{Error, Result};
use crate::mlp::{Activation, Mlp};
use safetensors::SafeTensors;
use std::collections::HashMap;

/// The newest model-file version this build reads.
pub const MODEL_FORMAT_VERSION: u32 = 1;
/// Feature names a model may use, in their canonical order.
pub const FEATURE_NAMES: [&str; 5] = ["x", "y", "p", "rho", "N"];

/// A loaded per-particle model: the network plus the standardisation around it.
#[derive(Clone, Debug)]
pub struct Model {
    pub arch: String,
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

impl Model {
    /// Parse a model file held in memory.
    pub fn from_bytes(bytes: &[u8]) -> Result<Model> {
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| merr(format!("not a readable safetensors model file ({e})")))?;
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| merr(format!("not a readable safetensors model file ({e})")))?;
        let meta: HashMap<String, String> = header.metadata().clone().unwrap_or_default();
        match meta.get("format").map(String::as_str) {
            Some("isotrack-model") => {}
            Some(other) => return Err(merr(format!("format is `{other}`, expected `isotrack-model`"))),
            None => return Err(merr("metadata has no `format` entry: not an isotrack model file")),
        }
        let version: u32 = meta
            .get("version")
            .and_then(|v| v.trim_matches('"').parse().ok())
            .ok_or_else(|| merr("metadata entry `version` is missing or not an integer"))?;
        if version > MODEL_FORMAT_VERSION {
            return Err(merr(format!(
                "model file version {version} is newer than this isotrack supports ({MODEL_FORMAT_VERSION})"
            )));
        }
        let arch = meta
            .get("arch")
            .cloned()
            .ok_or_else(|| merr("metadata entry `arch` is missing"))?;
        let arch = arch.trim_matches('"').to_string();
        if arch == "lstm" {
            return Err(merr(
                "the LSTM model runs in PyTorch only; native inference takes MLP models",
            ));
        }
        let layers: Vec<usize> = json(&meta, "layers")?;
        let activation: String = meta.get("activation").cloned().unwrap_or_else(|| "leaky_relu".into());
        let slope: f32 = meta.get("negative_slope").and_then(|s| s.parse().ok()).unwrap_or(0.01);
        let act = match activation.trim_matches('"') {
            "leaky_relu" => Activation::LeakyRelu(slope),
            "relu" => Activation::LeakyRelu(0.0),
            "none" => Activation::Identity,
            other => return Err(merr(format!("unknown activation `{other}`"))),
        };
        let features: Vec<String> = json(&meta, "features")?;
        for (i, f) in features.iter().enumerate() {
            if !FEATURE_NAMES.contains(&f.as_str()) {
                return Err(merr(format!("unknown feature `{f}` (known: x, y, p, rho, N)")));
            }
            if features[..i].contains(f) {
                return Err(merr(format!("duplicate feature `{f}` in {features:?}")));
            }
        }
        let feature_mean: Vec<f32> = json(&meta, "feature_mean")?;
        let feature_std: Vec<f32> = json(&meta, "feature_std")?;
        let target_mean: f32 = json(&meta, "target_mean")?;
        let target_std: f32 = json(&meta, "target_std")?;
        let offset_c: f64 = json(&meta, "offset_c")?;
        if layers.len() < 2 || layers[0] != features.len() || *layers.last().unwrap() != 1 {
            return Err(merr(format!(
                "layers {layers:?} do not fit {} features and one output",
                features.len()
            )));
        }
        if feature_mean.len() != features.len() || feature_std.len() != features.len() {
            return Err(merr("feature_mean/feature_std do not match the features"));
        }
        if feature_std
            .iter()
            .chain([&target_std])
            .any(|s| !(s.is_finite() && *s > 0.0))
            || feature_mean.iter().chain([&target_mean]).any(|m| !m.is_finite())
            || !offset_c.is_finite()
        {
            return Err(merr("standardisation statistics must be finite with positive std"));
        }
        let mut weights = Vec::new();
        for k in 0..layers.len() - 1 {
            let w = tensor(&st, &format!("layers.{k}.weight"), &[layers[k + 1], layers[k]])?;
            let b = tensor(&st, &format!("layers.{k}.bias"), &[layers[k + 1]])?;
            weights.push((w, b));
        }
        let mlp = Mlp::new(&layers, weights, act)?;
        Ok(Model {
            arch,
            features,
            feature_mean,
            feature_std,
            target_mean,
            target_std,
            offset_c,
            mlp,
            metadata: meta,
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

fn tensor(st: &SafeTensors, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
    let t = st
        .tensor(name)
        .map_err(|_| merr(format!("tensor `{name}` is missing")))?;
    if t.dtype() != safetensors::Dtype::F32 {
        return Err(merr(format!("tensor `{name}` is {:?}, expected F32", t.dtype())));
    }
    if t.shape() != shape {
        return Err(merr(format!(
            "tensor `{name}` has shape {:?}, expected {shape:?}",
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
