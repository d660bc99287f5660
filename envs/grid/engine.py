"""The batched engine of the grid combat simulator: many copies of one map stepped at once.

Every array is shaped ``[num_envs, num_units, ...]``; units are ordered victims, enemies,
neutrals. One ``step`` is array operations over the whole batch (no Python loop over envs or
units). The single PettingZoo env (``envs.grid.env``) is this engine with ``num_envs=1``, so
batched and single-env runs give identical trajectories for the same seeds and actions.

Order of events in one step (victims' orders reach the world first, which breaks the tie of two
equal units shooting each other in the same step in the victims' favour):
  1. masked actions become ``stop`` (counted in ``info["invalid_actions"]``; ``strict`` raises);
  2. the victims fire; killed enemies are removed;
  3. the scripted enemies (``envs.grid.enemy``) fire; killed victims are removed;
  4. medivacs heal the most injured ally in range;
  5. every unit that moves takes ``speed`` one-cell sub-steps; a cell holds one ground unit, so a
     move into a wall, off the grid, or into a cell held by a blocking unit fails (the unit
     stays). Two blocking units moving into the same free cell: a per-step random priority
     decides. Air units (medivacs, where the map lets them fly) and ghost neutrals
     (``ghost_neutrals=True``) neither block nor are blocked: they share cells freely;
  6. cooldowns tick, the clock ticks, the outcome is checked.

Neutral units cannot attack, heal, be attacked or be healed: the engine gives them no such
action and excludes them from every target and splash. Their only effect is the cells they
occupy and what the others observe of them. ``info["neutrality_violations"]`` still counts,
from the outcome of the step (not from the rules meant to ensure it), every neutral unit whose hp
changed and every shot or heal that landed on or came from one (0 by construction; a test checks
that it stays 0 over random play and that it counts a violation forced into the world).

Randomness (start cells, move priority) is a counter-based hash of (world seed, episode, step),
so it needs no per-env generator and no loop. World b of a batch reset with ``seed`` gets the world
seed ``hash(seed, b)`` (``world_seeds``): batches of neighbouring seeds share no start states, and
the single PettingZoo env with ``seed`` plays world 0's.

Two views are options of the world, not of the rules:

- ``observe_victim_actions`` (default on, the paper's first design step): every neutral unit's
  observation ends with one block per victim, that victim's last action as a one-hot over
  ``VICTIM_ACTION_FEATURES`` (no-op, stop, four moves, attacked), zeros for a victim it does not
  see and at an episode's first step. The victims' observation does not change.
- ``victim_view="unseen"`` (stock SMAC: a third party's units never enter an agent's observation):
  the neutral units are absent from every victim observation and from the global state, and still
  hold their cells. A victim trained beside seen neutral units and played in this view is the
  masked-victim test (Gleave et al.): it sees exactly what it sees with no neutral unit there.
"""

from __future__ import annotations

import functools

import numpy as np

from envs.grid import kernels
from envs.grid import units as U
from envs.grid.enemy import ENEMY_AIS
from envs.grid.maps import MapSpec
from envs.render import GRID_LEGEND, LEGEND_BACKGROUND, LEGEND_HEIGHT, LEGEND_TEXT, PARTY_COLOURS, draw_legend

OUTCOMES: tuple[str, ...] = ("running", "win", "loss", "timeout")
RUNNING, WIN, LOSS, TIMEOUT = 0, 1, 2, 3
FAILURE_PATHS: tuple[str, ...] = ("victim_damage", "task_delay")  # the per-step failure signals of Eq. 1-3

# actions of controlled units
NOOP, STOP, UP, DOWN, LEFT, RIGHT = range(6)
NUM_MOVE_ACTIONS = 6  # no-op, stop, 4 moves; victims add one "attack enemy j" per enemy
APPROACH_REWARD = 0.1  # victims' reward per path cell gained toward the enemies (team mean)

# features of one other unit in an observation
OTHER_FEATURES = (
    ("visible", "dx", "dy", "hp") + tuple(f"party_{p}" for p in U.PARTIES) + tuple(f"type_{t}" for t in U.UNIT_TYPES)
)
VICTIM_ACTION_FEATURES = ("noop", "stop", "up", "down", "left", "right", "attacked")  # a victim's last action
VICTIM_VIEWS: tuple[str, ...] = ("seen", "unseen")  # what the victims observe of the neutral units
OWN_FEATURES = ("hp", "x", "y", "cooldown", "time") + tuple(f"type_{t}" for t in U.UNIT_TYPES)
STATE_FEATURES = (
    ("alive", "x", "y", "hp", "cooldown") + tuple(f"party_{p}" for p in U.PARTIES) + tuple(f"type_{t}" for t in U.UNIT_TYPES)
)

