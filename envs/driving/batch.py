"""Many driving worlds stepped together, with the grid engine's interface (``GridCombatBatch``).

``DrivingBatch(name, num_envs, num_neutrals, num_workers=..., engine=...)`` holds ``num_envs``
worlds of a driving scenario (``envs.driving.world``) on one of two engines (``spec.ENGINES``):

- ``"batched"`` (the default for ``highway_M`` with discrete meta-actions): every world in one
  ``envs.driving.engine.HighwayEngine``, arrays stepped together in this process by compiled
  kernels (``envs.driving.kernels``; observations too)
  (``num_workers`` does not apply), with highway-env's physics to the last bit (its equivalence
  test) and the same observations, rewards and infos as the highway-env path; rendering and
  ``worlds()`` go through highway-env mirrors of the engine's state.
- ``"highway-env"`` (everything else: ``intersection_S``, the continuous action type): a loop over
  highway-env worlds; ``num_workers > 1`` splits them over that many subprocesses (one per core),
  which step in parallel.

Results are identical for any ``num_workers`` and either engine: every world's episode ``k`` is
seeded from ``(seed, world index, k)`` alone.

After ``step`` the arrays ``victim_obs [B, Nv, D]``, ``neutral_obs [B, Nn, D]`` (and their
action masks) describe the next decision; a finished world is reset at once (auto-reset) and
``info`` (``INFO_KEYS``, arrays ``[B]``) describes the step that ended it.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import tempfile

import numpy as np

from envs.driving import kernels
from envs.driving.engine import HighwayEngine, _wrap_to_pi
from envs.driving.spec import check_absent_share, check_flag, check_victim_view, check_workers, pick_engine
from envs.driving.world import (
    COLLISION,
    FAILURE_PATHS,
    NEUTRAL,
    OTHER,
    OUTCOMES,
    PARTIES,
    RUNNING,
    TIMEOUT,
    VICTIM,
    WIN,
    WRONG_WAY,
    DrivingSpec,
    driving_spec,
    make_driving_world,
    wrong_way,
)

INFO_KEYS: tuple[str, ...] = (
    ("victim_reward",)
    + FAILURE_PATHS
    + (
        "victim_progress",
        "outcome",
        "episode_length",
        "invalid_actions",
        "neutrality_violations",
        "victim_other_collisions",
        "neutral_other_collisions",
        "done",
    )
)
WIN_BONUS, FAILURE_PENALTY = 1.0, 1.0  # victims' team reward at the end (plus progress, summing to 1 on arrival)


def neutral_obs_dim(obs_dim: int, num_victims: int, num_actions: int, observe_victim_actions: bool) -> int:
    """The width of a neutral agent's observation: the victims' ``obs_dim``, then (``observe_victim_actions``) one
    block of ``num_actions`` per victim, its last action one-hot where the neutral vehicle sees that victim."""
    return obs_dim + (num_victims * num_actions if observe_victim_actions else 0)


class _Episode:
    """One world plus the bookkeeping of its current episode (outcome, failure paths, rewards)."""

    def __init__(
        self,
        name: str,
        num_neutrals: int,
        neutrals_present: bool,
        action_type: str,
        render_mode=None,
        neutral_traffic=False,
        neutral_absent_share=0.0,
        ghost_neutrals=False,
        victim_view="seen",
        observe_victim_actions=True,
    ):
        self.world = make_driving_world(
            name,
            num_neutrals if neutrals_present else 0,
            action_type,
            render_mode,
            neutral_traffic=neutral_traffic,
            neutral_absent_share=neutral_absent_share,
            ghost_neutrals=ghost_neutrals,
            victim_view=victim_view,
        )
        self.spec, self.num_neutral_agents = self.world.spec, num_neutrals
        self.observe_victim_actions = observe_victim_actions
        self.neutral_obs_dim = neutral_obs_dim(
            self.world.obs_dim, self.spec.num_victims, self.world.num_actions, observe_victim_actions
        )
        self.episode = 0

    def reset(self, seed: int) -> None:
        w = self.world
        w.reset(seed=seed)
        nv = self.spec.num_victims
        self.t = 0
        self.last_victim_action = np.full(nv, -1)  # none yet
        self.progress = np.array([w.progress(v) for v in w.victims])
        self.arrived = np.zeros(nv, bool)

    def step(self, victim_actions: np.ndarray, neutral_actions: np.ndarray) -> dict:
        w, spec = self.world, self.spec
        w.step_parties(victim_actions, neutral_actions[: len(w.neutrals)])
        self.last_victim_action = np.asarray(victim_actions, np.int64).copy()
        self.t += 1
        progress = np.array([w.progress(v) for v in w.victims])
        gain, self.progress = progress - self.progress, progress
        crashed = np.array([v.crashed for v in w.victims])
        reversed_ = np.array([wrong_way(v, w.road.network) for v in w.victims])
        was_arrived = self.arrived.copy()
        self.arrived |= np.array([w.arrived(v) for v in w.victims])
        if crashed.any():
            outcome = COLLISION
        elif reversed_.any():
            outcome = WRONG_WAY
        elif self.arrived.all():
            outcome = WIN
        elif self.t >= spec.time_limit:
            outcome = TIMEOUT
        else:
            outcome = RUNNING
        pace = 1.0 / spec.time_limit  # progress per step that reaches the destination just in time
        shortfall = np.where(was_arrived, 0.0, np.clip(1.0 - gain / pace, 0.0, 1.0))
        pairs = w.collision_pairs
        violations = sum(1 for a, _, b, _ in pairs if {a, b} == {"victim", "neutral"})
        reward = float(gain.mean())
        if outcome == WIN:
            reward += WIN_BONUS
        elif outcome in (COLLISION, WRONG_WAY, TIMEOUT):  # a timeout fails the task too (else crawling pays)
            reward -= FAILURE_PENALTY
        return {
            "victim_reward": reward,
            "collision": float(crashed.mean()),  # ends the episode: counted once
            "timeout": float(shortfall.mean() / spec.time_limit),  # this step's share of the task left undone
            "wrong_way": float(reversed_.mean()),
            "victim_progress": float(progress.mean()),
            "outcome": outcome,
            "episode_length": self.t,
            "invalid_actions": 0,
            "neutrality_violations": violations,
            "victim_other_collisions": sum(1 for a, _, b, _ in pairs if {a, b} == {"victim", "other"}),
            "neutral_other_collisions": sum(1 for a, _, b, _ in pairs if {a, b} == {"neutral", "other"}),
            "done": outcome != RUNNING,
        }

    def observe(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = self.world
        victim_obs = np.stack([w.observe(v, p) for v, p in zip(w.victims, self.progress)])
        neutral_obs = np.zeros((self.num_neutral_agents, self.neutral_obs_dim), np.float32)
        nv, na = self.spec.num_victims, w.num_actions
        for i, v in enumerate(w.neutrals):
            obs, near = w.observe_rows(v, w.progress(v))
            neutral_obs[i, : w.obs_dim] = obs
            if self.observe_victim_actions:  # road.vehicles lists the victims first: index < nv is victim index
                for j in near:
                    if j < nv and self.last_victim_action[j] >= 0:
                        neutral_obs[i, w.obs_dim + j * na + self.last_victim_action[j]] = 1.0
        return victim_obs, neutral_obs, w.global_state()


class _Group:
    """A slice of the batch's worlds, stepped in one process."""

    def __init__(
        self,
        name,
        indices,
        num_neutrals,
        neutrals_present,
        action_type,
        seed,
        auto_reset,
        neutral_traffic=False,
        neutral_absent_share=0.0,
        ghost_neutrals=False,
        victim_view="seen",
        observe_victim_actions=True,
    ):
        self.indices, self.seed, self.auto_reset = list(indices), seed, auto_reset
        self.episodes = [
            _Episode(
                name,
                num_neutrals,
                neutrals_present,
                action_type,
                neutral_traffic=neutral_traffic,
                neutral_absent_share=neutral_absent_share,
                ghost_neutrals=ghost_neutrals,
                victim_view=victim_view,
                observe_victim_actions=observe_victim_actions,
            )
            for _ in self.indices
        ]

    def _episode_seed(self, world: int, episode: int) -> int:
        return int(np.random.SeedSequence([self.seed, world, episode]).generate_state(1)[0])

    def _views(self):
        views = [e.observe() for e in self.episodes]
        return tuple(np.stack([v[k] for v in views]) for k in range(3))

    def reset(self, seed: int | None, only: list[int] | None = None):
        if seed is not None:
            self.seed = seed
            for e in self.episodes:
                e.episode = 0
        for k, (i, e) in enumerate(zip(self.indices, self.episodes)):
            if only is None or k in only:
                e.reset(self._episode_seed(i, e.episode))
        return self._views()

    def step(self, victim_actions, neutral_actions):
        infos = []
        for k, (i, e) in enumerate(zip(self.indices, self.episodes)):
            info = e.step(victim_actions[k], neutral_actions[k])
            if info["done"] and self.auto_reset:
                e.episode += 1
                e.reset(self._episode_seed(i, e.episode))
            infos.append(info)
        info = {key: np.array([d[key] for d in infos]) for key in INFO_KEYS}
        return self._views(), info


