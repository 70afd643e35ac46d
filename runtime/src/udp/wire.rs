//! The link's wire format: the packet kinds and their layout, HMAC-SHA256 tags under a
//! pre-shared key, the parse that refuses every malformed packet with a WireError.

use super::*;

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

    pub(super) fn tag(&self, bytes: &[u8]) -> [u8; TAG] {
        let mut mac = self.0.clone();
        mac.update(bytes);
        mac.finalize().into_bytes().into()
    }

    pub(super) fn verify(&self, bytes: &[u8], tag: &[u8]) -> bool {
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
