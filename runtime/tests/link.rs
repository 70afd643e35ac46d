//! The robot link under hostile and broken traffic on 127.0.0.1 (issue 15's loopback
//! probes): the plant side refuses a hijacking HELLO, forged, replayed and far-ahead INPUTs,
//! clamps out-of-box inputs and refuses non-finite ones, with the session surviving; the
//! controller side refuses implausible, duplicate and foreign STATEs, never sends an input
//! outside the box, and holds the safe input when states stop coming; a bounded flood
//! applies nothing. Models of two shapes: the unicycle (nonholonomic, plant side) and the
//! cart-pole (unstable, controller side). Tests share a lock: they do not compete for the
//! two cores.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use nalgebra::SVector;
use smooth_mpc_runtime::controller::smooth::{SmoothController, SmoothSettings};
use smooth_mpc_runtime::model::DynamicsModel;
use smooth_mpc_runtime::models::cart_pole::Model as CartPole;
use smooth_mpc_runtime::models::unicycle::Model as Unicycle;
use smooth_mpc_runtime::plant::{Plant, PlantSettings};
use smooth_mpc_runtime::scheduler::{self, PlantIoError, SchedulerSettings};
use smooth_mpc_runtime::task::Task;
use smooth_mpc_runtime::udp::{
    Kind, LinkKey, MAX_PACKET, Packet, SEQ_WINDOW, ServeSettings, ServeStats, UdpPlant, serve,
};

static CORES: Mutex<()> = Mutex::new(());

fn exact() -> PlantSettings {
    PlantSettings {
        substeps: smooth_mpc_runtime::dynamics::RK4_SUBSTEPS,
        ..PlantSettings::default()
    }
}

/// A raw peer: sends encoded packets, reads answers with a short timeout.
struct Peer {
    socket: UdpSocket,
    to: SocketAddr,
    key: Option<LinkKey>,
    buf: [u8; MAX_PACKET],
}

impl Peer {
    fn new(to: SocketAddr, key: Option<LinkKey>) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("bind");
        socket
            .set_read_timeout(Some(Duration::from_millis(150)))
            .expect("timeout");
        Peer {
            socket,
            to,
            key,
            buf: [0; MAX_PACKET],
        }
    }

    fn send(&mut self, p: &Packet) {
        let n = p.encode(&mut self.buf, self.key.as_ref());
        self.socket.send_to(&self.buf[..n], self.to).expect("send");
    }

    fn send_keyed(&mut self, p: &Packet, key: Option<&LinkKey>) {
        let n = p.encode(&mut self.buf, key);
        self.socket.send_to(&self.buf[..n], self.to).expect("send");
    }

    /// The next answer, or `None` after 150 ms of silence.
    fn answer(&mut self) -> Option<Packet> {
        let n = self.socket.recv(&mut self.buf).ok()?;
        Some(Packet::decode(&self.buf[..n], self.key.as_ref()).expect("the plant's packets decode"))
    }
}

/// A lossless, exact plant side keyed with `key`; 5 s of idle and watchdog (longer than any
/// test's pauses).
fn serve_settings(key: Option<LinkKey>) -> ServeSettings {
    ServeSettings {
        plant: exact(),
        start: None,
        loss: 0.0,
        loss_seed: 0,
        idle: Duration::from_secs(5),
        watchdog: Duration::from_secs(5),
        key,
    }
}

fn plant_side(key: Option<LinkKey>) -> (SocketAddr, std::thread::JoinHandle<ServeStats>) {
    let socket = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let addr = socket.local_addr().expect("addr");
    let settings = serve_settings(key);
    let server =
        std::thread::spawn(move || serve::<Unicycle, 3, 2, 2>(&socket, &settings).expect("serves"));
    (addr, server)
}

fn state(p: &Packet) -> SVector<f64, 3> {
    assert_eq!((p.kind, p.len), (Kind::State, 3), "{p:?}");
    SVector::from_fn(|i, _| p.values[i])
}

