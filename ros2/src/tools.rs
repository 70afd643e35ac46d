//! What the node publishes for tools — `~/plan`, `~/predicted_set`, `diagnostics` — from a
//! thread of its own, so that the control loop hands over a preallocated frame and never
//! waits (a frame with no spare is skipped; the next sample brings a new one).

use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::time::{Duration, Instant};

use smooth_mpc_control::model::DynamicsModel;
use smooth_mpc_control::record::RealtimeStats;
use smooth_mpc_control::scheduler::{LinkStats, SampleReport};

use crate::Ros2Error;
use crate::msg::{
    ColorRgba, DiagnosticArray, DiagnosticStatus, Header, KeyValue, Marker, Path, Point, Pose,
    PoseStamped, Time, Vector3, level,
};
use crate::node::Ros2Node;

/// Diagnostics are published at least this often while samples come, and at once when
/// their level changes or an event (a refused goal, a dropped state) happens.
const DIAGNOSTICS_PERIOD: Duration = Duration::from_secs(1);

/// What the loop hands the tools thread.
pub(crate) enum ToolMsg<const NX: usize> {
    /// A sample's plan, predicted set and counts.
    Frame(Box<Frame<NX>>),
    /// Something a user must hear of at once.
    Event {
        /// [`level`].
        level: u8,
        /// What.
        message: String,
    },
}

/// One sample as the tools see it (preallocated, recycled).
pub(crate) struct Frame<const NX: usize> {
    k: usize,
    /// The endpoint along the plan (x, y, z; 0 past the endpoint's dimension).
    plan: Vec<[f64; 3]>,
    /// The predicted set's endpoint ball: centre and radius.
    set: Option<([f64; 3], f64)>,
    failed: bool,
    solve_time: Option<f64>,
    stats: Option<RealtimeStats>,
    link: LinkStats,
    dropped_commands: usize,
    guarantee: Option<(bool, f64)>,
}

fn point3<const NPOS: usize>(e: &nalgebra::SVector<f64, NPOS>) -> [f64; 3] {
    let mut p = [0.0; 3];
    for (i, v) in e.iter().take(3).enumerate() {
        p[i] = *v;
    }
    p
}

impl<const NX: usize> Frame<NX> {
    fn new(stages: usize) -> Self {
        Frame {
            k: 0,
            plan: Vec::with_capacity(stages),
            set: None,
            failed: false,
            solve_time: None,
            stats: None,
            link: LinkStats::default(),
            dropped_commands: 0,
            guarantee: None,
        }
    }

    /// The frame of sample report `r` of model `M` (no allocation: the plan fits the
    /// capacity the frame was made with).
    pub(crate) fn fill<M, const NU: usize, const NPOS: usize>(
        &mut self,
        r: &SampleReport<'_, NX, NU>,
        link: LinkStats,
        dropped_commands: usize,
    ) where
        M: DynamicsModel<NX, NU, NPOS>,
    {
        self.k = r.k;
        self.plan.clear();
        if let Some(plan) = r.plan {
            let room = self.plan.capacity();
            self.plan
                .extend(plan.x.iter().take(room).map(|x| point3(&M::endpoint(x))));
        }
        // The set {‖x − x̂‖ ≤ r} seen at the endpoint: exactly a ball of radius r where the
        // endpoint is part of the state, else r·‖∂e/∂x(x̂)‖_F (first order, the Frobenius
        // norm bounding the spectral one).
        self.set = r.prediction.map(|p| {
            let radius = if M::POSITION_STATES.is_some() {
                p.radius
            } else {
                p.radius * M::endpoint_jac(&p.x_hat).norm()
            };
            (point3(&M::endpoint(&p.x_hat)), radius)
        });
        self.failed = r.failed;
        self.solve_time = r.solve_time;
        match &mut self.stats {
            Some(s) => s.clone_from(r.stats),
            None => self.stats = Some(r.stats.clone()),
        }
        self.link = link;
        self.dropped_commands = dropped_commands;
        self.guarantee = r.guarantee.map(|g| (g.holds, g.eta));
    }
}

/// Starts the tools thread of `node`: returns where frames and events go and where spare
/// frames come back from.
#[allow(clippy::type_complexity)]
pub(crate) fn spawn<M, const NX: usize, const NU: usize, const NPOS: usize>(
    node: &mut Ros2Node,
) -> Result<(SyncSender<ToolMsg<NX>>, Receiver<Box<Frame<NX>>>), Ros2Error>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let plan = node.publisher::<Path>("~/plan")?;
    let set = node.publisher::<Marker>("~/predicted_set")?;
    let diagnostics = node.publisher::<DiagnosticArray>("diagnostics")?;
    let frame_id = node.frame_id().to_owned();
    let (to_tools, from_loop) = sync_channel::<ToolMsg<NX>>(4);
    let (spare_tx, spare) = sync_channel::<Box<Frame<NX>>>(2);
    for _ in 0..2 {
        let _ = spare_tx.try_send(Box::new(Frame::new(M::N_HORIZON + 1)));
    }
    std::thread::Builder::new()
        .name("smpc-ros2-tools".to_owned())
        .spawn(move || {
            let mut tools = Tools {
                plan,
                set,
                diagnostics,
                frame_id,
                model: M::NAME,
                last: None,
                last_sent: None,
                level: level::OK,
                message: String::from("starting"),
            };
            loop {
                match from_loop.recv_timeout(DIAGNOSTICS_PERIOD) {
                    Ok(ToolMsg::Frame(f)) => {
                        tools.frame(&f);
                        let _ = spare_tx.try_send(f);
                    }
                    Ok(ToolMsg::Event { level, message }) => tools.diagnose(level, message),
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => return,
                }
            }
        })
        .map_err(|e| Ros2Error::Dds(format!("the tools thread: {e}")))?;
    Ok((to_tools, spare))
}