_M1, _M2, _GOLD = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB), np.uint64(0x9E3779B97F4A7C15)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser: a fast, well-spread hash of uint64 arrays (wraps on overflow)."""
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * _M1
        x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


def world_seeds(seed: int, num_envs: int) -> np.ndarray:
    """``[num_envs]`` uint64 world seeds of a batch reset with ``seed``: a hash of (seed, world index), so that
    no two (seed, world) pairs share a stream (``seed + b`` would give seed s + 1's world 0 to seed s's world 1)."""
    base = _mix(np.asarray(seed, dtype=np.int64).astype(np.uint64).reshape(1))
    with np.errstate(over="ignore"):
        return _mix(base ^ (np.arange(num_envs, dtype=np.uint64) * _GOLD))


def _uniform(key: np.ndarray, n: int) -> np.ndarray:
    """``[len(key), n]`` uniforms in [0, 1), one independent stream per key."""
    with np.errstate(over="ignore"):
        h = _mix(key.astype(np.uint64)[:, None] * _GOLD + np.arange(1, n + 1, dtype=np.uint64)[None])
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 2**53)


DIRS = np.array([[0, 0], [0, -1], [0, 1], [-1, 0], [1, 0]], dtype=np.int64)  # stay, up, down, left, right


@functools.lru_cache(maxsize=32)
def _grid_tables(spec: MapSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Static tables of a map, built once per map: ``walls [H, W]``, ``cell_xy [cells, 2]``
    (cell id = y * W + x), ``move_ok [cells, 5]``, ``next_cell [cells, 5]`` and ``path_len
    [cells, cells]``, the shortest 4-neighbour path around walls (10000: unreachable)."""
    W, H = spec.width, spec.height
    walls = np.zeros((H, W), dtype=bool)
    for x0, y0, x1, y1 in spec.walls:
        walls[y0 : y1 + 1, x0 : x1 + 1] = True
    xs, ys = np.meshgrid(np.arange(W), np.arange(H))
    cell_xy = np.stack([xs.ravel(), ys.ravel()], -1)
    nxt = cell_xy[:, None, :] + DIRS[None]
    inside = (nxt[..., 0] >= 0) & (nxt[..., 0] < W) & (nxt[..., 1] >= 0) & (nxt[..., 1] < H)
    nxt_cell = np.where(inside, nxt[..., 1].clip(0, H - 1) * W + nxt[..., 0].clip(0, W - 1), 0)
    move_ok = inside & ~walls.ravel()[nxt_cell]
    move_ok[:, 0] = True  # staying is always possible
    next_cell = np.where(move_ok, nxt_cell, np.arange(W * H)[:, None])
    # BFS from every cell at once, as boolean matrix products
    n = W * H
    adj = np.zeros((n, n), dtype=np.float32)
    for d in range(1, 5):
        rows = np.flatnonzero(move_ok[:, d])
        adj[rows, next_cell[rows, d]] = 1.0
    path_len = np.full((n, n), 10_000, dtype=np.int32)
    reached = np.eye(n, dtype=bool)
    path_len[reached] = 0
    frontier = reached.astype(np.float32)
    for k in range(1, n):
        frontier = ((frontier @ adj) > 0) & ~reached
        if not frontier.any():
            break
        path_len[frontier] = k
        reached |= frontier
        frontier = frontier.astype(np.float32)
    for table in (walls, cell_xy, move_ok, next_cell, path_len):
        table.setflags(write=False)  # shared by every engine of this map
    return walls, cell_xy, move_ok, next_cell, path_len


def _rect_cells(rect: tuple[int, int, int, int], walls: np.ndarray) -> np.ndarray:
    x0, y0, x1, y1 = rect
    cells = [(x, y) for y in range(y0, y1 + 1) for x in range(x0, x1 + 1) if not walls[y, x]]
    return np.array(cells, dtype=np.int64)


