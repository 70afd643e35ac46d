//! A plant over UDP: the wire format, the controller-side [`UdpPlant`] and the plant-side
//! [`serve`] loop behind `smpc plant-sim` (which a real robot driver can replace).
//!
//! **Wire format** (version 2, little-endian, one datagram per packet, at most
//! [`MAX_PACKET`] bytes):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `SMPC` |
//! | 4 | 1 | version = 2 |
//! | 5 | 1 | kind: 1 HELLO, 2 STATE, 3 INPUT, 4 BYE, 5 ERROR |
//! | 6 | 1 | flags: bit 0 set = a 32-byte HMAC-SHA256 tag ends the packet; other bits 0 |
//! | 7 | 1 | reserved, 0 |
//! | 8 | 2 | n: number of values (ERROR: bytes of UTF-8 text) |
//! | 10 | 2 | reserved, 0 |
//! | 12 | 8 | session id (random, chosen by the controller's HELLO) |
//! | 20 | 4 | seq: the sample k |
//! | 24 | 8 n | values, f64 each (ERROR: the text) |
//! | 24 + 8 n | 32 | tag (flag set): HMAC-SHA256 under the pre-shared key of bytes 0 .. 24 + 8 n |
//!
//! **Session.** The controller draws a random 64-bit session id from the OS and sends HELLO
//! (seq 0, values [nx, nu], zero-padded to [`MAX_VALUES`] values so that no reply is larger
//! than the request: the plant is no amplifier). A plant with no session checks the dims,
//! resets, binds the session to the sender's address and the id, and answers STATE seq 0
//! (x₀), or ERROR when the dims differ. From then on it accepts packets only from that
//! address with that id; a HELLO from anyone else is refused without an answer, and the
//! session ends with the peer's BYE (or when `plant-sim` exits after `--idle`). Each sample the
//! controller sends INPUT seq k (nu values), applied over [t_k, t_{k+1}); the plant answers
//! STATE seq k + 1. A plant at sample s that receives INPUT seq j with s ≤ j ≤ s +
//! [`SEQ_WINDOW`] holds its last input over s..j (as a robot holds its last command when one
//! is lost; the safe input once its watchdog has fired), applies u over sample j and answers
//! STATE seq j + 1. INPUT with j < s (a replay, a duplicate) and j > s + [`SEQ_WINDOW`] (never
//! integrated over) are dropped and counted.
//!
//! **At the robot.** Every input is clamped to the model's box U (counted); a non-finite one
//! is refused and answered with ERROR (to the session's peer only). Watchdog: no valid INPUT
//! for `watchdog` → the model's safe input (`safe_input` of model.yaml) is what the plant
//! holds, counted with the silence that fired it. A robot driver speaking this protocol must
//! do the same three things: clamp, refuse non-finite, fall back to the safe input.
//!
//! **Threat model.** Without a key the link is *unauthenticated*: the session id and the
//! address binding stop blind injection and stray traffic (an off-path sender must guess 64
//! random bits), not an attacker who sees the traffic; `smpc run` and `plant-sim` warn. With a
//! pre-shared key (`--key-file`, the same file on both ends, at least 16 bytes) every packet
//! carries an HMAC-SHA256 tag checked in constant time before any other byte is decoded: a
//! packet not made with the key is dropped and counted, whatever its source address; the
//! session id (fresh per run) and the seq window stop replays across and within sessions.
//! Nothing is encrypted (states and inputs are readable on the wire), and a flood can still
//! cost the controller states (counted as lost; safe mode past `--max-lost`). Only the
//! session's authenticated peer gets an ERROR; nobody else is ever answered with more bytes
//! than they sent.
//!
//! **Controller side.** The controller waits for the STATE of sample k up to its timeout,
//! drops stale and duplicate ones and anything not of its session (counted), and on a timeout
//! uses the model's prediction (counted as a lost state; the real-time loop refuses measured
//! states that are not finite or lie outside the state box, and enters safe mode after
//! `--max-lost` lost or refused states in a row).

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use hmac::{KeyInit, Mac};
use nalgebra::SVector;
use serde::Serialize;
use smooth_mpc_control::model::DynamicsModel;