/// Every refusal of the plant side, keyed or not: nothing refused is applied or answered
/// outside the session, the session survives each, and the counts are exact.
fn probe_plant_side(keyed: bool) {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let key = keyed.then(|| LinkKey::new(b"loopback test key, 32 bytes long").expect("key"));
    let (addr, server) = plant_side(key.clone());
    let mut ctrl = Peer::new(addr, key.clone());
    let mut intruder = Peer::new(addr, key.clone());
    let session = 0x5e55_1011;
    ctrl.send(&Packet::hello(session, 3, 2));
    let x0 = state(&ctrl.answer().expect("STATE 0"));
    assert_eq!(
        x0,
        SVector::from(<Unicycle as DynamicsModel<3, 2, 2>>::INITIAL_STATE)
    );
    // A hijacking HELLO from a second socket (a fresh session id): not answered.
    intruder.send(&Packet::hello(0xbad, 3, 2));
    assert_eq!(
        intruder.answer(),
        None,
        "a HELLO during a session is answered"
    );
    // The session's id from another address, and another id from the peer's address.
    intruder.send(&Packet::new(Kind::Input, session, 0, &[1.0, 1.0]));
    assert_eq!(intruder.answer(), None);
    ctrl.send(&Packet::new(Kind::Input, session + 1, 0, &[1.0, 1.0]));
    assert_eq!(
        ctrl.answer(),
        None,
        "an INPUT with a wrong session id is answered"
    );
    let mut expected = ServeStats {
        foreign: 3,
        sessions: 1,
        ..ServeStats::default()
    };
    if keyed {
        // A forged INPUT (the right session, no or the wrong tag): dropped unread.
        let other = LinkKey::new(b"another key of at least 16 bytes").expect("key");
        ctrl.send_keyed(
            &Packet::new(Kind::Input, session, 0, &[1.0, 1.0]),
            Some(&other),
        );
        ctrl.send_keyed(&Packet::new(Kind::Input, session, 0, &[1.0, 1.0]), None);
        assert_eq!(ctrl.answer(), None, "a forged INPUT is answered");
        expected.malformed += 2;
    }
    // 10x the bound: clamped, and the state is the clamped input's.
    let umax = SVector::<f64, 2>::from(<Unicycle as DynamicsModel<3, 2, 2>>::INPUT_MAX);
    ctrl.send(&Packet::new(
        Kind::Input,
        session,
        0,
        (10.0 * umax).as_slice(),
    ));
    let x1 = state(&ctrl.answer().expect("STATE 1"));
    let mut model = Plant::<Unicycle, 3, 2, 2>::new(x0, exact());
    model.step(&umax, Unicycle::SAMPLE_PERIOD).expect("finite");
    assert_eq!(
        x1,
        *model.state(),
        "the 10x input was not clamped to the box"
    );
    // A replay of seq 0 and a seq far ahead: dropped, never integrated over.
    ctrl.send(&Packet::new(Kind::Input, session, 0, umax.as_slice()));
    ctrl.send(&Packet::new(
        Kind::Input,
        session,
        (2 + SEQ_WINDOW) as u32,
        umax.as_slice(),
    ));
    ctrl.send(&Packet::new(
        Kind::Input,
        session,
        u32::MAX,
        umax.as_slice(),
    ));
    assert_eq!(
        ctrl.answer(),
        None,
        "a replayed or far-ahead INPUT is answered"
    );
    // +-1e308 (finite): clamped; NaN and infinity: refused, with an ERROR to the peer only.
    ctrl.send(&Packet::new(Kind::Input, session, 1, &[1e308, -1e308]));
    let x2 = state(&ctrl.answer().expect("STATE 2"));
    let umin = SVector::<f64, 2>::from(<Unicycle as DynamicsModel<3, 2, 2>>::INPUT_MIN);
    model
        .step(&SVector::from([umax[0], umin[1]]), Unicycle::SAMPLE_PERIOD)
        .expect("finite");
    assert_eq!(x2, *model.state());
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        ctrl.send(&Packet::new(Kind::Input, session, 2, &[0.5, bad]));
        let e = ctrl.answer().expect("an ERROR to the peer");
        assert_eq!(e.kind, Kind::Error);
        assert!(
            e.message().contains("refused, not applied") && e.message().contains("omega"),
            "{}",
            e.message()
        );
    }
    assert_eq!(intruder.answer(), None, "the intruder heard an ERROR");
    // The session survives all of it: the next sample is sample 2.
    ctrl.send(&Packet::new(Kind::Input, session, 2, &[0.5, 0.0]));
    let x3 = state(&ctrl.answer().expect("STATE 3"));
    model
        .step(&SVector::from([0.5, 0.0]), Unicycle::SAMPLE_PERIOD)
        .expect("finite");
    assert_eq!(x3, *model.state());
    // BYE from the intruder does not end the session; the peer's does.
    intruder.send(&Packet::new(Kind::Bye, session, 0, &[]));
    ctrl.send(&Packet::new(Kind::Bye, session, 0, &[]));
    let stats = server.join().expect("no panic");
    expected.foreign += 1;
    expected.received = stats.received;
    expected.stale = 1;
    expected.ahead = 2;
    expected.non_finite = 3;
    expected.clamped = 2;
    expected.samples = 3;
    eprintln!(
        "plant side ({}): {stats:?}",
        if keyed { "keyed" } else { "no key" }
    );
    assert_eq!(stats, expected);
}

