//! The plant side of the link (smpc plant-sim): the simulated plant served over UDP with
//! packet loss, a watchdog that holds the safe input, and its statistics.

use super::*;

/// Settings of the plant side.
#[derive(Debug, Clone)]
pub struct ServeSettings {
    /// The simulated plant.
    pub plant: PlantSettings,
    /// The state the plant starts (and restarts at each HELLO) from.
    pub start: Option<Vec<f64>>,
    /// Probability that a datagram (either way) is dropped: fault injection.
    pub loss: f64,
    /// Seed of the drops.
    pub loss_seed: u64,
    /// End after this long without a packet.
    pub idle: Duration,
    /// No valid INPUT for this long → the safe input.
    pub watchdog: Duration,
    /// The pre-shared key, if any.
    pub key: Option<LinkKey>,
}

/// What the plant side saw.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ServeStats {
    /// Datagrams received (before drops).
    pub received: usize,
    /// Datagrams dropped by the loss injection (in + out).
    pub dropped: usize,
    /// Of those, INPUT datagrams in and STATE datagrams out after the HELLO (each costs the
    /// controller exactly one state).
    pub dropped_in_session: usize,
    /// Undecodable datagrams (not a packet, or not made with the key): dropped unanswered.
    pub malformed: usize,
    /// Packets from outside the session (another address or session id), HELLOs included:
    /// dropped unanswered.
    pub foreign: usize,
    /// INPUTs behind the plant's sample (replays, duplicates): dropped.
    pub stale: usize,
    /// INPUTs more than [`SEQ_WINDOW`] samples ahead: dropped, never integrated over.
    pub ahead: usize,
    /// INPUTs with a value not finite: refused (ERROR to the peer).
    pub non_finite: usize,
    /// INPUTs clamped to the input box.
    pub clamped: usize,
    /// Sessions started.
    pub sessions: usize,
    /// Samples simulated.
    pub samples: usize,
    /// Times the watchdog fired (no valid INPUT for `watchdog`: the safe input held).
    pub watchdog_trips: usize,
    /// The longest silence that fired it, from the last valid INPUT to the safe input \[s\].
    pub watchdog_latency_s: f64,
    /// Samples simulated with the safe input because the watchdog had fired.
    pub safe_samples: usize,
}

