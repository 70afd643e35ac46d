//! The node: its DDS participant and topics, the plant side the real-time loop drives
//! ([`Ros2Plant`]: state in, command out) and the goals that arrive while it runs
//! ([`Ros2Goals`]).

use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::time::{Duration, Instant};

use nalgebra::SVector;
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher,
    QosProfile, Subscription, WriteError,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use smooth_mpc_control::controller::retarget::{TaskSource, keep_run};
use smooth_mpc_control::model::DynamicsModel;
use smooth_mpc_control::scheduler::{LinkStats, PlantIoError, RtPlant, SampleReport};
use smooth_mpc_control::task::Task;

use crate::Ros2Error;
use crate::msg::{self, Float64MultiArray, JointState, Msg, PointStamped};
use crate::state::{JointError, JointMap};
use crate::tools::{self, Frame, ToolMsg};

/// Which topic brings the state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateTopic {
    /// `~/state`, `std_msgs/msg/Float64MultiArray`: the full state in the model's order.
    State,
    /// `joint_states`, `sensor_msgs/msg/JointState` ([`JointMap`]).
    JointStates,
}

/// How the node is named and waits.
#[derive(Debug, Clone, PartialEq)]
pub struct Ros2Settings {
    /// The node's name (`smpc`).
    pub node_name: String,
    /// Its namespace (`/`, or `/robot1`).
    pub namespace: String,
    /// The DDS domain (`ROS_DOMAIN_ID`).
    pub domain_id: u16,
    /// Where the state comes from.
    pub state_topic: StateTopic,
    /// No valid state for this long → the sample's state is lost (the safe input follows,
    /// `max_lost` of the loop's settings in a row).
    pub state_timeout: Duration,
    /// How long the node waits for the first state.
    pub startup_timeout: Duration,
    /// The robot's joint names for some of the model's joint states (state, joint), for
    /// `joint_states`.
    pub joint_names: Vec<(String, String)>,
    /// The frame of the plan and the predicted set (`world`).
    pub frame_id: String,
    /// A JointState whose (nonzero) stamp is further than this from the node's clock is
    /// stale: dropped and counted.
    pub max_age: Duration,
}

impl Ros2Settings {
    /// Checks what can be checked before the node joins the network: the joint names fit
    /// model `M` and are given only for `joint_states`.
    ///
    /// # Errors
    /// [`Ros2Error::Joints`] naming the first misfit.
    pub fn check<M, const NX: usize, const NU: usize, const NPOS: usize>(
        &self,
    ) -> Result<JointMap<NX>, Ros2Error>
    where
        M: DynamicsModel<NX, NU, NPOS>,
    {
        if self.state_topic != StateTopic::JointStates && !self.joint_names.is_empty() {
            return Err(Ros2Error::Joints(
                "joint names rename the joints of `joint_states`: the state comes on `~/state`"
                    .to_owned(),
            ));
        }
        JointMap::of::<M, NU, NPOS>()
            .renamed(&self.joint_names)
            .map_err(Ros2Error::Joints)
    }
}

/// ROS 2's default QoS: reliable, volatile, keep-last 10; a publisher never waits (a full
/// send window fails the write at once, counted).
fn default_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Fail)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// The DDS name of `topic` for node `node` in `namespace` (ROS 2's mapping: the `rt`
/// prefix; `~/x` under the node, a relative name under the namespace, `/x` as it is).
pub fn dds_name(namespace: &str, node: &str, topic: &str) -> String {
    let ns = namespace.trim_end_matches('/');
    if let Some(t) = topic.strip_prefix("~/") {
        format!("rt{ns}/{node}/{t}")
    } else if topic.starts_with('/') {
        format!("rt{topic}")
    } else {
        format!("rt{ns}/{topic}")
    }
}

/// The node's DDS participant and name, from which its topics are made.
pub struct Ros2Node {
    node: Node,
    settings: Ros2Settings,
    /// `/<namespace>/<node>`: where `~/` names go.
    private: String,
}