struct Tools {
    plan: ros2_client::Publisher<Path>,
    set: ros2_client::Publisher<Marker>,
    diagnostics: ros2_client::Publisher<DiagnosticArray>,
    frame_id: String,
    model: &'static str,
    /// The last frame's figures (sample, stats, link, dropped commands, guarantee, solve
    /// time, failed).
    last: Option<Figures>,
    last_sent: Option<Instant>,
    level: u8,
    message: String,
}

#[derive(Clone)]
struct Figures {
    k: usize,
    stats: RealtimeStats,
    link: LinkStats,
    dropped_commands: usize,
    guarantee: Option<(bool, f64)>,
    solve_time: Option<f64>,
    fallbacks: usize,
}

impl Tools {
    fn header(&self) -> Header {
        Header {
            stamp: Time::now(),
            frame_id: self.frame_id.clone(),
        }
    }

    fn frame<const NX: usize>(&mut self, f: &Frame<NX>) {
        let header = self.header();
        if !f.plan.is_empty() {
            let poses = f
                .plan
                .iter()
                .map(|p| PoseStamped {
                    header: header.clone(),
                    pose: Pose {
                        position: Point {
                            x: p[0],
                            y: p[1],
                            z: p[2],
                        },
                        ..Pose::default()
                    },
                })
                .collect();
            let _ = self.plan.publish(Path {
                header: header.clone(),
                poses,
            });
        }
        if let Some((c, r)) = f.set {
            let d = 2.0 * r;
            let _ = self.set.publish(Marker {
                header: header.clone(),
                ns: "smpc".to_owned(),
                id: 0,
                kind: 2,
                action: 0,
                pose: Pose {
                    position: Point {
                        x: c[0],
                        y: c[1],
                        z: c[2],
                    },
                    ..Pose::default()
                },
                scale: Vector3 { x: d, y: d, z: d },
                color: ColorRgba {
                    r: 0.2,
                    g: 0.5,
                    b: 1.0,
                    a: 0.4,
                },
                ..Marker::default()
            });
        }
        let Some(stats) = &f.stats else { return };
        let prev = self.last.take();
        let fallbacks = prev.as_ref().map_or(0, |p| p.fallbacks) + usize::from(f.failed);
        let grew = |g: fn(&RealtimeStats) -> usize| {
            prev.as_ref()
                .map_or(g(stats) > 0, |p| g(stats) > g(&p.stats))
        };
        let (lvl, message) = if grew(|s| s.link_safe_samples) {
            (
                level::ERROR,
                "no valid state within the timeout: the safe input is sent".to_owned(),
            )
        } else if grew(|s| s.safe_mode_samples[1]) {
            (
                level::ERROR,
                "safe mode: failed or late solves in a row, the safe input is sent".to_owned(),
            )
        } else if grew(|s| s.safe_mode_samples[0]) {
            (
                level::WARN,
                "safe mode: plans late, holding the plan's state by the tube feedback".to_owned(),
            )
        } else if grew(|s| s.deadline_misses) || f.failed {
            (
                level::WARN,
                "a plan late or a solve failed: its fallback ran".to_owned(),
            )
        } else {
            (level::OK, "running".to_owned())
        };
        self.last = Some(Figures {
            k: f.k,
            stats: stats.clone(),
            link: f.link,
            dropped_commands: f.dropped_commands,
            guarantee: f.guarantee,
            solve_time: f.solve_time.or(prev.as_ref().and_then(|p| p.solve_time)),
            fallbacks,
        });
        let due = self
            .last_sent
            .is_none_or(|t| t.elapsed() >= DIAGNOSTICS_PERIOD);
        if lvl != self.level || lvl == level::ERROR || due {
            self.diagnose(lvl, message);
        }
    }

    /// Publishes a status of `lvl` saying `message`, with the last frame's figures.
    fn diagnose(&mut self, lvl: u8, message: String) {
        let mut values = Vec::new();
        let mut kv = |k: &str, v: String| {
            values.push(KeyValue {
                key: k.to_owned(),
                value: v,
            })
        };
        if let Some(f) = &self.last {
            let s = &f.stats;
            kv("sample", f.k.to_string());
            kv(
                "solve_time_ms",
                f.solve_time
                    .map_or_else(|| "none".to_owned(), |t| format!("{:.4}", 1e3 * t)),
            );
            kv("fallbacks", f.fallbacks.to_string());
            kv("deadline_misses", s.deadline_misses.to_string());
            kv(
                "safe_mode_samples",
                (s.safe_mode_samples[0] + s.safe_mode_samples[1]).to_string(),
            );
            kv("link_safe_samples", s.link_safe_samples.to_string());
            kv("states_lost", s.state_losses.to_string());
            kv(
                "states_refused",
                (s.bad_states + f.link.refused).to_string(),
            );
            kv("states_superseded", f.link.late.to_string());
            kv("inputs_clamped", s.inputs_clamped.to_string());
            kv("commands_dropped", f.dropped_commands.to_string());
            kv(
                "guarantee",
                match f.guarantee {
                    Some((true, eta)) => format!("holds (eta {eta:e})"),
                    Some((false, eta)) => format!("void (eta {eta:e})"),
                    None => "none (not a tube controller)".to_owned(),
                },
            );
        }
        self.level = lvl;
        self.message.clone_from(&message);
        let header = self.header();
        let _ = self.diagnostics.publish(DiagnosticArray {
            header,
            status: vec![DiagnosticStatus {
                level: lvl,
                name: format!("smpc: {}", self.model),
                message,
                hardware_id: self.model.to_owned(),
                values,
            }],
        });
        self.last_sent = Some(Instant::now());
    }
}
