"""MAVLink 2 signing on the orchestrator's side: the fleet's key, and what may come in.

The key (32 bytes) comes from the fleet file's ``signing:`` — ``key_file`` (raw, or 64 hex
digits; a relative path is relative to the fleet file) or ``key_env`` (64 hex digits) — and is
never printed or logged. With it, ``MavNetwork`` signs every frame it sends (link id = the
vehicle's system id, timestamps from the wall clock in 10 µs units since 2015-01-01 UTC, never
going backwards) and drops what vehicles send unless it is signed with the key and new
(``Verifier``): per stream (link id, system id, component id) each accepted timestamp must
exceed the last; a stream first seen may be at most a minute older than the newest timestamp
known. A stream's timestamp is recorded only for a frame whose signature checks out, so a
forged frame can neither pass nor lock the vehicle's real stream out.
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path
from typing import Any

from mission.recipes import Fleet

__all__ = [
    "SIM_KEY_ENV",
    "SigningError",
    "Verifier",
    "fleet_key",
    "fleet_key_path",
    "signing_time",
    "sim_signing",
]

SIM_KEY_ENV = "FAKEVEHICLE_SIGNING_KEY"
"""How ``--sim`` hands the fleet's key to its simulators: in their environment only."""

_KEY_LEN = 32
_SIG_BLOCK = 13  # link id (1), timestamp (6), signature (6)
_STX_V2 = 0xFD
_SIGNED_FLAG = 0x01
_STALE_STREAM = 60 * 100_000  # a minute of timestamp units
_UNIX_2015 = 1_420_070_400.0


class SigningError(Exception):
    """The fleet's key cannot be had; one line naming the fleet file and the fix."""


def signing_time() -> int:
    """Now on the signing clock: 10 µs units since 2015-01-01 00:00 UTC."""
    return int((time.time() - _UNIX_2015) * 1e5)


def _key_from_hex(text: str) -> bytes | None:
    text = text.strip()
    if len(text) != 2 * _KEY_LEN:
        return None
    try:
        return bytes.fromhex(text)
    except ValueError:
        return None


def fleet_key_path(fleet: Fleet) -> Path | None:
    """The file of the fleet's key (``signing.key_file``, relative to the fleet file), if any."""
    if fleet.signing_key_file is None:
        return None
    path = Path(fleet.signing_key_file)
    return path if path.is_absolute() else Path(fleet.source).parent / path


def fleet_key(fleet: Fleet) -> bytes | None:
    """The fleet's signing key, or None when it does not sign. Raises SigningError."""
    where = f"{fleet.source}: signing"
    if fleet.signing_key_env is not None:
        name = fleet.signing_key_env
        value = os.environ.get(name)
        if value is None:
            raise SigningError(f"{where}.key_env: {name} is not set; export it (64 hex digits)")
        key = _key_from_hex(value)
        if key is None:
            raise SigningError(f"{where}.key_env: {name} is not 64 hex digits (a 32-byte key)")
        return key
    path = fleet_key_path(fleet)
    if path is None:
        return None
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SigningError(
            f"{where}.key_file: cannot read {path} ({exc.strerror or exc}); "
            "give the path of the fleet's key (relative paths start at the fleet file)"
        ) from None
    key = data if len(data) == _KEY_LEN else _key_from_hex(data.decode("ascii", "replace"))
    if key is None:
        raise SigningError(
            f"{where}.key_file: {path} holds no 32-byte key (raw, or 64 hex digits); "
            f"make one with `head -c 32 /dev/urandom > {path.name}`"
        )
    return key


def sim_signing(key: bytes | None) -> tuple[tuple[str, ...], dict[str, str] | None]:
    """The fakevehicle flags and environment (None: this process's) that make simulated
    vehicles sign with ``key`` (nothing when None): the key never goes on a command line."""
    if key is None:
        return (), None
    return ("--signing-key-env", SIM_KEY_ENV), {**os.environ, SIM_KEY_ENV: key.hex()}


class Verifier:
    """Which incoming frames may be acted on; counts by reason what was dropped."""

    def __init__(self, key: bytes) -> None:
        self._key = key
        self._last: dict[tuple[int, int, int], int] = {}
        self._newest = signing_time()
        self.dropped: dict[str, int] = {"unsigned": 0, "bad signature": 0, "replayed": 0}

    def reason_to_drop(self, msg: Any) -> str | None:
        """None if ``msg`` (a decoded pymavlink message) is signed with the key and new;
        else why it is dropped (and counted)."""
        raw = bytes(msg.get_msgbuf())
        reason = self._check(raw, msg.get_srcSystem(), msg.get_srcComponent())
        if reason is not None:
            self.dropped[reason] += 1
        return reason

    def _check(self, raw: bytes, sysid: int, compid: int) -> str | None:
        if len(raw) < 12 + _SIG_BLOCK or raw[0] != _STX_V2 or not raw[2] & _SIGNED_FLAG:
            return "unsigned"  # MAVLink 1 frames cannot be signed
        body, signature = raw[:-6], raw[-6:]
        if hashlib.sha256(self._key + body).digest()[:6] != signature:
            return "bad signature"
        link = raw[-_SIG_BLOCK]
        stamp = int.from_bytes(raw[-12:-6], "little")
        stream = (link, sysid, compid)
        self._newest = max(self._newest, signing_time())
        previous = self._last.get(stream)
        fresh = stamp > previous if previous is not None else stamp >= self._newest - _STALE_STREAM
        if not fresh:
            return "replayed"
        self._last[stream] = stamp
        self._newest = max(self._newest, stamp)
        return None
