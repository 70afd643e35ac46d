//! A `sensor_msgs/JointState` as the model's state: positions matched by name to the
//! model's states, velocity states from the `velocity` field, endpoint states from the
//! kinematics.

use nalgebra::SVector;
use smooth_mpc_control::model::DynamicsModel;

/// Where one state comes from in a JointState.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Source {
    /// `position` of the joint named as the state.
    Position,
    /// `velocity` of the joint named as state `of` (ẋ_of = this state, exactly).
    Velocity { of: usize },
    /// The endpoint's coordinate `i`, from the kinematics of the joints.
    Endpoint { i: usize },
}

/// Why a JointState is not a state of the model.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum JointError {
    /// One of the model's joints is not in the message (naming it).
    #[error("{0}")]
    Missing(String),
    /// A field shorter or longer than the names.
    #[error("{0}")]
    Lengths(String),
}

/// How a JointState becomes model `M`'s state.
///
/// A state whose name is a joint's is that joint's `position`. A state `v` that is some
/// state `q`'s time derivative exactly (ẋ_q = x_v, whatever x and u: read off the model's
/// dynamics at points of its box, not typed in) is `q`'s `velocity` (the cart-pole's `v` of
/// `p`, `omega` of `theta`). The endpoint states of the kinematic arms are filled in from
/// the joints by the model's forward kinematics.
#[derive(Debug, Clone)]
pub struct JointMap<const NX: usize> {
    sources: [Source; NX],
    /// The model's state names.
    states: [&'static str; NX],
    /// The joint name each state is read from (the state's own unless renamed).
    names: [String; NX],
    /// The message's names the map was bound to, and each state's index among them.
    bound: Vec<String>,
    index: [usize; NX],
}

impl<const NX: usize> JointMap<NX> {
    /// The map of model `M`.
    pub fn of<M, const NU: usize, const NPOS: usize>() -> Self
    where
        M: DynamicsModel<NX, NU, NPOS>,
    {
        let mut sources = [Source::Position; NX];
        if let Some(pos) = M::POSITION_STATES {
            for (i, &s) in pos.iter().enumerate() {
                sources[s] = Source::Endpoint { i };
            }
        }
        for v in 0..NX {
            if sources[v] != Source::Position {
                continue;
            }
            if let Some(q) = (0..NX).find(|&q| {
                q != v && sources[q] == Source::Position && derivative_of::<M, NX, NU, NPOS>(q, v)
            }) {
                sources[v] = Source::Velocity { of: q };
            }
        }
        JointMap {
            sources,
            states: M::STATE_NAMES,
            names: M::STATE_NAMES.map(str::to_owned),
            bound: Vec::new(),
            index: [0; NX],
        }
    }

    /// The map with some joints named otherwise in the messages: (state, joint) pairs, as
    /// `--joint-names q1=panda_joint1,…` (the robot's joint names for the model's states).
    ///
    /// # Errors
    /// A name that is not one of the model's joint states (naming the joints).
    pub fn renamed(mut self, pairs: &[(String, String)]) -> Result<Self, String> {
        for (state, joint) in pairs {
            match (0..NX).find(|&i| self.states[i] == state) {
                Some(i) if self.sources[i] == Source::Position => self.names[i].clone_from(joint),
                _ => {
                    return Err(format!(
                        "`{state}` is not a joint state of the model (its joints: {})",
                        self.joints().collect::<Vec<_>>().join(", ")
                    ));
                }
            }
        }
        self.bound.clear();
        Ok(self)
    }

    /// The joints a JointState must name (each position state's joint name).
    pub fn joints(&self) -> impl Iterator<Item = &str> + '_ {
        (0..NX)
            .filter(|&i| self.sources[i] == Source::Position)
            .map(|i| self.names[i].as_str())
    }