use crate::plant::{Plant, PlantSettings};
use crate::rng::SplitMix64;
use crate::scheduler::{LinkStats, PlantIoError, RtPlant};

/// Bytes before the values.
pub const HEADER: usize = 24;
/// Bytes of the HMAC-SHA256 tag.
pub const TAG: usize = 32;
/// Largest number of values in one packet.
pub const MAX_VALUES: usize = 64;
/// Largest datagram.
pub const MAX_PACKET: usize = HEADER + 8 * MAX_VALUES + TAG;
/// How far ahead of the plant an INPUT's seq may be (samples); beyond, it is refused.
pub const SEQ_WINDOW: usize = 64;
/// Shortest pre-shared key, bytes.
pub const MIN_KEY: usize = 16;
const MAGIC: &[u8; 4] = b"SMPC";
const VERSION: u8 = 2;
const FLAG_TAG: u8 = 1;

type HmacSha256 = hmac::Hmac<sha2::Sha256>;

/// A pre-shared key of the link: every packet is tagged and checked with HMAC-SHA256.
#[derive(Clone)]
pub struct LinkKey(HmacSha256);

impl std::fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LinkKey(<secret>)")
    }
}

/// Why a key cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// The key file cannot be read.
    #[error("key file {path}: {message}")]
    Read {
        /// The file.
        path: String,
        /// The OS error.
        message: String,
    },
    /// Fewer than [`MIN_KEY`] bytes.
    #[error(
        "key file {path}: {len} bytes, at least {MIN_KEY} needed (e.g. `head -c 32 /dev/urandom > {path}`)"
    )]
    Short {
        /// The file.
        path: String,
        /// Its length after trailing whitespace.
        len: usize,
    },
}

impl LinkKey {
    /// A key from raw bytes (at least [`MIN_KEY`]).
    ///
    /// # Errors
    /// [`KeyError::Short`].
    pub fn new(bytes: &[u8]) -> Result<Self, KeyError> {
        if bytes.len() < MIN_KEY {
            return Err(KeyError::Short {
                path: "<bytes>".to_owned(),
                len: bytes.len(),
            });
        }
        // HMAC takes keys of any length.
        let mac = <HmacSha256 as KeyInit>::new_from_slice(bytes).map_err(|_| KeyError::Short {
            path: "<bytes>".to_owned(),
            len: bytes.len(),
        })?;
        Ok(LinkKey(mac))
    }

    /// The key in `path`: its bytes, trailing ASCII whitespace (a newline) removed.
    ///
    /// # Errors
    /// [`KeyError`] naming the file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, KeyError> {
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| KeyError::Read {
            path: shown.clone(),
            message: e.to_string(),
        })?;
        let end = bytes
            .iter()
            .rposition(|b| !b.is_ascii_whitespace())
            .map_or(0, |i| i + 1);
        Self::new(&bytes[..end]).map_err(|_| KeyError::Short {
            path: shown,
            len: end,
        })
    }

    fn tag(&self, bytes: &[u8]) -> [u8; TAG] {
        let mut mac = self.0.clone();
        mac.update(bytes);
        mac.finalize().into_bytes().into()
    }

    fn verify(&self, bytes: &[u8], tag: &[u8]) -> bool {
        let mut mac = self.0.clone();
        mac.update(bytes);
        mac.verify_slice(tag).is_ok()
    }
}

/// Packet kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Controller → plant: start (values [nx, nu], zero-padded).
    Hello = 1,
    /// Plant → controller: the state at sample `seq`.
    State = 2,
    /// Controller → plant: the input over sample `seq`.
    Input = 3,
    /// Controller → plant: end.
    Bye = 4,
    /// Plant → controller: a UTF-8 message in the value bytes.
    Error = 5,
}

/// One decoded packet (fixed size: decoding never allocates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Packet {
    /// Kind.
    pub kind: Kind,
    /// Session id.
    pub session: u64,
    /// Sample.
    pub seq: u32,
    /// Number of values (ERROR: text bytes).
    pub len: usize,
    /// Values (finite or not: [`Packet::first_non_finite`] tells).
    pub values: [f64; MAX_VALUES],
    /// ERROR text bytes.
    pub text: [u8; 8 * MAX_VALUES],
}