fn name_error(name: &str, e: impl std::fmt::Display) -> Ros2Error {
    Ros2Error::Name {
        name: name.to_owned(),
        why: e.to_string(),
    }
}

fn dds(e: impl std::fmt::Debug) -> Ros2Error {
    Ros2Error::Dds(format!("{e:?}"))
}

impl Ros2Node {
    /// A node named and placed as `settings` say, on its domain.
    ///
    /// # Errors
    /// A name ROS 2 does not allow, or the DDS participant cannot be made.
    pub fn new(settings: Ros2Settings) -> Result<Self, Ros2Error> {
        let ns = settings.namespace.trim_end_matches('/');
        let ns = if ns.is_empty() { "/" } else { ns };
        if !ns.starts_with('/') {
            return Err(name_error(ns, "a namespace starts with `/`"));
        }
        let name = NodeName::new(ns, &settings.node_name)
            .map_err(|e| name_error(&settings.node_name, e))?;
        let context = Context::with_options(ContextOptions::new().domain_id(settings.domain_id))
            .map_err(dds)?;
        let node = context
            .new_node(
                name,
                NodeOptions::new()
                    .enable_rosout(false)
                    .start_parameter_services(false),
            )
            .map_err(dds)?;
        let private = if ns == "/" {
            format!("/{}", settings.node_name)
        } else {
            format!("{ns}/{}", settings.node_name)
        };
        Ok(Ros2Node {
            node,
            settings,
            private,
        })
    }

    /// The frame the plan and the predicted set are in.
    pub fn frame_id(&self) -> &str {
        &self.settings.frame_id
    }

    /// The DDS name of a topic: `~/x` under the node, others under its namespace.
    pub fn dds_name(&self, topic: &str) -> String {
        dds_name(&self.settings.namespace, &self.settings.node_name, topic)
    }

    fn name(&self, topic: &str) -> Result<Name, Ros2Error> {
        let ns = self.settings.namespace.trim_end_matches('/');
        let (space, base) = match topic.strip_prefix("~/") {
            Some(t) => (self.private.clone(), t),
            None if ns.is_empty() => ("/".to_owned(), topic),
            None => (ns.to_owned(), topic),
        };
        Name::new(&space, base).map_err(|e| name_error(topic, e))
    }

    fn topic<T: Msg>(&self, topic: &str) -> Result<ros2_client::dds::rustdds::Topic, Ros2Error> {
        self.node
            .create_topic(
                &self.name(topic)?,
                MessageTypeName::new(T::TYPE.0, T::TYPE.1),
                &default_qos(),
            )
            .map_err(dds)
    }

    pub(crate) fn publisher<T: Msg + Serialize>(
        &mut self,
        topic: &str,
    ) -> Result<Publisher<T>, Ros2Error> {
        let t = self.topic::<T>(topic)?;
        self.node
            .create_publisher(&t, Some(default_qos()))
            .map_err(dds)
    }

