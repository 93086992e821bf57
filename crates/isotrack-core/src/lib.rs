//! isotrack-core: the engine of isotrack (design.md §4). 2D SPH fluid simulation, the
//! Zhu–Bridson level set, marching squares, reconstruction from per-particle values and
//! native MLP inference. No Python here; the bindings live in `isotrack-py`.
//!
//! Units are SI throughout: metres, seconds, kilograms (2D: per unit depth).

pub mod boundary;
pub mod contour;
pub mod error;
pub mod features;
pub mod flip;
pub mod geometry;
pub mod kernels;
pub mod levelset;
pub mod metrics;
pub mod mlp;
pub mod model;
pub mod narrowband;
pub mod neighbors;
pub mod pbf;
pub mod scene;
pub mod sph;
pub mod surface;
pub mod team;
pub mod tracker;

pub use error::{Error, Result};
pub use kernels::Kernel;
pub use levelset::{GridSpec, Method, Radius};
pub use model::Model;
pub use scene::{Scene, Solver};
pub use sph::Simulation;
pub use tracker::Tracker;

/// The crate version (the workspace's single version).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