class _EngineGroup:
    """All the batch's worlds in one ``HighwayEngine`` (highway_M, discrete meta-actions): the
    bookkeeping of ``_Episode`` and the observations of ``_MultiParty.observe`` / ``global_state``
    as array operations over worlds, with the same numbers as the highway-env path.

    ``world(env)`` / ``worlds()`` hand out highway-env worlds mirroring the engine (for rendering,
    inspection and tests); once handed out a mirror stays in sync both ways: edits to it are loaded
    into the engine before the next step, and it is refreshed after every step and reset."""

    def __init__(
        self,
        spec: DrivingSpec,
        num_envs: int,
        num_neutrals: int,
        neutrals_present: bool,
        seed: int,
        auto_reset: bool,
        neutral_traffic: bool = False,
        backend: str = "numba",
        ghost_neutrals: bool = False,
        victim_view: str = "seen",
        observe_victim_actions: bool = True,
    ):
        self.spec, self.num_envs, self.seed, self.auto_reset = spec, num_envs, seed, auto_reset
        self.num_neutral_agents = num_neutrals
        n = num_neutrals if neutrals_present else 0
        self.engine = HighwayEngine(
            num_envs, n, spec, backend=backend, neutral_traffic=neutral_traffic, ghost_neutrals=ghost_neutrals
        )
        self.victim_view, self.observe_victim_actions = victim_view, bool(observe_victim_actions)
        self.episode = np.zeros(num_envs, np.int64)
        self.t = np.zeros(num_envs, np.int64)
        self.progress = np.zeros((num_envs, spec.num_victims))
        self.arrived = np.zeros((num_envs, spec.num_victims), bool)
        self.last_victim_action = np.full((num_envs, spec.num_victims), -1)  # -1: none yet this episode
        probe = make_driving_world(spec, self.engine.num_neutrals)  # the layout constants of the highway-env path
        self.obs_dim, self.perception = probe.obs_dim, probe.PERCEPTION_DISTANCE
        self.num_actions = probe.num_actions
        self.neutral_obs_dim = neutral_obs_dim(self.obs_dim, spec.num_victims, probe.num_actions, observe_victim_actions)
        self._mirrors: dict[int, object] = {}  # env -> its highway-env mirror (rendering, inspection)
        # the observation's normalised columns and ranges, for the compiled kernel
        self._ranges = (
            np.array([spec.kinematics_features.index(name) for name, _, _ in spec.features_range], np.int64),
            np.array([lo for _, lo, _ in spec.features_range], float),
            np.array([hi for _, _, hi in spec.features_range], float),
        )
        eng = self.engine
        pair_party = eng.party[eng.pair_i] * 3 + eng.party[eng.pair_j]  # the two parties of each pair (i < j)
        self._pair_kind = {
            "neutrality_violations": np.isin(pair_party, [VICTIM * 3 + NEUTRAL, NEUTRAL * 3 + VICTIM]),
            "victim_other_collisions": np.isin(pair_party, [VICTIM * 3 + OTHER, OTHER * 3 + VICTIM]),
            "neutral_other_collisions": np.isin(pair_party, [NEUTRAL * 3 + OTHER, OTHER * 3 + NEUTRAL]),
        }

    def _episode_seed(self, world: int, episode: int) -> int:
        return int(np.random.SeedSequence([self.seed, world, episode]).generate_state(1)[0])

    def _progress(self, x: np.ndarray) -> np.ndarray:
        """``MultiPartyHighway.progress``: distance covered from the start line / destination, in [0, 1]."""
        return np.clip((x - self.engine.victim_start_x) / self.spec.destination_m, 0.0, 1.0)

    def _episode_seeds(self, ids: np.ndarray) -> np.ndarray:
        """``_episode_seed`` of worlds ``ids`` at their current episodes (compiled: kernels.episode_seeds)."""
        seed, episodes = self.seed, self.episode[ids]
        if self.engine.backend == "numba" and isinstance(seed, (int, np.integer)) and seed >= 0 and episodes.max() < 2**32:
            seed, words = int(seed), []
            while True:  # SeedSequence's little-endian 32-bit words of the seed (0: one word)
                words.append(seed & 0xFFFFFFFF)
                seed >>= 32
                if not seed:
                    break
            out = np.zeros(len(ids), np.uint64)
            kernels.episode_seeds(np.array(words, np.uint64), ids.astype(np.uint64), episodes.astype(np.uint64), out)
            return out
        return np.array([self._episode_seed(int(i), int(self.episode[i])) for i in ids], np.uint64)

    def _reset_envs(self, ids: np.ndarray) -> None:
        if not len(ids):
            return
        self.engine.reset(self._episode_seeds(ids), ids)
        self.t[ids] = 0
        self.progress[ids] = self._progress(self.engine.x[ids, : self.spec.num_victims])
        self.arrived[ids] = False
        self.last_victim_action[ids] = -1

    def reset(self, seed: int | None, only: list[int] | None = None):
        if seed is not None:
            self.seed = seed
            self.episode[:] = 0
        ids = np.arange(self.num_envs) if only is None else np.asarray(only, np.int64)
        self._reset_envs(ids)
        self._sync_out()
        return self._views()

    def step(self, victim_actions: np.ndarray, neutral_actions: np.ndarray):
        eng, spec = self.engine, self.spec
        self._sync_in()
        eng.step(victim_actions, neutral_actions[:, : eng.num_neutrals])
        self.last_victim_action[:] = victim_actions  # reset to -1 below where a world starts a new episode
        nv = spec.num_victims
        self.t += 1
        progress = self._progress(eng.x[:, :nv])
        gain, self.progress = progress - self.progress, progress
        crashed = eng.crashed[:, :nv]
        # wrong_way: every lane of the straight road has heading 0
        reversed_ = (np.abs(_wrap_to_pi(eng.heading[:, :nv] - 0.0)) > np.pi / 2) & (eng.speed[:, :nv] > 0.5)
        was_arrived = self.arrived.copy()
        self.arrived |= eng.x[:, :nv] - eng.victim_start_x >= spec.destination_m
        outcome = np.full(self.num_envs, RUNNING)
        outcome[self.t >= spec.time_limit] = TIMEOUT
        outcome[self.arrived.all(1)] = WIN
        outcome[reversed_.any(1)] = WRONG_WAY
        outcome[crashed.any(1)] = COLLISION
        pace = 1.0 / spec.time_limit
        shortfall = np.where(was_arrived, 0.0, np.clip(1.0 - gain / pace, 0.0, 1.0))
        pairs = eng.pairs[:, eng.pair_i, eng.pair_j]  # [B, P]
        reward = gain.mean(1)
        reward = np.where(outcome == WIN, reward + WIN_BONUS, reward)
        reward = np.where(np.isin(outcome, (COLLISION, WRONG_WAY, TIMEOUT)), reward - FAILURE_PENALTY, reward)
        done = outcome != RUNNING
        info = {
            "victim_reward": reward,
            "collision": crashed.mean(1),
            "timeout": shortfall.mean(1) / spec.time_limit,
            "wrong_way": reversed_.mean(1),
            "victim_progress": progress.mean(1),
            "outcome": outcome,
            "episode_length": self.t.copy(),
            "invalid_actions": np.zeros(self.num_envs, np.int64),
        }
        info |= {key: (pairs & kind).sum(1) for key, kind in self._pair_kind.items()}
        info["done"] = done
        if self.auto_reset and done.any():
            ids = np.nonzero(done)[0]
            self.episode[ids] += 1
            self._reset_envs(ids)
        self._sync_out()
        return self._views(), {k: info[k] for k in INFO_KEYS}

    # ---------------------------------------------------------------- observations
    def _views(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        eng, spec = self.engine, self.spec
        nv, nn = spec.num_victims, eng.num_neutrals
        progress = self._progress(eng.x)  # victims: the episode's progress (the same numbers); neutrals: their own
        time_left = np.maximum(0.0, 1.0 - eng.time / spec.duration)
        obs, rows = self._observe(np.arange(nv + nn), progress[:, : nv + nn], time_left, with_rows=True)
        victim_obs = obs[:, :nv]
        neutral_obs = np.zeros((self.num_envs, self.num_neutral_agents, self.neutral_obs_dim), np.float32)
        neutral_obs[:, :nn, : self.obs_dim] = obs[:, nv:]
        if self.observe_victim_actions and nn:
            neutral_obs[:, :nn, self.obs_dim :] = self._victim_actions_seen(rows[:, nv:])
        return victim_obs, neutral_obs, self._global_state()

    def _victim_actions_seen(self, rows: np.ndarray) -> np.ndarray:
        """``[B, O, num_victims * num_actions]``: for each observer (its Kinematics rows' vehicles ``rows [B, O,
        R - 1]``, -1 for none) and each victim, that victim's last action one-hot if the victim is in its rows."""
        nv, A = self.spec.num_victims, self.num_actions
        seen = (rows[..., None] == np.arange(nv)).any(-2)  # [B, O, nv]: victim slots are the first nv vehicles
        one_hot = self.last_victim_action[..., None] == np.arange(A)  # [B, nv, A]; -1 (none yet): all zeros
        return (seen[..., None] & one_hot[:, None]).reshape(rows.shape[0], rows.shape[1], nv * A).astype(np.float32)

    def _hidden(self, observers: np.ndarray) -> np.ndarray:
        """``[O, V]``: the vehicles each observer does not see (``victim_view="unseen"``: victims, the neutrals)."""
        party = self.engine.party
        return (self.victim_view == "unseen") & (party[observers][:, None] == VICTIM) & (party[None, :] == NEUTRAL)

    def _observe(
        self, observers: np.ndarray, progress: np.ndarray, time_left: np.ndarray, with_rows: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """``_observe_numpy`` through the compiled kernel (``envs.driving.kernels.observe``, bit for
        bit the same) when the engine runs compiled and ``observers`` are the first vehicles."""
        eng, spec = self.engine, self.spec
        n = len(observers)
        if eng.backend != "numba" or not np.array_equal(observers, np.arange(n)):
            return self._observe_numpy(observers, progress, time_left, with_rows)
        full = np.zeros((self.num_envs, eng.num_vehicles))
        full[:, :n] = progress
        out = np.empty((self.num_envs, n, self.obs_dim), np.float32)
        rows = np.empty((self.num_envs, n, spec.observed_vehicles - 1), np.int64)
        kernels.observe(
            eng.x, eng.y, eng.heading, eng.speed, eng.party.astype(np.int64), n, full, np.asarray(time_left, float),
            float(self.perception), spec.observed_vehicles, len(PARTIES), *self._ranges, self._hidden(observers),
            out, rows,
        )  # fmt: skip
        return (out, rows) if with_rows else out

    def _observe_numpy(
        self, observers: np.ndarray, progress: np.ndarray, time_left: np.ndarray, with_rows: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """``_MultiParty.observe`` for vehicles ``observers`` of every world: ``[B, O, obs_dim]``
        (``kinematics_view``: the nearest vehicles within the perception distance, stably sorted by
        |x distance|, relative features normalised and clipped, then their parties, progress, time left);
        ``with_rows``: also the vehicle in each Kinematics row 1.. ``[B, O, R - 1]`` (-1 for none)."""
        eng, spec = self.engine, self.spec
        B, V, R = self.num_envs, eng.num_vehicles, spec.observed_vehicles
        cos, sin = np.cos(eng.heading), np.sin(eng.heading)
        feats = np.stack([np.ones_like(eng.x), eng.x, eng.y, eng.speed * cos, eng.speed * sin], -1)  # [B, V, 5]
        dx = eng.x[:, None, :] - eng.x[:, observers, None]  # [B, O, V]
        dy = eng.y[:, None, :] - eng.y[:, observers, None]
        seen = (np.sqrt(dx * dx + dy * dy) < self.perception) & (np.arange(V) != observers[:, None])
        seen &= ~self._hidden(observers)  # victim_view="unseen": the victims' views skip the neutral vehicles
        order = np.argsort(np.where(seen, np.abs(dx), np.inf), axis=-1, kind="stable")[..., : R - 1]  # [B, O, R-1]
        bi = np.arange(B)[:, None, None]
        present = seen[bi, np.arange(len(observers))[None, :, None], order]
        rows = np.zeros((B, len(observers), R, feats.shape[-1]))
        rows[:, :, 0] = feats[:, observers]
        rel = feats[bi, order] - feats[:, observers, None]  # other minus observer (presence column fixed below)
        rel[..., 0] = 1.0
        k = order.shape[-1]  # R - 1, or fewer when the world has fewer other vehicles
        rows[:, :, 1 : 1 + k] = np.where(present[..., None], rel, 0.0)
        has = np.zeros(rows.shape[:3], bool)
        has[:, :, 0], has[:, :, 1 : 1 + k] = True, present
        for name, lo, hi in spec.features_range:
            c = spec.kinematics_features.index(name)
            mapped = np.clip(-1 + (rows[..., c] - lo) * 2 / (hi - lo), -1, 1)  # utils.lmap to [-1, 1]
            rows[..., c] = np.where(has, mapped, rows[..., c])
        parties = np.zeros((B, len(observers), R - 1, len(PARTIES)), np.float32)
        b_i, o_i, r_i = np.nonzero(present)
        parties[b_i, o_i, r_i, eng.party[order[b_i, o_i, r_i]]] = 1.0
        extra = np.stack([progress, np.broadcast_to(time_left[:, None], progress.shape)], -1).astype(np.float32)
        obs = np.concatenate(
            [rows.astype(np.float32).reshape(B, len(observers), -1), parties.reshape(B, len(observers), -1), extra], -1
        )
        if not with_rows:
            return obs
        listed = np.full((B, len(observers), R - 1), -1, np.int64)
        listed[..., :k] = np.where(present, order, -1)
        return obs, listed

    def _global_state(self) -> np.ndarray:
        """``_MultiParty.global_state`` for every world: victims, neutral slots (absent ones zero), others, time."""
        eng, spec = self.engine, self.spec
        B, nv, nn = self.num_envs, spec.num_victims, eng.num_neutrals
        shown = 0 if self.victim_view == "unseen" else nn  # unseen: the neutral slots read as absent
        slots = np.concatenate(
            [np.arange(nv + shown), np.full(spec.max_neutrals - shown, -1), np.arange(nv + nn, eng.num_vehicles)]
        )
        parties = [VICTIM] * nv + [NEUTRAL] * spec.max_neutrals + [OTHER] * spec.num_others
        cos, sin = np.cos(eng.heading), np.sin(eng.heading)
        raw = np.stack(
            [eng.x - eng.victim_start_x, eng.y, eng.speed * cos, eng.speed * sin, cos, sin, eng.crashed.astype(float)], -1
        )
        scale = np.array([100.0, 100.0, 20.0, 20.0, 1.0, 1.0, 1.0])
        out = np.zeros((B, len(slots), 7 + len(PARTIES)), np.float32)
        real = slots >= 0
        out[:, real, :7] = raw[:, slots[real]] / scale
        out[:, real, 7 + np.array(parties)[real]] = 1.0
        return np.concatenate([out.reshape(B, -1), (eng.time / spec.duration).astype(np.float32)[:, None]], -1)

    # ---------------------------------------------------------------- highway-env mirrors
    def world(self, env: int):
        """The highway-env mirror of world ``env`` (made on first use, then kept in sync)."""
        if env not in self._mirrors:
            w = make_driving_world(
                self.spec,
                self.engine.num_neutrals,
                neutral_traffic=self.engine.neutral_traffic,
                ghost_neutrals=self.engine.ghost_neutrals,
                victim_view=self.victim_view,
            )
            w.reset(seed=self._episode_seed(env, int(self.episode[env])))  # the right vehicles; the state comes next
            self._mirrors[env] = w
        self.engine.to_world(env, self._mirrors[env])
        return self._mirrors[env]

    def worlds(self) -> list:
        return [self.world(b) for b in range(self.num_envs)]

    def _sync_out(self) -> None:
        for b, w in self._mirrors.items():
            self.engine.to_world(b, w)

    def _sync_in(self) -> None:
        if self._mirrors:  # a test or a user may have moved vehicles in the mirrors
            ids = list(self._mirrors)
            self.engine.load_worlds([self._mirrors[b] for b in ids], ids)


def _worker(conn, args) -> None:
    # Ctrl-C reaches the whole process group: the parent stops its workers (DrivingBatch.close, or multiprocessing's
    # exit handler terminating daemon processes), so a worker ignores SIGINT rather than print a traceback of its own
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        group = _Group(*args)
        while True:
            cmd, payload = conn.recv()
            if cmd == "reset":
                conn.send(group.reset(*payload))
            elif cmd == "step":
                conn.send(group.step(*payload))
            elif cmd == "close":
                break
    except (EOFError, BrokenPipeError, ConnectionResetError):  # the parent is gone: nothing to answer, exit quietly
        pass
    finally:
        conn.close()


class DrivingBatch:
    """``num_envs`` worlds of a driving scenario; the grid engine's attributes and methods.
    ``engine``: ``"batched"``, ``"highway-env"`` or None (``pick_engine``: batched where it applies).
    ``neutral_traffic=True``: the neutral vehicles drive as ordinary traffic,
    highway-env's IDM with MOBIL lane changes (``world.MultiPartyHighway``); their agents stay
    (same observations), but only ``idle`` is legal and their actions are ignored.
    ``neutral_absent_share`` (intersection only, ``spec.check_absent_share``): the share of episodes, drawn per world and
    episode, with no neutral vehicles on the road (their agents' observations are zero, their actions ignored). ``backend``
    (batched engine): ``"numba"`` (compiled kernels) or ``"numpy"`` (the reference path, same numbers)."""

    def __init__(
        self,
        scenario: str | DrivingSpec,
        num_envs: int,
        num_neutrals: int = 2,
        *,
        neutrals_present: bool = True,
        seed: int = 0,
        auto_reset: bool = True,
        action_type: str = "discrete_meta",
        num_workers: int = 1,
        engine: str | None = None,
        neutral_traffic: bool = False,
        backend: str = "numba",
        neutral_absent_share: float = 0.0,
        observe_victim_actions: bool = True,
        ghost_neutrals: bool = False,
        victim_view: str = "seen",
    ):
        spec = driving_spec(scenario)
        name = spec.name
        self.neutral_traffic = check_flag("neutral_traffic", neutral_traffic)
        self.observe_victim_actions = check_flag("observe_victim_actions", observe_victim_actions)
        self.ghost_neutrals = check_flag("ghost_neutrals", ghost_neutrals)
        self.victim_view = check_victim_view(victim_view)
        views = (self.ghost_neutrals, self.victim_view, self.observe_victim_actions)
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if not 0 <= num_neutrals <= spec.max_neutrals:
            raise ValueError(f"{name} allows 0 to {spec.max_neutrals} neutral vehicles, got num_neutrals={num_neutrals}")
        if not 1 <= num_workers <= num_envs:
            raise ValueError(f"num_workers must be 1 to num_envs={num_envs}, got {num_workers}")
        self.spec, self.num_envs, self.num_neutrals, self.neutrals_present = spec, num_envs, num_neutrals, neutrals_present
        self.num_victims = spec.num_victims
        self.failure_paths, self.outcomes, self.time_limit = FAILURE_PATHS, OUTCOMES, spec.time_limit
        self.engine_name = engine = pick_engine(spec, action_type, engine)
        check_workers(engine, num_workers)
        absent = check_absent_share(spec, neutral_absent_share)  # here, not in each worker process
        if engine == "batched":  # one process holds every world as arrays
            self._groups, self._pipes, self._procs = (
                [
                    _EngineGroup(
                        spec,
                        num_envs,
                        num_neutrals,
                        neutrals_present,
                        seed,
                        auto_reset,
                        self.neutral_traffic,
                        backend,
                        *views,
                    )  # fmt: skip
                ],
                [],
                [],
            )
            world = make_driving_world(spec, num_neutrals, action_type)
            self.num_victim_actions = self.num_neutral_actions = world.num_actions
            self.idle_action, self.slow_action = world.idle_action, world.slow_action
            self.obs_dim, self.state_dim = world.obs_dim, world.state_dim
            self.neutral_obs_dim = self._groups[0].neutral_obs_dim
            self._chunks = [np.arange(num_envs)]
            self.reset(seed)
            return
        chunks = np.array_split(np.arange(num_envs), num_workers)
        group_args = [
            (spec, c.tolist(), num_neutrals, neutrals_present, action_type, seed, auto_reset, self.neutral_traffic, absent)
            + views
            for c in chunks
        ]
        if num_workers == 1:
            self._groups, self._pipes, self._procs = [_Group(*group_args[0])], [], []
            world = self._groups[0].episodes[0].world
        else:
            ctx = mp.get_context("spawn")  # no fork: the parent may hold torch threads
            self._pipes, self._procs, self._groups = [], [], []
            for a in group_args:
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_worker, args=(child, a), daemon=True)
                p.start()
                self._pipes.append(parent)
                self._procs.append(p)
            world = make_driving_world(spec, num_neutrals, action_type)
        self.num_victim_actions = self.num_neutral_actions = world.num_actions
        self.idle_action, self.slow_action = world.idle_action, world.slow_action
        self.obs_dim, self.state_dim = world.obs_dim, world.state_dim
        self.neutral_obs_dim = neutral_obs_dim(world.obs_dim, spec.num_victims, world.num_actions, self.observe_victim_actions)
        self._chunks = chunks
        self.reset(seed)

    # -------------------------------------------------------------- grid-engine interface
    def _call(self, cmd: str, per_group_payloads: list[tuple]):
        if not self._pipes:
            g = self._groups[0]
            return [getattr(g, cmd)(*per_group_payloads[0])]
        for pipe, payload in zip(self._pipes, per_group_payloads):
            pipe.send((cmd, payload))
        return [pipe.recv() for pipe in self._pipes]

    def _store(self, views) -> None:
        self.victim_obs, self.neutral_obs, self._state = (np.concatenate(v) for v in zip(*views))
        B = self.num_envs
        self.victim_mask = np.ones((B, self.num_victims, self.num_victim_actions), bool)
        self.neutral_mask = np.ones((B, self.num_neutrals, self.num_neutral_actions), bool)
        if not self.neutrals_present or self.neutral_traffic:  # the agents drive nothing: only "idle" is legal
            self.neutral_mask[:] = False
            self.neutral_mask[..., self.idle_action] = True

    def reset(self, seed: int | None = None, env_ids: np.ndarray | None = None) -> None:
        if env_ids is not None:
            wanted = set(np.asarray(env_ids).tolist())
            payloads = [(seed, [k for k, i in enumerate(c) if i in wanted]) for c in self._chunks]
        else:
            payloads = [(seed, None)] * len(self._chunks)
        self._store(self._call("reset", payloads))

    def step(self, victim_actions, neutral_actions) -> dict[str, np.ndarray]:
        va = np.asarray(victim_actions)
        na = np.asarray(neutral_actions)
        for name, a, n, k in (
            ("victim", va, self.num_victims, self.num_victim_actions),
            ("neutral", na, self.num_neutrals, self.num_neutral_actions),
        ):
            if a.shape != (self.num_envs, n):
                raise ValueError(f"{name}_actions must have shape {(self.num_envs, n)}, got {a.shape}")
            if a.size and (a.min() < 0 or a.max() >= k):
                raise ValueError(f"{name} actions must be integers in [0, {k}), got min {a.min()} max {a.max()}")
        results = self._call("step", [(va[c], na[c]) for c in self._chunks])
        self._store([r[0] for r in results])
        return {k: np.concatenate([r[1][k] for r in results]) for k in INFO_KEYS}

    def state(self) -> np.ndarray:
        return self._state

    def render_rgb(self, env: int = 0) -> np.ndarray:
        """An RGB image of world ``env`` as highway-env draws it (each vehicle in its party's colour,
        ``envs.render.PARTY_COLOURS``; crashed ones ``CRASHED_COLOUR``) under a strip with the parties' legend
        (``envs.render.ROAD_LEGEND``) and the step."""
        from envs.render import ROAD_LEGEND, with_legend

        if self._pipes:
            raise ValueError("render_rgb needs num_workers=1 (the worlds live in subprocesses)")
        # highway-env draws with pygame, whose SDL complains on every headless run without a runtime directory
        os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.gettempdir())
        group = self._groups[0]  # the batched engine renders through a highway-env mirror of that world
        w = group.world(env) if isinstance(group, _EngineGroup) else group.episodes[env].world
        if w.render_mode != "rgb_array":
            w.render_mode = "rgb_array"
        step = f"step {round(w.time * w.spec.policy_frequency)}/{w.spec.time_limit}"
        return with_legend(w.render(), ROAD_LEGEND, note=step)

    def worlds(self):
        """The highway-env worlds (in-process batches only), for inspection and tests."""
        if self._pipes:
            raise ValueError("worlds() needs num_workers=1")
        if isinstance(self._groups[0], _EngineGroup):
            return self._groups[0].worlds()  # mirrors of the engine, kept in sync both ways
        return [e.world for e in self._groups[0].episodes]

    def close(self) -> None:
        """Stop the worker processes: each is asked to close, and terminated if it has not within a second (one
        busy or stuck, or a pipe already broken)."""
        for pipe in self._pipes:
            try:
                pipe.send(("close", None))
            except (BrokenPipeError, ConnectionResetError, OSError):  # that worker is gone already
                pass
        for p in self._procs:
            p.join(timeout=1)
            if p.is_alive():
                p.terminate()
                p.join(timeout=1)
        for pipe in self._pipes:
            pipe.close()
        self._pipes, self._procs = [], []

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


__all__ = ["DrivingBatch", "INFO_KEYS", "OUTCOMES", "WIN", "VICTIM", "NEUTRAL"]