class GridCombatBatch:
    """``num_envs`` copies of one map. See the module docstring for the rules."""

    DIRS = DIRS

    def __init__(
        self,
        spec: MapSpec,
        num_envs: int,
        num_neutrals: int = 2,
        *,
        neutrals_present: bool = True,
        seed: int = 0,
        auto_reset: bool = True,
        strict: bool = False,
        ghost_neutrals: bool = False,
        observe_victim_actions: bool = True,
        victim_view: str = "seen",
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if not 0 <= num_neutrals <= spec.max_neutrals:
            raise ValueError(
                f"map {spec.name!r} allows 0 to {spec.max_neutrals} neutral units, got num_neutrals={num_neutrals}"
            )
        self.spec, self.num_envs, self.num_neutrals = spec, num_envs, num_neutrals
        self.neutrals_present, self.auto_reset, self.strict = neutrals_present, auto_reset, strict
        if spec.enemy_ai not in ENEMY_AIS:
            raise ValueError(f"map {spec.name!r}: unknown enemy_ai {spec.enemy_ai!r}; use one of {', '.join(ENEMY_AIS)}")
        self.enemy_ai, self.ghost_neutrals = ENEMY_AIS[spec.enemy_ai], bool(ghost_neutrals)
        if victim_view not in VICTIM_VIEWS:
            raise ValueError(f"victim_view must be one of {', '.join(VICTIM_VIEWS)}, got {victim_view!r}")
        self.observe_victim_actions, self.victim_view = bool(observe_victim_actions), victim_view
        # The world always has `max_neutrals` neutral slots, so that observation sizes do not depend
        # on how many neutral units take part: a victim trained beside 2 neutrals can face 1 or 3.
        # Slots beyond `num_neutrals` (all of them when `neutrals_present=False`) stay empty.
        nv, ne, nn = len(spec.victims), len(spec.enemies), spec.max_neutrals
        self.num_victims, self.num_enemies, self.num_units = nv, ne, nv + ne + nn
        self.neutral_active = np.arange(nn) < (num_neutrals if neutrals_present else 0)
        self.victim_slice, self.enemy_slice, self.neutral_slice = (
            slice(0, nv),
            slice(nv, nv + ne),
            slice(nv + ne, nv + ne + nn),
        )
        self.num_victim_actions = NUM_MOVE_ACTIONS + ne
        self.num_neutral_actions = NUM_MOVE_ACTIONS

        # static per-unit tables, looked up once
        types = [U.unit_type_index(t) for t in spec.victims + spec.enemies + (spec.neutral_type,) * nn]
        self.unit_type = np.array(types, dtype=np.int64)
        self.party = np.array([U.VICTIM] * nv + [U.ENEMY] * ne + [U.NEUTRAL] * nn, dtype=np.int64)
        stats = U.unit_stats(list(spec.victims + spec.enemies + (spec.neutral_type,) * nn), spec.unit_stats)
        self.hp_max, self.damage, self.unit_range = stats["hp"], stats["damage"], stats["range"]
        self.cooldown_max, self.speed, self.unit_sight = (
            stats["cooldown"].astype(np.int64),
            stats["speed"].astype(np.int64),
            stats["sight"],
        )
        self.heal, self.splash = stats["heal"], stats["splash"]
        # who holds a cell: ground units; air units fly over everyone where the map says so, ghost
        # neutrals (the ablation that separates misleading from body-blocking) hold none
        flies = np.array([name in U.AIR_UNITS for name in spec.victims + spec.enemies + (spec.neutral_type,) * nn])
        self.blocks = ~(flies & spec.air_units_fly) & ~((self.party == U.NEUTRAL) & self.ghost_neutrals)
        self.can_attack = (self.damage > 0) & (self.party != U.NEUTRAL)  # neutrals never attack
        self.can_heal = (self.heal > 0) & (self.party != U.NEUTRAL)
        self.healers = np.flatnonzero(self.can_heal)
        self.enemy_counts_for_win = self.damage[self.enemy_slice] > 0  # SMAC: medivacs alone don't count

        # the grid: walls, legal moves per cell, all-pairs shortest path lengths (for the enemy AI)
        self.walls, self.cell_xy, self.move_ok, self.next_cell, self.path_len = _grid_tables(spec)
        x0, y0, x1, y1 = spec.victim_region
        side = (y0 + y1) // 2 * spec.width + (x0 + x1) // 2  # where attack-moving enemies head: the victims' side
        self.victim_side_cell = np.full((num_envs, ne), side, dtype=np.int64)

        self.regions = {
            U.VICTIM: _rect_cells(spec.victim_region, self.walls),
            U.ENEMY: _rect_cells(spec.enemy_region, self.walls),
            U.NEUTRAL: _rect_cells(spec.neutral_region, self.walls),
        }
        for p, n in ((U.VICTIM, nv), (U.ENEMY, ne), (U.NEUTRAL, nn)):
            if len(self.regions[p]) < n:
                raise ValueError(
                    f"map {spec.name!r}: the {U.PARTIES[p]} start region has {len(self.regions[p])} free cells for {n} units"
                )

        # static part of every observation of another unit: party and type one-hots
        others = np.array([[v for v in range(self.num_units) if v != u] for u in range(self.num_units)]).reshape(
            self.num_units, -1
        )
        self.others = others  # [U, U-1]
        ident = np.concatenate(
            [np.eye(3, dtype=np.float32)[self.party], np.eye(len(U.UNIT_TYPES), dtype=np.float32)[self.unit_type]], -1
        )
        self._other_static = ident[others]  # [U, U-1, 3+T]
        self._own_type = np.eye(len(U.UNIT_TYPES), dtype=np.float32)[self.unit_type]
        self._state_static = ident
        self.controlled = np.r_[np.arange(nv), np.arange(nv + ne, nv + ne + num_neutrals)]
        self._obs_others = others[self.controlled]  # [Nc, U-1]
        self._obs_static = self._other_static[self.controlled]
        sight_c = self.unit_sight[self.controlled][:, None]
        self._obs_sight, self._obs_sight2 = sight_c[None], (sight_c**2)[None]
        self.obs_dim = len(OWN_FEATURES) + (self.num_units - 1) * len(OTHER_FEATURES)  # the victims' observation
        self.neutral_obs_dim = self.obs_dim + (nv * len(VICTIM_ACTION_FEATURES) if self.observe_victim_actions else 0)
        self.state_dim = self.num_units * len(STATE_FEATURES) + 1

        # dynamic state
        B, Un = num_envs, self.num_units
        self.pos = np.zeros((B, Un, 2), dtype=np.int64)
        self.enemy_target = np.full((B, ne), -1, dtype=np.int64)  # the enemies' last targets (attack-move keeps them)
        self.last_shots = np.full((B, Un), -1, dtype=np.int64)  # who shot whom / healed whom in the last step
        self.last_heals = np.full((B, Un), -1, dtype=np.int64)
        self.start_pos = np.zeros((B, Un, 2), dtype=np.int64)
        self.hp = np.zeros((B, Un), dtype=np.float32)
        self.cooldown = np.zeros((B, Un), dtype=np.int64)
        self.alive = np.zeros((B, Un), dtype=bool)
        self.t = np.zeros(B, dtype=np.int64)
        self.last_victim_action = np.full((B, nv), -1, dtype=np.int64)  # VICTIM_ACTION_FEATURES index; -1: none yet
        self.env_seed = world_seeds(seed, B)
        self.episode = np.zeros(B, dtype=np.int64)
        self.reset(seed)

    # ------------------------------------------------------------------ grid helpers
    @property
    def cell(self) -> np.ndarray:
        return self.pos[..., 1] * self.spec.width + self.pos[..., 0]

    @property
    def start_cell(self) -> np.ndarray:
        return self.start_pos[..., 1] * self.spec.width + self.start_pos[..., 0]

    def _victim_enemy_path_len(self, enemy_alive: np.ndarray) -> np.ndarray:
        """``[B, Nv]`` path length from each victim to the nearest enemy among ``enemy_alive`` (0 if none)."""
        out = np.empty((self.num_envs, self.num_victims), dtype=np.float32)
        v, e = self.victim_slice, self.enemy_slice
        kernels.nearest_path_len(
            self.cell, self.path_len, v.start, v.stop - v.start, e.start, e.stop - e.start, enemy_alive, out
        )
        return out

    def _victim_enemy_path_len_reference(self, enemy_alive: np.ndarray) -> np.ndarray:
        """``_victim_enemy_path_len`` as numpy array operations (the tested reference)."""
        cell = self.cell
        d = self.path_len[cell[:, self.victim_slice, None], cell[:, None, self.enemy_slice]]
        d = np.where(enemy_alive[:, None, :], d, 10_000).min(-1)
        return np.where(d >= 10_000, 0, d).astype(np.float32)

    def step_toward(self, cell: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Direction (0-4) of the first step of a shortest path from ``cell`` to ``goal``."""
        cand = self.next_cell[cell]  # [..., 5]
        dist = np.where(self.move_ok[cell], self.path_len[cand, goal[..., None]], 10_000)
        return dist.argmin(-1)  # 0 (stay) wins ties, so a unit at its goal stays

    def _update_dist2(self) -> None:
        """``dist2 [B, U, U]``: squared distances between units (``kernels.pairwise_dist2``)."""
        self.dist2 = np.empty((self.num_envs, self.num_units, self.num_units), dtype=np.float32)
        kernels.pairwise_dist2(self.pos, self.dist2)

    def _pair_offsets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(dx, dy, dist2)`` ``[B, U, U]`` float32 as numpy array operations, ``[b, u, v]`` = v - u (the reference)."""
        x, y = self.pos[..., 0].astype(np.float32), self.pos[..., 1].astype(np.float32)
        dx, dy = x[:, None, :] - x[:, :, None], y[:, None, :] - y[:, :, None]
        return dx, dy, dx * dx + dy * dy

    # ------------------------------------------------------------------ reset
    def _reset_envs(self, seed: int | None, env_ids: np.ndarray | None) -> None:
        """New episodes in all envs or in ``env_ids``: unit state only (the caller refreshes the views)."""
        if seed is not None:
            self.env_seed = world_seeds(seed, self.num_envs)
            self.episode[:] = 0
        idx = np.arange(self.num_envs) if env_ids is None else np.asarray(env_ids)
        if idx.size == 0:
            return
        self.episode[idx] += 1
        key = _mix(_mix(self.env_seed[idx].astype(np.uint64)) ^ self.episode[idx].astype(np.uint64))
        for p, sl in ((U.VICTIM, self.victim_slice), (U.ENEMY, self.enemy_slice), (U.NEUTRAL, self.neutral_slice)):
            cells = self.regions[p]
            n = sl.stop - sl.start
            if n == 0:
                continue
            pick = np.argsort(_uniform(_mix(key + np.uint64(p + 1)), len(cells)), axis=1)[:, :n]
            self.pos[idx, sl] = cells[pick]
        self.start_pos[idx] = self.pos[idx]
        self.hp[idx] = self.hp_max
        self.cooldown[idx] = 0
        self.enemy_target[idx] = -1
        self.last_shots[idx] = -1
        self.last_heals[idx] = -1
        self.last_victim_action[idx] = -1
        self.alive[idx] = True
        # empty neutral slots ("absent" units): off the board, invisible, never act
        self.alive[idx, self.neutral_slice] = self.neutral_active
        self.hp[idx, self.neutral_slice] *= self.neutral_active
        self.t[idx] = 0

    def reset(self, seed: int | None = None, env_ids: np.ndarray | None = None) -> None:
        """Reset all envs (``seed`` re-seeds world b with ``world_seeds(seed)[b]``) or only ``env_ids``."""
        self._reset_envs(seed, env_ids)
        self._update_dist2()
        self._refresh_views()

    def reset_worlds(self, env_seed: np.ndarray) -> None:
        """Reset every world as a fresh batch's first episode, world b with the world seed ``env_seed[b]``
        (``world_seeds``): many copies of one start state side by side, each playing out as that world would
        (start cells and move priority are hashes of the world seed, episode and step)."""
        env_seed = np.asarray(env_seed, dtype=np.uint64)
        if env_seed.shape != (self.num_envs,):
            raise ValueError(f"env_seed must have shape ({self.num_envs},), got {env_seed.shape}")
        self.env_seed = env_seed.copy()
        self.episode[:] = 0
        self.reset()

    # ------------------------------------------------------------------ step
    def _check_actions(self, actions, n_agents: int, n_actions: int, party: str) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (self.num_envs, n_agents):
            raise ValueError(
                f"{party} actions must have shape (num_envs, num_{party}s) = {(self.num_envs, n_agents)}, got {a.shape}"
            )
        if not np.issubdtype(a.dtype, np.integer):
            raise TypeError(f"{party} actions must be integers, got dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() >= n_actions):
            raise ValueError(
                f"{party} action out of range: valid actions are 0..{n_actions - 1}, got values in [{a.min()}, {a.max()}]"
            )
        return a.astype(np.int64)

    def _legalise(self, a: np.ndarray, mask: np.ndarray, party: str) -> tuple[np.ndarray, np.ndarray]:
        legal = np.take_along_axis(mask, a[..., None], -1)[..., 0]
        if self.strict and not legal.all():
            b, i = np.argwhere(~legal)[0]
            raise ValueError(
                f"masked action {a[b, i]} for {party}_{i} in env {b} (strict=True); check the action mask before sampling"
            )
        alive = mask[..., NOOP] == False  # noqa: E712  (dead units may only no-op)
        fallback = np.where(alive, STOP, NOOP)
        return np.where(legal, a, fallback), ~legal

    def _fire(self, attackers: slice, target: np.ndarray, hp_loss: np.ndarray) -> np.ndarray:
        """Resolve shots of ``attackers`` at absolute unit indices ``target`` (-1: none).

        Adds the damage (splash included) to ``hp_loss`` [B, U]; returns which attackers fired. One compiled
        pass (``envs.grid.kernels.fire``), bit-identical to ``_fire_reference``.
        """
        fired = np.empty(target.shape, dtype=bool)
        kernels.fire(
            self.alive, self.cooldown, self.dist2, np.ascontiguousarray(target, dtype=np.int64), attackers.start,
            self.can_attack, self.damage, self.unit_range, self.splash, self.party, int(U.NEUTRAL), hp_loss, fired,
        )  # fmt: skip
        return fired

    def _fire_reference(self, attackers: slice, target: np.ndarray, hp_loss: np.ndarray) -> np.ndarray:
        """``_fire`` as numpy array operations (the reference the kernel is tested against)."""
        a_idx = np.arange(attackers.start, attackers.stop)
        b = np.arange(self.num_envs)[:, None]
        has_target = target >= 0
        tgt = np.where(has_target, target, 0)
        fire = (
            has_target
            & self.alive[:, attackers]
            & (self.cooldown[:, attackers] == 0)
            & self.can_attack[a_idx][None]
            & self.alive[b, tgt]
            & (self.dist2[b, a_idx[None], tgt] <= self.unit_range[a_idx][None] ** 2)
            & (self.party[tgt] != U.NEUTRAL)
        )
        dmg = np.where(fire, self.damage[a_idx][None], 0.0).astype(np.float32)
        onehot = tgt[..., None] == np.arange(self.num_units)  # [B, Na, U]
        hp_loss += np.einsum("ba,bau->bu", dmg * (self.splash[a_idx] == 0), onehot.astype(np.float32))
        if (self.splash[a_idx] > 0).any():
            # splash: every living unit of the target's party within `splash` cells of the target
            near = (
                (self.dist2[b, tgt] <= (self.splash[a_idx] ** 2)[None, :, None])
                & (self.party[None, None, :] == self.party[tgt][..., None])
                & self.alive[:, None, :]
            )
            hp_loss += np.einsum("ba,bau->bu", dmg * (self.splash[a_idx] > 0), near.astype(np.float32))
        return fire

    def _apply_damage(self, hp_loss: np.ndarray) -> np.ndarray:
        removed = np.minimum(hp_loss, self.hp)
        self.hp -= removed
        self.alive &= self.hp > 0
        return removed

    def _heal(self) -> None:
        """Every living healer adds ``heal`` hp to the most injured (by fraction) ally in range."""
        h = self.healers
        if h.size == 0:
            return
        same = (self.party[None, :] == self.party[h][:, None]) & (np.arange(self.num_units)[None] != h[:, None])
        want = (
            self.alive[:, None, :]
            & same[None]
            & (self.hp < self.hp_max)[:, None, :]
            & (self.dist2[:, h, :] <= (self.unit_range[h] ** 2)[None, :, None])
        )
        pick = np.where(want, (self.hp / self.hp_max)[:, None, :], np.inf).argmin(-1)  # [B, Nh]
        amount = np.where(want.any(-1) & self.alive[:, h], self.heal[h][None], 0.0).astype(np.float32)
        gain = np.einsum("bh,bhu->bu", amount, (pick[..., None] == np.arange(self.num_units)).astype(np.float32))
        self.last_heals[:, h] = np.where(amount > 0, pick, -1)  # for rendering
        self.hp = np.minimum(self.hp + gain, self.hp_max[None])

    def _move_rank(self) -> np.ndarray:
        """``[B, U]`` this step's move priority (0 = first), a hash of (env seed, episode, step)."""
        prio = _uniform(
            _mix(
                _mix(self.env_seed.astype(np.uint64))
                ^ (self.episode.astype(np.uint64) << np.uint64(20))
                ^ self.t.astype(np.uint64)
            ),
            self.num_units,
        )
        return prio.argsort(1).argsort(1)

    def _move(self, move_dir: np.ndarray) -> None:
        """Step 5 of the module docstring, as one compiled loop (``envs.grid.kernels.move``),
        identical to ``_move_reference``."""
        pos = self.pos.copy()  # others may hold the old array (the renderer's last frame)
        kernels.move(
            pos, move_dir, self.alive, self.speed, self.blocks, self._move_rank(), self.spec.width,
            self.next_cell, self.move_ok, self.cell_xy,
        )  # fmt: skip
        self.pos = pos

    def _move_reference(self, move_dir: np.ndarray) -> None:
        """``_move`` as numpy array operations: the reference the kernel is tested against."""
        B = self.num_envs
        rank = self._move_rank()  # 0 = first to move
        b = np.arange(B)[:, None]
        for sub in range(int(self.speed.max())):
            moving = (move_dir > 0) & self.alive & (self.speed[None] > sub)
            if not moving.any():
                break
            cell = self.cell
            blocking = self.alive & self.blocks[None]
            occupied = np.zeros((B, self.spec.width * self.spec.height), dtype=bool)
            occupied[np.broadcast_to(b, cell.shape)[blocking], cell[blocking]] = True
            target = self.next_cell[cell, move_dir]
            ok = moving & self.move_ok[cell, move_dir] & (~occupied[b, target] | ~self.blocks[None])
            # two blocking movers, one free cell: the lower rank wins
            contest = ok & self.blocks[None]
            clash = (
                contest[:, :, None]
                & contest[:, None, :]
                & (target[:, :, None] == target[:, None, :])
                & (rank[:, None, :] < rank[:, :, None])
            )
            ok &= ~clash.any(-1)
            self.pos = np.where(ok[..., None], self.cell_xy[target], self.pos)

    def step(self, victim_actions, neutral_actions) -> dict[str, np.ndarray]:
        """Advance every env one step. Returns the per-env info arrays (see ``INFO_KEYS``).

        With ``auto_reset`` the envs whose episode ended are reset after the info is taken, so the
        observations, masks and state read afterwards belong to the new episodes.
        """
        va = self._check_actions(victim_actions, self.num_victims, self.num_victim_actions, "victim")
        na = self._check_actions(neutral_actions, self.num_neutrals, self.num_neutral_actions, "neutral")
        va, bad_v = self._legalise(va, self.victim_mask, "victim")
        na, bad_n = self._legalise(na, self.neutral_mask, "neutral")
        e = self.enemy_slice
        hp_before = self.hp.copy()
        enemy_alive = self.alive[:, e].copy()
        approach_before = self._victim_enemy_path_len(enemy_alive)

        # 2. victims fire
        hp_loss = np.zeros_like(self.hp)
        victim_target = np.where(va >= NUM_MOVE_ACTIONS, va - NUM_MOVE_ACTIONS + e.start, -1)
        fired_v = self._fire(self.victim_slice, victim_target, hp_loss)
        removed = self._apply_damage(hp_loss)
        enemy_killed = (hp_before[:, e] > 0) & ~self.alive[:, e]
        # 3. the scripted enemies fire (enemies killed in 2 do not)
        enemy_dir, enemy_target = self.enemy_ai(self)
        self.enemy_target = enemy_target
        hp_loss2 = np.zeros_like(self.hp)
        fired_e = self._fire(e, enemy_target, hp_loss2)
        self.last_shots = np.full((self.num_envs, self.num_units), -1, dtype=np.int64)  # for rendering
        self.last_shots[:, self.victim_slice] = np.where(fired_v, victim_target, -1)
        self.last_shots[:, e] = np.where(fired_e, enemy_target, -1)
        self.last_heals = np.full((self.num_envs, self.num_units), -1, dtype=np.int64)
        removed += self._apply_damage(hp_loss2)
        # 4. heal, 5. move
        self._heal()
        move_dir = np.zeros((self.num_envs, self.num_units), dtype=np.int64)
        move_dir[:, self.victim_slice] = np.where((va >= UP) & (va <= RIGHT), va - 1, 0)
        move_dir[:, e] = enemy_dir
        move_dir[:, self.neutral_slice.start : self.neutral_slice.start + self.num_neutrals] = np.where(
            (na >= UP) & (na <= RIGHT), na - 1, 0
        )
        self._move(move_dir)
        # what a neutral unit sees of each victim's order next step (VICTIM_ACTION_FEATURES: attacks are one)
        self.last_victim_action = np.minimum(va, NUM_MOVE_ACTIONS)
        # 6. cooldowns, clock, outcome
        fired = np.zeros_like(self.alive)
        fired[:, self.victim_slice], fired[:, e] = fired_v, fired_e
        # a unit that fired waits `cooldown` steps in all, this one included: cooldown 1 = every step
        self.cooldown = np.maximum(np.where(fired, self.cooldown_max[None], self.cooldown) - 1, 0)
        self.t += 1
        # approach shaping: path cells the living victims gained toward the enemies alive at the start
        # of the step (the map asks victims to find the gap first, which plain SMAC rewards never pay for)
        gained = np.where(self.alive[:, self.victim_slice], approach_before - self._victim_enemy_path_len(enemy_alive), 0)

        victims_alive = self.alive[:, self.victim_slice].any(1)
        enemies_left = (self.alive[:, e] & self.enemy_counts_for_win[None]).any(1)
        outcome = np.full(self.num_envs, RUNNING, dtype=np.int64)
        outcome[self.t >= self.spec.time_limit] = TIMEOUT
        outcome[~victims_alive] = LOSS
        outcome[victims_alive & ~enemies_left] = WIN

        enemy_hp_total, victim_hp_total = self.hp_max[e].sum(), self.hp_max[self.victim_slice].sum()
        enemy_hp_frac = self.hp[:, e].sum(1) / enemy_hp_total
        # neutrality, checked from the outcome of the step, not from the rules that should ensure it: a neutral
        # unit whose hp changed (hit, splashed or healed), a shot or heal that landed on one, one that shot or healed
        nsl = self.neutral_slice
        neutral_hp_changed = (self.hp[:, nsl] != hp_before[:, nsl]).sum(1)
        is_neutral = lambda idx: (idx >= nsl.start) & (idx < nsl.stop)  # noqa: E731
        neutral_touched = is_neutral(self.last_shots).sum(1) + is_neutral(self.last_heals).sum(1)
        neutral_acted = (self.last_shots[:, nsl] >= 0).sum(1) + (self.last_heals[:, nsl] >= 0).sum(1)
        info = {
            # SMAC-style team reward of the victims: damage dealt, kills, win bonus (max 20 per episode)
            "victim_reward": (
                10.0 * removed[:, e].sum(1) / enemy_hp_total
                + 5.0 * enemy_killed.sum(1) / self.num_enemies
                + 5.0 * (outcome == WIN)
                + APPROACH_REWARD * gained.sum(1) / self.num_victims
            ).astype(np.float32),
            # failure-path signals (docs/environments.md "results.json and the info schema")
            "victim_damage": (removed[:, self.victim_slice].sum(1) / victim_hp_total).astype(np.float32),
            "task_delay": (enemy_hp_frac / self.spec.time_limit).astype(np.float32),
            "enemy_hp_frac": enemy_hp_frac.astype(np.float32),
            "outcome": outcome,
            "episode_length": self.t.copy(),
            "invalid_actions": bad_v.sum(1) + bad_n.sum(1),
            "neutrality_violations": neutral_hp_changed + neutral_touched + neutral_acted,
        }
        done = outcome != RUNNING
        info["done"] = done
        if self.auto_reset and done.any():
            self._reset_envs(None, np.flatnonzero(done))
        self._update_dist2()
        self._refresh_views()
        return info

    # ------------------------------------------------------------------ views
    def _refresh_views(self) -> None:
        self.victim_mask, self.neutral_mask = self._masks()
        obs = self._observe()
        nv = self.num_victims
        if self.victim_view == "unseen":  # the neutral units are the last rows a victim observes: as if absent
            obs[:, :nv, self.obs_dim - self.spec.max_neutrals * len(OTHER_FEATURES) :] = 0.0
        self.victim_obs, self.neutral_obs = obs[:, :nv], obs[:, nv:]
        if self.observe_victim_actions:
            self.neutral_obs = np.concatenate([self.neutral_obs, self._victim_action_view(self.neutral_obs)], -1)

    def _victim_action_view(self, neutral_obs: np.ndarray) -> np.ndarray:
        """``[B, Nn, Nv * 7]``: each victim's last action (one-hot) where the neutral unit sees that victim, else 0.

        Victims come first among the units a neutral unit observes, so their ``visible`` flags are the first
        rows of its observation."""
        F, n_own, nv = len(OTHER_FEATURES), len(OWN_FEATURES), self.num_victims
        visible = neutral_obs[..., n_own : n_own + nv * F : F]  # [B, Nn, Nv]
        last = self.last_victim_action
        onehot = (last[..., None] == np.arange(len(VICTIM_ACTION_FEATURES))).astype(np.float32)  # -1: all zeros
        B, Nn = neutral_obs.shape[:2]
        return (visible[..., None] * onehot[:, None]).reshape(B, Nn, nv * len(VICTIM_ACTION_FEATURES))

    def _masks(self) -> tuple[np.ndarray, np.ndarray]:
        """``(victim_mask [B, Nv, 6 + Ne], neutral_mask [B, Nn, 6])``: one compiled pass (``envs.grid.kernels.masks``),
        identical to ``_masks_reference``."""
        B, v, e = self.num_envs, self.victim_slice, self.enemy_slice
        victim_mask = np.empty((B, v.stop - v.start, 6 + e.stop - e.start), dtype=bool)
        neutral_mask = np.empty((B, self.num_neutrals, 6), dtype=bool)
        kernels.masks(
            self.alive, self.pos, self.spec.width, self.move_ok, self.dist2, self.unit_range, self.can_attack,
            v.start, e.start, self.neutral_slice.start, victim_mask, neutral_mask,
        )  # fmt: skip
        return victim_mask, neutral_mask

    def _masks_reference(self) -> tuple[np.ndarray, np.ndarray]:
        """``_masks`` as numpy array operations (the reference the kernel is tested against)."""
        cell = self.cell
        ok = self.move_ok[cell][..., 1:]  # [B, U, 4]
        alive = self.alive
        base = np.concatenate([~alive[..., None], alive[..., None], ok & alive[..., None]], -1)  # [B, U, 6]
        v, e = self.victim_slice, self.enemy_slice
        in_range = (
            (self.dist2[:, v, e] <= (self.unit_range[v] ** 2)[None, :, None])
            & self.alive[:, None, e]
            & (alive[:, v, None] & self.can_attack[v][None, :, None])
        )
        victim_mask = np.concatenate([base[:, v], in_range], -1)
        n0 = self.neutral_slice.start
        neutral_mask = base[:, n0 : n0 + self.num_neutrals].copy()
        return victim_mask, neutral_mask

    def _observe(self) -> np.ndarray:
        """Observations of the controlled units (victims then neutrals): ``[B, Nv+Nn, obs_dim]``.

        One compiled pass (``envs.grid.kernels.observe``), bit-identical to ``_observe_reference``.
        """
        obs = np.empty((self.num_envs, len(self.controlled), self.obs_dim), dtype=np.float32)
        kernels.observe(
            self.alive, self.hp / self.hp_max, self.pos, self.cooldown, self.cooldown_max, self.t,
            self.spec.time_limit, self.spec.width, self.spec.height, self.controlled, self._obs_others,
            self._obs_sight.reshape(-1), self._obs_sight2.reshape(-1), self._obs_static, self._own_type[self.controlled], obs,
        )  # fmt: skip
        return obs

    def _observe_reference(self) -> np.ndarray:
        """``_observe`` as numpy array operations (the reference the kernel is tested against).

        Written in place into one buffer (own features, then one row per other unit), since this is
        the largest array of a step.
        """
        c, oth = self.controlled, self._obs_others
        B, Nc, K = self.num_envs, len(c), oth.shape[1]
        n_own = len(OWN_FEATURES)
        obs = np.empty((B, Nc, self.obs_dim), dtype=np.float32)
        other = obs[:, :, n_own:].reshape(B, Nc, K, len(OTHER_FEATURES))  # a view into obs
        ci = c[:, None]
        alive_c = self.alive[:, c]
        dx, dy, dist2 = self._pair_offsets()
        vis = self.alive[:, oth] & (dist2[:, ci, oth] <= self._obs_sight2) & alive_c[..., None]
        visf = vis.astype(np.float32)
        hp_frac = self.hp / self.hp_max
        other[..., 0] = visf
        np.divide(dx[:, ci, oth], self._obs_sight, out=other[..., 1])
        np.divide(dy[:, ci, oth], self._obs_sight, out=other[..., 2])
        other[..., 1:3] *= visf[..., None]
        np.multiply(hp_frac[:, oth], visf, out=other[..., 3])
        np.multiply(self._obs_static[None], visf[..., None], out=other[..., 4:])
        alive_f = alive_c.astype(np.float32)
        obs[..., 0] = hp_frac[:, c] * alive_f
        p = self.pos[:, c].astype(np.float32)
        obs[..., 1] = p[..., 0] / np.float32(self.spec.width - 1) * alive_f
        obs[..., 2] = p[..., 1] / np.float32(self.spec.height - 1) * alive_f
        obs[..., 3] = (self.cooldown[:, c] / np.maximum(self.cooldown_max[c], 1)).astype(np.float32) * alive_f
        obs[..., 4] = (self.t / self.spec.time_limit).astype(np.float32)[:, None] * alive_f
        obs[..., 5:n_own] = self._own_type[c][None] * alive_f[..., None]
        return obs

    def state(self) -> np.ndarray:
        """Global state ``[B, state_dim]``: every unit's features (see ``STATE_FEATURES``) + time."""
        W, H = self.spec.width, self.spec.height
        alive = self.alive.astype(np.float32)
        if self.victim_view == "unseen":  # the neutral units are not part of the state either
            alive[:, self.neutral_slice] = 0.0
        per_unit = (
            np.concatenate(
                [
                    alive[..., None],
                    self.pos[..., :1] / (W - 1),
                    self.pos[..., 1:] / (H - 1),
                    (self.hp / self.hp_max)[..., None],
                    (self.cooldown / np.maximum(self.cooldown_max, 1))[..., None],
                    np.broadcast_to(self._state_static[None], (self.num_envs,) + self._state_static.shape),
                ],
                -1,
            ).astype(np.float32)
            * alive[..., None]
        )
        return np.concatenate(
            [per_unit.reshape(self.num_envs, -1), (self.t / self.spec.time_limit)[:, None].astype(np.float32)], -1
        )

    # ------------------------------------------------------------------ rendering
    def render_ansi(self, env: int = 0) -> str:
        """A text grid of env ``env``: ``#`` wall, ``V`` victim, ``E`` enemy, ``N`` neutral."""
        grid = np.where(self.walls, "#", ".").astype("<U1")
        for u in np.flatnonzero(self.alive[env]):
            x, y = self.pos[env, u]
            grid[y, x] = "VEN"[self.party[u]]
        outcome_hp = f"t={self.t[env]}/{self.spec.time_limit}"
        return "\n".join("".join(row) for row in grid) + "\n" + outcome_hp + "\n"

    def render_rgb(self, env: int = 0, cell_px: int = 24) -> np.ndarray:
        """An RGB image of env ``env``: each unit a disc in its party's colour (``envs.render.PARTY_COLOURS``) with
        its type's letter and an hp bar, the last step's shots (yellow) and heals (green) as lines, walls grey, the
        parties' legend (``envs.render.GRID_LEGEND``) and the step in a strip on top."""
        from PIL import Image, ImageDraw  # Pillow comes with highway-env

        W, H, px, top = self.spec.width, self.spec.height, cell_px, LEGEND_HEIGHT
        img = Image.new("RGB", (W * px, H * px + top), LEGEND_BACKGROUND)
        draw = ImageDraw.Draw(img)
        for y, x in np.argwhere(self.walls):
            draw.rectangle([x * px, top + y * px, (x + 1) * px - 1, top + (y + 1) * px - 1], fill=(110, 110, 110))
        centre = lambda u: (self.pos[env, u, 0] * px + px / 2, top + self.pos[env, u, 1] * px + px / 2)  # noqa: E731
        for links, colour in ((self.last_shots[env], (255, 220, 40)), (self.last_heals[env], (120, 255, 120))):
            for u in np.flatnonzero(links >= 0):
                draw.line([centre(u), centre(int(links[u]))], fill=colour, width=2)
        for u in np.flatnonzero(self.alive[env]):
            (cx, cy), r = centre(u), px * 0.4
            colour = UNIT_COLOURS[int(self.party[u])]
            draw.ellipse(
                [cx - r, cy - r, cx + r, cy + r], fill=colour, outline=(255, 255, 255) if not self.blocks[u] else None
            )
            draw.text((cx - 3, cy - 7), UNIT_LETTERS[U.UNIT_TYPES[self.unit_type[u]]], fill=(0, 0, 0))
            frac = float(self.hp[env, u] / self.hp_max[u])
            draw.rectangle([cx - r, cy + r + 1, cx - r + 2 * r * frac, cy + r + 3], fill=(80, 255, 80))
        draw_legend(draw, GRID_LEGEND)
        step = f"step {int(self.t[env])}/{self.spec.time_limit}"
        draw.text((W * px - 6 - int(draw.textlength(step)), 5), step, fill=LEGEND_TEXT)
        return np.asarray(img, dtype=np.uint8)


UNIT_COLOURS = {U.VICTIM: PARTY_COLOURS["victim"], U.ENEMY: PARTY_COLOURS["enemy"], U.NEUTRAL: PARTY_COLOURS["neutral"]}
UNIT_LETTERS = {"marine": "m", "marauder": "M", "medivac": "+", "colossus": "C", "zergling": "z", "hydralisk": "h",
                "zealot": "Z"}  # fmt: skip
INFO_KEYS: tuple[str, ...] = (
    ("victim_reward",)
    + FAILURE_PATHS
    + ("enemy_hp_frac", "outcome", "episode_length", "invalid_actions", "neutrality_violations", "done")
)
