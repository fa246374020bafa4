"""A vehicle past its mission's time budget is sent home and its work handed over
(``fleetctl.runner.fly_to_the_end``); it no longer aborts every vehicle's mission."""

from __future__ import annotations

import asyncio
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from fleetctl.autopilots.base import MISSION, RTL
from fleetctl.client.telemetry import VehicleState
from fleetctl.link import LinkTimeout
from fleetctl.runner import VehicleFlight, fly_to_the_end


class _Link:
    @property
    def last_heard_wall(self) -> float:
        return time.monotonic()


class _Vehicle:
    """In its mission, never at its end; sent home, it lands a moment later."""

    sysid = 4

    def __init__(self) -> None:
        self.link = _Link()
        self.state = VehicleState(
            armed=True,
            mode="AUTO",
            mode_role=MISSION,
            landed_state=mav.MAV_LANDED_STATE_IN_AIR,
            mission_seq=3,
            max_mission_seq=3,
            battery_remaining_pct=70.0,
        )
        self.rtl_sent = 0

    async def return_to_launch(self) -> None:
        self.rtl_sent += 1
        self.state.mode, self.state.mode_role = "RTL", RTL
        asyncio.get_running_loop().call_later(0.3, self._landed)

    def _landed(self) -> None:
        self.state.armed = False
        self.state.landed_state = mav.MAV_LANDED_STATE_ON_GROUND


@pytest.mark.asyncio
async def test_a_vehicle_past_its_budget_is_sent_home_and_its_work_handed_over() -> None:
    vehicle = _Vehicle()
    record = VehicleFlight("uav4", 4, items=10)
    record.deadline_wall = time.monotonic() + 0.5
    told: list[tuple[str, str]] = []
    await asyncio.wait_for(
        fly_to_the_end(vehicle, record, 20.0, lambda vid, kind: told.append((vid, kind))), 10.0
    )
    assert told == [("uav4", "overran")]
    assert vehicle.rtl_sent == 1 and record.overran and record.orphaned
    assert any(e.startswith("overran its time budget") for e in record.events), record.events
    assert record.landed_at_s is not None and not record.completed
    # without anyone to take its work (no re-planner) the overrun stays a failure
    alone = _Vehicle()
    record = VehicleFlight("uav4", 4, items=10)
    record.deadline_wall = time.monotonic() + 0.3
    with pytest.raises(LinkTimeout, match="the mission's last item"):
        await asyncio.wait_for(fly_to_the_end(alone, record, 20.0), 10.0)
