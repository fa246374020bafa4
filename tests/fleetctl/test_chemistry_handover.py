"""The chemistry pilot lets go of a vehicle whose mission is replaced (``hand_over``), and of one
whose link got too poor for velocity control in the middle of a correction."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

import numpy as np
import pytest

from fleetctl.autopilots.base import GUIDED
from fleetctl.client.telemetry import VehicleState
from fleetctl.corrections import ChemistryConfig
from fleetctl.flight_chemistry import ChemistryLog, ChemistryPilot, Correction, _Active
from tests.fleetctl.test_live_coverage import flown  # noqa: F401  (the fixture)


@pytest.mark.asyncio
async def test_a_vehicle_handed_over_gets_no_late_resume(flown):  # noqa: F811
    """A correction past its bound keeps retrying the resume of its mission; when the vehicle is
    handed over (sent home, its mission replaced) that resume is cancelled: it would put the
    old mission back over the RTL (seen in CI: the vehicle flew its last leg again)."""
    p, flights = flown
    vids = [vp.vehicle.id for vp in p.vehicles]
    records = {f.vehicle_id: f for f in flights}
    config = ChemistryConfig()
    pilot = ChemistryPilot(p, dict.fromkeys(vids), records, config, ChemistryLog(config))
    resume = asyncio.create_task(asyncio.sleep(60))  # a resume waiting for its ack
    log = Correction(vids[1], "separation", vids[0], 0.0, 45.0, seq=3, scanning_leg=False)
    pilot._late.append(_Active(index=1, log=log, start_vt=0.0, phase="resume", task=resume))
    pilot.hand_over(vids[0])  # another vehicle: its resume goes on
    await asyncio.sleep(0)
    assert not resume.cancelled() and pilot._late
    pilot.hand_over(vids[1])
    await asyncio.sleep(0)
    assert resume.cancelled() and not pilot._late


def _pilot_of_guided_vehicles(
    plan_and_flights: tuple, vehicle_s: float, resumed: list[int]
) -> tuple[ChemistryPilot, SimpleNamespace]:
    """A pilot over the plan's vehicles, all one stand-in: guided at ``vehicle_s`` vehicle s,
    a good link (0.05 s round trip, no loss); resumes are appended to ``resumed``."""
    p, flights = plan_and_flights

    async def resume_mission(_commands: object, seq: int) -> None:
        resumed.append(seq)

    state = VehicleState(mode="GUIDED", mode_role=GUIDED, time_boot_ms=int(vehicle_s * 1000))
    vehicle = SimpleNamespace(
        link=SimpleNamespace(rtt_s=0.05, loss_fraction=lambda: 0.0), state=state, commands=None,
        autopilot=SimpleNamespace(resume_mission=resume_mission),
    )  # fmt: skip
    vids = [vp.vehicle.id for vp in p.vehicles]
    records = {f.vehicle_id: f for f in flights}
    config = ChemistryConfig()
    pilot = ChemistryPilot(p, dict.fromkeys(vids, vehicle), records, config, ChemistryLog(config))
    return pilot, vehicle


@pytest.mark.asyncio
async def test_a_correction_whose_link_degrades_resumes_the_mission(flown):  # noqa: F811
    """A correction began over a good link; then its round trip grew past
    ``CORRECTION_MAX_RTT_S`` (20 vehicles on a loaded machine: 1.1 s, 9 vehicle s at 8x). Its
    setpoints now land too late to steer by: it resumes the mission at once instead of flying
    on to its bound (two such vehicles breached their fence in bench/soak.py)."""
    p, _ = flown
    vids = [vp.vehicle.id for vp in p.vehicles]
    resumed: list[int] = []
    pilot, vehicle = _pilot_of_guided_vehicles(flown, 30.0, resumed)
    link = vehicle.link
    log = Correction(vids[1], "separation", vids[0], 20.0, 45.0, seq=3, scanning_leg=False)
    act = _Active(index=1, log=log, start_vt=29.0, phase="active", active_since_vt=29.0)
    pilot.active[1] = act
    others = np.zeros(len(vids), dtype=bool)
    others[0] = True
    d_path = np.zeros(len(vids))  # the other is in the way: not clear to resume

    def advance() -> None:
        pilot._advance(act, vehicle, {"seq": np.full(len(vids), 3)}, d_path, others, False, True)

    advance()
    assert act.phase == "active"  # good link, not clear: the correction goes on
    link.rtt_s = 1.1
    advance()
    await asyncio.sleep(0)
    assert act.phase == "resume" and act.log.ended == "link" and resumed == [3]


@pytest.mark.asyncio
async def test_a_straying_correction_that_ends_out_of_reach_is_not_started_again(flown):  # noqa: F811
    """A straying correction that reaches its bound still out of reach means the mission leads
    there (a re-planned route, the relays landed): no further straying correction on that
    mission (repeated, they held a soak vehicle back past its time budget); a new mission
    (``take_over``) may be corrected again."""
    p, flights = flown
    vids = [vp.vehicle.id for vp in p.vehicles]
    records = {f.vehicle_id: f for f in flights}
    pilot, vehicle = _pilot_of_guided_vehicles(flown, 80.0, [])
    log = Correction(vids[2], "straying", None, 20.0, 45.0, seq=5, scanning_leg=True)
    act = _Active(index=2, log=log, start_vt=30.0, phase="active", active_since_vt=30.0)
    pilot.active[2] = act
    none = np.zeros(len(vids), dtype=bool)
    pilot._advance(
        act, vehicle, {"seq": np.full(len(vids), 5)}, np.zeros(len(vids)), none, True, True
    )
    await asyncio.sleep(0)
    assert act.phase == "resume" and act.log.ended == "bound"
    assert pilot._stray_spent == {2}
    assert any("no more straying corrections" in e for e in records[vids[2]].events)
    pilot.take_over(vids[2], p.vehicles[2])
    assert pilot._stray_spent == set()


def test_no_correction_starts_while_another_command_decides(flown):  # noqa: F811
    """A vehicle flying its mission on a waypoint over a good link may be corrected, but not
    while a mode command of another concern awaits its ACK (its MISSION_START, a hold): the
    guided mode would overtake that command (seen under 10 % loss: MISSION_START overtaken,
    the whole fleet sent home)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from fleetctl.autopilots.base import MISSION

    p, flights = flown
    vids = [vp.vehicle.id for vp in p.vehicles]
    records = {f.vehicle_id: f for f in flights}
    lon, lat = p.area.frame.to_lonlat(*p.vehicles[0].route.points_en[1])
    vehicles = {}
    for vid in vids:
        records[vid].seq_points = {3: 1}
        state = VehicleState(
            mode="AUTO", mode_role=MISSION, armed=True, lat_deg=float(lat), lon_deg=float(lon),
            rel_alt_m=40.0, vel_ned_mps=(0.0, 0.0, 0.0), mission_seq=3,
            landed_state=mav.MAV_LANDED_STATE_IN_AIR,
        )  # fmt: skip
        vehicles[vid] = SimpleNamespace(
            link=SimpleNamespace(rtt_s=0.05, loss_fraction=lambda: 0.0), state=state,
            commands=SimpleNamespace(deciding=False),
        )  # fmt: skip
    config = ChemistryConfig()
    pilot = ChemistryPilot(p, vehicles, records, config, ChemistryLog(config))
    assert pilot._snapshot()["correctable"].all()
    vehicles[vids[1]].commands.deciding = True
    correctable = pilot._snapshot()["correctable"]
    assert not correctable[1] and correctable[0] and correctable[2:].all()
