//! Native MLP inference: batched, cache-blocked f32 matrix products (`matrixmultiply`, which
//! picks AVX2/FMA or SSE kernels at run time) over blocks of rows, in parallel with rayon.
//! Each block's activations stay in cache from layer to layer.

use crate::error::{Error, Result};
use rayon::prelude::*;

/// Rows per block: activations of the widest layer stay in L2.
const BLOCK: usize = 256;
/// Fewest rows the fused kernel splits across threads.
const PAR_MIN_ROWS: usize = 4096;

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
        Ok(Mlp {
            layers: layers.to_vec(),
            weights,
            biases,
            activation,
        })
    }

    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.weights.iter().map(Vec::len).sum::<usize>() + self.biases.iter().map(Vec::len).sum::<usize>()
    }

    /// `out[r] = net((x[r] − mean)·scale)` for row-major `x` of shape `(out.len(), layers[0])`.
    ///
    /// Two-hidden-layer nets of widths 64 and 32 with at most 8 inputs (the proposed
    /// architecture) take a fused per-row kernel (weights transposed, activations in
    /// registers, AVX2+FMA when the CPU has it); others take blocked `sgemm`. Results agree
    /// with an exact evaluation to f32 rounding (the summation order differs by path).
    pub fn forward(&self, x: &[f32], mean: &[f32], scale: &[f32], out: &mut [f32]) {
        if self.layers.len() == 4 && self.layers[1] == 64 && self.layers[2] == 32 && self.layers[0] <= 8 {
            let slope = self.slope();
            return self.forward_fused::<64, 32>(x, mean, scale, out, Kernel::best(slope));
        }
        self.forward_gemm(x, mean, scale, out)
    }

    fn slope(&self) -> f32 {
        match self.activation {
            Activation::LeakyRelu(s) => s,
            Activation::Identity => 1.0,
        }
    }

    fn forward_fused<const H1: usize, const H2: usize>(
        &self,
        x: &[f32],
        mean: &[f32],
        scale: &[f32],
        out: &mut [f32],
        kernel: Kernel,
    ) {
        let nin = self.layers[0];
        let slope = self.slope();
        // Transposed weights (in, out); the input standardisation folded into layer 0:
        // W0·((x − mean)·scale) + b0 = (W0·diag(scale))·x + (b0 − W0·diag(scale)·mean).
        let mut w0t = [[0.0f32; H1]; 8];
        let mut b0 = [0.0f32; H1];
        for o in 0..H1 {
            let mut b = self.biases[0][o];
            for c in 0..nin {
                let w = self.weights[0][o * nin + c] * scale[c];
                w0t[c][o] = w;
                b -= w * mean[c];
            }
            b0[o] = b;
        }
        let mut w1t = vec![[0.0f32; H2]; H1];
        for o in 0..H2 {
            for c in 0..H1 {
                w1t[c][o] = self.weights[1][o * H1 + c];
            }
        }
        let mut b1 = [0.0f32; H2];
        b1.copy_from_slice(&self.biases[1]);
        let mut w2 = [0.0f32; H2];
        w2.copy_from_slice(&self.weights[2]);
        let b2 = self.biases[2][0];
        let k = Fused {
            nin,
            w0t: &w0t,
            b0: &b0,
            w1t: &w1t,
            b1: &b1,
            w2: &w2,
            b2,
            slope,
            kernel,
        };
        let run = |(blk, out): (usize, &mut [f32])| {
            let x = &x[blk * BLOCK * nin..(blk * BLOCK + out.len()) * nin];
            k.rows(x, out);
        };
        // On the calling thread when there is little to split or no one to split with: a
        // hand-off to the pool costs wake-ups (measured, 2 cores: 2 threads give 1.1x at 1.5k
        // rows in a tight loop and less when the pool has gone to sleep; 1.5x at 10k).
        if out.len() < PAR_MIN_ROWS || rayon::current_num_threads() == 1 {
            out.chunks_mut(BLOCK).enumerate().for_each(run);
        } else {
            out.par_chunks_mut(BLOCK).enumerate().for_each(run);
        }
    }

    fn forward_gemm(&self, x: &[f32], mean: &[f32], scale: &[f32], out: &mut [f32]) {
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
                            rows,
                            n_in,
                            n_out,
                            1.0,
                            a.as_ptr(),
                            n_in as isize,
                            1,
                            w.as_ptr(),
                            1,
                            n_in as isize,
                            1.0,
                            b.as_mut_ptr(),
                            n_out as isize,
                            1,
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

/// The instruction set of the fused kernel, chosen at run time.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Kernel {
    Scalar,
    Avx2,
    Avx512,
}

impl Kernel {
    /// The widest the CPU supports. (AVX-512 computes LeakyReLU as max(v, s·v), which needs
    /// 0 ≤ s ≤ 1: always so for trained models.)
    fn best(slope: f32) -> Kernel {
        #[cfg(target_arch = "x86_64")]
        {
            if (0.0..=1.0).contains(&slope) && std::arch::is_x86_feature_detected!("avx512f") {
                return Kernel::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return Kernel::Avx2;
            }
        }
        let _ = slope;
        Kernel::Scalar
    }
}

