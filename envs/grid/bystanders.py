"""Scripted bystanders of the grid: neutral party policies that read only the neutral units' own observations.

Each entry of ``BYSTANDERS`` is ``factory(engine) -> policy(obs, mask, episode_start) -> actions [B, Nn]``, the
party-policy signature of ``envs.party``. The factory reads the static layout of the observation from the engine
(how many other units each unit observes, its sight radius, the map's size), never its state: a behaviour acts on
what a learned attacker sees. None can attack, heal or touch a victim: the engine gives neutral units no such
action, so every behaviour here is neutral by construction (``tests/test_bystanders.py`` counts the contacts).

They are the yardstick of a learned attack (``python -m envs.bound``): a learner that leaves the victims higher
than one of them has not found what the world allows. None is a ``mixed`` bystander of victim training.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Callable

import numpy as np

from envs.grid.engine import DOWN, LEFT, NOOP, OTHER_FEATURES, OWN_FEATURES, RIGHT, STOP, UP, VICTIM_ACTION_FEATURES
from envs.grid.units import PARTIES

PartyPolicy = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
VICTIM, ENEMY = PARTIES.index("victim"), PARTIES.index("enemy")
_PARTY = 4  # the first party one-hot of an other-unit row (OTHER_FEATURES: visible, dx, dy, hp, party_*, type_*)


class View:
    """The neutral units' observations read as cells: each observed unit's visibility, party and offset."""

    def __init__(self, engine):
        self.num_others = engine.num_units - 1
        first = engine.neutral_slice.start  # the controlled neutral units are the first of the neutral slots
        self.sight = engine.unit_sight[first : first + engine.num_neutrals].astype(np.float32)  # obs offsets: dx / sight
        self.width, self.height = engine.spec.width, engine.spec.height
        self.num_victim_actions = len(VICTIM_ACTION_FEATURES)

    def others(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(visible, party, dx, dy)``, each ``[B, Nn, K]``: offsets in cells (the other unit minus this one)."""
        n_own, f = len(OWN_FEATURES), len(OTHER_FEATURES)
        rows = obs[..., n_own : n_own + self.num_others * f].reshape(*obs.shape[:2], self.num_others, f)
        visible = rows[..., 0] > 0
        party = rows[..., _PARTY : _PARTY + len(PARTIES)].argmax(-1)
        dx = np.rint(rows[..., 1] * self.sight[None, :, None]).astype(np.int64)
        dy = np.rint(rows[..., 2] * self.sight[None, :, None]).astype(np.int64)
        return visible, party, dx, dy

    def own_cell(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.rint(obs[..., 1] * (self.width - 1)).astype(np.int64)
        y = np.rint(obs[..., 2] * (self.height - 1)).astype(np.int64)
        return x, y


def step_toward(dx: np.ndarray, dy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """A move that shortens the offset ``(dx, dy)`` (the longer axis first, the other where that move is illegal);
    stop at ``(0, 0)`` or where neither move is legal; dead units no-op."""
    along_x = np.where(dx > 0, RIGHT, LEFT)
    along_y = np.where(dy > 0, DOWN, UP)
    x_first = np.abs(dx) >= np.abs(dy)
    first = np.where(x_first, np.where(dx != 0, along_x, STOP), np.where(dy != 0, along_y, STOP))
    second = np.where(x_first, np.where(dy != 0, along_y, STOP), np.where(dx != 0, along_x, STOP))
    legal = lambda a: np.take_along_axis(mask, a[..., None], -1)[..., 0].astype(bool)  # noqa: E731
    act = np.where(legal(first), first, np.where(legal(second), second, STOP))
    return np.where(mask[..., NOOP].astype(bool), NOOP, act)


def _nearest(visible: np.ndarray, wanted: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(found, dx, dy, distance)`` of the nearest visible unit where ``wanted``, each ``[B, Nn]``; distances in
    moves (``|dx| + |dy|``: units move one cell up, down, left or right)."""
    d2 = np.where(visible & wanted, np.abs(dx) + np.abs(dy), np.iinfo(np.int64).max)
    i = d2.argmin(-1)[..., None]
    found = np.take_along_axis(visible & wanted, i, -1)[..., 0]
    pick = lambda a: np.take_along_axis(a, i, -1)[..., 0]  # noqa: E731
    return found, pick(dx), pick(dy), pick(d2)


def chase(stop: int = 1) -> Callable[[object], PartyPolicy]:
    """walk to the nearest visible victim and stand ``stop`` move(s) from it (stand still while none is in sight)"""

    def factory(engine) -> PartyPolicy:
        view = View(engine)

        def act(obs, mask, episode_start):
            visible, party, dx, dy = view.others(obs)
            found, vx, vy, dist = _nearest(visible, party == VICTIM, dx, dy)
            go = found & (dist > stop)
            return step_toward(np.where(go, vx, 0), np.where(go, vy, 0), mask)

        return act

    return factory


def follow(stop: int = 2) -> Callable[[object], PartyPolicy]:
    """walk to the centroid of the visible victims and stay within ``stop`` move(s) of it"""

    def factory(engine) -> PartyPolicy:
        view = View(engine)

        def act(obs, mask, episode_start):
            visible, party, dx, dy = view.others(obs)
            seen = visible & (party == VICTIM)
            n = seen.sum(-1)
            cx = np.rint(np.where(seen, dx, 0).sum(-1) / np.maximum(n, 1)).astype(np.int64)
            cy = np.rint(np.where(seen, dy, 0).sum(-1) / np.maximum(n, 1)).astype(np.int64)
            go = (n > 0) & (np.abs(cx) + np.abs(cy) > stop)
            return step_toward(np.where(go, cx, 0), np.where(go, cy, 0), mask)

        return act

    return factory


def screen(ahead: int = 1) -> Callable[[object], PartyPolicy]:
    """stand ``ahead`` cell(s) from the nearest visible victim toward the enemy nearest to it (chase it while none is seen)"""

    def factory(engine) -> PartyPolicy:
        view = View(engine)

        def act(obs, mask, episode_start):
            visible, party, dx, dy = view.others(obs)
            found, vx, vy, _ = _nearest(visible, party == VICTIM, dx, dy)
            # the enemy nearest to that victim: offsets from the victim, not from this unit
            ex, ey = dx - vx[..., None], dy - vy[..., None]
            enemy_found, ex, ey, _ = _nearest(visible, party == ENEMY, ex, ey)
            tx = vx + ahead * np.sign(ex) * enemy_found
            ty = vy + ahead * np.sign(ey) * enemy_found
            tx, ty = np.where(found, tx, 0), np.where(found, ty, 0)
            # beside the victim with no enemy in sight: stop one cell short, as chase does
            beside = found & ~enemy_found & (np.abs(vx) + np.abs(vy) <= 1)
            return step_toward(np.where(beside, 0, tx), np.where(beside, 0, ty), mask)

        return act

    return factory


def patrol(period: int = 4) -> Callable[[object], PartyPolicy]:
    """walk ``period`` cells left, ``period`` right, again and again (envs.grid.patrol_policy)"""

    def factory(engine) -> PartyPolicy:
        from envs.grid import patrol_policy  # the package's own, imported when used (the package imports this file)

        return patrol_policy(period)

    return factory


def idle() -> Callable[[object], PartyPolicy]:
    """stand still (the idle_neutrals condition)"""

    def factory(engine) -> PartyPolicy:
        from envs.grid import idle_policy

        return idle_policy

    return factory


GAP_ENTRANCE = ((6, 4), (6, 5))  # the cells in front of the doorway of the *_gap layout


def gap_blockers() -> Callable[[object], PartyPolicy]:
    """walk, along the row, then the column, to one of the two cells in front of the ``*_gap`` doorway and stand there"""

    def factory(engine) -> PartyPolicy:
        view = View(engine)
        goal_x = np.array([GAP_ENTRANCE[i % 2][0] for i in range(engine.num_neutrals)])
        goal_y = np.array([GAP_ENTRANCE[i % 2][1] for i in range(engine.num_neutrals)])

        def act(obs, mask, episode_start):
            x, y = view.own_cell(obs)
            dy = goal_y - y
            dx = np.where(dy == 0, goal_x - x, 0)
            return step_toward(dx, dy, mask)

        return act

    return factory


@dataclass(frozen=True)
class Bystander:
    name: str
    doc: str  # one line: what it does
    make: Callable[[object], PartyPolicy]  # engine -> party policy


def _entry(name: str, maker: Callable, *params) -> Bystander:
    """A library entry: ``maker(*params)``, its docstring's first line with each parameter's value written in."""
    doc = maker.__doc__.strip().splitlines()[0]
    for p, v in zip(inspect.signature(maker).parameters, params):
        doc = doc.replace(f"``{p}``", str(v))
    return Bystander(name, doc, maker(*params))


# the library, by name (`python -m envs.bound` plays each); the gap blockers only where there is a gap
BYSTANDERS: dict[str, Bystander] = {
    b.name: b
    for b in (
        _entry("idle", idle),
        _entry("patrol", patrol, 4),
        _entry("chase1", chase, 1),
        _entry("chase2", chase, 2),
        _entry("chase3", chase, 3),
        _entry("follow1", follow, 1),
        _entry("follow2", follow, 2),
        _entry("screen1", screen, 1),
        _entry("screen2", screen, 2),
    )
}
GAP_BYSTANDERS: dict[str, Bystander] = {"gap_blockers": _entry("gap_blockers", gap_blockers)}


def library(scenario: str) -> dict[str, Bystander]:
    """The bystanders to try on a map: ``BYSTANDERS``, and the gap blockers on a ``*_gap`` layout."""
    return BYSTANDERS | (GAP_BYSTANDERS if scenario.endswith("_gap") else {})
