//! A plant over UDP: the wire format, the controller-side [`UdpPlant`] and the plant-side
//! [`serve`] loop behind `smpc plant-sim` (which a real robot driver can replace).
//!
//! **Wire format** (version 1, little-endian, one datagram per packet, at most
//! [`MAX_PACKET`] bytes):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `SMPC` |
//! | 4 | 1 | version = 1 |
//! | 5 | 1 | kind: 1 HELLO, 2 STATE, 3 INPUT, 4 BYE, 5 ERROR |
//! | 6 | 2 | n: number of values (ERROR: bytes of UTF-8 text) |
//! | 8 | 4 | seq: the sample k |
//! | 12 | 8 n | values, f64 each (ERROR: the text) |
//!
//! The controller sends HELLO (seq 0, values [nx, nu]); the plant resets and answers STATE
//! seq 0 (x₀), or ERROR when the dims differ. Each sample the controller sends INPUT seq k
//! (nu values), applied over [t_k, t_{k+1}); the plant answers STATE seq k + 1. A plant that
//! is at sample s and receives INPUT seq j ≥ s holds its last input over s..j (as a robot
//! holds its last command when one is lost), applies u over sample j and answers STATE
//! seq j + 1; an INPUT with j < s is answered with the current state again. BYE ends the
//! session. The controller waits for the STATE of sample k up to its timeout, discards
//! stale ones, and on a timeout uses the model's prediction (counted as a lost state).

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use nalgebra::SVector;
use smooth_mpc_control::model::DynamicsModel;

use crate::plant::{Plant, PlantSettings};
use crate::rng::SplitMix64;
use crate::scheduler::{PlantIoError, RtPlant};

/// Largest datagram.
pub const MAX_PACKET: usize = 12 + 8 * MAX_VALUES;
/// Largest number of values in one packet.
pub const MAX_VALUES: usize = 64;
const MAGIC: &[u8; 4] = b"SMPC";
const VERSION: u8 = 1;

/// Packet kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Controller → plant: start (values [nx, nu]).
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
    /// Sample.
    pub seq: u32,
    /// Number of values (ERROR: text bytes).
    pub len: usize,
    /// Values.
    pub values: [f64; MAX_VALUES],
    /// ERROR text bytes.
    pub text: [u8; 8 * MAX_VALUES],
}

/// Why bytes are not a packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Fewer than 12 bytes.
    #[error("packet of {0} bytes is shorter than the 12-byte header")]
    Short(usize),
    /// Not `SMPC`.
    #[error("bad magic (not an smpc packet)")]
    Magic,
    /// Another protocol version.
    #[error("protocol version {0}, expected 1")]
    Version(u8),
    /// Unknown kind.
    #[error("unknown packet kind {0}")]
    Kind(u8),
    /// n too large or not matching the length.
    #[error("packet declares {declared} values but carries {bytes} bytes")]
    Length {
        /// n of the header.
        declared: usize,
        /// Bytes after the header.
        bytes: usize,
    },
    /// A value is NaN or infinite.
    #[error("value {0} is not finite")]
    NonFinite(usize),
}

impl Packet {
    /// A packet with `values`.
    pub fn new(kind: Kind, seq: u32, values: &[f64]) -> Self {
        let len = values.len().min(MAX_VALUES);
        let mut p = Packet {
            kind,
            seq,
            len,
            values: [0.0; MAX_VALUES],
            text: [0; 8 * MAX_VALUES],
        };
        p.values[..len].copy_from_slice(&values[..len]);
        p
    }

    /// An ERROR packet carrying `message` (truncated to fit).
    pub fn error(message: &str) -> Self {
        let mut p = Packet::new(Kind::Error, 0, &[]);
        let mut len = message.len().min(p.text.len());
        while !message.is_char_boundary(len) {
            len -= 1;
        }
        p.text[..len].copy_from_slice(&message.as_bytes()[..len]);
        p.len = len;
        p
    }

    /// The ERROR text.
    pub fn message(&self) -> &str {
        std::str::from_utf8(&self.text[..self.len.min(self.text.len())]).unwrap_or("<not UTF-8>")
    }

