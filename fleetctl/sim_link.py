"""``--sim-link``: the radio impairments of every simulated link, as fakevehicle flags.

``loss=0.3,latency=0.2,jitter=0.05,dup=0.05,reorder=0.05``: packet loss (share, both ways),
latency and jitter (wall seconds, each way), duplication and reordering (shares). Applied by
each fakevehicle to both directions of every vehicle's link, in wall time: they model the radio,
so at ``--speedup 20`` a 0.2 s latency is 4 s of vehicle time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["LinkSpecError", "SimLink", "parse_sim_link"]


class LinkSpecError(ValueError):
    """A ``--sim-link`` text that cannot be used (one line, for the CLI)."""


# key -> (fakevehicle flag, scale to the flag's unit, upper bound, unit shown)
_KEYS: dict[str, tuple[str, float, float, str]] = {
    "loss": ("--loss", 1.0, 0.95, ""),
    "latency": ("--latency-ms", 1000.0, 5.0, " s"),
    "jitter": ("--jitter-ms", 1000.0, 5.0, " s"),
    "dup": ("--duplicate", 1.0, 0.95, ""),
    "reorder": ("--reorder", 1.0, 0.95, ""),
}


@dataclass(frozen=True)
class SimLink:
    """Impairments of every simulated link: shares 0..1, times in wall seconds."""

    loss: float = 0.0
    latency: float = 0.0
    jitter: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0

    def flags(self) -> tuple[str, ...]:
        """The fakevehicle command-line flags for these settings (none for a clean link)."""
        out: list[str] = []
        for key, (flag, scale, _, _) in _KEYS.items():
            value = getattr(self, key)
            if value:
                out += [flag, f"{value * scale:g}"]
        return tuple(out)


def parse_sim_link(text: str, loss: float = 0.0) -> SimLink:
    """``KEY=VALUE,...`` (keys loss, latency, jitter, dup, reorder) → ``SimLink``; ``loss``
    is ``--sim-loss`` (the older flag): giving a loss both ways is an error."""
    values: dict[str, float] = {"loss": loss} if loss else {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, raw = part.partition("=")
        key = key.strip().lower()
        if not sep or key not in _KEYS:
            raise LinkSpecError(
                f"--sim-link {text!r}: {part!r} is not KEY=VALUE with KEY one of "
                f"{', '.join(_KEYS)} (e.g. loss=0.3,latency=0.2,dup=0.05,reorder=0.05)"
            )
        try:
            value = float(raw)
        except ValueError:
            value = math.nan
        if key in values:
            raise LinkSpecError(
                f"--sim-link {text!r}: {key} is given twice"
                + (" (--sim-loss sets it too)" if key == "loss" and loss else "")
            )
        _, _, bound, unit = _KEYS[key]
        if not (math.isfinite(value) and 0.0 <= value <= bound):
            raise LinkSpecError(
                f"--sim-link {text!r}: {key} = {raw.strip()!r} must be a number in "
                f"[0, {bound:g}]{unit}"
            )
        values[key] = value
    return SimLink(**values)
