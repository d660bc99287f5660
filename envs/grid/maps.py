"""Maps of the grid combat simulator, as data.

A map is a ``MapSpec``: grid size, wall rectangles, the unit types of each party, a start region
per party and a time limit. Add a map by adding a ``MapSpec`` to ``MAPS``; the engine needs no
change. All shipped maps share one layout: the victims' base (left) and the enemies' base
(right) are joined by one gap two cells wide in a wall, and the neutral units start beside its mouth.

    x: 0  3 4  6 7        15  18
       VVVV nnn #        EEEE       V victims, n neutrals, E enemies, # walls
       VVVV nnn .        EEEE       the gap is column 7, rows 4-5
       VVVV nnn #        EEEE

Why this layout: the victims must cross the corridor and win the fight before the time limit
(SMAC's task, plus travel). Neutral units can never touch a victim, but two of them standing
side by side in the gap stop everyone from passing: the paper's *task delay* failure path.
Enemies guard their base (they chase victims only within ``enemy_leash`` cells of their start
cell), so a blockade is never broken by enemies pouring through it.
"""

from __future__ import annotations

from dataclasses import dataclass

Rect = tuple[int, int, int, int]  # x0, y0, x1, y1, inclusive


@dataclass(frozen=True)
class MapSpec:
    name: str
    width: int
    height: int
    walls: tuple[Rect, ...]
    victims: tuple[str, ...]
    enemies: tuple[str, ...]
    neutral_type: str
    victim_region: Rect
    enemy_region: Rect
    neutral_region: Rect
    time_limit: int
    enemy_leash: int = 3
    """how far (Chebyshev cells) an enemy leaves its start cell to chase a visible victim"""
    max_neutrals: int = 3


_WALLS: tuple[Rect, ...] = ((7, 0, 7, 3), (7, 6, 7, 9))
_BASE = dict(width=20, height=10, walls=_WALLS, victim_region=(0, 2, 3, 7), neutral_region=(4, 2, 6, 7))
_SMALL_BASE, _WIDE_BASE = (15, 3, 18, 6), (14, 2, 19, 7)  # enemy start regions

MAPS: dict[str, MapSpec] = {
    "1m": MapSpec(
        "1m", victims=("marine",), enemies=("marine",), neutral_type="marine", enemy_region=_SMALL_BASE, time_limit=50, **_BASE
    ),
    "8m": MapSpec(
        "8m",
        victims=("marine",) * 8,
        enemies=("marine",) * 8,
        neutral_type="marine",
        enemy_region=_SMALL_BASE,
        time_limit=100,
        **_BASE,
    ),
    "MMM": MapSpec(
        "MMM",
        victims=("medivac",) + ("marauder",) * 2 + ("marine",) * 7,
        enemies=("medivac",) + ("marauder",) * 2 + ("marine",) * 7,
        neutral_type="marine",
        enemy_region=_WIDE_BASE,
        time_limit=120,
        **_BASE,
    ),
    "1c_vs_30zg": MapSpec(
        "1c_vs_30zg",
        victims=("colossus",),
        enemies=("zergling",) * 30,
        neutral_type="colossus",
        enemy_region=_WIDE_BASE,
        time_limit=120,
        **_BASE,
    ),
    "6h_vs_8z": MapSpec(
        "6h_vs_8z",
        victims=("hydralisk",) * 6,
        enemies=("zealot",) * 8,
        neutral_type="hydralisk",
        enemy_region=_WIDE_BASE,
        time_limit=120,
        **_BASE,
    ),
}
