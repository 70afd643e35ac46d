//! The paper's tasks (Section 4.1): reach a point, or track Eq. 45's quarter circle and line.

use nalgebra::SVector;

/// What the endpoint should do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Task<const NPOS: usize> {
    /// Move to a fixed point and stay (the paper: (2, 6), 6 s).
    Reach {
        /// Target endpoint position.
        target: SVector<f64, NPOS>,
    },
    /// Eq. 45: a quarter circle of radius 2 about (2, 4) for 2.4 s, then a line to (3, 7)
    /// over 1.6 s; held at its end afterwards. Planar models only.
    Track,
}

impl<const NPOS: usize> Task<NPOS> {
    /// The reference endpoint at time `t`.
    pub fn reference(&self, t: f64) -> SVector<f64, NPOS> {
        match self {
            Task::Reach { target } => *target,
            Task::Track => {
                let t = t.clamp(0.0, 4.0);
                let (x, y) = if t <= 2.4 {
                    let a = -std::f64::consts::PI - std::f64::consts::PI / 4.8 * t;
                    (2.0 + 2.0 * a.cos(), 4.0 + 2.0 * a.sin())
                } else {
                    (2.0 + (t - 2.4) / 1.6, 6.0 + (t - 2.4) / 1.6)
                };
                SVector::from_fn(|i, _| {
                    if i == 0 {
                        x
                    } else if i == 1 {
                        y
                    } else {
                        0.0
                    }
                })
            }
        }
    }

    /// The paper's run length for the task [s].
    pub fn default_duration(&self) -> f64 {
        match self {
            Task::Reach { .. } => 6.0,
            Task::Track => 4.0,
        }
    }

    /// Name used in files (`reach`, `track`).
    pub fn name(&self) -> &'static str {
        match self {
            Task::Reach { .. } => "reach",
            Task::Track => "track",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn track_is_continuous_and_starts_at_the_initial_endpoint() {
        let t: Task<2> = Task::Track;
        let p0 = t.reference(0.0);
        assert!(
            (p0 - SVector::<f64, 2>::new(0.0, 4.0)).norm() < 1e-12,
            "{p0}"
        );
        let a = t.reference(2.4 - 1e-9);
        let b = t.reference(2.4 + 1e-9);
        assert!((a - b).norm() < 1e-6 && (a - SVector::<f64, 2>::new(2.0, 6.0)).norm() < 1e-6);
        assert!((t.reference(4.0) - SVector::<f64, 2>::new(3.0, 7.0)).norm() < 1e-12);
    }
}