/// The fused 2-hidden-layer kernel's prepared weights.
struct Fused<'a, const H1: usize, const H2: usize> {
    nin: usize,
    w0t: &'a [[f32; H1]; 8],
    b0: &'a [f32; H1],
    w1t: &'a [[f32; H2]],
    b1: &'a [f32; H2],
    w2: &'a [f32; H2],
    b2: f32,
    slope: f32,
    kernel: Kernel,
}

impl<const H1: usize, const H2: usize> Fused<'_, H1, H2> {
    fn rows(&self, x: &[f32], out: &mut [f32]) {
        match self.kernel {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Kernel::best` chose AVX-512F only where the CPU has it (and the tests
            // force it only after the same check).
            Kernel::Avx512 if H1 == 64 && H2 == 32 => unsafe { self.rows_avx512(x, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX2 and FMA.
            Kernel::Avx2 => unsafe { self.rows_avx2(x, out) },
            _ => self.rows_generic::<false>(x, out),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rows_avx2(&self, x: &[f32], out: &mut [f32]) {
        self.rows_generic::<true>(x, out)
    }

    /// Eight rows at a time with 512-bit registers: layer 1 row by row into an L1 buffer,
    /// then layer 2 with the 8 × 32 accumulators in 16 registers, each weight row loaded
    /// once per 8 rows and each activation broadcast from memory, so the loop is bound by
    /// the FMA units rather than by loads. Only for H1 = 64, H2 = 32.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn rows_avx512(&self, x: &[f32], out: &mut [f32]) {
        use std::arch::x86_64::*;
        const R: usize = 8;
        let nin = self.nin;
        let slope = _mm512_set1_ps(self.slope);
        let leaky = |v: __m512| _mm512_max_ps(v, _mm512_mul_ps(v, slope));
        let w0 = |c: usize, q: usize| _mm512_loadu_ps(self.w0t[c].as_ptr().add(16 * q));
        let b0: [__m512; 4] = std::array::from_fn(|q| _mm512_loadu_ps(self.b0.as_ptr().add(16 * q)));
        let b1 = [
            _mm512_loadu_ps(self.b1.as_ptr()),
            _mm512_loadu_ps(self.b1.as_ptr().add(16)),
        ];
        let w2 = [
            _mm512_loadu_ps(self.w2.as_ptr()),
            _mm512_loadu_ps(self.w2.as_ptr().add(16)),
        ];
        let mut h1 = [[0.0f32; 64]; R];
        let mut pad = [0.0f32; R * 8];
        let mut res = [0.0f32; R];
        for (blk, o) in out.chunks_mut(R).enumerate() {
            let rows = o.len();
            let xb: &[f32] = if rows == R {
                &x[blk * R * nin..(blk + 1) * R * nin]
            } else {
                pad[..rows * nin].copy_from_slice(&x[blk * R * nin..(blk * R + rows) * nin]);
                pad[rows * nin..].iter_mut().for_each(|v| *v = 0.0);
                &pad[..R * nin]
            };
            for r in 0..R {
                let mut acc = b0;
                for c in 0..nin {
                    let a = _mm512_set1_ps(xb[r * nin + c]);
                    for (q, v) in acc.iter_mut().enumerate() {
                        *v = _mm512_fmadd_ps(a, w0(c, q), *v);
                    }
                }
                for (q, v) in acc.iter().enumerate() {
                    _mm512_storeu_ps(h1[r].as_mut_ptr().add(16 * q), leaky(*v));
                }
            }
            let mut acc = [[b1[0], b1[1]]; R];
            for c in 0..64 {
                let wa = _mm512_loadu_ps(self.w1t[c].as_ptr());
                let wb = _mm512_loadu_ps(self.w1t[c].as_ptr().add(16));
                for r in 0..R {
                    let a = _mm512_set1_ps(h1[r][c]);
                    acc[r][0] = _mm512_fmadd_ps(a, wa, acc[r][0]);
                    acc[r][1] = _mm512_fmadd_ps(a, wb, acc[r][1]);
                }
            }
            for r in 0..R {
                let v = _mm512_fmadd_ps(leaky(acc[r][0]), w2[0], _mm512_mul_ps(leaky(acc[r][1]), w2[1]));
                res[r] = self.b2 + _mm512_reduce_add_ps(v);
            }
            o.copy_from_slice(&res[..rows]);
        }
    }

    #[inline(always)]
    fn rows_generic<const FMA: bool>(&self, x: &[f32], out: &mut [f32]) {
        let nin = self.nin;
        // Two rows at a time: twice the independent accumulator chains per weight load.
        let mut pairs = out.chunks_exact_mut(2);
        let mut r = 0;
        for o in &mut pairs {
            let (xa, xb) = (&x[r * nin..(r + 1) * nin], &x[(r + 1) * nin..(r + 2) * nin]);
            let (mut ha, mut hb) = (*self.b0, *self.b0);
            for c in 0..nin {
                let (a, b) = (xa[c], xb[c]);
                let w = &self.w0t[c];
                for k in 0..H1 {
                    ha[k] = mac::<FMA>(ha[k], a, w[k]);
                    hb[k] = mac::<FMA>(hb[k], b, w[k]);
                }
            }
            for k in 0..H1 {
                ha[k] = if ha[k] < 0.0 { ha[k] * self.slope } else { ha[k] };
                hb[k] = if hb[k] < 0.0 { hb[k] * self.slope } else { hb[k] };
            }
            let (mut ga, mut gb) = (*self.b1, *self.b1);
            for c in 0..H1 {
                let (a, b) = (ha[c], hb[c]);
                let w = &self.w1t[c];
                for k in 0..H2 {
                    ga[k] = mac::<FMA>(ga[k], a, w[k]);
                    gb[k] = mac::<FMA>(gb[k], b, w[k]);
                }
            }
            o[0] = self.head::<FMA>(&ga);
            o[1] = self.head::<FMA>(&gb);
            r += 2;
        }
        for o in pairs.into_remainder() {
            let xr = &x[r * nin..(r + 1) * nin];
            let mut h1 = *self.b0;
            for c in 0..nin {
                let a = xr[c];
                let w = &self.w0t[c];
                for k in 0..H1 {
                    h1[k] = mac::<FMA>(h1[k], a, w[k]);
                }
            }
            for v in h1.iter_mut() {
                *v = if *v < 0.0 { *v * self.slope } else { *v };
            }
            let mut h2 = *self.b1;
            for c in 0..H1 {
                let a = h1[c];
                let w = &self.w1t[c];
                for k in 0..H2 {
                    h2[k] = mac::<FMA>(h2[k], a, w[k]);
                }
            }
            *o = self.head::<FMA>(&h2);
        }
    }

    /// Activation of the last hidden layer and the 1-output layer.
    #[inline(always)]
    fn head<const FMA: bool>(&self, h2: &[f32; H2]) -> f32 {
        let mut acc = [0.0f32; 8];
        for k in 0..H2 {
            let v = if h2[k] < 0.0 { h2[k] * self.slope } else { h2[k] };
            acc[k % 8] = mac::<FMA>(acc[k % 8], v, self.w2[k]);
        }
        self.b2 + acc.iter().sum::<f32>()
    }
}

#[inline(always)]
fn mac<const FMA: bool>(acc: f32, a: f32, w: f32) -> f32 {
    if FMA {
        a.mul_add(w, acc)
    } else {
        acc + a * w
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
                            z.iter_mut().for_each(|v| {
                                if *v < 0.0 {
                                    *v *= s as f64
                                }
                            });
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
                (
                    (0..layers[k] * layers[k + 1]).map(|_| rnd()).collect(),
                    (0..layers[k + 1]).map(|_| rnd()).collect(),
                )
            })
            .collect();
        let m = Mlp::new(&layers, wb, Activation::LeakyRelu(0.01)).unwrap();
        let (mean, scale) = ([0.3f32, -0.2, 0.0, 1.0, 0.5], [1.0f32, 2.0, 0.5, 1.0, 1.5]);
        for n in [1usize, 7, 8, 9, 256, 257, 1000] {
            let x: Vec<f32> = (0..n * 5).map(|_| rnd() * 4.0).collect();
            let xs: Vec<f32> = x
                .iter()
                .enumerate()
                .map(|(i, &v)| (v - mean[i % 5]) * scale[i % 5])
                .collect();
            let r = reference(&m, &xs);
            let (mut fused, mut gemm) = (vec![0.0; n], vec![0.0; n]);
            m.forward(&x, &mean, &scale, &mut fused);
            m.forward_gemm(&x, &mean, &scale, &mut gemm);
            // Every kernel this CPU can run, not only the one `forward` picks.
            let mut kernels = vec![Kernel::Scalar];
            #[cfg(target_arch = "x86_64")]
            {
                if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    kernels.push(Kernel::Avx2);
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    kernels.push(Kernel::Avx512);
                }
            }
            for &k in &kernels {
                let mut o = vec![0.0; n];
                m.forward_fused::<64, 32>(&x, &mean, &scale, &mut o, k);
                for i in 0..n {
                    assert!(
                        (o[i] as f64 - r[i]).abs() < 2e-5,
                        "{k:?} n={n} row {i}: {} vs {}",
                        o[i],
                        r[i]
                    );
                }
            }
            for i in 0..n {
                assert!(
                    (fused[i] as f64 - r[i]).abs() < 2e-5,
                    "n={n} row {i}: {} vs {}",
                    fused[i],
                    r[i]
                );
                assert!(
                    (gemm[i] as f64 - r[i]).abs() < 2e-5,
                    "n={n} row {i}: {} vs {}",
                    gemm[i],
                    r[i]
                );
            }
        }
    }
}
