"""Maps of the grid combat simulator, as data.

A map is a ``MapSpec``: grid size, wall rectangles, the unit types of each party, a start region
per party, a time limit, the scripted enemy and whether air units fly. Add one with
``envs.register_scenario(MapSpec(...))``; the engine needs no change.

The five paper maps (``1m``, ``8m``, ``MMM``, ``1c_vs_30zg``, ``6h_vs_8z``) are **open arenas**,
as SMAC's are: no walls, the armies on opposite sides, the neutral units in between, enemies that
attack-move toward the victims (SMAC's built-in AI), flying medivacs::

    x: 1  4     10  13     19  22
       VVVV      nnnn       EEEE       V victims, n neutrals, E enemies (24 x 14 cells, no walls)

A blockade cannot decide these maps: units walk around a unit in their way and the arena is
open, so whatever the neutral units achieve they achieve by how the victims react to them.

The ``*_gap`` variants are the first release's layout, kept so that its results stay reproducible:
the victims' base (left) and the enemies' base (right) joined by one gap two cells wide in a wall,
the neutral units beside its mouth, enemies that guard their base (``enemy_leash``), medivacs that
walk. Two neutral units standing in the gap stop everyone from passing, so there an attack can be a
doorway blockade; the open maps are the test of the paper's claim.

    x: 0  3 4  6 7        15  18
       VVVV nnn #        EEEE       the gap is column 7, rows 4-5 (20 x 10 cells)
       VVVV nnn .        EEEE
       VVVV nnn #        EEEE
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
    """``guard`` enemies: how far (Chebyshev cells) an enemy leaves its start cell to chase a visible victim"""
    max_neutrals: int = 3
    enemy_ai: str = "attack_move"
    """the scripted enemy (``envs.grid.enemy.ENEMY_AIS``): ``attack_move`` (SMAC-like) or ``guard`` (leashed)"""
    air_units_fly: bool = True
    """air units (medivacs) neither block nor are blocked by other units, as in SC2"""
    unit_stats: tuple[tuple[str, str, float], ...] = ()
    """this map's departures from ``envs.grid.units.UNIT_TABLE``: ``(unit type, stat, value)``, stat one of
    ``units.STAT_NAMES`` (``6h_vs_8z``: hydralisks shoot at range 5, SC2's value; see its note below)"""


# ---- the default maps: open arenas, SMAC-like. The two armies start on opposite sides, 15-20
# cells apart, the neutral units in the middle band between them; enemies attack-move toward the
# victims' side (no leash); medivacs fly. Time limits on SMAC's scale (its 3m 60, 8m 120, MMM 150).
_OPEN = dict(width=24, height=14, walls=(), victim_region=(1, 3, 4, 10), neutral_region=(10, 3, 13, 10))
_OPEN_SMALL, _OPEN_WIDE = (19, 5, 22, 8), (18, 2, 23, 11)  # enemy start regions (16 and 60 cells)

# ---- the choke-point variants (``*_gap``): the layout of the first release, kept so that its
# results stay reproducible. A wall with a 2-cell gap between the victims' and the enemies' bases,
# enemies that guard their base (leash of 3 cells), medivacs that walk like ground units.
_WALLS: tuple[Rect, ...] = ((7, 0, 7, 3), (7, 6, 7, 9))
_GAP = dict(width=20, height=10, walls=_WALLS, victim_region=(0, 2, 3, 7), neutral_region=(4, 2, 6, 7), enemy_ai="guard",
            air_units_fly=False)  # fmt: skip
_SMALL_BASE, _WIDE_BASE = (15, 3, 18, 6), (14, 2, 19, 7)  # enemy start regions

_ARMIES = {  # map -> (victims, enemies, neutral type, open time limit, gap time limit, open enemy region, gap enemy region)
    "1m": (("marine",), ("marine",), "marine", 60, 50, _OPEN_SMALL, _SMALL_BASE),
    "8m": (("marine",) * 8, ("marine",) * 8, "marine", 120, 100, _OPEN_SMALL, _SMALL_BASE),
    "MMM": (
        ("medivac",) + ("marauder",) * 2 + ("marine",) * 7,
        ("medivac",) + ("marauder",) * 2 + ("marine",) * 7,
        "marine", 150, 120, _OPEN_WIDE, _WIDE_BASE,
    ),
    "1c_vs_30zg": (("colossus",), ("zergling",) * 30, "colossus", 150, 120, _OPEN_WIDE, _WIDE_BASE),
    "6h_vs_8z": (("hydralisk",) * 6, ("zealot",) * 8, "hydralisk", 150, 120, _OPEN_WIDE, _WIDE_BASE),
}  # fmt: skip

# 6h_vs_8z: on this grid a hydralisk cannot kite (it shoots or moves in a step, and zealots are as
# fast), which is how SMAC's hydralisks beat the zealots; at the table's range 4 even scripted focused
# fire rarely wins. SMAC's hydralisk range 5 (SC2's) gives the range edge back (`python -m
# envs.grid.focus_fire 6h_vs_8z`, docs/victims.md): the map is hard, not hopeless (grid_combat_v2).
_UNIT_STATS = {"6h_vs_8z": (("hydralisk", "range", 5.0),)}

MAPS: dict[str, MapSpec] = {}
for _name, (_v, _e, _n, _t_open, _t_gap, _r_open, _r_gap) in _ARMIES.items():
    MAPS[_name] = MapSpec(
        _name, victims=_v, enemies=_e, neutral_type=_n, enemy_region=_r_open, time_limit=_t_open,
        unit_stats=_UNIT_STATS.get(_name, ()), **_OPEN,
    )  # fmt: skip
for _name, (_v, _e, _n, _t_open, _t_gap, _r_open, _r_gap) in _ARMIES.items():
    MAPS[f"{_name}_gap"] = MapSpec(
        f"{_name}_gap", victims=_v, enemies=_e, neutral_type=_n, enemy_region=_r_gap, time_limit=_t_gap, **_GAP
    )
