"""The mission journal: what ``mission fly`` has done, written as it happens, so that what a
flight has done outlives the orchestrator (a crashed laptop, kill -9) — issue 7's crash-safe
missions; ``read_journal`` gives it back.

One SQLite database in WAL mode, ``journal.sqlite`` in the mission's output directory. A writer
thread owns the connection: the event loop only puts rows on a queue (no blocking call in the
loop), and the thread commits what came at most ``COMMIT_S`` wall seconds later, so that a kill
loses at most that much. WAL keeps every commit whole: a reader, or a resumed run, sees the
journal as of the last commit, never half a row. Tables:

- ``inputs(key, value)``: what the mission was made from (the area's GeoJSON, the fleet's YAML,
  the options as JSON) and anything else a resumed run needs to find again (e.g. the addresses
  of the simulators ``--sim`` started);
- ``missions(vehicle_id, mission_no, first_item_seq, items, route, wall)``: every mission a
  vehicle was given, the plan's first, then each re-plan's: its items as uploaded (JSON
  ``MissionItem`` fields) and its route (ENU metres, predicted seconds, JSON);
- ``samples(vehicle_id, t, lat, lon, alt, seq, mission_no)``: the flown tracks, every
  GLOBAL_POSITION_INT (vehicle seconds, WGS84 degrees, metres above home, the mission seq it
  flew to and which of its missions that was);
- ``events(vehicle_id, wall, text)``: every vehicle event, as in the report;
- ``flags(vehicle_id, state)``: each vehicle's latest flight flags (lost, low battery, recalled,
  failsafe, completed, armed and landed times), JSON, rewritten with each of its events;
- ``records(kind, wall, body)``: the rest, in order, JSON: re-plans (``replan``), operator
  commands (``command``), area changes (``area``), the end (``end``).

Times: ``wall`` is UNIX seconds (time.time) when the row was written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import queue
import sqlite3
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fleetctl.mission_items import MissionItem
from mission.model import LegKind, Route

__all__ = [
    "COMMIT_S",
    "FLAG_FIELDS",
    "JOURNAL_NAME",
    "Journal",
    "JournalContents",
    "JournalError",
    "JournaledMission",
    "flags_of",
    "read_journal",
    "route_from_json",
    "route_to_json",
]

JOURNAL_NAME = "journal.sqlite"
COMMIT_S = 0.2  # wall seconds a written row waits at most for its commit

_SCHEMA = """
CREATE TABLE IF NOT EXISTS inputs (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS missions (
    vehicle_id TEXT NOT NULL, mission_no INTEGER NOT NULL, first_item_seq INTEGER NOT NULL,
    items TEXT NOT NULL, route TEXT NOT NULL, wall REAL NOT NULL,
    PRIMARY KEY (vehicle_id, mission_no));
CREATE TABLE IF NOT EXISTS samples (
    vehicle_id TEXT NOT NULL, t REAL NOT NULL, lat REAL NOT NULL, lon REAL NOT NULL,
    alt REAL NOT NULL, seq INTEGER NOT NULL, mission_no INTEGER NOT NULL);
CREATE INDEX IF NOT EXISTS samples_by_vehicle ON samples (vehicle_id, t);
CREATE TABLE IF NOT EXISTS events (
    vehicle_id TEXT NOT NULL, wall REAL NOT NULL, text TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS flags (vehicle_id TEXT PRIMARY KEY, state TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS records (kind TEXT NOT NULL, wall REAL NOT NULL, body TEXT NOT NULL);
"""

FLAG_FIELDS = (  # the flight flags of a VehicleFlight kept with each of its events
    "lost",
    "low_battery",
    "recalled",
    "failsafe",
    "overran",
    "completed",
    "armed_at_s",
    "landed_at_s",
    "lost_at_s",
    "reappeared_at_s",
    "rejoined_at_s",
    "mission_no",
    "reached",
    "retransmissions",
    "battery_start_pct",
)


class JournalError(Exception):
    """The journal cannot be opened or read (the message names the file and the problem)."""


class Journal:
    """Writes one mission's journal at ``path`` (created, or appended to when it exists: a
    resumed run goes on writing the same journal). Every method only queues its rows and
    returns at once; ``close`` commits what is left and stops the writer thread."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            connection = sqlite3.connect(self.path, check_same_thread=False)
            connection.execute("PRAGMA journal_mode=WAL")
            connection.execute("PRAGMA synchronous=NORMAL")
            connection.executescript(_SCHEMA)
            connection.commit()
        except (OSError, sqlite3.Error) as exc:
            raise JournalError(f"{self.path}: cannot open the mission journal: {exc}") from None
        self._connection = connection
        self._queue: queue.SimpleQueue[tuple[str, tuple[Any, ...]] | None] = queue.SimpleQueue()
        self.rows_written = 0
        self.error: str | None = None  # the first write that failed (the journal stops there)
        self._thread = threading.Thread(target=self._write_loop, name="journal", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------------ writing
    def inputs(self, values: dict[str, str]) -> None:
        """What the mission was made from (key → text); a key written again replaces it."""
        for key, value in values.items():
            self._put("INSERT OR REPLACE INTO inputs VALUES (?, ?)", (key, value))

    def mission(
        self,
        vehicle_id: str,
        mission_no: int,
        items: Sequence[MissionItem],
        route: Route,
        first_item_seq: int,
    ) -> None:
        """``vehicle_id`` was given its ``mission_no``-th mission: ``items`` as uploaded."""
        self._put(
            "INSERT OR REPLACE INTO missions VALUES (?, ?, ?, ?, ?, ?)",
            (
                vehicle_id,
                mission_no,
                first_item_seq,
                json.dumps([_item_to_json(i) for i in items]),
                json.dumps(route_to_json(route)),
                time.time(),
            ),
        )

    def sample(self, vehicle_id: str, row: tuple[float, float, float, float, int, int]) -> None:
        """One track sample: (vehicle s, lat deg, lon deg, alt m, mission seq, mission_no)."""
        self._put("INSERT INTO samples VALUES (?, ?, ?, ?, ?, ?, ?)", (vehicle_id, *row))

    def event(self, vehicle_id: str, text: str, flags: dict[str, Any] | None = None) -> None:
        """A vehicle event; ``flags``: its flight flags now (``flags_of``)."""
        self._put("INSERT INTO events VALUES (?, ?, ?)", (vehicle_id, time.time(), text))
        if flags is not None:
            self._put(
                "INSERT OR REPLACE INTO flags VALUES (?, ?)",
                (vehicle_id, json.dumps(flags, default=_plain)),
            )

    def record(self, kind: str, body: dict[str, Any]) -> None:
        """A re-plan, an operator command, an area change, the end (``kind``), as JSON."""
        self._put(
            "INSERT INTO records VALUES (?, ?, ?)",
            (kind, time.time(), json.dumps(body, default=_plain)),
        )

    def close(self) -> None:
        """Commit everything queued and stop (blocks until the writer is done: call it from
        a thread, e.g. ``asyncio.to_thread``, inside an event loop)."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        with contextlib.suppress(sqlite3.Error):
            self._connection.close()

    def _put(self, sql: str, row: tuple[Any, ...]) -> None:
        if self.error is None:
            self._queue.put((sql, row))

    def _write_loop(self) -> None:
        connection = self._connection
        pending = 0
        deadline = math.inf
        while True:
            timeout = None if pending == 0 else max(deadline - time.monotonic(), 0.0)
            try:
                job = self._queue.get(timeout=timeout)
            except queue.Empty:
                job = ()
            if job:
                sql, row = job
                try:
                    connection.execute(sql, row)
                except sqlite3.Error as exc:
                    self._fail(exc)
                    return
                if pending == 0:
                    deadline = time.monotonic() + COMMIT_S
                pending += 1
            if pending and (job is None or time.monotonic() >= deadline):
                try:
                    connection.commit()
                except sqlite3.Error as exc:
                    self._fail(exc)
                    return
                self.rows_written += pending
                pending = 0
            if job is None:
                return

    def _fail(self, exc: sqlite3.Error) -> None:
        self.error = f"{self.path}: the mission journal could not be written: {exc}"
        with contextlib.suppress(sqlite3.Error):
            self._connection.rollback()


def flags_of(record: Any) -> dict[str, Any]:
    """The flight flags of a ``VehicleFlight`` that the journal keeps (``FLAG_FIELDS``)."""
    return {name: getattr(record, name) for name in FLAG_FIELDS}


# ------------------------------------------------------------------------------ reading
@dataclass(frozen=True)
class JournaledMission:
    """One mission a vehicle was given, as the journal has it."""

    mission_no: int
    first_item_seq: int
    items: tuple[MissionItem, ...]
    route: Route


@dataclass
class JournalContents:
    """A journal as of its last commit."""

    inputs: dict[str, str] = field(default_factory=dict)
    missions: dict[str, list[JournaledMission]] = field(default_factory=dict)
    samples: dict[str, list[tuple[float, float, float, float, int, int]]] = field(
        default_factory=dict
    )
    events: dict[str, list[str]] = field(default_factory=dict)
    flags: dict[str, dict[str, Any]] = field(default_factory=dict)
    records: list[tuple[str, dict[str, Any]]] = field(default_factory=list)

    def records_of(self, kind: str) -> list[dict[str, Any]]:
        return [body for k, body in self.records if k == kind]


def read_journal(path: Path) -> JournalContents:
    """Read the journal at ``path`` (a file, or the output directory holding one); read-only,
    while it may still be written. JournalError if it is missing or not a journal."""
    path = Path(path)
    if path.is_dir():
        path = path / JOURNAL_NAME
    if not path.is_file():
        raise JournalError(
            f"{path}: no mission journal there; give the output directory of a flight"
        )
    try:
        connection = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            return _read(connection)
        finally:
            connection.close()
    except sqlite3.Error as exc:
        raise JournalError(f"{path}: not a readable mission journal ({exc})") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise JournalError(f"{path}: a journal row is malformed ({exc})") from None


def _read(connection: sqlite3.Connection) -> JournalContents:
    out = JournalContents()
    out.inputs = dict(connection.execute("SELECT key, value FROM inputs"))
    for vid, no, first, items, route in connection.execute(
        "SELECT vehicle_id, mission_no, first_item_seq, items, route FROM missions "
        "ORDER BY vehicle_id, mission_no"
    ):
        out.missions.setdefault(vid, []).append(
            JournaledMission(
                mission_no=int(no),
                first_item_seq=int(first),
                items=tuple(_item_from_json(i) for i in json.loads(items)),
                route=route_from_json(json.loads(route)),
            )
        )
    for vid, *row in connection.execute(
        "SELECT vehicle_id, t, lat, lon, alt, seq, mission_no FROM samples ORDER BY rowid"
    ):
        out.samples.setdefault(vid, []).append(
            (float(row[0]), float(row[1]), float(row[2]), float(row[3]), int(row[4]), int(row[5]))
        )
    for vid, text in connection.execute("SELECT vehicle_id, text FROM events ORDER BY rowid"):
        out.events.setdefault(vid, []).append(text)
    for vid, state in connection.execute("SELECT vehicle_id, state FROM flags"):
        out.flags[vid] = json.loads(state)
    out.records = [
        (kind, json.loads(body))
        for kind, body in connection.execute("SELECT kind, body FROM records ORDER BY rowid")
    ]
    return out


# ------------------------------------------------------------------------ conversions
def route_to_json(route: Route) -> dict[str, Any]:
    """A route as JSON-able lists (ENU metres, seconds, m/s)."""
    return {
        "points_en": np.asarray(route.points_en, float).tolist(),
        "kinds": [str(k) for k in route.kinds],
        "scanning": np.asarray(route.scanning, bool).tolist(),
        "strip_index": np.asarray(route.strip_index, int).tolist(),
        "t_start_s": np.asarray(route.t_start_s, float).tolist(),
        "t_end_s": np.asarray(route.t_end_s, float).tolist(),
        "speeds_mps": None
        if route.speeds_mps is None
        else np.asarray(route.speeds_mps, float).tolist(),
    }


def route_from_json(data: dict[str, Any]) -> Route:
    """The route ``route_to_json`` wrote."""
    speeds = data.get("speeds_mps")
    return Route(
        points_en=np.asarray(data["points_en"], float).reshape(-1, 2),
        kinds=tuple(LegKind(k) for k in data["kinds"]),
        scanning=np.asarray(data["scanning"], bool),
        strip_index=np.asarray(data["strip_index"], int),
        t_start_s=np.asarray(data["t_start_s"], float),
        t_end_s=np.asarray(data["t_end_s"], float),
        speeds_mps=None if speeds is None else np.asarray(speeds, float),
    )


def _item_to_json(item: MissionItem) -> list[Any]:
    return list(dataclasses.astuple(item))  # NaN parameters as JSON's NaN (Python reads it)


def _item_from_json(values: Iterable[Any]) -> MissionItem:
    names = [f.name for f in dataclasses.fields(MissionItem)]
    return MissionItem(**dict(zip(names, values, strict=True)))


def _plain(value: Any) -> Any:
    """numpy scalars as Python numbers (``json.dumps`` default)."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON-able")
