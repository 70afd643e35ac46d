//! Settings of every controller and of the plant, with model defaults (`for_model`) and
//! checks (`validate`), and the standard OCP 2 structure of a model — what a controller
//! is built from, in one place, so an embedding application and the CLI build the same one.

use crate::dynamics::RK4_SUBSTEPS;
use crate::model::DynamicsModel;
use crate::ocp::{Ocp1Error, Ocp1Settings};
use crate::plant::{Disturbance, PlantSettings};
use crate::qp::QpError;

pub use crate::error::SettingsError;
pub(crate) use crate::error::{
    check_at_least_one, check_budget, check_nonnegative, check_positive, invalid,
};

/// The paper's computation budget m in samples (Section 4).
pub const DEFAULT_BUDGET: usize = 4;

/// Why a controller could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// Settings out of range.
    #[error(transparent)]
    Settings(#[from] SettingsError),
    /// The QP layout could not be built for the structure.
    #[error(transparent)]
    Layout(#[from] QpError),
    /// OCP 1's solver could not be set up.
    #[error(transparent)]
    Ocp1(#[from] Ocp1Error),
}

impl Ocp1Settings {
    /// SQP settings for model `M`: its δ, [`RK4_SUBSTEPS`], the default tolerances.
    #[must_use]
    pub fn for_model<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >() -> Self {
        Ocp1Settings {
            dt: M::SAMPLE_PERIOD,
            substeps: RK4_SUBSTEPS,
            ..Ocp1Settings::default()
        }
    }

    /// Checks every field's range.
    ///
    /// # Errors
    /// The first field out of range.
    pub fn validate(&self) -> Result<(), SettingsError> {
        check_positive("ocp1.dt", self.dt)?;
        check_at_least_one("ocp1.substeps", self.substeps)?;
        if !(1..=RK4_SUBSTEPS).contains(&self.hessian_substeps) {
            return Err(invalid(
                "ocp1.hessian_substeps",
                self.hessian_substeps,
                "must lie in 1..=RK4_SUBSTEPS, the RK4 tape's length",
            ));
        }
        check_positive("ocp1.rti_qp_tolerance", self.rti_qp_tolerance)?;
        check_at_least_one("ocp1.rti_hessian_period", self.rti_hessian_period)?;
        check_at_least_one("ocp1.max_iterations", self.max_iterations)?;
        check_positive("ocp1.tol_defect", self.tol_defect)?;
        check_positive("ocp1.tol_step", self.tol_step)?;
        if !(self.armijo > 0.0 && self.armijo < 1.0) {
            return Err(invalid("ocp1.armijo", self.armijo, "must lie in (0, 1)"));
        }
        if !(self.min_alpha > 0.0 && self.min_alpha <= 1.0) {
            return Err(invalid(
                "ocp1.min_alpha",
                self.min_alpha,
                "must lie in (0, 1]",
            ));
        }
        Ok(())
    }
}

impl PlantSettings {
    /// The simulated plant of model `M` with [`RK4_SUBSTEPS`] (the controllers' model),
    /// `disturbance` of bound `eta` and `seed`.
    #[must_use]
    pub fn for_model<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >(
        disturbance: Disturbance,
        eta: f64,
        seed: u64,
    ) -> Self {
        PlantSettings {
            substeps: RK4_SUBSTEPS,
            disturbance,
            eta,
            seed,
        }
    }

    /// Checks every field's range.
    ///
    /// # Errors
    /// The first field out of range.
    pub fn validate(&self) -> Result<(), SettingsError> {
        check_at_least_one("substeps", self.substeps)?;
        check_nonnegative("eta", self.eta)
    }
}

/// Settings of the ideal controller ([`crate::controller::ideal::Ideal`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdealSettings {
    /// Horizon N in samples.
    pub horizon: usize,
    /// The SQP of OCP 1.
    pub ocp1: Ocp1Settings,
}

impl IdealSettings {
    /// Model `M`'s horizon and [`Ocp1Settings::for_model`].
    #[must_use]
    pub fn for_model<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >() -> Self {
        IdealSettings {
            horizon: M::N_HORIZON,
            ocp1: Ocp1Settings::for_model::<M, NX, NU, NPOS>(),
        }
    }

    /// Checks every field's range.
    ///
    /// # Errors
    /// The first field out of range.
    pub fn validate(&self) -> Result<(), SettingsError> {
        check_at_least_one("horizon", self.horizon)?;
        self.ocp1.validate()
    }
}

/// Settings of the time-triggered controller
/// ([`crate::controller::time_triggered::TimeTriggered`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeTriggeredSettings {
    /// Horizon N in samples.
    pub horizon: usize,
    /// Samples from a state to its answer (the budget m ≥ 1).
    pub delay: usize,
    /// The SQP of OCP 1.
    pub ocp1: Ocp1Settings,
}

impl TimeTriggeredSettings {
    /// Model `M`'s horizon, the paper's m = 4 and [`Ocp1Settings::for_model`].
    #[must_use]
    pub fn for_model<
        M: DynamicsModel<NX, NU, NPOS>,
        const NX: usize,
        const NU: usize,
        const NPOS: usize,
    >() -> Self {
        TimeTriggeredSettings {
            horizon: M::N_HORIZON,
            delay: DEFAULT_BUDGET,
            ocp1: Ocp1Settings::for_model::<M, NX, NU, NPOS>(),
        }
    }

    /// Checks every field's range (N ≥ m ≥ 1).
    ///
    /// # Errors
    /// The first field out of range.
    pub fn validate(&self) -> Result<(), SettingsError> {
        check_at_least_one("delay", self.delay)?;
        check_budget(self.horizon, self.delay)?;
        self.ocp1.validate()
    }
}