/// Why bytes are not a packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Fewer bytes than the header (and tag).
    #[error("packet of {0} bytes is shorter than its header")]
    Short(usize),
    /// Not `SMPC`.
    #[error("bad magic (not an smpc packet)")]
    Magic,
    /// Another protocol version.
    #[error("protocol version {0}, expected 2")]
    Version(u8),
    /// Unknown kind.
    #[error("unknown packet kind {0}")]
    Kind(u8),
    /// Unknown flag bits or non-zero reserved bytes.
    #[error("unknown flags or reserved bytes set")]
    Flags,
    /// This end has a key and the packet carries no tag.
    #[error("packet has no HMAC tag but the link is keyed")]
    Untagged,
    /// The packet carries a tag and this end has no key.
    #[error("packet carries an HMAC tag but this end has no key (--key-file)")]
    Tagged,
    /// The tag does not match: another key, or a forged or damaged packet.
    #[error("HMAC tag does not match (another key, or a forged packet)")]
    BadTag,
    /// n too large or not matching the length.
    #[error("packet declares {declared} values but carries {bytes} bytes")]
    Length {
        /// n of the header.
        declared: usize,
        /// Bytes after the header.
        bytes: usize,
    },
}

impl Packet {
    /// A packet with `values`.
    pub fn new(kind: Kind, session: u64, seq: u32, values: &[f64]) -> Self {
        let len = values.len().min(MAX_VALUES);
        let mut p = Packet {
            kind,
            session,
            seq,
            len,
            values: [0.0; MAX_VALUES],
            text: [0; 8 * MAX_VALUES],
        };
        p.values[..len].copy_from_slice(&values[..len]);
        p
    }

    /// An ERROR packet of `session` carrying `message` (truncated to fit).
    pub fn error(session: u64, message: &str) -> Self {
        let mut p = Packet::new(Kind::Error, session, 0, &[]);
        let mut len = message.len().min(p.text.len());
        while !message.is_char_boundary(len) {
            len -= 1;
        }
        p.text[..len].copy_from_slice(&message.as_bytes()[..len]);
        p.len = len;
        p
    }

    /// The HELLO of `session` for a model of these dims, padded to [`MAX_VALUES`] values.
    pub fn hello(session: u64, nx: usize, nu: usize) -> Self {
        let mut p = Packet::new(Kind::Hello, session, 0, &[nx as f64, nu as f64]);
        p.len = MAX_VALUES;
        p
    }

    /// The ERROR text.
    pub fn message(&self) -> &str {
        std::str::from_utf8(&self.text[..self.len.min(self.text.len())]).unwrap_or("<not UTF-8>")
    }

    /// The index of the first value that is NaN or infinite.
    pub fn first_non_finite(&self) -> Option<usize> {
        if self.kind == Kind::Error {
            return None;
        }
        self.values[..self.len].iter().position(|v| !v.is_finite())
    }

    /// Encodes into `buf`, tagged under `key` when there is one; returns the byte count.
    pub fn encode(&self, buf: &mut [u8; MAX_PACKET], key: Option<&LinkKey>) -> usize {
        buf[..4].copy_from_slice(MAGIC);
        buf[4] = VERSION;
        buf[5] = self.kind as u8;
        buf[6] = if key.is_some() { FLAG_TAG } else { 0 };
        buf[7] = 0;
        buf[8..10].copy_from_slice(&(self.len as u16).to_le_bytes());
        buf[10..12].copy_from_slice(&[0, 0]);
        buf[12..20].copy_from_slice(&self.session.to_le_bytes());
        buf[20..24].copy_from_slice(&self.seq.to_le_bytes());
        let end = if self.kind == Kind::Error {
            buf[HEADER..HEADER + self.len].copy_from_slice(&self.text[..self.len]);
            HEADER + self.len
        } else {
            for (i, v) in self.values[..self.len].iter().enumerate() {
                buf[HEADER + 8 * i..HEADER + 8 + 8 * i].copy_from_slice(&v.to_le_bytes());
            }
            HEADER + 8 * self.len
        };
        match key {
            Some(k) => {
                let tag = k.tag(&buf[..end]);
                buf[end..end + TAG].copy_from_slice(&tag);
                end + TAG
            }
            None => end,
        }
    }

