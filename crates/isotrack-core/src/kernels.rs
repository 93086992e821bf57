//! SPH smoothing kernels of Müller, Charypar & Gross (2003) with their correct **2D**
//! normalisations. All lengths are in metres; `h` is the support radius (every kernel
//! vanishes for `r ≥ h`), not a smoothing length relative to the particle spacing.
//!
//! The widely copied 2D code with a spiky gradient constant of `−10/(π h⁵)` is wrong (that is
//! the kernel's own constant); the 3D poly6 constant `315/(64π h⁹)` is wrong in 2D too.

use std::f32::consts::PI;

/// Precomputed kernel constants for one support radius `h` (metres).
#[derive(Clone, Copy, Debug)]
pub struct Kernels {
    /// Support radius in metres.
    pub h: f32,
    /// `h²`, m².
    pub h2: f32,
    poly6: f32,
    spiky_grad: f32,
    visc_lap: f32,
}

impl Kernels {
    pub fn new(h: f32) -> Self {
        Kernels {
            h,
            h2: h * h,
            poly6: 4.0 / (PI * h.powi(8)),
            spiky_grad: -30.0 / (PI * h.powi(5)),
            visc_lap: 40.0 / (PI * h.powi(5)),
        }
    }

    /// The constant `4/(π h⁸)` of [`Kernels::poly6`], for loops that sum `(h² − r²)³` first.
    pub fn poly6_coef(&self) -> f32 {
        self.poly6
    }

    /// The constant `−30/(π h⁵)` of [`Kernels::spiky_grad_factor`].
    pub fn spiky_grad_coef(&self) -> f32 {
        self.spiky_grad
    }

    /// The constant `40/(π h⁵)` of [`Kernels::visc_laplacian`].
    pub fn visc_lap_coef(&self) -> f32 {
        self.visc_lap
    }

    /// Poly6 density kernel `W(r) = 4/(π h⁸)(h² − r²)³`, taking `r²` (m²); units 1/m².
    #[inline(always)]
    pub fn poly6(&self, r2: f32) -> f32 {
        if r2 >= self.h2 {
            return 0.0;
        }
        let t = self.h2 - r2;
        self.poly6 * t * t * t
    }

    /// Scalar factor `s(r)` of the spiky gradient so that `∇W = s(r) · (x_i − x_j)`, with
    /// `∇W(r) = −30/(π h⁵)(h − r)² r̂`. Zero at `r = 0` (no direction) and for `r ≥ h`.
    #[inline(always)]
    pub fn spiky_grad_factor(&self, r: f32) -> f32 {
        if r >= self.h || r <= 0.0 {
            return 0.0;
        }
        let t = self.h - r;
        self.spiky_grad * t * t / r
    }

    /// Viscosity kernel Laplacian `∇²W(r) = 40/(π h⁵)(h − r)`; units 1/m⁴. (Only the
    /// Laplacian is used; it is positive inside the support, so the term only diffuses.)
    #[inline(always)]
    pub fn visc_laplacian(&self, r: f32) -> f32 {
        if r >= self.h {
            return 0.0;
        }
        self.visc_lap * (self.h - r)
    }

    /// The spiky kernel itself, `W(r) = 10/(π h⁵)(h − r)³` (used only to check its gradient).
    pub fn spiky(&self, r: f32) -> f32 {
        if r >= self.h {
            return 0.0;
        }
        10.0 / (PI * self.h.powi(5)) * (self.h - r).powi(3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 2D integral ∫ W dA by midpoint quadrature in polar coordinates (f64 accumulation).
    fn integrate(f: impl Fn(f32) -> f32, h: f32) -> f64 {
        let n = 20000;
        let dr = h as f64 / n as f64;
        (0..n)
            .map(|i| {
                let r = (i as f64 + 0.5) * dr;
                f(r as f32) as f64 * 2.0 * std::f64::consts::PI * r * dr
            })
            .sum()
    }

    #[test]
    fn poly6_and_spiky_kernels_integrate_to_one_in_2d() {
        let k = Kernels::new(0.05);
        assert!((integrate(|r| k.poly6(r * r), k.h) - 1.0).abs() < 1e-4);
        assert!((integrate(|r| k.spiky(r), k.h) - 1.0).abs() < 1e-4);
    }

    #[test]
    fn kernels_vanish_at_and_beyond_support() {
        let k = Kernels::new(0.1);
        for r in [0.1f32, 0.1000001, 0.2, 10.0] {
            assert_eq!(k.poly6(r * r), 0.0);
            assert_eq!(k.spiky_grad_factor(r), 0.0);
            assert_eq!(k.visc_laplacian(r), 0.0);
        }
        assert!(k.poly6(0.0999 * 0.0999) > 0.0);
    }

    #[test]
    fn spiky_gradient_matches_finite_difference_of_spiky_kernel() {
        let k = Kernels::new(0.1);
        for &r in &[0.01f32, 0.03, 0.05, 0.08, 0.095] {
            let e = 1e-4f64;
            let w = |r: f64| 10.0 / (std::f64::consts::PI * 0.1f64.powi(5)) * (0.1 - r).powi(3);
            let fd = (w(r as f64 + e) - w(r as f64 - e)) / (2.0 * e);
            // ∇W = s(r)·r_vec, so its radial component is s(r)·r.
            let analytic = (k.spiky_grad_factor(r) * r) as f64;
            assert!(
                (analytic - fd).abs() < 1e-3 * fd.abs().max(1.0),
                "r={r} {analytic} {fd}"
            );
        }
    }
}
