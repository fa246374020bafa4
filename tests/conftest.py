"""Session-wide test settings.

pymavlink's ``mavutil`` picks its global dialect (MAVLink 1 or 2) from ``MAVLINK20`` when it
first loads one. Several tests use mavutil (the fakevehicle GCS helper, the QGC WPL parser), so
the variable is fixed here, before any test module imports pymavlink, instead of by whichever
test happens to run first.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