    /// Decodes one datagram; with `key`, the tag is checked (constant time) before any other
    /// byte is read. Any byte string gives a packet or a [`WireError`], never a panic.
    ///
    /// # Errors
    /// [`WireError`] naming what is wrong.
    pub fn decode(bytes: &[u8], key: Option<&LinkKey>) -> Result<Packet, WireError> {
        let bytes = match key {
            Some(k) => {
                if bytes.len() < HEADER + TAG {
                    // (The flag bit only names the refusal; nothing is taken from it.)
                    return Err(if bytes.len() > 6 && bytes[6] & FLAG_TAG == 0 {
                        WireError::Untagged
                    } else {
                        WireError::Short(bytes.len())
                    });
                }
                let (body, tag) = bytes.split_at(bytes.len() - TAG);
                if !k.verify(body, tag) {
                    return Err(if bytes[6] & FLAG_TAG == 0 {
                        WireError::Untagged
                    } else {
                        WireError::BadTag
                    });
                }
                body
            }
            None => bytes,
        };
        if bytes.len() < HEADER {
            return Err(WireError::Short(bytes.len()));
        }
        if &bytes[..4] != MAGIC {
            return Err(WireError::Magic);
        }
        if bytes[4] != VERSION {
            return Err(WireError::Version(bytes[4]));
        }
        let kind = match bytes[5] {
            1 => Kind::Hello,
            2 => Kind::State,
            3 => Kind::Input,
            4 => Kind::Bye,
            5 => Kind::Error,
            k => return Err(WireError::Kind(k)),
        };
        let tagged = bytes[6] & FLAG_TAG != 0;
        if bytes[6] & !FLAG_TAG != 0 || bytes[7] != 0 || bytes[10] != 0 || bytes[11] != 0 {
            return Err(WireError::Flags);
        }
        match (tagged, key.is_some()) {
            (true, false) => return Err(WireError::Tagged),
            (false, true) => return Err(WireError::Untagged),
            _ => {}
        }
        let n = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        let mut s = [0u8; 8];
        s.copy_from_slice(&bytes[12..20]);
        let session = u64::from_le_bytes(s);
        let seq = u32::from_le_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]);
        let body = &bytes[HEADER..];
        let mut p = Packet::new(kind, session, seq, &[]);
        if kind == Kind::Error {
            if n != body.len() || n > p.text.len() {
                return Err(WireError::Length {
                    declared: n,
                    bytes: body.len(),
                });
            }
            p.text[..n].copy_from_slice(body);
            p.len = n;
            return Ok(p);
        }
        if n > MAX_VALUES || body.len() != 8 * n {
            return Err(WireError::Length {
                declared: n,
                bytes: body.len(),
            });
        }
        for i in 0..n {
            let mut b = [0u8; 8];
            b.copy_from_slice(&body[8 * i..8 * i + 8]);
            p.values[i] = f64::from_le_bytes(b);
        }
        p.len = n;
        Ok(p)
    }
}

/// A fresh session id from the OS's random source.
///
/// # Errors
/// [`PlantIoError::Io`] when the OS has none.
pub fn session_id() -> Result<u64, PlantIoError> {
    getrandom::u64().map_err(|e| PlantIoError::Io(format!("no random session id: {e}")))
}

/// The controller's side: a plant reached over UDP.
pub struct UdpPlant<const NX: usize, const NU: usize> {
    socket: UdpSocket,
    timeout: Duration,
    key: Option<LinkKey>,
    session: u64,
    /// The last sample whose state was taken.
    taken: Option<usize>,
    stats: LinkStats,
    buf: [u8; MAX_PACKET],
}

impl<const NX: usize, const NU: usize> UdpPlant<NX, NU> {
    /// Connects to the plant at `addr` (a fresh random session; tagged under `key` when
    /// given); a state not there `timeout` after it is asked for is lost.
    ///
    /// # Errors
    /// [`PlantIoError::Io`] naming the address.
    pub fn connect(
        addr: SocketAddr,
        timeout: Duration,
        key: Option<LinkKey>,
    ) -> Result<Self, PlantIoError> {
        let io = |e: std::io::Error| PlantIoError::Io(format!("{addr}: {e}"));
        let bind = if addr.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let socket = UdpSocket::bind(bind).map_err(io)?;
        // A connected socket takes datagrams from `addr` only.
        socket.connect(addr).map_err(io)?;
        socket.set_nonblocking(true).map_err(io)?;
        Ok(UdpPlant {
            socket,
            timeout,
            key,
            session: session_id()?,
            taken: None,
            stats: LinkStats::default(),
            buf: [0; MAX_PACKET],
        })
    }