/// Plays the robot: the model `M` simulated (RK4, the configured disturbance) and driven
/// over `socket` until the session's BYE or `idle` without a packet. Inputs are clamped to
/// the box, non-finite ones refused; the watchdog falls back to `M::SAFE_INPUT`.
///
/// # Errors
/// Socket errors.
#[allow(clippy::too_many_lines)]
pub fn serve<M, const NX: usize, const NU: usize, const NPOS: usize>(
    socket: &UdpSocket,
    settings: &ServeSettings,
) -> std::io::Result<ServeStats>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let key = settings.key.as_ref();
    let mut stats = ServeStats::default();
    let mut rng = SplitMix64::new(settings.loss_seed);
    let x0: SVector<f64, NX> = match &settings.start {
        Some(x) if x.len() == NX => SVector::from_column_slice(x),
        _ => SVector::from(M::INITIAL_STATE),
    };
    let safe = SVector::<f64, NU>::from(M::SAFE_INPUT);
    let mut plant = Plant::<M, NX, NU, NPOS>::new(x0, settings.plant);
    let (mut s, mut last_u) = (0usize, safe);
    // The session: peer address and id.
    let mut session: Option<(SocketAddr, u64)> = None;
    // The last valid INPUT: the watchdog is armed by the session's first one (before it
    // the robot rests at its start while the controller makes its first plan).
    let mut last_valid: Option<Instant> = None;
    let mut last_packet = Instant::now();
    let mut tripped = false;
    let mut buf = [0u8; MAX_PACKET];
    let mut out = [0u8; MAX_PACKET];
    // Polls often enough for the watchdog to fire within a tenth of its time.
    let poll = (settings.watchdog / 10)
        .clamp(Duration::from_micros(500), Duration::from_millis(50))
        .min(settings.idle);
    socket.set_read_timeout(Some(poll))?;
    loop {
        let now = Instant::now();
        if let Some(valid) = last_valid
            && session.is_some()
            && !tripped
            && now - valid > settings.watchdog
        {
            tripped = true;
            last_u = safe;
            stats.watchdog_trips += 1;
            stats.watchdog_latency_s = stats.watchdog_latency_s.max((now - valid).as_secs_f64());
        }
        if now - last_packet > settings.idle {
            return Ok(stats);
        }
        let (n, from) = match socket.recv_from(&mut buf) {
            Ok(r) => r,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::ConnectionReset
                ) =>
            {
                continue;
            }
            Err(e) => return Err(e),
        };
        last_packet = Instant::now();
        stats.received += 1;
        if settings.loss > 0.0 && rng.next_f64() < settings.loss {
            stats.dropped += 1;
            let input = buf.get(5) == Some(&(Kind::Input as u8));
            stats.dropped_in_session += usize::from(input && session.is_some());
            continue;
        }
        let Ok(p) = Packet::decode(&buf[..n], key) else {
            // Not a packet, or not made with the key: nobody is answered.
            stats.malformed += 1;
            continue;
        };
        let ours = session == Some((from, p.session));
        let reply = match p.kind {
            Kind::Hello if session.is_none() => {
                if p.len != MAX_VALUES {
                    // An unpadded HELLO would make the answer larger than the request.
                    stats.malformed += 1;
                    continue;
                }
                if p.values[0] != NX as f64 || p.values[1] != NU as f64 {
                    Packet::error(
                        p.session,
                        &format!(
                            "model `{}` has nx = {NX}, nu = {NU}; HELLO asked for nx = {}, nu = {}",
                            M::NAME,
                            p.values[0],
                            p.values[1]
                        ),
                    )
                } else {
                    plant = Plant::new(x0, settings.plant);
                    (s, last_u, tripped) = (0, safe, false);
                    session = Some((from, p.session));
                    stats.sessions += 1;
                    last_valid = None;
                    Packet::new(Kind::State, p.session, 0, plant.state().as_slice())
                }
            }
            // The HELLO again (its STATE 0 was lost): the same answer, before any INPUT.
            Kind::Hello if ours && s == 0 => {
                Packet::new(Kind::State, p.session, 0, plant.state().as_slice())
            }
            _ if !ours => {
                stats.foreign += 1;
                continue;
            }
            Kind::Input => {
                let j = p.seq as usize;
                if p.len != NU {
                    Packet::error(
                        p.session,
                        &format!("INPUT with {} values, expected {NU}", p.len),
                    )
                } else if let Some(i) = p.first_non_finite() {
                    stats.non_finite += 1;
                    Packet::error(
                        p.session,
                        &format!(
                            "INPUT seq {j}: value {i} ({}) is {}: refused, not applied",
                            M::INPUT_NAMES[i],
                            p.values[i]
                        ),
                    )
                } else if j < s {
                    stats.stale += 1;
                    continue;
                } else if j > s + SEQ_WINDOW {
                    stats.ahead += 1;
                    continue;
                } else {
                    let raw = SVector::<f64, NU>::from_fn(|i, _| p.values[i]);
                    let u = M::clamp_input(&raw);
                    stats.clamped += usize::from(u != raw);
                    // The samples of a gap after the watchdog fired were held at the safe input.
                    let held_safe = tripped;
                    last_valid = Some(Instant::now());
                    tripped = false;
                    let mut failed = None;
                    while s <= j {
                        let applied = if s == j { u } else { last_u };
                        if let Err(e) = plant.step(&applied, M::SAMPLE_PERIOD) {
                            failed = Some(e.to_string());
                            break;
                        }
                        stats.safe_samples += usize::from(s < j && held_safe);
                        s += 1;
                        stats.samples += 1;
                    }
                    last_u = u;
                    match failed {
                        Some(e) => Packet::error(p.session, &e),
                        None => {
                            Packet::new(Kind::State, p.session, s as u32, plant.state().as_slice())
                        }
                    }
                }
            }
            Kind::Bye => return Ok(stats),
            // A late HELLO again, or a kind the controller does not send.
            _ => {
                stats.malformed += 1;
                continue;
            }
        };
        if settings.loss > 0.0 && rng.next_f64() < settings.loss {
            stats.dropped += 1;
            stats.dropped_in_session += usize::from(reply.kind == Kind::State && reply.seq > 0);
            continue;
        }
        let len = reply.encode(&mut out, key);
        match socket.send_to(&out[..len], from) {
            Ok(_) => {}
            // The peer has gone: its watchdog-side consequences are the controller's.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {}
            Err(e) => return Err(e),
        }
    }
}