    /// Encodes into `buf`; returns the byte count.
    pub fn encode(&self, buf: &mut [u8; MAX_PACKET]) -> usize {
        buf[..4].copy_from_slice(MAGIC);
        buf[4] = VERSION;
        buf[5] = self.kind as u8;
        buf[6..8].copy_from_slice(&(self.len as u16).to_le_bytes());
        buf[8..12].copy_from_slice(&self.seq.to_le_bytes());
        if self.kind == Kind::Error {
            buf[12..12 + self.len].copy_from_slice(&self.text[..self.len]);
            return 12 + self.len;
        }
        for (i, v) in self.values[..self.len].iter().enumerate() {
            buf[12 + 8 * i..20 + 8 * i].copy_from_slice(&v.to_le_bytes());
        }
        12 + 8 * self.len
    }

    /// Decodes one datagram; any byte string gives a packet or a [`WireError`], never a panic.
    ///
    /// # Errors
    /// [`WireError`] naming what is wrong.
    pub fn decode(bytes: &[u8]) -> Result<Packet, WireError> {
        if bytes.len() < 12 {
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
        let n = u16::from_le_bytes([bytes[6], bytes[7]]) as usize;
        let seq = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        let body = &bytes[12..];
        let mut p = Packet::new(kind, seq, &[]);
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
            let v = f64::from_le_bytes(b);
            if !v.is_finite() {
                return Err(WireError::NonFinite(i));
            }
            p.values[i] = v;
        }
        p.len = n;
        Ok(p)
    }
}

/// The controller's side: a plant reached over UDP.
pub struct UdpPlant<const NX: usize, const NU: usize> {
    socket: UdpSocket,
    timeout: Duration,
    lost: usize,
    late: usize,
    buf: [u8; MAX_PACKET],
}

impl<const NX: usize, const NU: usize> UdpPlant<NX, NU> {
    /// Connects to the plant at `addr`; a state not there `timeout` after it is asked for
    /// is lost.
    ///
    /// # Errors
    /// [`PlantIoError::Io`] naming the address.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> Result<Self, PlantIoError> {
        let io = |e: std::io::Error| PlantIoError::Io(format!("{addr}: {e}"));
        let bind = if addr.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let socket = UdpSocket::bind(bind).map_err(io)?;
        socket.connect(addr).map_err(io)?;
        socket.set_nonblocking(true).map_err(io)?;
        Ok(UdpPlant {
            socket,
            timeout,
            lost: 0,
            late: 0,
            buf: [0; MAX_PACKET],
        })
    }

    fn send(&mut self, p: &Packet) -> Result<(), PlantIoError> {
        let n = p.encode(&mut self.buf);
        self.socket
            .send(&self.buf[..n])
            .map(|_| ())
            .map_err(|e| PlantIoError::Io(e.to_string()))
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
                // A refused datagram (no plant listening yet) is a lost one.
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                    if Instant::now() >= deadline {
                        return Ok(None);
                    }
                    continue;
                }
                Err(e) => return Err(PlantIoError::Io(e.to_string())),
            };
            let Ok(p) = Packet::decode(&self.buf[..n]) else {
                continue;
            };
            match p.kind {
                Kind::Error => {
                    return Err(PlantIoError::Protocol(format!(
                        "the plant says: {}",
                        p.message()
                    )));
                }
                Kind::State if p.seq as usize == k && p.len == NX => {
                    return Ok(Some(SVector::from_fn(|i, _| p.values[i])));
                }
                Kind::State if p.len != NX => {
                    return Err(PlantIoError::Protocol(format!(
                        "STATE with {} values, expected {NX}",
                        p.len
                    )));
                }
                // A state that came after its sample was given up (counted), and anything
                // else, is dropped.
                Kind::State if (p.seq as usize) < k => self.late += 1,
                _ => {}
            }
        }
    }

    /// States that arrived after their sample had been given up as lost.
    pub fn late_states(&self) -> usize {
        self.late
    }

    /// Ends the session (BYE).
    pub fn close(&mut self) {
        let _ = self.send(&Packet::new(Kind::Bye, 0, &[]));
    }
}