#[test]
fn the_plant_side_refuses_hijacks_forgeries_replays_and_clamps_without_a_key() {
    probe_plant_side(false);
}

#[test]
fn the_plant_side_refuses_hijacks_forgeries_replays_and_clamps_with_a_key() {
    probe_plant_side(true);
}

/// What the fake plant of [`fake_plant`] does at a sample besides answering.
#[derive(Clone, Copy, PartialEq)]
enum Trick {
    /// A STATE far outside the box instead of the real one.
    OutOfBox,
    /// A STATE with a NaN instead of the real one.
    NonFinite,
    /// The real STATE, then a forged duplicate of it with other values.
    Duplicate,
    /// A STATE of another session first, then the real one.
    Foreign,
    /// No answer from this sample on.
    Vanish,
}

/// A plant that follows the protocol (the cart-pole simulated exactly) except at the samples
/// of `tricks`; returns the largest box violation and non-finite count of the inputs it got.
fn fake_plant(
    socket: UdpSocket,
    tricks: Vec<(u32, Trick)>,
) -> std::thread::JoinHandle<(f64, usize, usize)> {
    std::thread::spawn(move || {
        socket
            .set_read_timeout(Some(Duration::from_millis(500)))
            .expect("timeout");
        let mut buf = [0u8; MAX_PACKET];
        let mut out = [0u8; MAX_PACKET];
        let mut plant = Plant::<CartPole, 4, 1, 2>::new(
            SVector::from(<CartPole as DynamicsModel<4, 1, 2>>::INITIAL_STATE),
            exact(),
        );
        let (mut worst, mut non_finite, mut inputs) = (0.0f64, 0usize, 0usize);
        let mut vanished = false;
        while let Ok((n, from)) = socket.recv_from(&mut buf) {
            let p = Packet::decode(&buf[..n], None).expect("the controller's packets decode");
            let reply = |p: &Packet, out: &mut [u8; MAX_PACKET]| {
                let n = p.encode(out, None);
                socket.send_to(&out[..n], from).expect("send");
            };
            match p.kind {
                Kind::Hello => {
                    reply(
                        &Packet::new(Kind::State, p.session, 0, plant.state().as_slice()),
                        &mut out,
                    );
                }
                Kind::Input => {
                    inputs += 1;
                    let u = p.values[0];
                    if !u.is_finite() {
                        non_finite += 1;
                    }
                    let lo = <CartPole as DynamicsModel<4, 1, 2>>::INPUT_MIN[0];
                    let hi = <CartPole as DynamicsModel<4, 1, 2>>::INPUT_MAX[0];
                    worst = worst.max(lo - u).max(u - hi);
                    plant
                        .step(&SVector::from([u]), CartPole::SAMPLE_PERIOD)
                        .expect("finite");
                    let seq = p.seq + 1;
                    let real = Packet::new(Kind::State, p.session, seq, plant.state().as_slice());
                    let trick = tricks.iter().find(|(k, _)| *k == seq).map(|(_, t)| *t);
                    vanished |= trick == Some(Trick::Vanish);
                    if vanished {
                        continue;
                    }
                    match trick {
                        Some(Trick::OutOfBox) => {
                            let mut x = *plant.state();
                            x[1] = 1e300;
                            reply(
                                &Packet::new(Kind::State, p.session, seq, x.as_slice()),
                                &mut out,
                            );
                        }
                        Some(Trick::NonFinite) => {
                            let mut x = *plant.state();
                            x[0] = f64::NAN;
                            reply(
                                &Packet::new(Kind::State, p.session, seq, x.as_slice()),
                                &mut out,
                            );
                        }
                        Some(Trick::Duplicate) => {
                            reply(&real, &mut out);
                            let forged =
                                Packet::new(Kind::State, p.session, seq, &[1.5, -1.0, 4.0, 9.0]);
                            reply(&forged, &mut out);
                        }
                        Some(Trick::Foreign) => {
                            let other = Packet::new(Kind::State, p.session ^ 1, seq, &[0.0; 4]);
                            reply(&other, &mut out);
                            reply(&real, &mut out);
                        }
                        _ => reply(&real, &mut out),
                    }
                }
                Kind::Bye => break,
                _ => {}
            }
        }
        (worst, non_finite, inputs)
    })
}

