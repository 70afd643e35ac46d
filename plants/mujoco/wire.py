"""The UDP wire format, version 2 (the reference is `runtime/src/udp.rs`'s module doc):
little-endian, one datagram per packet, a 24-byte header, f64 values, and with a
pre-shared key a 32-byte HMAC-SHA256 tag over everything before it, checked in constant
time before any other byte is read."""

from __future__ import annotations

import hashlib
import hmac
import struct
from dataclasses import dataclass, field
from typing import List, Optional

MAGIC = b"SMPC"
VERSION = 2
HEADER = 24
TAG = 32
MAX_VALUES = 64
MAX_PACKET = HEADER + 8 * MAX_VALUES + TAG
SEQ_WINDOW = 64
MIN_KEY = 16
FLAG_TAG = 1

HELLO, STATE, INPUT, BYE, ERROR = 1, 2, 3, 4, 5
_HEAD = struct.Struct("<4sBBBBHHQI")


class WireError(Exception):
    """Bytes that are not a packet of this link (named why)."""


@dataclass
class Packet:
    """One packet: ERROR carries `text`, the others `values`."""

    kind: int
    session: int
    seq: int
    values: List[float] = field(default_factory=list)
    text: bytes = b""


def read_key(path: str) -> bytes:
    """The pre-shared key of `--key-file` (trailing whitespace dropped), at least
    :data:`MIN_KEY` bytes, as `smpc` reads it."""
    try:
        with open(path, "rb") as f:
            key = f.read().rstrip(b" \t\n\r\x0c")  # as Rust's is_ascii_whitespace
    except OSError as e:
        raise WireError(f"key file {path}: {e.strerror}") from None
    if len(key) < MIN_KEY:
        raise WireError(
            f"key file {path}: {len(key)} bytes, at least {MIN_KEY} needed "
            f"(e.g. `head -c 32 /dev/urandom > {path}`)"
        )
    return key


def encode(p: Packet, key: Optional[bytes]) -> bytes:
    """The datagram of `p`, tagged when there is a key."""
    if p.kind == ERROR:
        body, n = p.text[: 8 * MAX_VALUES], len(p.text[: 8 * MAX_VALUES])
    else:
        n = len(p.values)
        body = struct.pack(f"<{n}d", *p.values)
    flags = FLAG_TAG if key is not None else 0
    out = _HEAD.pack(MAGIC, VERSION, p.kind, flags, 0, n, 0, p.session, p.seq) + body
    if key is not None:
        out += hmac.new(key, out, hashlib.sha256).digest()
    return out


def decode(data: bytes, key: Optional[bytes]) -> Packet:
    """The packet in `data`; any bytes give a packet or a :class:`WireError`."""
    if key is not None:
        if len(data) < HEADER + TAG:
            raise WireError("short or untagged packet")
        body, tag = data[:-TAG], data[-TAG:]
        if not hmac.compare_digest(hmac.new(key, body, hashlib.sha256).digest(), tag):
            raise WireError("HMAC tag does not match")
        data = body
    if len(data) < HEADER:
        raise WireError(f"packet of {len(data)} bytes is shorter than its header")
    magic, version, kind, flags, r7, n, r10, session, seq = _HEAD.unpack_from(data)
    if magic != MAGIC:
        raise WireError("bad magic")
    if version != VERSION:
        raise WireError(f"protocol version {version}, expected {VERSION}")
    if kind not in (HELLO, STATE, INPUT, BYE, ERROR):
        raise WireError(f"unknown packet kind {kind}")
    if flags & ~FLAG_TAG or r7 or r10:
        raise WireError("unknown flags or reserved bytes set")
    if bool(flags & FLAG_TAG) != (key is not None):
        raise WireError("tagged packet without a key, or untagged with one")
    body = data[HEADER:]
    if kind == ERROR:
        if n != len(body):
            raise WireError(f"packet declares {n} bytes but carries {len(body)}")
        return Packet(kind, session, seq, text=bytes(body))
    if n > MAX_VALUES or len(body) != 8 * n:
        raise WireError(f"packet declares {n} values but carries {len(body)} bytes")
    return Packet(kind, session, seq, list(struct.unpack(f"<{n}d", body)))