    /// This run's session id.
    pub fn session(&self) -> u64 {
        self.session
    }

    /// The local address (the plant sees packets from it).
    ///
    /// # Errors
    /// The socket's.
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    fn send(&mut self, p: &Packet) -> Result<(), PlantIoError> {
        let n = p.encode(&mut self.buf, self.key.as_ref());
        match self.socket.send(&self.buf[..n]) {
            Ok(_) => Ok(()),
            // No plant listening (yet, or any more): the state it would answer is lost.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(PlantIoError::Io(e.to_string())),
        }
    }

    /// Waits until `deadline` for the STATE of sample `k` (non-blocking reads with short
    /// sleeps: socket timeouts are rounded to the kernel tick, milliseconds).
    fn wait_state(
        &mut self,
        k: usize,
        deadline: Instant,
    ) -> Result<Option<SVector<f64, NX>>, PlantIoError> {
        loop {
            let n = match self.socket.recv(&mut self.buf) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    if Instant::now() >= deadline {
                        return Ok(None);
                    }
                    std::thread::sleep(Duration::from_micros(20));
                    continue;
                }
                // A refused datagram (no plant listening) is a lost one.
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                    if Instant::now() >= deadline {
                        return Ok(None);
                    }
                    std::thread::sleep(Duration::from_micros(20));
                    continue;
                }
                Err(e) => return Err(PlantIoError::Io(e.to_string())),
            };
            let p = match Packet::decode(&self.buf[..n], self.key.as_ref()) {
                Ok(p) if p.session == self.session => p,
                // Not of this session, not made with the key, not a packet: dropped.
                _ => {
                    self.stats.refused += 1;
                    continue;
                }
            };
            match p.kind {
                Kind::Error => {
                    return Err(PlantIoError::Protocol(format!(
                        "the plant says: {}",
                        p.message()
                    )));
                }
                Kind::State if p.len != NX => {
                    return Err(PlantIoError::Protocol(format!(
                        "STATE with {} values, expected {NX}",
                        p.len
                    )));
                }
                Kind::State => {
                    let seq = p.seq as usize;
                    if self.taken.is_some_and(|t| seq <= t) {
                        // The state of a sample already taken again: a duplicate or replay.
                        self.stats.duplicates += 1;
                    } else if seq == k {
                        self.taken = Some(k);
                        // Not checked here: the real-time loop refuses non-finite states
                        // and states outside the box, for every plant alike.
                        return Ok(Some(SVector::from_fn(|i, _| p.values[i])));
                    } else if seq < k {
                        // It came after its sample was given up.
                        self.stats.late += 1;
                    } else {
                        // A state of a sample not asked for yet: never from a plant that
                        // follows the protocol.
                        self.stats.refused += 1;
                    }
                }
                _ => self.stats.refused += 1,
            }
        }
    }

    /// States that arrived after their sample had been given up as lost.
    pub fn late_states(&self) -> usize {
        self.stats.late
    }

    /// Ends the session (BYE).
    pub fn close(&mut self) {
        let bye = Packet::new(Kind::Bye, self.session, 0, &[]);
        let _ = self.send(&bye);
    }
}

impl<const NX: usize, const NU: usize> RtPlant<NX, NU> for UdpPlant<NX, NU> {
    fn read(&mut self, k: usize) -> Result<SVector<f64, NX>, PlantIoError> {
        if k == 0 {
            // HELLO until the plant answers (2 s).
            let give_up = Instant::now() + Duration::from_secs(2);
            let hello = Packet::hello(self.session, NX, NU);
            while Instant::now() < give_up {
                self.send(&hello)?;
                if let Some(x) = self.wait_state(0, Instant::now() + Duration::from_millis(50))? {
                    return Ok(x);
                }
            }
            return Err(PlantIoError::Io(
                "no answer to HELLO within 2 s (is `smpc plant-sim` listening, with the same --key-file, and not in another session?)".to_owned(),
            ));
        }
        match self.wait_state(k, Instant::now() + self.timeout)? {
            Some(x) => Ok(x),
            None => {
                self.stats.lost += 1;
                Err(PlantIoError::Lost { k })
            }
        }
    }