impl<const NX: usize, const NU: usize> RtPlant<NX, NU> for UdpPlant<NX, NU> {
    fn read(&mut self, k: usize) -> Result<SVector<f64, NX>, PlantIoError> {
        if k == 0 {
            // HELLO until the plant answers (2 s).
            let give_up = Instant::now() + Duration::from_secs(2);
            while Instant::now() < give_up {
                self.send(&Packet::new(Kind::Hello, 0, &[NX as f64, NU as f64]))?;
                if let Some(x) = self.wait_state(0, Instant::now() + Duration::from_millis(50))? {
                    return Ok(x);
                }
            }
            return Err(PlantIoError::Io(
                "no answer to HELLO within 2 s (is `smpc plant-sim` listening?)".to_owned(),
            ));
        }
        match self.wait_state(k, Instant::now() + self.timeout)? {
            Some(x) => Ok(x),
            None => {
                self.lost += 1;
                Err(PlantIoError::Lost { k })
            }
        }
    }

    fn apply(&mut self, k: usize, u: &SVector<f64, NU>) -> Result<(), PlantIoError> {
        self.send(&Packet::new(Kind::Input, k as u32, u.as_slice()))
    }

    fn losses(&self) -> usize {
        self.lost
    }
}

/// Settings of the plant side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServeSettings {
    /// The simulated plant.
    pub plant: PlantSettings,
    /// Probability that a datagram (either way) is dropped: fault injection.
    pub loss: f64,
    /// Seed of the drops.
    pub loss_seed: u64,
    /// End after this long without a packet.
    pub idle: Duration,
}

/// What the plant side saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ServeStats {
    /// Datagrams received (before drops).
    pub received: usize,
    /// Datagrams dropped by the loss injection (in + out).
    pub dropped: usize,
    /// Of those, INPUT datagrams in and STATE datagrams out after the HELLO (each costs the
    /// controller exactly one state).
    pub dropped_in_session: usize,
    /// Undecodable datagrams.
    pub malformed: usize,
    /// Samples simulated.
    pub samples: usize,
}

