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

mod plant_side;
mod wire;
pub use plant_side::{ServeSettings, ServeStats, serve};
pub use wire::{KeyError, Kind, LinkKey, Packet, WireError};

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
