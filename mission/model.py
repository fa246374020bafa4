"""Value objects a plan is made of: routes, per-vehicle plans, subregions, coverage metrics.

All geometry here is in the area's local frame: east/north metres (ENU, ``_en``) around the
origin of ``Area.frame``; conversion to WGS84 lon/lat happens only at the edges (export).
Times are seconds from launch, lengths metres, speeds m/s, energy joules.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from shapely.geometry import LineString, MultiPolygon, Polygon

from mission.area import Area
from mission.recipes import Fleet, VehicleSpec

__all__ = [
    "CoverageReport",
    "LegKind",
    "Plan",
    "Route",
    "Subregion",
    "TourReport",
    "VehiclePlan",
]


class LegKind(StrEnum):
    """What a route segment is for."""

    TRANSIT = "transit"
    """Flight between work (home → area, region → region, around no-fly zones); camera off."""
    LANE = "lane"
    """A boustrophedon scan line; camera on."""
    CONNECTOR = "connector"
    """The short turn-over between two lanes; camera on only where it covers a lane-end wedge."""


@dataclass(frozen=True, eq=False)
class Route:
    """A vehicle's horizontal path at mission altitude, local ENU metres, launch to return.

    The first point is the vehicle's launch point (above home, after the climb) and the last is
    back above it: the first segments are the transit to its work, the last ones the return
    transit (routed around no-fly zones, so the autopilot's straight-line RTL is safe).

    ``points_en`` has shape (N, 2); segment ``i`` joins point ``i`` to point ``i + 1`` and has
    kind ``kinds[i]`` and ``scanning[i]`` (True when its footprint counts as scanned).
    ``strip_index[i]`` numbers the lane piece the segment works on, in flight order (-1 for
    transits). ``t_start_s[i]`` is the predicted time the segment starts (seconds from launch,
    climb included) and ``t_end_s[i]`` when it ends.
    """

    points_en: np.ndarray
    kinds: tuple[LegKind, ...]
    scanning: np.ndarray
    strip_index: np.ndarray
    t_start_s: np.ndarray
    t_end_s: np.ndarray
    speeds_mps: np.ndarray | None = None
    """Commanded cruise speed per segment (m/s): scan speed on lanes and connectors, the
    vehicle's maximum speed on transits. None: the scan speed everywhere."""

    @property
    def segment_count(self) -> int:
        return len(self.kinds)

    def segment_speeds(self, scan_speed_mps: float) -> np.ndarray:
        """Cruise speed of every segment (m/s)."""
        if self.speeds_mps is None:
            return np.full(self.segment_count, float(scan_speed_mps))
        return np.asarray(self.speeds_mps, dtype=float)

    @property
    def scan_end_s(self) -> float:
        """Seconds from the route's start until its last scanning segment ends (0: none)."""
        scanning = np.flatnonzero(self.scanning)
        return float(self.t_end_s[scanning[-1]]) if len(scanning) else 0.0

    @property
    def length_m(self) -> float:
        """Total horizontal path length, metres."""
        if len(self.points_en) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.points_en, axis=0), axis=1).sum())

    def line(self) -> LineString:
        """The whole route as a LineString (ENU metres)."""
        return LineString(self.points_en)


@dataclass(frozen=True, eq=False)
class VehiclePlan:
    """One vehicle's share of the plan.

    ``strips`` are the polygons it sweeps, in the order it flies them (ENU metres).
    ``scan_end_s`` is when its last scanning segment ends (seconds from launch, climb
    included); ``return_s`` is the extra time to fly back to home and land.
    ``energy_j`` is the predicted propulsion energy for the whole flight including return.
    """

    vehicle: VehicleSpec
    route: Route
    strips: tuple[Polygon, ...]
    area_m2: float
    scan_end_s: float
    return_s: float
    energy_j: float

    @property
    def path_length_m(self) -> float:
        return self.route.length_m


@dataclass(frozen=True, eq=False)
class Subregion:
    """A piece of the partition of the scan zone P. ``order`` is its rank in the visit order
    (0 = first visited); ``id`` is stable and independent of the order."""

    id: int
    order: int
    polygon_en: Polygon | MultiPolygon

    @property
    def area_m2(self) -> float:
        return float(self.polygon_en.area)


@dataclass(frozen=True)
class TourReport:
    """Visit order of the subregions: greedy nearest neighbour from the entry point and the
    2-opt improvement of it (closed tour entry → regions → entry, metres between centroids)."""

    greedy_order: tuple[int, ...]
    greedy_length_m: float
    improved_order: tuple[int, ...]
    improved_length_m: float


@dataclass(frozen=True, eq=False)
class CoverageReport:
    """Rasterised evaluation of a plan over P.

    The grid has square cells of ``cell_m`` metres; cell (row r, col c) has its centre at
    ``(x0_m + (c + 0.5) * cell_m, y0_m + (r + 0.5) * cell_m)`` in ENU metres. ``inside`` marks
    the cells whose centre lies in P; ``pass_count`` counts scanning passes per cell (0 outside
    P); ``first_seen_s`` is the earliest time a cell is scanned (inf where never).
    """

    cell_m: float
    x0_m: float
    y0_m: float
    inside: np.ndarray
    pass_count: np.ndarray
    first_seen_s: np.ndarray
    coverage: float
    """Fraction of P's cells scanned at least once."""
    overlap: float
    """Fraction of P's cells scanned by two or more passes."""
    gap_area_m2: float
    """Area of P never scanned, m²."""
    target_coverage: float
    time_to_target_s: float
    """Time from launch until ``target_coverage`` of P is scanned (inf if never reached)."""
    time_to_full_s: float
    """Time from launch until the plan's final coverage is reached."""


@dataclass(frozen=True, eq=False)
class Plan:
    """The planner's output: partition, visit order, per-vehicle routes and predictions.

    ``predicted_mission_time_s`` is the paper's scanning time: launch until the target coverage
    is reached. ``lower_bound_time_s`` is the physical limit (see ``mission.timing``);
    ``efficiency`` = lower bound / predicted mission time. ``alternatives`` maps every strategy
    that was evaluated to its predicted mission time (the chosen one included).
    """

    area: Area
    fleet: Fleet
    strategy: str
    subregions: tuple[Subregion, ...]
    tour: TourReport | None
    vehicles: tuple[VehiclePlan, ...]
    coverage: CoverageReport
    predicted_mission_time_s: float
    lower_bound_time_s: float
    alternatives: dict[str, float] = field(default_factory=dict)
    planning_time_s: float = 0.0
    sidelap: float = 0.0
    """Fraction of scan width shared by neighbouring lanes that the plan used."""
    notes: tuple[str, ...] = ()
    subregion_finish_s: tuple[dict[int, float], ...] = ()
    """Per vehicle (fleet order): subregion id → predicted time its last lane there ends."""

    @property
    def efficiency(self) -> float:
        if not np.isfinite(self.predicted_mission_time_s) or self.predicted_mission_time_s <= 0:
            return 0.0
        return self.lower_bound_time_s / self.predicted_mission_time_s

    @property
    def scan_complete_s(self) -> float:
        """When the slowest vehicle finishes its last scanning segment (seconds from launch)."""
        return max((v.scan_end_s for v in self.vehicles), default=0.0)

    @property
    def mission_with_return_s(self) -> float:
        """When the last vehicle is back home (seconds from launch)."""
        return max((v.scan_end_s + v.return_s for v in self.vehicles), default=0.0)