    fn subscription<T: Msg + DeserializeOwned + 'static>(
        &mut self,
        topic: &str,
    ) -> Result<Subscription<T>, Ros2Error> {
        let t = self.topic::<T>(topic)?;
        self.node
            .create_subscription(&t, Some(default_qos()))
            .map_err(dds)
    }

    /// The plant side (state in, command out; plan, predicted set and diagnostics published
    /// from a thread of their own) and the goal side of model `M`'s node.
    ///
    /// # Errors
    /// A topic that cannot be made.
    #[allow(clippy::type_complexity)]
    pub fn split<M, const NX: usize, const NU: usize, const NPOS: usize>(
        mut self,
        base: &Task<NX, NU, NPOS>,
    ) -> Result<(Ros2Plant<M, NX, NU, NPOS>, Ros2Goals<M, NX, NU, NPOS>), Ros2Error>
    where
        M: DynamicsModel<NX, NU, NPOS>,
    {
        let map = self.settings.check::<M, NX, NU, NPOS>()?;
        let mut state = match self.settings.state_topic {
            StateTopic::State => StateSub::Array(self.subscription("~/state")?),
            StateTopic::JointStates => {
                StateSub::Joints(self.subscription("joint_states")?, Box::new(map))
            }
        };
        let state_name = match self.settings.state_topic {
            StateTopic::State => self.dds_name("~/state"),
            StateTopic::JointStates => self.dds_name("joint_states"),
        };
        let command = self.publisher("~/command")?;
        let goal = self.subscription("~/goal")?;
        let target = self.subscription("~/target")?;
        let parameters = self.subscription("~/parameters")?;
        let (to_tools, spare) = tools::spawn::<M, NX, NU, NPOS>(&mut self)?;
        let poll = Poll::new().map_err(dds)?;
        match &mut state {
            StateSub::Array(s) => poll.registry().register(s, Token(0), Interest::READABLE),
            StateSub::Joints(s, _) => poll.registry().register(s, Token(0), Interest::READABLE),
        }
        .map_err(dds)?;
        let goals = Ros2Goals {
            goal,
            target,
            parameters,
            base: base.clone(),
            events: to_tools.clone(),
            refused: 0,
            _model: std::marker::PhantomData,
        };
        let plant = Ros2Plant {
            state,
            state_name,
            poll,
            events: Events::with_capacity(8),
            command,
            to_tools,
            spare,
            settings: self.settings.clone(),
            link: LinkStats::default(),
            dropped_commands: 0,
            _node: self.node,
            _model: std::marker::PhantomData,
        };
        Ok((plant, goals))
    }
}

enum StateSub<const NX: usize> {
    Array(Subscription<Float64MultiArray>),
    Joints(Subscription<JointState>, Box<JointMap<NX>>),
}

/// The plant as the real-time loop sees it through the node: [`RtPlant::read`] waits for
/// the next state message (the latest, when several wait), [`RtPlant::apply`] publishes
/// the command, [`RtPlant::report`] hands the plan, the predicted set and the loop's counts
/// to the tools thread without waiting.
pub struct Ros2Plant<M, const NX: usize, const NU: usize, const NPOS: usize> {
    state: StateSub<NX>,
    state_name: String,
    poll: Poll,
    events: Events,
    command: Publisher<Float64MultiArray>,
    to_tools: SyncSender<ToolMsg<NX>>,
    spare: Receiver<Box<Frame<NX>>>,
    settings: Ros2Settings,
    link: LinkStats,
    dropped_commands: usize,
    _node: Node,
    _model: std::marker::PhantomData<fn() -> M>,
}

impl<M, const NX: usize, const NU: usize, const NPOS: usize> Ros2Plant<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    /// Commands the send window had no room for (dropped, never waited for).
    pub fn dropped_commands(&self) -> usize {
        self.dropped_commands
    }

    fn event(&self, level: u8, message: String) {
        // A full channel drops it: the loop never waits for the tools thread.
        let _ = self.to_tools.try_send(ToolMsg::Event { level, message });
    }

    /// The state of one message (`None`: none waiting), or why it was dropped (with
    /// whether a joint of the model is missing, which the start-up refuses for good).
    fn decode(&mut self) -> Result<Option<SVector<f64, NX>>, (String, bool)> {
        match &mut self.state {
            StateSub::Array(s) => match s.take() {
                Ok(Some((m, _))) if m.data.len() == NX => {
                    Ok(Some(SVector::from_fn(|i, _| m.data[i])))
                }
                Ok(Some((m, _))) => Err((
                    format!(
                        "{}: {} values, model `{}` has {NX} states ({})",
                        self.state_name,
                        m.data.len(),
                        M::NAME,
                        M::STATE_NAMES.join(", ")
                    ),
                    false,
                )),
                Ok(None) => Ok(None),
                Err(e) => Err((
                    format!("{}: unreadable message: {e:?}", self.state_name),
                    false,
                )),
            },
            StateSub::Joints(s, map) => match s.take() {
                Ok(Some((m, _))) => {
                    let stamp = m.header.stamp;
                    if stamp != msg::Time::default() {
                        let age = msg::Time::now().secs() - stamp.secs();
                        if age.abs() > self.settings.max_age.as_secs_f64() {
                            return Err((
                                format!(
                                    "{}: stale message (stamp {:.6} s is {age:+.3} s from the node's clock; at most {} s)",
                                    self.state_name,
                                    stamp.secs(),
                                    self.settings.max_age.as_secs_f64()
                                ),
                                false,
                            ));
                        }
                    }
                    map.state::<M, NU, NPOS>(&m.name, &m.position, &m.velocity)
                        .map(Some)
                        .map_err(|e| {
                            let missing = matches!(e, JointError::Missing(_));
                            (format!("{}: {e}", self.state_name), missing)
                        })
                }
                Ok(None) => Ok(None),
                Err(e) => Err((
                    format!("{}: unreadable message: {e:?}", self.state_name),
                    false,
                )),
            },
        }
    }
}