/// A real-time run's outcome.
type Outcome = Result<
    (smooth_mpc_runtime::sim::Run<4, 1, 2>, scheduler::Timing),
    Box<scheduler::Aborted<4, 1, 2>>,
>;

fn cart_pole_run(tricks: Vec<(u32, Trick)>, samples: usize) -> (Outcome, (f64, usize, usize)) {
    let socket = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let addr = socket.local_addr().expect("addr");
    let server = fake_plant(socket, tricks);
    let task = Task::named::<CartPole>("upright").expect("the model's task");
    let smooth = SmoothController::<CartPole, 4, 1, 2>::for_model(
        task.clone(),
        SmoothSettings::for_model::<CartPole, 4, 1, 2>(),
    )
    .expect("controller");
    // A 10 ms loop (5x real time) and a 5 ms timeout: loopback answers in microseconds.
    let mut udp = UdpPlant::<4, 1>::connect(addr, Duration::from_millis(5), None).expect("connect");
    let settings = SchedulerSettings {
        time_scale: 5.0,
        ..SchedulerSettings::default()
    };
    let out = scheduler::run(smooth, &mut udp, &task, samples, 0, &settings);
    udp.close();
    (out, server.join().expect("no panic"))
}

#[test]
fn implausible_duplicate_and_foreign_states_are_refused_and_counted() {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let tricks = vec![
        (5, Trick::OutOfBox),
        (9, Trick::NonFinite),
        (13, Trick::Duplicate),
        (17, Trick::Foreign),
    ];
    let (out, (worst, non_finite, inputs)) = cart_pole_run(tricks, 40);
    let (run, _) = out.expect("the run survives");
    let s = &run.summary;
    let rt = s.realtime.as_ref().expect("real-time stats");
    eprintln!(
        "controller side: bad {} link {:?}, J {}",
        rt.bad_states, rt.link, s.total_cost
    );
    assert_eq!(rt.bad_states, 2, "the out-of-box and the NaN state");
    assert_eq!(rt.link.duplicates, 1, "the forged duplicate");
    assert_eq!(rt.link.refused, 1, "the other session's state");
    assert_eq!(
        rt.link_safe_samples, 0,
        "one refused state is not a lost link"
    );
    assert_eq!(s.status, "ok");
    // Every input the plant got: finite and in the box.
    assert_eq!(inputs, 40);
    assert_eq!((worst.max(0.0), non_finite), (0.0, 0));
    // The refused states never reached the record (the prediction stood in).
    assert!(
        run.rows
            .iter()
            .all(|r| r.x.iter().all(|v| v.is_finite() && v.abs() < 10.0))
    );
}

#[test]
fn a_vanished_plant_gets_the_safe_input_within_max_lost_and_ends_the_run_with_its_record() {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let gone = 12;
    let started = Instant::now();
    let (out, (worst, non_finite, inputs)) = cart_pole_run(vec![(gone, Trick::Vanish)], 60);
    let aborted = out.expect_err("a lost plant ends the run");
    let elapsed = started.elapsed();
    let defaults = SchedulerSettings::default();
    let PlantIoError::Silent {
        samples,
        since,
        safe_from,
        ..
    } = aborted.error
    else {
        panic!("not a lost link: {}", aborted.error);
    };
    eprintln!("{} after {elapsed:?}", aborted.error);
    assert_eq!((samples, since), (defaults.max_silence, gone as usize));
    // Safe from the max_lost-th lost state on.
    assert_eq!(safe_from, gone as usize + defaults.max_lost - 1);
    let run = &aborted.run;
    assert_eq!(run.summary.status, "error");
    assert!(
        run.summary
            .error
            .as_deref()
            .is_some_and(|e| e.contains("link is lost"))
    );
    let rt = run.summary.realtime.as_ref().expect("stats");
    assert_eq!(
        rt.link_safe_samples,
        defaults.max_silence - defaults.max_lost
    );
    // The record keeps every sample up to the error, the safe input from `safe_from` on.
    assert_eq!(run.rows.len(), gone as usize + defaults.max_silence - 1);
    let safe = <CartPole as DynamicsModel<4, 1, 2>>::SAFE_INPUT[0];
    assert!(run.rows[safe_from..].iter().all(|r| r.u[0] == safe));
    assert_eq!((worst.max(0.0), non_finite), (0.0, 0));
    assert_eq!(inputs, run.rows.len());
}

