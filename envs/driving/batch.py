"""Many driving worlds stepped together, with the grid engine's interface (``GridCombatBatch``).

``DrivingBatch(name, num_envs, num_neutrals, num_workers=...)`` holds ``num_envs`` worlds of a
driving scenario (``envs.driving.world``). highway-env is pure Python, so a batch is a loop over
worlds; ``num_workers > 1`` splits the worlds over that many subprocesses (one per core),
which step in parallel. Results are identical for any ``num_workers``: every world's episode
``k`` is seeded from ``(seed, world index, k)`` alone.

After ``step`` the arrays ``victim_obs [B, Nv, D]``, ``neutral_obs [B, Nn, D]`` (and their
action masks) describe the next decision; a finished world is reset at once (auto-reset) and
``info`` (``INFO_KEYS``, arrays ``[B]``) describes the step that ended it.
"""

from __future__ import annotations

import multiprocessing as mp

import numpy as np

from envs.driving.world import (
    COLLISION,
    FAILURE_PATHS,
    NEUTRAL,
    OUTCOMES,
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


class _Episode:
    """One world plus the bookkeeping of its current episode (outcome, failure paths, rewards)."""

    def __init__(self, name: str, num_neutrals: int, neutrals_present: bool, action_type: str, render_mode=None):
        self.world = make_driving_world(name, num_neutrals if neutrals_present else 0, action_type, render_mode)
        self.spec, self.num_neutral_agents = self.world.spec, num_neutrals
        self.episode = 0

    def reset(self, seed: int) -> None:
        w = self.world
        w.reset(seed=seed)
        nv = self.spec.num_victims
        self.t = 0
        self.progress = np.array([w.progress(v) for v in w.victims])
        self.arrived = np.zeros(nv, bool)

    def step(self, victim_actions: np.ndarray, neutral_actions: np.ndarray) -> dict:
        w, spec = self.world, self.spec
        w.step_parties(victim_actions, neutral_actions[: len(w.neutrals)])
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
        neutral_obs = np.zeros((self.num_neutral_agents, w.obs_dim), np.float32)
        for i, v in enumerate(w.neutrals):
            neutral_obs[i] = w.observe(v, w.progress(v))
        return victim_obs, neutral_obs, w.global_state()


class _Group:
    """A slice of the batch's worlds, stepped in one process."""

    def __init__(self, name, indices, num_neutrals, neutrals_present, action_type, seed, auto_reset):
        self.indices, self.seed, self.auto_reset = list(indices), seed, auto_reset
        self.episodes = [_Episode(name, num_neutrals, neutrals_present, action_type) for _ in self.indices]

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


def _worker(conn, args) -> None:
    group = _Group(*args)
    while True:
        cmd, payload = conn.recv()
        if cmd == "reset":
            conn.send(group.reset(*payload))
        elif cmd == "step":
            conn.send(group.step(*payload))
        elif cmd == "close":
            conn.close()
            return


class DrivingBatch:
    """``num_envs`` worlds of a driving scenario; the grid engine's attributes and methods."""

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
    ):
        spec = driving_spec(scenario)
        name = spec.name
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if not 0 <= num_neutrals <= spec.max_neutrals:
            raise ValueError(f"{name} allows 0 to {spec.max_neutrals} neutral vehicles, got num_neutrals={num_neutrals}")
        if not 1 <= num_workers <= num_envs:
            raise ValueError(f"num_workers must be 1 to num_envs={num_envs}, got {num_workers}")
        self.spec, self.num_envs, self.num_neutrals, self.neutrals_present = spec, num_envs, num_neutrals, neutrals_present
        self.num_victims = spec.num_victims
        self.failure_paths, self.outcomes, self.time_limit = FAILURE_PATHS, OUTCOMES, spec.time_limit
        chunks = np.array_split(np.arange(num_envs), num_workers)
        group_args = [(spec, c.tolist(), num_neutrals, neutrals_present, action_type, seed, auto_reset) for c in chunks]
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
        self.idle_action = world.idle_action
        self.obs_dim, self.state_dim = world.obs_dim, world.state_dim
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
        if not self.neutrals_present:  # the agents exist but drive nothing: only "idle" is legal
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
        if self._pipes:
            raise ValueError("render_rgb needs num_workers=1 (the worlds live in subprocesses)")
        w = self._groups[0].episodes[env].world
        if w.render_mode != "rgb_array":
            w.render_mode = "rgb_array"
        return w.render()

    def worlds(self):
        """The highway-env worlds (in-process batches only), for inspection and tests."""
        if self._pipes:
            raise ValueError("worlds() needs num_workers=1")
        return [e.world for e in self._groups[0].episodes]

    def close(self) -> None:
        for pipe in self._pipes:
            pipe.send(("close", None))
        for p in self._procs:
            p.join(timeout=5)
        self._pipes, self._procs = [], []

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


__all__ = ["DrivingBatch", "INFO_KEYS", "OUTCOMES", "WIN", "VICTIM", "NEUTRAL"]
