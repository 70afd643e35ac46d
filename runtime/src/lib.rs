//! The `smpc` application over [`smooth_mpc_control`]: the command line, run files
//! ([`output`]), plots ([`plot`]), Monte Carlo campaigns ([`campaign`]) and the UDP robot
//! link ([`udp`]), with the built-in models ([`models`]).
//!
//! The controller, solvers, tube, simulator and scheduler are the embeddable library
//! `smooth-mpc-control`; its modules are re-exported here under their own names so that
//! the application's code reads `smooth_mpc_runtime::controller::…` as before.

pub mod campaign;
pub mod cli;
pub mod output;
pub mod plot;
pub mod recording;
pub mod udp;

pub use smooth_mpc_control::{
    check, controller, dynamics, model, ocp, plant, predict, qp, qp_layout, record, riccati, rng,
    scheduler, settings, sim, task, tube,
};

/// The generated model registry: one module per model plus [`models::MODELS`].
pub use smooth_mpc_generated as models;

use smooth_mpc_control::model::ModelInfo;

/// Why a model could not be found.
#[derive(Debug, thiserror::Error)]
#[error("unknown model `{name}` (built-in models: {known})")]
pub struct UnknownModel {
    /// The name asked for.
    pub name: String,
    /// The built-in names, comma-separated.
    pub known: String,
}

/// The built-in model called `name`.
///
/// # Errors
/// [`UnknownModel`] listing the built-in names.
pub fn model(name: &str) -> Result<&'static ModelInfo, UnknownModel> {
    models::find(name).ok_or_else(|| UnknownModel {
        name: name.to_owned(),
        known: models::MODELS
            .iter()
            .map(|m| m.name)
            .collect::<Vec<_>>()
            .join(", "),
    })
}
