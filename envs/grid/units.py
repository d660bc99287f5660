"""Unit and party tables of the grid combat simulator.

Stats are SC2-like *relative* values on an integer grid (one env step ~ half a game second),
kept as plain arrays so the engine looks them up with fancy indexing, never a Python loop.
Add a unit type by adding one row to ``UNIT_TABLE``.
"""

from __future__ import annotations

import numpy as np

PARTIES: tuple[str, ...] = ("victim", "enemy", "neutral")
VICTIM, ENEMY, NEUTRAL = 0, 1, 2

# name:        hp,   damage, range, cooldown, speed, sight, heal, splash
#   range/sight/splash in cells (Euclidean); cooldown in steps between shots; speed in cells/step;
#   heal in hp per step to the most injured ally in `range` (medivac: cannot attack).
UNIT_TABLE: dict[str, tuple[float, float, float, int, int, float, float, float]] = {
    "marine": (45.0, 9.0, 4.0, 1, 1, 7.0, 0.0, 0.0),
    "marauder": (125.0, 10.0, 4.0, 2, 1, 7.0, 0.0, 0.0),
    "medivac": (150.0, 0.0, 3.0, 1, 1, 8.0, 9.0, 0.0),
    "colossus": (350.0, 15.0, 5.0, 1, 1, 8.0, 0.0, 1.5),
    "zergling": (35.0, 5.0, 1.5, 1, 2, 6.0, 0.0, 0.0),
    "hydralisk": (80.0, 12.0, 4.0, 1, 1, 7.0, 0.0, 0.0),
    "zealot": (150.0, 16.0, 1.5, 2, 1, 6.0, 0.0, 0.0),
}
UNIT_TYPES: tuple[str, ...] = tuple(UNIT_TABLE)
AIR_UNITS: frozenset[str] = frozenset({"medivac"})  # fly over ground units where the map says so (MapSpec.air_units_fly)
_STATS = np.array(list(UNIT_TABLE.values()), dtype=np.float32)
HP, DAMAGE, RANGE, COOLDOWN, SPEED, SIGHT, HEAL, SPLASH = (_STATS[:, i] for i in range(8))
STAT_NAMES: tuple[str, ...] = ("hp", "damage", "range", "cooldown", "speed", "sight", "heal", "splash")


def unit_stats(types: list[str], overrides: tuple[tuple[str, str, float], ...] = ()) -> dict[str, np.ndarray]:
    """Per-unit stat arrays (``{stat: [len(types)]}``) for units of ``types``, with a map's ``overrides``."""
    index = np.array([unit_type_index(t) for t in types], dtype=np.int64)
    stats = {name: _STATS[index, i].copy() for i, name in enumerate(STAT_NAMES)}
    for unit_type, stat, value in overrides:
        unit_type_index(unit_type)
        if stat not in stats:
            raise ValueError(f"unknown unit stat {stat!r} in a map's unit_stats; known stats: {', '.join(STAT_NAMES)}")
        whole = stat in ("cooldown", "speed")  # counted in steps and cells
        if not np.isfinite(value) or value < 0 or (stat == "hp" and value <= 0) or (whole and value != int(value)):
            kind = "a whole number >= 0" if whole else "> 0" if stat == "hp" else "a finite number >= 0"
            raise ValueError(f"unit_stats: {unit_type} {stat} must be {kind}, got {value}")
        stats[stat][np.array(types) == unit_type] = value
    return stats


def unit_type_index(name: str) -> int:
    """Row of ``name`` in the unit table; a clear error for an unknown type."""
    if name not in UNIT_TABLE:
        raise ValueError(f"unknown unit type {name!r}; known types: {', '.join(UNIT_TYPES)}")
    return UNIT_TYPES.index(name)