impl<M, const NX: usize, const NU: usize, const NPOS: usize> RtPlant<NX, NU>
    for Ros2Plant<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    fn read(&mut self, k: usize) -> Result<SVector<f64, NX>, PlantIoError> {
        let wait = if k == 0 {
            self.settings.startup_timeout
        } else {
            self.settings.state_timeout
        };
        let deadline = Instant::now() + wait;
        loop {
            let mut latest = None;
            loop {
                match self.decode() {
                    Ok(Some(x)) => {
                        // An older state not answered: superseded by this one.
                        self.link.late += usize::from(latest.is_some());
                        latest = Some(x);
                    }
                    Ok(None) => break,
                    Err((why, missing_joint)) => {
                        self.link.refused += 1;
                        if k == 0 && missing_joint {
                            return Err(PlantIoError::Protocol(format!("{why}: not starting")));
                        }
                        self.event(msg::level::WARN, format!("{why}: dropped"));
                    }
                }
            }
            if let Some(x) = latest {
                return Ok(x);
            }
            let now = Instant::now();
            if now >= deadline {
                self.link.lost += 1;
                if k == 0 {
                    return Err(PlantIoError::Io(format!(
                        "no state on {} within {} s of start-up",
                        self.state_name,
                        wait.as_secs_f64()
                    )));
                }
                return Err(PlantIoError::Lost { k });
            }
            // Woken by a message, or at the deadline; an error is a wake-up too.
            let _ = self.poll.poll(&mut self.events, Some(deadline - now));
        }
    }

    fn apply(&mut self, _k: usize, u: &SVector<f64, NU>) -> Result<(), PlantIoError> {
        match self
            .command
            .publish(Float64MultiArray::vector("command", u.as_slice()))
        {
            Ok(()) => Ok(()),
            Err(WriteError::WouldBlock { .. }) => {
                self.dropped_commands += 1;
                Ok(())
            }
            Err(e) => Err(PlantIoError::Io(format!("publishing the command: {e}"))),
        }
    }

    fn link(&self) -> LinkStats {
        self.link
    }

    fn report(&mut self, r: &SampleReport<'_, NX, NU>) {
        let Ok(mut frame) = self.spare.try_recv() else {
            return;
        };
        frame.fill::<M, NU, NPOS>(r, self.link, self.dropped_commands);
        if let Err(
            TrySendError::Full(ToolMsg::Frame(f)) | TrySendError::Disconnected(ToolMsg::Frame(f)),
        ) = self.to_tools.try_send(ToolMsg::Frame(frame))
        {
            drop(f);
        }
    }
}

/// New goals from `~/goal` (state names and values, as `--goal`) and `~/target` (the
/// endpoint, as `--target`), each checked against the model as the command line checks
/// them: a refused one gets a diagnostic and the old goal stays. `~/parameters` (names and
/// positions: online parameter values, as `--param`) holds them from the next solve on,
/// checked against their ranges; a refused message changes nothing.
pub struct Ros2Goals<M, const NX: usize, const NU: usize, const NPOS: usize> {
    goal: Subscription<JointState>,
    target: Subscription<PointStamped>,
    parameters: Subscription<JointState>,
    /// The task followed now (the first one until a goal, target or parameters came).
    base: Task<NX, NU, NPOS>,
    events: SyncSender<ToolMsg<NX>>,
    refused: usize,
    _model: std::marker::PhantomData<fn() -> M>,
}

