//! SPH smoothing kernels with their correct **2D** normalisations: the Wendland C2 kernel the
//! solver uses for both the density and the pressure gradient, and the kernels of Müller,
//! Charypar & Gross (2003) (the viscosity Laplacian; poly6 and spiky with
//! `physics.kernel = "muller"`, see [`Kernel`]). All lengths are in
//! metres; `h` is the support radius (every kernel vanishes for `r ≥ h`), not a smoothing
//! length relative to the particle spacing.
//!
//! Density and pressure force must come from the *same* kernel: the symmetric pressure force
//! is then minus the gradient of the internal energy `Σ m u(ρ)`, so it can only exchange
//! energy with the motion, not create it. Müller's poly6 density with the spiky gradient is
//! not such a pair and pumps energy into a fluid at rest (measured: a resting pool kept 4 % of
//! `√(gH)` of mean speed). Poly6's own gradient vanishes at `r → 0` (particles pair up);
//! Wendland C2 is smooth, has no pairing instability (Dehnen & Aly 2012) and at `h = 2.8 d`
//! its gradient of a linear field on the lattice is 99 % of exact (spiky: 96 %).
//!
//! The widely copied 2D code with a spiky gradient constant of `−10/(π h⁵)` is wrong (that is
//! the kernel's own constant); the 3D poly6 constant `315/(64π h⁹)` is wrong in 2D too.

use std::f32::consts::PI;

/// Which kernels the solver uses for the density and the pressure force (the scene's
/// `physics.kernel`). The viscosity is Müller's Laplacian in both.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// `"wendland"` (the default): Wendland C2 density and pressure gradient, the boundary
    /// force `−ψ_b p_i/ρ_i² ∇W` and the lattice normalisation (`sph::lattice_norm`); the
    /// pressure force is the gradient of the internal energy and a pool at rest settles.
    #[default]
    Wendland,
    /// `"muller"`: the paper's Müller kernels as the solver had them for the study, poly6
    /// density, spiky gradient, boundary samples mirroring the particle's pressure
    /// (`2 p_i/ρ_i²`), no normalisation. Kept to reproduce the study; a pool at rest does not
    /// settle (about 4 % of `√(gH)` of mean speed).
    Muller,
}

impl Kernel {
    /// Every kernel, the default first.
    pub const ALL: [Kernel; 2] = [Kernel::Wendland, Kernel::Muller];

    /// The scene name of the kernel (`"wendland"`, `"muller"`).
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Wendland => "wendland",
            Kernel::Muller => "muller",
        }
    }

    /// The kernel of a scene name, `None` for an unknown one.
    pub fn from_name(name: &str) -> Option<Kernel> {
        Kernel::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// Precomputed kernel constants for one support radius `h` (metres).
#[derive(Clone, Copy, Debug)]
pub struct Kernels {
    /// Support radius in metres.
    pub h: f32,
    /// `h²`, m².
    pub h2: f32,
    inv_h: f32,
    wendland: f32,
    wendland_grad: f32,
    poly6: f32,
    spiky_grad: f32,
    visc_lap: f32,
}

impl Kernels {
    pub fn new(h: f32) -> Self {
        Kernels {
            h,
            h2: h * h,
            inv_h: 1.0 / h,
            wendland: 7.0 / (PI * h * h),
            wendland_grad: -140.0 / (PI * h.powi(4)),
            poly6: 4.0 / (PI * h.powi(8)),
            spiky_grad: -30.0 / (PI * h.powi(5)),
            visc_lap: 40.0 / (PI * h.powi(5)),
        }
    }

    /// `1/h`, 1/m.
    pub fn inv_h(&self) -> f32 {
        self.inv_h
    }

    /// The constant `7/(π h²)` of [`Kernels::wendland`], for loops that sum `(1−q)⁴(1+4q)`.
    pub fn wendland_coef(&self) -> f32 {
        self.wendland
    }

    /// The constant `−140/(π h⁴)` of [`Kernels::wendland_grad_factor`].
    pub fn wendland_grad_coef(&self) -> f32 {
        self.wendland_grad
    }

    /// Wendland C2 kernel `W(r) = 7/(π h²)(1 − q)⁴(1 + 4q)`, `q = r/h`; units 1/m².
    #[inline(always)]
    pub fn wendland(&self, r: f32) -> f32 {
        let q = r * self.inv_h;
        if q >= 1.0 {
            return 0.0;
        }
        let t = 1.0 - q;
        self.wendland * t * t * t * t * (1.0 + 4.0 * q)
    }

    /// Scalar factor `s(r)` of the Wendland C2 gradient so that `∇W = s(r) · (x_i − x_j)`:
    /// `s(r) = −140/(π h⁴)(1 − q)³`. Finite at `r = 0` (where `∇W = 0`), zero for `r ≥ h`.
    #[inline(always)]
    pub fn wendland_grad_factor(&self, r: f32) -> f32 {
        let q = r * self.inv_h;
        if q >= 1.0 {
            return 0.0;
        }
        let t = 1.0 - q;
        self.wendland_grad * t * t * t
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
    fn wendland_kernel_integrates_to_one_in_2d() {
        let k = Kernels::new(0.05);
        assert!((integrate(|r| k.wendland(r), k.h) - 1.0).abs() < 1e-4);
    }

    #[test]
    fn wendland_gradient_matches_finite_difference_of_the_kernel() {
        let k = Kernels::new(0.1);
        for &r in &[0.002f32, 0.01, 0.03, 0.05, 0.08, 0.095] {
            let e = 1e-4f64;
            let w = |r: f64| {
                let q = r / 0.1;
                7.0 / (std::f64::consts::PI * 0.01) * (1.0 - q).powi(4) * (1.0 + 4.0 * q)
            };
            let fd = (w(r as f64 + e) - w(r as f64 - e)) / (2.0 * e);
            let analytic = (k.wendland_grad_factor(r) * r) as f64;
            assert!(
                (analytic - fd).abs() < 1e-3 * fd.abs().max(1.0),
                "r={r} {analytic} {fd}"
            );
        }
    }

    #[test]
    fn kernels_vanish_at_and_beyond_support() {
        let k = Kernels::new(0.1);
        for r in [0.1f32, 0.1000001, 0.2, 10.0] {
            assert_eq!(k.wendland(r), 0.0);
            assert_eq!(k.wendland_grad_factor(r), 0.0);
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
