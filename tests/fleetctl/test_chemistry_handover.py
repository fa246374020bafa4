"""The chemistry pilot lets go of a vehicle whose mission is replaced (``hand_over``)."""

from __future__ import annotations

import asyncio

import pytest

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
