"""Signing set-up microservice: SETUP_SIGNING installs (or, all zeros, removes) a link's key.

As the MAVLink guide's "Message Signing" describes: a ground station sends the 32-byte key and
an initial timestamp over a link it trusts; from then on the vehicle signs everything it sends
on that link and takes in only frames signed with the key (``fakevehicle.signing``). A vehicle
that already signs takes a new key only in a frame signed with the current one (the endpoint
drops anything else before it gets here). A key of all zeros with timestamp 0 turns signing
off. The protocol has no acknowledgement: a ground station sees the key took when the
vehicle's own frames arrive signed with it.

The key belongs to the link (the UDP endpoint): with ``--same-port`` every vehicle on the
shared port takes it. With ``--signing-store FILE`` an installed key survives a restart of the
simulator, as a real autopilot keeps it in its storage (``KeyStore``); the key is never logged.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fakevehicle.signing import KEY_BYTES, SignatureCheck, sign_outgoing

if TYPE_CHECKING:
    from fakevehicle.node import VehicleNode

__all__ = ["KeyStore", "SigningService"]


class KeyStore:
    """Installed keys by system id in a text file (``SYSID HEXKEY`` per line, mode 0600)."""

    def __init__(self, path: str) -> None:
        self.path = Path(path)

    def load(self) -> dict[int, bytes]:
        """The stored keys; ValueError with one line if the file is unreadable or malformed."""
        flag = f"--signing-store {self.path}"
        try:
            text = self.path.read_text(encoding="ascii")
        except FileNotFoundError:
            return {}
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"{flag}: cannot read it ({exc})") from None
        keys: dict[int, bytes] = {}
        for number, line in enumerate(text.splitlines(), 1):
            if not line.strip():
                continue
            try:
                sysid_text, hex_key = line.split()
                sysid, key = int(sysid_text), bytes.fromhex(hex_key)
            except ValueError:
                sysid, key = 0, b""
            if not 1 <= sysid <= 255 or len(key) != KEY_BYTES:
                raise ValueError(
                    f"{flag}: line {number} is not 'SYSID HEXKEY' (64 hex digits); "
                    "delete the file to start without keys"
                )
            keys[sysid] = key
        return keys

    def save(self, sysids: list[int], key: bytes | None) -> None:
        """Record ``key`` (None: removed) for ``sysids``; written atomically, owner-only."""
        keys = self.load()
        for sysid in sysids:
            if key is None:
                keys.pop(sysid, None)
            else:
                keys[sysid] = key
        tmp = self.path.with_name(self.path.name + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.writelines(f"{sysid} {k.hex()}\n" for sysid, k in sorted(keys.items()))
        os.replace(tmp, self.path)


class SigningService:
    """SETUP_SIGNING for one vehicle: sets the key of the vehicle's link."""

    name = "signing"

    def __init__(self, node: VehicleNode, store: KeyStore | None = None) -> None:
        self.node = node
        self.store = store
        self.installed = 0  # keys taken (a counter only: the key itself is never kept here)

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        return {"SETUP_SIGNING": self.on_setup_signing}

    def on_setup_signing(self, msg: Any) -> None:
        if msg.target_system != self.node.sysid:
            return  # never taken from a broadcast (the guide: SETUP_SIGNING is never broadcast)
        key = bytes(msg.secret_key)
        if len(key) != KEY_BYTES:
            return
        endpoint = self.node.port
        nodes = list(getattr(endpoint, "nodes", {}).values()) or [self.node]
        if key == bytes(KEY_BYTES) and msg.initial_timestamp == 0:
            endpoint.signing = None
            for node in nodes:
                node.mav.signing.sign_outgoing = False
                node.mav.signing.secret_key = None
            installed: bytes | None = None
        else:
            check = SignatureCheck(key)
            check.timestamp = max(check.timestamp, int(msg.initial_timestamp))
            endpoint.signing = check
            for node in nodes:
                sign_outgoing(node.mav, key)
                node.mav.signing.timestamp = max(
                    node.mav.signing.timestamp, int(msg.initial_timestamp)
                )
            installed = key
        self.installed += 1
        if self.store is not None:
            with contextlib.suppress(OSError):  # a full disk: the key holds until restart
                self.store.save([n.sysid for n in nodes], installed)
