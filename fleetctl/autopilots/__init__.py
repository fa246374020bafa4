"""Per-stack behaviour of real autopilots, chosen from HEARTBEAT.autopilot (or the fleet config).

Everything that differs between PX4 and ArduPilot for a ground station lives here: mode
encodings, the streams to request, how takeoff and mission start are commanded, and mission
numbering (ArduPilot's seq 0 is home). Nothing else in fleetctl tests ``if ardupilot``.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from fleetctl.autopilots.ardupilot import ArduPilot
from fleetctl.autopilots.base import Autopilot
from fleetctl.autopilots.px4 import Px4

__all__ = ["ArduPilot", "Autopilot", "Px4", "autopilot_for"]


def autopilot_for(mav_autopilot: int | None, configured: str = "auto") -> Autopilot:
    """The behaviour for a vehicle: the fleet config's choice, else its HEARTBEAT.autopilot."""
    if configured == "px4":
        return Px4()
    if configured == "ardupilot":
        return ArduPilot()
    if mav_autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ArduPilot()
    return Px4()  # PX4, or any other stack speaking the standard (PX4-like) modes