    fn apply(&mut self, k: usize, u: &SVector<f64, NU>) -> Result<(), PlantIoError> {
        let k = u32::try_from(k).map_err(|_| {
            PlantIoError::Protocol(format!("sample {k} does not fit the 32-bit seq"))
        })?;
        self.send(&Packet::new(Kind::Input, self.session, k, u.as_slice()))
    }

    fn link(&self) -> LinkStats {
        self.stats
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    fn key(b: u8) -> LinkKey {
        LinkKey::new(&[b; 32]).expect("32 bytes")
    }

    #[test]
    fn packets_round_trip_and_bad_bytes_are_errors() {
        let p = Packet::new(Kind::State, 0xdead_beef_0123_4567, 7, &[1.0, -2.5, 3.25]);
        let mut buf = [0u8; MAX_PACKET];
        let n = p.encode(&mut buf, None);
        assert_eq!(n, HEADER + 24);
        assert_eq!(Packet::decode(&buf[..n], None), Ok(p));
        let e = Packet::error(9, "dims differ: ü");
        let n = e.encode(&mut buf, None);
        assert_eq!(
            Packet::decode(&buf[..n], None).map(|p| (p.session, p.message().to_owned())),
            Ok((9, "dims differ: ü".to_owned()))
        );
        assert_eq!(Packet::decode(&buf[..5], None), Err(WireError::Short(5)));
        let n = p.encode(&mut buf, None);
        let mut bad = buf;
        bad[0] = b'X';
        assert_eq!(Packet::decode(&bad[..n], None), Err(WireError::Magic));
        bad = buf;
        bad[4] = 1;
        assert_eq!(Packet::decode(&bad[..n], None), Err(WireError::Version(1)));
        bad = buf;
        bad[5] = 42;
        assert_eq!(Packet::decode(&bad[..n], None), Err(WireError::Kind(42)));
        for at in [6, 7, 10, 11] {
            bad = buf;
            bad[at] = 0x80;
            assert_eq!(
                Packet::decode(&bad[..n], None),
                Err(WireError::Flags),
                "byte {at}"
            );
        }
        assert_eq!(
            Packet::decode(&buf[..n - 1], None),
            Err(WireError::Length {
                declared: 3,
                bytes: 23
            })
        );
        // Non-finite values decode (the receiver refuses them, naming the value).
        bad = buf;
        bad[HEADER + 8..HEADER + 16].copy_from_slice(&f64::NAN.to_le_bytes());
        let nan = Packet::decode(&bad[..n], None).expect("decodes");
        assert_eq!(nan.first_non_finite(), Some(1));
        assert_eq!(p.first_non_finite(), None);
    }

    #[test]
    fn keyed_packets_are_checked_before_anything_is_read() {
        let p = Packet::new(Kind::Input, 77, 3, &[0.1, 0.2, 0.3]);
        let mut buf = [0u8; MAX_PACKET];
        let n = p.encode(&mut buf, Some(&key(1)));
        assert_eq!(n, HEADER + 24 + TAG);
        assert_eq!(Packet::decode(&buf[..n], Some(&key(1))), Ok(p));
        // Another key, an untagged packet to a keyed end, a tagged one to an unkeyed end.
        assert_eq!(
            Packet::decode(&buf[..n], Some(&key(2))),
            Err(WireError::BadTag)
        );
        assert_eq!(Packet::decode(&buf[..n], None), Err(WireError::Tagged));
        let m = p.encode(&mut buf, None);
        assert_eq!(
            Packet::decode(&buf[..m], Some(&key(1))),
            Err(WireError::Untagged)
        );
        // A changed seq (a forged or replayed-with-new-seq packet) breaks the tag.
        let n = p.encode(&mut buf, Some(&key(1)));
        buf[20] ^= 1;
        assert_eq!(
            Packet::decode(&buf[..n], Some(&key(1))),
            Err(WireError::BadTag)
        );
        assert!(matches!(
            LinkKey::new(&[0; 15]),
            Err(KeyError::Short { len: 15, .. })
        ));
    }

    #[test]
    fn key_files_drop_a_trailing_newline_and_refuse_short_keys() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("link.key");
        std::fs::write(&path, b"0123456789abcdef\n").expect("write");
        let k = LinkKey::from_file(&path).expect("16 bytes");
        let same = LinkKey::new(b"0123456789abcdef").expect("16 bytes");
        let p = Packet::new(Kind::Bye, 1, 0, &[]);
        let mut a = [0u8; MAX_PACKET];
        let mut b = [0u8; MAX_PACKET];
        let n = p.encode(&mut a, Some(&k));
        assert_eq!(p.encode(&mut b, Some(&same)), n);
        assert_eq!(a[..n], b[..n]);
        std::fs::write(&path, b"short\n").expect("write");
        let e = LinkKey::from_file(&path).expect_err("short");
        assert!(e.to_string().contains("5 bytes, at least 16"), "{e}");
        let e = LinkKey::from_file(&dir.path().join("none")).expect_err("missing");
        assert!(e.to_string().contains("none"), "{e}");
    }

