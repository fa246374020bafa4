"""Autopilot profiles: PX4 and ArduPilot wire behaviour behind one interface."""

from __future__ import annotations

from fakevehicle.autopilots.ardupilot import ArduPilotProfile
from fakevehicle.autopilots.base import Profile
from fakevehicle.autopilots.px4 import Px4Profile

PROFILES: dict[str, type[Profile]] = {"px4": Px4Profile, "ardupilot": ArduPilotProfile}


def make_profile(name: str) -> Profile:
    """The profile for ``name`` ('px4' or 'ardupilot')."""
    return PROFILES[name]()