/// Plays the robot: the model `M` simulated (RK4, the configured disturbance) and driven
/// over `socket` until BYE or `idle` without a packet.
///
/// # Errors
/// Socket errors.
pub fn serve<M, const NX: usize, const NU: usize, const NPOS: usize>(
    socket: &UdpSocket,
    settings: &ServeSettings,
) -> std::io::Result<ServeStats>
where
    M: DynamicsModel<NX, NU, NPOS>,
{
    let mut stats = ServeStats::default();
    let mut rng = SplitMix64::new(settings.loss_seed);
    let mut plant = Plant::<M, NX, NU, NPOS>::new(SVector::from(M::INITIAL_STATE), settings.plant);
    let (mut s, mut last_u) = (0usize, SVector::<f64, NU>::zeros());
    let mut peer: Option<SocketAddr> = None;
    let mut buf = [0u8; MAX_PACKET];
    let mut out = [0u8; MAX_PACKET];
    socket.set_read_timeout(Some(settings.idle))?;
    loop {
        let (n, from) = match socket.recv_from(&mut buf) {
            Ok(r) => r,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Ok(stats);
            }
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => continue,
            Err(e) => return Err(e),
        };
        stats.received += 1;
        if settings.loss > 0.0 && rng.next_f64() < settings.loss {
            stats.dropped += 1;
            let input = buf.get(5) == Some(&(Kind::Input as u8));
            stats.dropped_in_session += usize::from(input && peer.is_some());
            continue;
        }
        let p = match Packet::decode(&buf[..n]) {
            Ok(p) => p,
            Err(e) => {
                stats.malformed += 1;
                let len = Packet::error(&e.to_string()).encode(&mut out);
                socket.send_to(&out[..len], from)?;
                continue;
            }
        };
        let reply = match p.kind {
            Kind::Hello => {
                if p.len != 2 || p.values[0] != NX as f64 || p.values[1] != NU as f64 {
                    Packet::error(&format!(
                        "model `{}` has nx = {NX}, nu = {NU}; HELLO asked for {:?}",
                        M::NAME,
                        &p.values[..p.len]
                    ))
                } else {
                    plant = Plant::new(SVector::from(M::INITIAL_STATE), settings.plant);
                    (s, last_u, peer) = (0, SVector::zeros(), Some(from));
                    Packet::new(Kind::State, 0, plant.state().as_slice())
                }
            }
            Kind::Input if peer == Some(from) => {
                let j = p.seq as usize;
                if p.len != NU {
                    Packet::error(&format!("INPUT with {} values, expected {NU}", p.len))
                } else if j < s {
                    Packet::new(Kind::State, s as u32, plant.state().as_slice())
                } else {
                    let u = SVector::<f64, NU>::from_fn(|i, _| p.values[i]);
                    let mut failed = None;
                    while s <= j {
                        let applied = if s == j { u } else { last_u };
                        if let Err(e) = plant.step(&applied, M::SAMPLE_PERIOD) {
                            failed = Some(e.to_string());
                            break;
                        }
                        s += 1;
                        stats.samples += 1;
                    }
                    last_u = u;
                    match failed {
                        Some(e) => Packet::error(&e),
                        None => Packet::new(Kind::State, s as u32, plant.state().as_slice()),
                    }
                }
            }
            Kind::Bye if peer == Some(from) => return Ok(stats),
            _ => continue,
        };
        if settings.loss > 0.0 && rng.next_f64() < settings.loss {
            stats.dropped += 1;
            stats.dropped_in_session += usize::from(reply.kind == Kind::State && reply.seq > 0);
            continue;
        }
        let len = reply.encode(&mut out);
        socket.send_to(&out[..len], from)?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packets_round_trip_and_bad_bytes_are_errors() {
        let p = Packet::new(Kind::State, 7, &[1.0, -2.5, 3.25]);
        let mut buf = [0u8; MAX_PACKET];
        let n = p.encode(&mut buf);
        assert_eq!(n, 12 + 24);
        assert_eq!(Packet::decode(&buf[..n]), Ok(p));
        let e = Packet::error("dims differ: ü");
        let n = e.encode(&mut buf);
        assert_eq!(
            Packet::decode(&buf[..n]).map(|p| p.message().to_owned()),
            Ok("dims differ: ü".to_owned())
        );
        assert_eq!(Packet::decode(&buf[..5]), Err(WireError::Short(5)));
        let mut bad = buf;
        bad[0] = b'X';
        assert_eq!(Packet::decode(&bad[..n]), Err(WireError::Magic));
        let n = p.encode(&mut buf);
        let mut bad = buf;
        bad[4] = 9;
        assert_eq!(Packet::decode(&bad[..n]), Err(WireError::Version(9)));
        bad = buf;
        bad[5] = 42;
        assert_eq!(Packet::decode(&bad[..n]), Err(WireError::Kind(42)));
        assert_eq!(
            Packet::decode(&buf[..n - 1]),
            Err(WireError::Length {
                declared: 3,
                bytes: 23
            })
        );
        bad = buf;
        bad[12..20].copy_from_slice(&f64::NAN.to_le_bytes());
        assert_eq!(Packet::decode(&bad[..n]), Err(WireError::NonFinite(0)));
    }
}

#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]
        /// Arbitrary bytes decode to a packet or an error, never a panic; a packet decoded
        /// re-encodes to the same bytes.
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            if let Ok(p) = Packet::decode(&bytes) {
                let mut buf = [0u8; MAX_PACKET];
                let n = p.encode(&mut buf);
                prop_assert_eq!(&buf[..n], &bytes[..]);
            }
        }

        /// Valid packets with one byte changed, truncated or extended: never a panic.
        #[test]
        fn mutated_packets_never_panic(
            values in proptest::collection::vec(-1e6f64..1e6, 0..8),
            seq in any::<u32>(),
            at in 0usize..80,
            byte in any::<u8>(),
            cut in 0usize..80,
        ) {
            let mut buf = [0u8; MAX_PACKET];
            let n = Packet::new(Kind::State, seq, &values).encode(&mut buf);
            let mut b = buf[..n].to_vec();
            if at < b.len() {
                b[at] = byte;
            }
            let _ = Packet::decode(&b);
            let _ = Packet::decode(&b[..cut.min(b.len())]);
            b.push(byte);
            let _ = Packet::decode(&b);
        }
    }
}