    #[test]
    fn hello_is_padded_so_no_answer_is_larger() {
        let mut buf = [0u8; MAX_PACKET];
        let hello = Packet::hello(5, 5, 3).encode(&mut buf, None);
        let state = Packet::new(Kind::State, 5, 0, &[0.0; MAX_VALUES]).encode(&mut buf, None);
        let error = Packet::error(5, &"x".repeat(4096)).encode(&mut buf, None);
        assert!(hello >= state && hello >= error, "{hello} {state} {error}");
    }
}

#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;

    fn key() -> LinkKey {
        LinkKey::new(b"a pre-shared key of 32 bytes....").expect("key")
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]
        /// Arbitrary bytes decode to a packet or an error, never a panic, keyed or not; a
        /// packet decoded re-encodes to the same bytes.
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..700)) {
            if let Ok(p) = Packet::decode(&bytes, None) {
                let mut buf = [0u8; MAX_PACKET];
                let n = p.encode(&mut buf, None);
                prop_assert_eq!(&buf[..n], &bytes[..]);
            }
            // Random bytes never carry a valid tag.
            prop_assert!(Packet::decode(&bytes, Some(&key())).is_err());
        }

        /// Session id, seq and values survive the round trip, keyed and not.
        #[test]
        fn header_fields_round_trip(
            session in any::<u64>(),
            seq in any::<u32>(),
            values in proptest::collection::vec(any::<f64>(), 0..MAX_VALUES),
            keyed in any::<bool>(),
        ) {
            let k = key();
            let k = keyed.then_some(&k);
            let p = Packet::new(Kind::State, session, seq, &values);
            let mut buf = [0u8; MAX_PACKET];
            let n = p.encode(&mut buf, k);
            let q = Packet::decode(&buf[..n], k).expect("decodes");
            prop_assert_eq!((q.session, q.seq, q.len), (session, seq, values.len()));
            for (a, b) in q.values[..q.len].iter().zip(&values) {
                prop_assert_eq!(a.to_bits(), b.to_bits());
            }
        }

        /// Any one byte of a keyed packet changed, or the packet cut or extended: refused.
        #[test]
        fn tampered_keyed_packets_are_refused(
            values in proptest::collection::vec(-1e6f64..1e6, 0..8),
            session in any::<u64>(),
            seq in any::<u32>(),
            at in 0usize..400,
            flip in 1u8..=255,
            cut in 0usize..400,
        ) {
            let mut buf = [0u8; MAX_PACKET];
            let n = Packet::new(Kind::Input, session, seq, &values).encode(&mut buf, Some(&key()));
            let mut b = buf[..n].to_vec();
            let at = at % n;
            b[at] ^= flip;
            prop_assert!(Packet::decode(&b, Some(&key())).is_err());
            let cut = cut % n;
            prop_assert!(Packet::decode(&buf[..cut], Some(&key())).is_err());
            let mut longer = buf[..n].to_vec();
            longer.push(flip);
            prop_assert!(Packet::decode(&longer, Some(&key())).is_err());
        }
    }
}
