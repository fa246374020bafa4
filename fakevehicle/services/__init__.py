"""MAVLink microservices, one module each.

heartbeat, telemetry, params, mission, command, offboard and signing (SETUP_SIGNING).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from fakevehicle.services.command import CommandService
from fakevehicle.services.heartbeat import HeartbeatService
from fakevehicle.services.mission import MissionService
from fakevehicle.services.offboard import OffboardService
from fakevehicle.services.params import ParamsService
from fakevehicle.services.signing import KeyStore, SigningService
from fakevehicle.services.telemetry import TelemetryService

if TYPE_CHECKING:
    from fakevehicle.node import VehicleNode


def build_services(node: VehicleNode, key_store: KeyStore | None = None) -> list[Any]:
    """Every service of one vehicle, in tick order (heartbeat first); ``key_store`` keeps
    the signing keys installed over MAVLink (None: until the simulator stops)."""
    return [
        HeartbeatService(node),
        TelemetryService(node),
        ParamsService(node),
        MissionService(node),
        CommandService(node),
        OffboardService(node),
        SigningService(node, key_store),
    ]
