"""MAVLink 2 message signing for the simulated vehicles (the MAVLink guide's "Message Signing").

With a key (``fakevehicle --signing-key FILE``) every vehicle signs what it sends, and takes in
only what is signed with the same key:

- MAVLink 1 frames and unsigned MAVLink 2 frames are dropped (a signing vehicle refuses
  MAVLink 1 altogether);
- a frame whose signature (SHA-256 of key + frame, first 6 bytes) does not match is dropped;
- replays: each stream (link id, system id, component id of the sender) must carry a newer
  timestamp than its last accepted frame, and a new stream may start at most one minute behind
  the newest timestamp seen. A stream's timestamp moves only once a signature has checked out,
  so forged frames cannot lock a genuine sender out (pymavlink's own check records the
  timestamp before it checks the signature, which is why it is not used here).

Timestamps count 10 µs units since 2015-01-01 00:00 UTC, from the wall clock (a simulator's
speedup never runs them ahead of real time), never going backwards.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "KEY_BYTES",
    "SignatureCheck",
    "load_key",
    "load_key_env",
    "now_timestamp",
    "sign_outgoing",
]

KEY_BYTES = 32
_EPOCH_2015_UNIX_S = 1_420_070_400
_NEW_STREAM_WINDOW = 60 * 100_000  # one minute, in timestamp units
_MAGIC_V2 = 0xFD
_IFLAG_SIGNED = 0x01
_SIGNATURE_LEN = 13


def now_timestamp() -> int:
    """The signing clock now: 10 µs units since 2015-01-01 00:00 UTC."""
    return int((time.time() - _EPOCH_2015_UNIX_S) * 100_000)


def load_key(path: str) -> bytes:
    """The 32-byte secret key in ``path``: 32 raw bytes, or 64 hex digits (a text line, as
    ``sha256sum`` of a passphrase prints it). ValueError with one line otherwise."""
    flag = f"--signing-key {path}"
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ValueError(f"{flag}: cannot read it ({exc.strerror or exc})") from None
    if len(data) == KEY_BYTES:
        return data
    text = data.decode("ascii", errors="replace").split()
    if text and len(text[0]) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text[0])
        except ValueError:
            pass
    raise ValueError(
        f"{flag}: expected a 32-byte key, raw or as 64 hex digits "
        f"(e.g. `head -c 32 /dev/urandom > {Path(path).name}`)"
    )


def load_key_env(name: str) -> bytes:
    """The key (64 hex digits) in environment variable ``name``; ValueError with one line."""
    flag = f"--signing-key-env {name}"
    value = os.environ.get(name)
    if value is None:
        raise ValueError(f"{flag}: the variable is not set; export it (64 hex digits)")
    try:
        key = bytes.fromhex(value.strip())
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise ValueError(f"{flag}: not 64 hex digits (a 32-byte key)")
    return key


def sign_outgoing(codec: Any, key: bytes, link_id: int = 0) -> None:
    """Make the pymavlink ``codec`` sign every frame it packs with ``key`` on ``link_id``."""
    codec.signing.secret_key = key
    codec.signing.link_id = link_id
    codec.signing.timestamp = now_timestamp()
    codec.signing.sign_outgoing = True


@dataclass
class SignatureCheck:
    """The receiving side of signing for one endpoint: ``accept(msg)`` says whether a decoded
    message may be acted on; the counters say what was dropped and why."""

    key: bytes
    timestamp: int = field(default_factory=now_timestamp)
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    accepted: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0

    def accept(self, msg: Any) -> bool:
        frame = bytes(msg.get_msgbuf())
        if len(frame) < _SIGNATURE_LEN + 12 or frame[0] != _MAGIC_V2:
            self.unsigned += 1  # MAVLink 1: refused while signing
            return False
        if not frame[2] & _IFLAG_SIGNED:
            self.unsigned += 1
            return False
        digest = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if digest != frame[-6:]:
            self.bad_signature += 1
            return False
        link_id = frame[-_SIGNATURE_LEN]
        stamp = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, msg.get_srcSystem(), msg.get_srcComponent())
        last = self.streams.get(stream)
        self.timestamp = max(self.timestamp, now_timestamp())
        if last is not None and stamp <= last:
            self.replayed += 1
            return False
        if last is None and stamp + _NEW_STREAM_WINDOW < self.timestamp:
            self.replayed += 1  # a new stream from more than a minute ago
            return False
        self.streams[stream] = stamp
        self.timestamp = max(self.timestamp, stamp)
        self.accepted += 1
        return True

    def counters(self) -> dict[str, int]:
        return {
            "accepted": self.accepted,
            "unsigned": self.unsigned,
            "bad_signature": self.bad_signature,
            "replayed": self.replayed,
        }
