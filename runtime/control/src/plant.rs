//! The simulated robot: the true nonlinear model ẋ = f(x, u) + e(t) (Eq. 1), integrated
//! by RK4 with sub-steps inside each sample, input held (zero-order hold), disturbance
//! ‖e‖ ≤ η₁ from a seeded generator. The same seed gives the same run.

use crate::model::DynamicsModel;
use nalgebra::SVector;

use crate::rng::SplitMix64;

/// How the disturbance e(t) is drawn; it is held constant over each sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Disturbance {
    /// e = 0.
    None,
    /// e uniform in the ball ‖e‖ ≤ η₁, drawn anew each sample.
    Uniform,
    /// Bang-bang: ‖e‖ = η₁ always, along one seeded direction for the whole run, so the
    /// deviation accumulates as fast as the bound allows (the Gronwall worst case).
    WorstCase,
    /// e(t_k) = η₁ d sin(2π t_k / T): a seeded unit direction d and a seeded period T in
    /// [0.5, 2] s, so that the disturbance reverses slowly (resonant with the plan).
    Sinusoid,
}

/// Why a plant step failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// The integration produced NaN or infinity (an input or state blew up).
    #[error("the plant state became non-finite at t = {t} s")]
    NonFinite {
        /// Time of the failed step.
        t: f64,
    },
}

/// Plant settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantSettings {
    /// RK4 sub-steps per sample.
    pub substeps: usize,
    /// Disturbance profile.
    pub disturbance: Disturbance,
    /// Disturbance bound η₁.
    pub eta: f64,
    /// Seed of the disturbance generator.
    pub seed: u64,
}

impl Default for PlantSettings {
    fn default() -> Self {
        PlantSettings {
            substeps: 10,
            disturbance: Disturbance::None,
            eta: 0.0,
            seed: 0,
        }
    }
}

/// The simulated plant.
#[derive(Debug, Clone)]
pub struct Plant<M, const NX: usize, const NU: usize, const NPOS: usize> {
    x: SVector<f64, NX>,
    t: f64,
    settings: PlantSettings,
    rng: SplitMix64,
    direction: SVector<f64, NX>,
    period: f64,
    last_disturbance: SVector<f64, NX>,
    _model: std::marker::PhantomData<M>,
}

impl<M: DynamicsModel<NX, NU, NPOS>, const NX: usize, const NU: usize, const NPOS: usize>
    Plant<M, NX, NU, NPOS>
{
    /// A plant at `x0`, time 0.
    pub fn new(x0: SVector<f64, NX>, settings: PlantSettings) -> Self {
        let mut rng = SplitMix64::new(settings.seed);
        let direction = rng.unit::<NX>();
        // Its own stream, so that the other profiles' draws do not depend on it.
        let period = 0.5 + 1.5 * SplitMix64::new(settings.seed ^ 0x7369_6e75_736f_6964).next_f64();
        Plant {
            x: x0,
            t: 0.0,
            settings,
            rng,
            direction,
            period,
            last_disturbance: SVector::zeros(),
            _model: std::marker::PhantomData,
        }
    }

    /// Current state.
    pub fn state(&self) -> &SVector<f64, NX> {
        &self.x
    }

    /// Current time.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The disturbance applied during the last step.
    pub fn last_disturbance(&self) -> &SVector<f64, NX> {
        &self.last_disturbance
    }

    /// Advances one sample `dt` with input `u` held.
    ///
    /// # Errors
    /// [`PlantError::NonFinite`] when the state blows up; the state is left unchanged.
    pub fn step(&mut self, u: &SVector<f64, NU>, dt: f64) -> Result<&SVector<f64, NX>, PlantError> {
        let eta = self.settings.eta;
        let e = match self.settings.disturbance {
            Disturbance::None => SVector::zeros(),
            Disturbance::Uniform => self.rng.in_ball::<NX>(eta),
            Disturbance::WorstCase => self.direction * eta,
            Disturbance::Sinusoid => {
                self.direction * (eta * (std::f64::consts::TAU * self.t / self.period).sin())
            }
        };
        let next = M::rk4_disturbed(&self.x, u, &e, dt, self.settings.substeps);
        if !next.iter().all(|v| v.is_finite()) || !u.iter().all(|v| v.is_finite()) {
            return Err(PlantError::NonFinite { t: self.t });
        }
        self.x = next;
        self.t += dt;
        self.last_disturbance = e;
        Ok(&self.x)
    }
}