    /// The states read from `velocity`, with the joints whose velocity they are.
    pub fn velocities(&self) -> impl Iterator<Item = (&'static str, &str)> + '_ {
        (0..NX).filter_map(|i| match self.sources[i] {
            Source::Velocity { of } => Some((self.states[i], self.names[of].as_str())),
            _ => None,
        })
    }

    /// The state of a JointState with `names`, `position` and `velocity`.
    ///
    /// # Errors
    /// [`JointError::Missing`]: a joint of the model missing from `names` (naming it and
    /// the names given); [`JointError::Lengths`]: `position`/`velocity` not as long as
    /// `names` where the model reads them.
    pub fn state<M, const NU: usize, const NPOS: usize>(
        &mut self,
        names: &[String],
        position: &[f64],
        velocity: &[f64],
    ) -> Result<SVector<f64, NX>, JointError>
    where
        M: DynamicsModel<NX, NU, NPOS>,
    {
        if self.bound.as_slice() != names {
            self.bind(names)?;
        }
        if position.len() != names.len() {
            return Err(JointError::Lengths(format!(
                "{} names but {} positions",
                names.len(),
                position.len()
            )));
        }
        let needs_velocity = self.velocities().next().is_some();
        if needs_velocity && velocity.len() != names.len() {
            return Err(JointError::Lengths(format!(
                "{} names but {} velocities (the model's {} come from `velocity`)",
                names.len(),
                velocity.len(),
                self.velocities()
                    .map(|(v, q)| format!("{v} = d{q}/dt"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        let mut x = SVector::<f64, NX>::zeros();
        for i in 0..NX {
            match self.sources[i] {
                Source::Position => x[i] = position[self.index[i]],
                Source::Velocity { of } => x[i] = velocity[self.index[of]],
                Source::Endpoint { .. } => {}
            }
        }
        if M::POSITION_STATES.is_some() {
            let e = M::endpoint(&x);
            for i in 0..NX {
                if let Source::Endpoint { i: c } = self.sources[i] {
                    x[i] = e[c];
                }
            }
        }
        Ok(x)
    }

    fn bind(&mut self, names: &[String]) -> Result<(), JointError> {
        for i in 0..NX {
            if self.sources[i] != Source::Position {
                continue;
            }
            match names.iter().position(|n| *n == self.names[i]) {
                Some(j) => self.index[i] = j,
                None => {
                    self.bound.clear();
                    return Err(JointError::Missing(format!(
                        "no joint `{}` (the model's joints: {}; the message names: {})",
                        self.names[i],
                        self.joints().collect::<Vec<_>>().join(", "),
                        if names.is_empty() {
                            "none".to_owned()
                        } else {
                            names.join(", ")
                        }
                    )));
                }
            }
        }
        self.bound = names.to_vec();
        Ok(())
    }
}

/// Whether ẋ_q = x_v exactly at points across the box (and never depends on u).
fn derivative_of<M, const NX: usize, const NU: usize, const NPOS: usize>(q: usize, v: usize) -> bool
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let at = |lo: f64, hi: f64, s: f64| {
        if lo.is_finite() && hi.is_finite() {
            lo + s * (hi - lo)
        } else {
            2.0 * s - 1.0
        }
    };
    [0.23, 0.5, 0.71].iter().all(|&s| {
        let x = SVector::<f64, NX>::from_fn(|i, _| {
            // Each state at another fraction of its range: no accidental equalities.
            let s = (s + 0.137 * i as f64).fract();
            at(M::STATE_MIN[i], M::STATE_MAX[i], s)
        });
        let u = SVector::<f64, NU>::from_fn(|j, _| {
            let s = (s + 0.311 * j as f64).fract();
            at(M::INPUT_MIN[j], M::INPUT_MAX[j], s)
        });
        let f = M::f(&x, &u);
        let (a, b) = (M::jac_x(&x, &u), M::jac_u(&x, &u));
        (f[q] - x[v]).abs() <= 1e-12 * (1.0 + x[v].abs())
            && (0..NX).all(|j| a[(q, j)] == if j == v { 1.0 } else { 0.0 })
            && (0..NU).all(|j| b[(q, j)] == 0.0)
    })
}
