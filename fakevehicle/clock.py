"""The simulated clock: simulated time runs ``speedup`` times faster than wall time.

Vehicle behaviour (motion, hold times, loiter delays, auto-disarm, battery) runs on simulated
seconds; ``time_boot_ms`` and SYSTEM_TIME follow simulated time. Protocol timers that guard a
link to a peer running on wall time (mission re-requests and upload timeouts, command
de-duplication, setpoint-stream loss) use wall seconds, so a ground station at 1× keeps working
against a vehicle at 20×.

Overloaded (the physics cannot keep up with ``speedup``: too many vehicles, or the machine's
cores are busy), simulated time slips (``slip``) instead of catching up in a burst: a burst of
seconds of physics would leave every received command waiting that long (an ACK seconds late,
setpoints applied far too late at 20×), where a slower clock only slows the whole world evenly,
as a lockstep simulator does.
"""

from __future__ import annotations

import time


class SimClock:
    """Simulated seconds since boot, derived from the monotonic wall clock."""

    def __init__(self, speedup: float = 1.0) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = float(speedup)
        self._wall0 = time.monotonic()
        self._unix0 = time.time()
        self.sim_s = 0.0  # simulated time of the last physics step (set by the simulation)
        self.slipped_s = 0.0  # simulated seconds given up to overload (``slip``)

    def wall_s(self) -> float:
        """Monotonic wall seconds (for protocol timers)."""
        return time.monotonic()

    def now_s(self) -> float:
        """Simulated seconds since boot."""
        return (time.monotonic() - self._wall0) * self.speedup

    def slip(self, sim_s: float) -> None:
        """Let simulated time fall behind the wall clock by ``sim_s`` more seconds."""
        if sim_s > 0:
            self._wall0 += sim_s / self.speedup
            self.slipped_s += sim_s

    def boot_ms(self) -> int:
        """``time_boot_ms`` of the state being reported: the last physics step (wraps at 2³²)."""
        return int(self.sim_s * 1000.0) & 0xFFFFFFFF

    def unix_us(self) -> int:
        """Simulated UNIX time in microseconds at the last physics step."""
        return int((self._unix0 + self.sim_s) * 1e6)
