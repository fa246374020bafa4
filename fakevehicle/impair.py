"""Per-vehicle link impairments: loss, latency and jitter, duplication, reordering, cuts.

Applied to both directions of a vehicle's link, in wall time (they model the radio, not the
vehicle). Random draws come from a seeded generator, so a run with ``--seed`` repeats.
"""

from __future__ import annotations

import asyncio
import random
import time
from collections.abc import Callable
from typing import Any

REORDER_DELAY_S = 0.08  # a reordered packet is held back this long, so later ones overtake it


class Impairments:
    """The impairment settings of one vehicle's link and the logic that applies them."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.loss = 0.0
        self.latency_s = 0.0
        self.jitter_s = 0.0
        self.duplicate = 0.0
        self.reorder = 0.0
        self.cut_until_wall = 0.0
        # packets offered to the link and dropped (lost or cut), per direction: the truth a
        # ground station's measured loss is checked against
        self.offered = {"out": 0, "in": 0}
        self.dropped = {"out": 0, "in": 0}

    def settings(self) -> dict[str, float]:
        return {
            "loss": self.loss,
            "latency_ms": self.latency_s * 1000.0,
            "jitter_ms": self.jitter_s * 1000.0,
            "duplicate": self.duplicate,
            "reorder": self.reorder,
            "cut_remaining_s": max(self.cut_until_wall - time.monotonic(), 0.0),
            "sent_offered": self.offered["out"],
            "sent_dropped": self.dropped["out"],
            "received_offered": self.offered["in"],
            "received_dropped": self.dropped["in"],
        }

    def cut(self, seconds: float) -> None:
        self.cut_until_wall = time.monotonic() + max(seconds, 0.0)

    @property
    def active(self) -> bool:
        return (
            bool(self.loss or self.latency_s or self.jitter_s or self.duplicate or self.reorder)
            or time.monotonic() < self.cut_until_wall
        )

    def outgoing(self, payload: Any, deliver: Callable[[Any], None]) -> None:
        self._apply(payload, deliver, "out")

    def incoming(self, payload: Any, deliver: Callable[[Any], None]) -> None:
        self._apply(payload, deliver, "in")

    def _apply(self, payload: Any, deliver: Callable[[Any], None], way: str) -> None:
        self.offered[way] += 1
        if not self.active:
            deliver(payload)
            return
        if time.monotonic() < self.cut_until_wall or self.rng.random() < self.loss:
            self.dropped[way] += 1
            return
        copies = 2 if self.rng.random() < self.duplicate else 1
        for _ in range(copies):
            delay = self.latency_s + self.rng.uniform(0.0, self.jitter_s)
            if self.rng.random() < self.reorder:
                delay += REORDER_DELAY_S
            if delay <= 0:
                deliver(payload)
            else:
                asyncio.get_running_loop().call_later(delay, deliver, payload)
