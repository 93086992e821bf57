//! Native MLP inference: batched, cache-blocked f32 matrix products (`matrixmultiply`, which
//! picks AVX2/FMA or SSE kernels at run time) over blocks of rows, in parallel with rayon.
//! Each block's activations stay in cache from layer to layer.

use crate::error::{Error, Result};
use rayon::prelude::*;

/// Rows per block: activations of the widest layer stay in L2.
const BLOCK: usize = 256;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    /// `max(x, slope·x)` between layers (never after the last).
    LeakyRelu(f32),
    /// No activation (a linear model).
    Identity,
}

/// A fully connected network: `layers[k] → layers[k+1]`, weights `(out, in)` row-major.
#[derive(Clone, Debug)]
pub struct Mlp {
    pub layers: Vec<usize>,
    weights: Vec<Vec<f32>>,
    biases: Vec<Vec<f32>>,
    pub activation: Activation,
}

impl Mlp {
    pub fn new(layers: &[usize], wb: Vec<(Vec<f32>, Vec<f32>)>, activation: Activation) -> Result<Self> {
        if layers.len() < 2 || wb.len() != layers.len() - 1 || layers.contains(&0) {
            return Err(Error::Model(format!("inconsistent layer sizes {layers:?}")));
        }
        for (k, (w, b)) in wb.iter().enumerate() {
            if w.len() != layers[k] * layers[k + 1] || b.len() != layers[k + 1] {
                return Err(Error::Model(format!("layer {k} weights do not match sizes {layers:?}")));
            }
        }
        let (weights, biases) = wb.into_iter().unzip();
        Ok(Mlp { layers: layers.to_vec(), weights, biases, activation })
    }

    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.weights.iter().map(Vec::len).sum::<usize>() + self.biases.iter().map(Vec::len).sum::<usize>()
    }

    /// `out[r] = net((x[r] − mean)·scale)` for row-major `x` of shape `(out.len(), layers[0])`.
    pub fn forward(&self, x: &[f32], mean: &[f32], scale: &[f32], out: &mut [f32]) {
        let nin = self.layers[0];
        let widest = *self.layers.iter().max().unwrap();
        out.par_chunks_mut(BLOCK).enumerate().for_each_init(
            || (vec![0.0f32; BLOCK * widest], vec![0.0f32; BLOCK * widest]),
            |(a, b), (blk, out)| {
                let rows = out.len();
                let x = &x[blk * BLOCK * nin..(blk * BLOCK + rows) * nin];
                for r in 0..rows {
                    for c in 0..nin {
                        a[r * nin + c] = (x[r * nin + c] - mean[c]) * scale[c];
                    }
                }
                let last = self.weights.len() - 1;
                for (k, (w, bias)) in self.weights.iter().zip(&self.biases).enumerate() {
                    let (n_in, n_out) = (self.layers[k], self.layers[k + 1]);
                    for r in 0..rows {
                        b[r * n_out..(r + 1) * n_out].copy_from_slice(bias);
                    }
                    // b (rows × n_out) += a (rows × n_in) · wᵀ (n_in × n_out); w is (n_out, n_in).
                    unsafe {
                        matrixmultiply::sgemm(
                            rows, n_in, n_out, 1.0,
                            a.as_ptr(), n_in as isize, 1,
                            w.as_ptr(), 1, n_in as isize,
                            1.0,
                            b.as_mut_ptr(), n_out as isize, 1,
                        );
                    }
                    if k < last {
                        if let Activation::LeakyRelu(s) = self.activation {
                            for v in &mut b[..rows * n_out] {
                                if *v < 0.0 {
                                    *v *= s;
                                }
                            }
                        }
                    }
                    std::mem::swap(a, b);
                }
                out.copy_from_slice(&a[..rows]);
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Straightforward reference forward pass in f64.
    fn reference(m: &Mlp, x: &[f32]) -> Vec<f64> {
        let nin = m.layers[0];
        x.chunks(nin)
            .map(|row| {
                let mut a: Vec<f64> = row.iter().map(|&v| v as f64).collect();
                for (k, (w, b)) in m.weights.iter().zip(&m.biases).enumerate() {
                    let (n_in, n_out) = (m.layers[k], m.layers[k + 1]);
                    let mut z: Vec<f64> = (0..n_out)
                        .map(|o| b[o] as f64 + (0..n_in).map(|i| w[o * n_in + i] as f64 * a[i]).sum::<f64>())
                        .collect();
                    if k + 1 < m.weights.len() {
                        if let Activation::LeakyRelu(s) = m.activation {
                            z.iter_mut().for_each(|v| if *v < 0.0 { *v *= s as f64 });
                        }
                    }
                    a = z;
                }
                a[0]
            })
            .collect()
    }

    #[test]
    fn blocked_forward_matches_reference_for_any_batch_size() {
        let layers = [5, 64, 32, 1];
        let mut seed = 1u32;
        let mut rnd = || {
            seed = seed.wrapping_mul(1664525).wrapping_add(1013904223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        };
        let wb: Vec<(Vec<f32>, Vec<f32>)> = (0..3)
            .map(|k| {
                ((0..layers[k] * layers[k + 1]).map(|_| rnd()).collect(), (0..layers[k + 1]).map(|_| rnd()).collect())
            })
            .collect();
        let m = Mlp::new(&layers, wb, Activation::LeakyRelu(0.01)).unwrap();
        for n in [1usize, 7, 256, 257, 1000] {
            let x: Vec<f32> = (0..n * 5).map(|_| rnd() * 4.0).collect();
            let mut out = vec![0.0; n];
            m.forward(&x, &[0.0; 5], &[1.0; 5], &mut out);
            let r = reference(&m, &x);
            for i in 0..n {
                assert!((out[i] as f64 - r[i]).abs() < 1e-5, "n={n} row {i}: {} vs {}", out[i], r[i]);
            }
        }
    }
}