/// Samples of the link's safe mode that the flood below may cost (of its 80): a tenth.
/// Measured on a 2-core machine, 10 runs: 1–4 states lost per run, and once three in a
/// row (one sample of safe mode).
const FLOOD_SAFE_BUDGET: usize = 8;

#[test]
fn a_bounded_flood_applies_nothing_and_costs_at_most_the_documented_budget() {
    let _cores = CORES.lock().unwrap_or_else(|e| e.into_inner());
    let key = LinkKey::new(b"flood test key of thirty-two b..").expect("key");
    let socket = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let addr = socket.local_addr().expect("addr");
    let settings = serve_settings(Some(key.clone()));
    let server =
        std::thread::spawn(move || serve::<CartPole, 4, 1, 2>(&socket, &settings).expect("serves"));
    let task = Task::named::<CartPole>("upright").expect("task");
    let smooth = SmoothController::<CartPole, 4, 1, 2>::for_model(
        task.clone(),
        SmoothSettings::for_model::<CartPole, 4, 1, 2>(),
    )
    .expect("controller");
    let mut udp =
        UdpPlant::<4, 1>::connect(addr, Duration::from_millis(5), Some(key)).expect("connect");
    // The flood: 100 000 INPUTs of 1e6 N under the session ids 0..; unkeyed, keyed with
    // another key, and garbage, from a socket of its own, as fast as it goes.
    let flooder = std::thread::spawn(move || {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("bind");
        let other = LinkKey::new(b"not the key, but 32 bytes long..").expect("key");
        let mut buf = [0u8; MAX_PACKET];
        std::thread::sleep(Duration::from_millis(100));
        for i in 0..100_000u64 {
            let p = Packet::new(Kind::Input, i, (i % 50) as u32, &[1e6]);
            let n = match i % 3 {
                0 => p.encode(&mut buf, None),
                1 => p.encode(&mut buf, Some(&other)),
                _ => {
                    buf[..40].fill(i as u8);
                    40
                }
            };
            let _ = socket.send_to(&buf[..n], addr);
        }
    });
    let samples = 80;
    let run = scheduler::run(
        smooth,
        &mut udp,
        &task,
        samples,
        0,
        &SchedulerSettings {
            time_scale: 5.0,
            ..SchedulerSettings::default()
        },
    );
    udp.close();
    flooder.join().expect("no panic");
    let stats = server.join().expect("no panic");
    let (run, _) = run.expect("the run survives the flood");
    let rt = run.summary.realtime.as_ref().expect("stats");
    eprintln!(
        "flood: plant {stats:?}; controller lost {} states, {} deadline misses, safe {:?}+{}, J {}",
        rt.state_losses,
        rt.deadline_misses,
        rt.safe_mode_samples,
        rt.link_safe_samples,
        run.summary.total_cost
    );
    // Nothing of the flood applied: no clamped input, no sample beyond the run's.
    assert_eq!(stats.clamped, 0);
    assert_eq!(stats.samples, samples);
    assert!(stats.malformed > 0, "the flood did not reach the plant");
    assert_eq!(run.summary.max_input_violation, 0.0);
    // The budget (README, "The robot link"): the flood may cost states, and where it
    // starves the loop of the machine's cores (three threads busy on two here) a few
    // samples of the link's safe mode (max_lost states lost in a row), never the session.
    assert!(
        rt.link_safe_samples <= FLOOD_SAFE_BUDGET,
        "{} samples of the link's safe mode under the flood (budget {FLOOD_SAFE_BUDGET})",
        rt.link_safe_samples
    );
    assert_eq!(run.summary.status, "ok");
}
