//! Typed errors of the engine; the Python and C boundaries convert them in one place.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum Error {
    /// An argument has a value the operation cannot accept (the message names it).
    #[error("{0}")]
    InvalidInput(String),
    /// A scene file could not be parsed or describes an impossible scene.
    #[error("scene: {0}")]
    Scene(String),
    /// A model file is missing, corrupt or does not fit the inputs.
    #[error("model: {0}")]
    Model(String),
    /// The simulation state became invalid (e.g. a non-finite value appeared).
    #[error("simulation: {0}")]
    Simulation(String),
}

pub type Result<T> = std::result::Result<T, Error>;

pub(crate) fn invalid(msg: impl Into<String>) -> Error {
    Error::InvalidInput(msg.into())
}