impl<M, const NX: usize, const NU: usize, const NPOS: usize> Ros2Goals<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    /// Goals, targets and parameters refused so far.
    pub fn refused(&self) -> usize {
        self.refused
    }

    fn refuse(&mut self, message: String) {
        self.refused += 1;
        let _ = self.events.try_send(ToolMsg::Event {
            level: msg::level::WARN,
            message,
        });
    }

    fn goal(&mut self, m: &JointState) -> Option<Task<NX, NU, NPOS>> {
        if m.name.len() != m.position.len() {
            self.refuse(format!(
                "goal refused: {} names but {} positions; the old goal stays",
                m.name.len(),
                m.position.len()
            ));
            return None;
        }
        let goal: Vec<(&str, f64)> = m
            .name
            .iter()
            .map(String::as_str)
            .zip(m.position.iter().copied())
            .collect();
        match Task::goal_checked::<M>(&goal) {
            Ok(t) => Some(keep_run(t, &self.base)),
            Err(e) => {
                self.refuse(format!("goal refused: {e}; the old goal stays"));
                None
            }
        }
    }

    fn parameters(
        &mut self,
        m: &JointState,
        over: Option<&Task<NX, NU, NPOS>>,
    ) -> Option<Task<NX, NU, NPOS>> {
        if M::ONLINE_PARAMS.is_empty() {
            self.refuse(format!(
                "parameters refused: model `{}` declares no online parameters (given: {})",
                M::NAME,
                m.name.join(", ")
            ));
            return None;
        }
        if m.name.len() != m.position.len() {
            self.refuse(format!(
                "parameters refused: {} names but {} positions; the old values stay",
                m.name.len(),
                m.position.len()
            ));
            return None;
        }
        let values: Vec<(&str, f64)> = m
            .name
            .iter()
            .map(String::as_str)
            .zip(m.position.iter().copied())
            .collect();
        let task = over.unwrap_or(&self.base);
        match task.parameters().with_held::<M, NX, NU, NPOS>(&values) {
            Ok(p) => Some(task.clone().with_parameters(p)),
            Err(e) => {
                self.refuse(format!("parameters refused: {e}; the old values stay"));
                None
            }
        }
    }

    fn target(&mut self, m: &PointStamped) -> Option<Task<NX, NU, NPOS>> {
        let p = [m.point.x, m.point.y, m.point.z];
        if NPOS > 3 || NPOS == 0 {
            self.refuse(format!(
                "target refused: model `{}` has a {NPOS}-D endpoint",
                M::NAME
            ));
            return None;
        }
        match Task::reach_checked::<M>(SVector::from_fn(|i, _| p[i])) {
            Ok(t) => Some(keep_run(t, &self.base)),
            Err(e) => {
                self.refuse(format!("target refused: {e}; the old goal stays"));
                None
            }
        }
    }
}

impl<M, const NX: usize, const NU: usize, const NPOS: usize> TaskSource<NX, NU, NPOS>
    for Ros2Goals<M, NX, NU, NPOS>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    /// The last goal or target that arrived since the last sample and was not refused.
    fn poll(&mut self, _k: usize, _t: f64) -> Option<Task<NX, NU, NPOS>> {
        let mut next = None;
        while let Ok(Some((m, _))) = self.goal.take() {
            next = self.goal(&m).or(next);
        }
        while let Ok(Some((m, _))) = self.target.take() {
            next = self.target(&m).or(next);
        }
        while let Ok(Some((m, _))) = self.parameters.take() {
            next = self.parameters(&m, next.as_ref()).or(next);
        }
        if let Some(t) = &next {
            self.base = t.clone();
        }
        next
    }
}
