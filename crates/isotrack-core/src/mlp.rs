//! Native MLP inference: batched, cache-blocked f32 matrix products (`matrixmultiply`, which
//! picks AVX2/FMA or SSE kernels at run time) over blocks of rows, in parallel with rayon.
//! Each block's activations stay in cache from layer to layer.

use crate::error::{Error, Result};
use rayon::prelude::*;

/// Rows per block: activations of the widest layer stay in L2.
const BLOCK: usize = 256;
/// Fewest rows the fused kernel splits across rayon's threads (without the team).
const PAR_MIN_ROWS: usize = 4096;
/// Most inputs the fused kernel takes: the paper's five features and the learned surface's
/// twelve.
const FUSED_MAX_IN: usize = 16;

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
    /// Two-hidden-layer nets of widths 64 and 32 with at most 16 inputs (the proposed
    /// architecture, on the paper's features or the invariant ones) take a fused kernel, chosen at run time: AVX-512 with rows in the
    /// vector lanes, else a per-row kernel (weights transposed, AVX2+FMA when the CPU has
    /// it); others take blocked `sgemm`. Results agree
    /// with an exact evaluation to f32 rounding (the summation order differs by path).
    pub fn forward(&self, x: &[f32], mean: &[f32], scale: &[f32], out: &mut [f32]) {
        if self.layers.len() == 4 && self.layers[1] == 64 && self.layers[2] == 32 && self.layers[0] <= FUSED_MAX_IN {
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
        let mut w0 = [[0.0f32; FUSED_MAX_IN]; H1];
        let mut w0t = [[0.0f32; H1]; FUSED_MAX_IN];
        let mut b0 = [0.0f32; H1];
        for o in 0..H1 {
            let mut b = self.biases[0][o];
            for c in 0..nin {
                let w = self.weights[0][o * nin + c] * scale[c];
                w0[o][c] = w;
                w0t[c][o] = w;
                b -= w * mean[c];
            }
            b0[o] = b;
        }
        // The AVX-512 kernel reads layer 1 in its stored (out, in) order; the others want it
        // transposed (built per call: 8 KB, negligible beside the rows).
        let mut w1t = Vec::new();
        if !(matches!(kernel, Kernel::Avx512 | Kernel::Avx2Lanes) && H1 == 64 && H2 == 32) {
            w1t = vec![[0.0f32; H2]; H1];
            for o in 0..H2 {
                for c in 0..H1 {
                    w1t[c][o] = self.weights[1][o * H1 + c];
                }
            }
        }
        let mut b1 = [0.0f32; H2];
        b1.copy_from_slice(&self.biases[1]);
        let mut w2 = [0.0f32; H2];
        w2.copy_from_slice(&self.weights[2]);
        let b2 = self.biases[2][0];
        let k = Fused {
            nin,
            w0: &w0,
            w0t: &w0t,
            b0: &b0,
            w1: &self.weights[1],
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
        // The spinning team splits from two blocks up (1.5k rows, 2 cores: 44–58 µs against
        // 76–85 µs inline, design.md §11). Without it (`ISOTRACK_SPIN=0`), on the calling
        // thread when there is little to split or no one to split with: a rayon hand-off
        // costs wake-ups (1.5k rows: 52 µs inline, 85 µs with half on a pool thread).
        if crate::team::enabled() {
            crate::team::for_each(out.par_chunks_mut(BLOCK).enumerate(), 1, run);
        } else if out.len() < PAR_MIN_ROWS || rayon::current_num_threads() == 1 {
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
    /// One row at a time in 256-bit registers (any slope).
    Avx2,
    /// Rows in the lanes of 256-bit registers (0 ≤ slope ≤ 1).
    Avx2Lanes,
    Avx512,
}

impl Kernel {
    /// The widest the CPU supports. (The kernels with rows in the lanes compute LeakyReLU as
    /// max(v, s·v), which needs 0 ≤ s ≤ 1: always so for trained models.)
    fn best(slope: f32) -> Kernel {
        #[cfg(target_arch = "x86_64")]
        {
            if (0.0..=1.0).contains(&slope) && std::arch::is_x86_feature_detected!("avx512f") {
                return Kernel::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return if (0.0..=1.0).contains(&slope) {
                    Kernel::Avx2Lanes
                } else {
                    Kernel::Avx2
                };
            }
        }
        let _ = slope;
        Kernel::Scalar
    }
}

/// The fused 2-hidden-layer kernel's prepared weights.
struct Fused<'a, const H1: usize, const H2: usize> {
    nin: usize,
    /// Layer 0 with the standardisation folded in, (out, in) and transposed (in, out).
    w0: &'a [[f32; FUSED_MAX_IN]; H1],
    w0t: &'a [[f32; H1]; FUSED_MAX_IN],
    b0: &'a [f32; H1],
    /// Layer 1, (out, in) as stored, and transposed (empty for the AVX-512 kernel).
    w1: &'a [f32],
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
            Kernel::Avx2Lanes if H1 == 64 && H2 == 32 => unsafe { self.rows_avx2_lanes(x, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX2 and FMA.
            Kernel::Avx2 | Kernel::Avx2Lanes => unsafe { self.rows_avx2(x, out) },
            _ => self.rows_generic::<false>(x, out),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rows_avx2(&self, x: &[f32], out: &mut [f32]) {
        self.rows_generic::<true>(x, out)
    }

    /// Rows in the lanes of 256-bit registers, as [`Fused::rows_avx512`] with half the lanes:
    /// 16 rows (two registers) at a time; inputs copied into columns; layer 0 four outputs at a
    /// time into an L1 buffer of 64 × 2 registers; layer 1 four outputs at a time (eight
    /// accumulators, so that the two activation loads and four weight broadcasts per input
    /// keep to the sixteen registers), each finished output folded into the 1-output layer.
    /// Measured on a 2-core AMD EPYC (AVX2, no AVX-512): about twice the rows a second of the
    /// row-at-a-time kernel. Only for H1 = 64, H2 = 32.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rows_avx2_lanes(&self, x: &[f32], out: &mut [f32]) {
        use std::arch::x86_64::*;
        const G: usize = 16;
        let nin = self.nin;
        let slope = _mm256_set1_ps(self.slope);
        let leaky = |v: __m256| _mm256_max_ps(v, _mm256_mul_ps(v, slope));
        let mut h1 = [[_mm256_setzero_ps(); 2]; 64];
        let mut cols = [[0.0f32; G]; FUSED_MAX_IN];
        let w1 = self.w1.as_ptr();
        for (blk, o) in out.chunks_mut(G).enumerate() {
            let rows = o.len();
            let xb = &x[blk * G * nin..(blk * G + rows) * nin];
            for (r, xr) in xb.chunks_exact(nin).enumerate() {
                for c in 0..nin {
                    cols[c][r] = xr[c];
                }
            }
            for col in cols.iter_mut().take(nin) {
                col[rows..].iter_mut().for_each(|v| *v = 0.0);
            }
            let mut xc = [[_mm256_setzero_ps(); 2]; FUSED_MAX_IN];
            for c in 0..nin {
                for g in 0..2 {
                    xc[c][g] = _mm256_loadu_ps(cols[c].as_ptr().add(8 * g));
                }
            }
            for ob in 0..16 {
                let mut acc = [[_mm256_setzero_ps(); 2]; 4];
                for j in 0..4 {
                    let b = _mm256_set1_ps(self.b0[4 * ob + j]);
                    acc[j] = [b, b];
                }
                for c in 0..nin {
                    for j in 0..4 {
                        let w = _mm256_set1_ps(self.w0[4 * ob + j][c]);
                        acc[j][0] = _mm256_fmadd_ps(w, xc[c][0], acc[j][0]);
                        acc[j][1] = _mm256_fmadd_ps(w, xc[c][1], acc[j][1]);
                    }
                }
                for j in 0..4 {
                    h1[4 * ob + j] = [leaky(acc[j][0]), leaky(acc[j][1])];
                }
            }
            let b2 = _mm256_set1_ps(self.b2);
            let mut res = [b2, b2];
            for ob in 0..8 {
                let mut acc = [[_mm256_setzero_ps(); 2]; 4];
                for j in 0..4 {
                    let b = _mm256_set1_ps(self.b1[4 * ob + j]);
                    acc[j] = [b, b];
                }
                for c in 0..64 {
                    let (ha, hb) = (h1[c][0], h1[c][1]);
                    for j in 0..4 {
                        // SAFETY: (4·ob + j)·64 + c < 32·64 = w1.len() (checked in `Mlp::new`).
                        let w = _mm256_set1_ps(*w1.add((4 * ob + j) * 64 + c));
                        acc[j][0] = _mm256_fmadd_ps(w, ha, acc[j][0]);
                        acc[j][1] = _mm256_fmadd_ps(w, hb, acc[j][1]);
                    }
                }
                for j in 0..4 {
                    let w = _mm256_set1_ps(self.w2[4 * ob + j]);
                    res[0] = _mm256_fmadd_ps(w, leaky(acc[j][0]), res[0]);
                    res[1] = _mm256_fmadd_ps(w, leaky(acc[j][1]), res[1]);
                }
            }
            let mut tmp = [0.0f32; G];
            _mm256_storeu_ps(tmp.as_mut_ptr(), res[0]);
            _mm256_storeu_ps(tmp.as_mut_ptr().add(8), res[1]);
            o.copy_from_slice(&tmp[..rows]);
        }
    }

    /// Rows in the lanes of 512-bit registers, 32 rows (two registers) at a time, so every
    /// FMA does useful work and the output needs no horizontal sum: inputs gathered into
    /// columns; layer 0 four outputs at a time into an L1 buffer of 64 × 2 registers; layer 1
    /// eight outputs at a time (16 accumulators; per input two activation loads and eight
    /// weight broadcasts feed 16 FMAs, so the loop is bound by the FMA units), each finished
    /// output folded straight into the 1-output layer. Only for H1 = 64, H2 = 32.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn rows_avx512(&self, x: &[f32], out: &mut [f32]) {
        use std::arch::x86_64::*;
        const G: usize = 32;
        let nin = self.nin;
        let slope = _mm512_set1_ps(self.slope);
        let leaky = |v: __m512| _mm512_max_ps(v, _mm512_mul_ps(v, slope));
        let lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
        let stride = _mm512_mullo_epi32(lane, _mm512_set1_epi32(nin as i32));
        let mut h1 = [[_mm512_setzero_ps(); 2]; 64];
        let mut pad = [0.0f32; G * FUSED_MAX_IN];
        let w1 = self.w1.as_ptr();
        for (blk, o) in out.chunks_mut(G).enumerate() {
            let rows = o.len();
            let xb: *const f32 = if rows == G {
                x[blk * G * nin..(blk + 1) * G * nin].as_ptr()
            } else {
                pad[..rows * nin].copy_from_slice(&x[blk * G * nin..(blk * G + rows) * nin]);
                pad[rows * nin..G * nin].iter_mut().for_each(|v| *v = 0.0);
                pad.as_ptr()
            };
            // Column c of rows 16g..16g+16: x[(16g + lane)·nin + c].
            let mut xc = [[_mm512_setzero_ps(); 2]; FUSED_MAX_IN];
            for c in 0..nin {
                for g in 0..2 {
                    xc[c][g] = _mm512_i32gather_ps::<4>(stride, xb.add(16 * g * nin + c));
                }
            }
            for ob in 0..16 {
                let mut acc = [[_mm512_setzero_ps(); 2]; 4];
                for j in 0..4 {
                    let b = _mm512_set1_ps(self.b0[4 * ob + j]);
                    acc[j] = [b, b];
                }
                for c in 0..nin {
                    for j in 0..4 {
                        let w = _mm512_set1_ps(self.w0[4 * ob + j][c]);
                        acc[j][0] = _mm512_fmadd_ps(w, xc[c][0], acc[j][0]);
                        acc[j][1] = _mm512_fmadd_ps(w, xc[c][1], acc[j][1]);
                    }
                }
                for j in 0..4 {
                    h1[4 * ob + j] = [leaky(acc[j][0]), leaky(acc[j][1])];
                }
            }
            let b2 = _mm512_set1_ps(self.b2);
            let mut res = [b2, b2];
            for ob in 0..4 {
                let mut acc = [[_mm512_setzero_ps(); 2]; 8];
                for j in 0..8 {
                    let b = _mm512_set1_ps(self.b1[8 * ob + j]);
                    acc[j] = [b, b];
                }
                for c in 0..64 {
                    let (ha, hb) = (h1[c][0], h1[c][1]);
                    for j in 0..8 {
                        // SAFETY: (8·ob + j)·64 + c < 32·64 = w1.len() (checked in `Mlp::new`).
                        let w = _mm512_set1_ps(*w1.add((8 * ob + j) * 64 + c));
                        acc[j][0] = _mm512_fmadd_ps(w, ha, acc[j][0]);
                        acc[j][1] = _mm512_fmadd_ps(w, hb, acc[j][1]);
                    }
                }
                for j in 0..8 {
                    let w = _mm512_set1_ps(self.w2[8 * ob + j]);
                    res[0] = _mm512_fmadd_ps(w, leaky(acc[j][0]), res[0]);
                    res[1] = _mm512_fmadd_ps(w, leaky(acc[j][1]), res[1]);
                }
            }
            let mut tmp = [0.0f32; G];
            _mm512_storeu_ps(tmp.as_mut_ptr(), res[0]);
            _mm512_storeu_ps(tmp.as_mut_ptr().add(16), res[1]);
            o.copy_from_slice(&tmp[..rows]);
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
    fn blocked_forward_matches_reference_for_any_batch_size_and_input_width() {
        // The paper's five features, the learned surface's twelve, the fused kernel's widest.
        for nin in [5, 12, FUSED_MAX_IN] {
            forward_matches_reference(nin);
        }
    }

    fn forward_matches_reference(nin: usize) {
        let layers = [nin, 64, 32, 1];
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
        let mean: Vec<f32> = (0..nin).map(|c| 0.3 * (c as f32).sin()).collect();
        let scale: Vec<f32> = (0..nin).map(|c| 0.5 + 0.25 * (c % 5) as f32).collect();
        for n in [1usize, 7, 8, 9, 31, 33, 256, 257, 1000, 1500, 5000] {
            let x: Vec<f32> = (0..n * nin).map(|_| rnd() * 4.0).collect();
            let xs: Vec<f32> = x
                .iter()
                .enumerate()
                .map(|(i, &v)| (v - mean[i % nin]) * scale[i % nin])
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
                    kernels.extend([Kernel::Avx2, Kernel::Avx2Lanes]);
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
                        "{k:?} nin={nin} n={n} row {i}: {} vs {}",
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
