//! smooth-mpc-control: robust tube-based smooth MPC as an embeddable library.
//!
//! MPC that solves a slow nonlinear optimal control problem (OCP 1) applies its answer
//! late. The smooth controller instead linearises the model, bounds the linearisation error
//! as a disturbance (Lemma 2), predicts the set the next state will lie in (Lemma 3) and
//! solves the next *linear, convex* OCP 2 ahead of time, so its plan is ready at the
//! sampling instant; tube feedback u = v* + K(x − x*) keeps the real state near it.
//!
//! The architecture, from model to loop:
//!
//! ```text
//! model (generated or hand-written)         model::DynamicsModel
//!   → RK4 step + exact Jacobians, ZOH        dynamics (Discrete { a, b, c }, RK4_SUBSTEPS)
//!   → OCP 2 data and sparse layouts          qp (Ocp2Data, qp_layout!, DynamicLayout)
//!   → Riccati interior point, Clarabel backup riccati, qp::QpSolver; OCP 1 by SQP: ocp
//!   → tube design (K, P, r_m, tightening)    tube (Eq. 26–34), check (Theorem 1 report)
//!   → controllers                            controller::{ideal, time_triggered, smooth}
//!   → settings (for_model, validate)         settings
//!   → closed loops                           sim (simulated), scheduler (wall clock), record
//! ```
//!
//! A controller is built for a model from its settings and stepped in the user's own loop:
//!
//! ```no_run
//! use smooth_mpc_control::prelude::*;
//! # fn demo<M: DynamicsModel<5, 3, 2>>() -> Result<(), Box<dyn std::error::Error>> {
//! let task = Task::reach_checked::<M>(SVector::<f64, 2>::new(2.0, 6.0))?;
//! let mut ctrl = SmoothController::<M, 5, 3, 2>::for_model(task, SmoothSettings::for_model::<M, 5, 3, 2>())?;
//! let mut x = SVector::<f64, 5>::from(M::INITIAL_STATE);
//! for k in 0..60 {
//!     let u = ctrl.step(k, k as f64 * M::SAMPLE_PERIOD, &x).u;
//!     // … apply u to the robot, read the next x …
//! #   let _ = (&mut x, u);
//! }
//! # Ok(()) }
//! ```
//!
//! Everything here is allocation-free once built, and a solver that does not converge is a
//! status, never a panic: each controller falls back to a documented safe action and counts it.

/// A method compiled twice: for the build's baseline and for AVX2, the one a call runs
/// chosen at run time ([`riccati::Vectors`]). `vectorised!(fn step / step_avx2 =
/// step_in(&mut self, args) -> R)` defines `step`, `#[inline(never)]` (so that a profile
/// names it), which calls `step_avx2` (the body `step_in` inlined, compiled with AVX2's
/// instructions) where the receiver's `avx2` flag is set, else `step_in` inlined for the
/// baseline. The flag must be set only from [`riccati::Vectors`]'s detection (the
/// Riccati solver's steps, OCP 1's linearisation). The two are the same arithmetic in the
/// same order (AVX2 without FMA: wider and three-operand vector instructions, which change
/// no rounding), so the same bits; everything the body calls must be `#[inline(always)]`
/// for it to run as AVX2 code too.
macro_rules! vectorised {
    ($(#[$m:meta])* $vis:vis fn $name:ident / $avx:ident = $body:ident
        (&mut self $(, $arg:ident: $ty:ty)* $(,)?) $(-> $ret:ty)?) => {
        vectorised!(@fn [mut] $(#[$m])* $vis $name $avx $body ($($arg: $ty),*) $(-> $ret)?);
    };
    ($(#[$m:meta])* $vis:vis fn $name:ident / $avx:ident = $body:ident
        (&self $(, $arg:ident: $ty:ty)* $(,)?) $(-> $ret:ty)?) => {
        vectorised!(@fn [] $(#[$m])* $vis $name $avx $body ($($arg: $ty),*) $(-> $ret)?);
    };
    (@fn [$($mutable:tt)?] $(#[$m:meta])* $vis:vis $name:ident $avx:ident $body:ident
        ($($arg:ident: $ty:ty),*) $(-> $ret:ty)?) => {
        $(#[$m])*
        #[inline(never)]
        #[allow(unsafe_code)]
        $vis fn $name(&$($mutable)? self $(, $arg: $ty)*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            if self.avx2 {
                // SAFETY: `avx2` is set only where the CPU reports AVX2 (`Vectors::avx2`).
                return unsafe { self.$avx($($arg),*) };
            }
            self.$body($($arg),*)
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        fn $avx(&$($mutable)? self $(, $arg: $ty)*) $(-> $ret)? {
            self.$body($($arg),*)
        }
    };
}

// Lets `qp_layout!` expansions name `::smooth_mpc_control` inside this crate too.
extern crate self as smooth_mpc_control;

pub mod check;
mod closed_loop;
pub mod constraints;
pub mod controller;
pub mod dynamics;
pub mod engine;
mod error;
pub mod model;
pub mod ocp;
pub mod plant;
pub mod predict;
pub mod qp;
pub mod record;
pub mod riccati;
pub mod rng;
pub mod scheduler;
pub mod settings;
pub mod sim;
pub mod task;
pub mod tube;

/// The QP-layout proc-macro (see `macros/README.md`).
pub use smooth_mpc_macros::qp_layout;

/// The linear algebra crate of every public signature (`SVector`, `SMatrix`).
pub use nalgebra;

/// Paths used by macro expansions and generated code; not part of the public API.
#[doc(hidden)]
pub mod __private {
    pub use clarabel;
    pub use nalgebra;
}

pub use controller::ideal::{Ideal, IdealController};
pub use controller::smooth::{Linearise, Smooth, SmoothController, SmoothSettings};
pub use controller::time_triggered::{TimeTriggered, TimeTriggeredController};
pub use controller::{Action, Controller, Guarantee, Prediction};
pub use model::{DynamicsModel, ModelInfo, ModelOps};
pub use ocp::Ocp1Settings;
pub use plant::{Disturbance, Plant, PlantSettings};
pub use settings::{IdealSettings, SettingsError, SetupError, TimeTriggeredSettings};
pub use task::{Task, TaskError};

/// The names an embedding application needs: `use smooth_mpc_control::prelude::*;`.
pub mod prelude {
    pub use crate::controller::ideal::{Ideal, IdealController};
    pub use crate::controller::smooth::{Linearise, Smooth, SmoothController, SmoothSettings};
    pub use crate::controller::time_triggered::{TimeTriggered, TimeTriggeredController};
    pub use crate::controller::{Action, Controller};
    pub use crate::model::{DynamicsModel, ModelOps};
    pub use crate::ocp::Ocp1Settings;
    pub use crate::plant::{Disturbance, Plant, PlantSettings};
    pub use crate::settings::{IdealSettings, SetupError, TimeTriggeredSettings};
    pub use crate::task::Task;
    pub use nalgebra::{SMatrix, SVector};
}
