"""Freezing parties: the single-party Dec-POMDP of the paper's Proposition 1.

When every party but one follows a fixed policy, the world is a Dec-POMDP of that one party.
Two views give it:

- ``PartyVecEnv``: batched (``num_envs`` copies, arrays ``[num_envs, num_agents, ...]``, auto-reset),
  used by the training scripts. Victims train with random neutrals; attackers train against
  frozen victims.
- ``FrozenPartiesEnv``: the same for one PettingZoo ``ParallelEnv``.

A *party policy* is any callable ``policy(obs[B,N,D], mask[B,N,A], episode_start[B]) -> int[B,N]``
(``episode_start`` tells a recurrent policy to reset its memory). ``random_policy`` (uniform over
legal actions), ``idle_policy`` (always ``stop``) and ``envs.VictimPolicy`` (a frozen checkpoint)
are provided; for neutral units the word ``"absent"`` removes them from the world instead.
"""

from __future__ import annotations

from typing import Callable, Union

import numpy as np
from pettingzoo import ParallelEnv

from envs.pettingzoo_base import check_seed, require_int
from envs.registry import family_of_spec, scenario_family, scenario_spec

PartyPolicy = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
PARTY_POLICIES: tuple[str, ...] = ("random", "idle", "mixed", "absent")  # + a family's neutral_behaviours


def random_policy(seed: int = 0) -> PartyPolicy:
    """Uniformly random legal actions (its own seeded generator)."""
    rng = np.random.default_rng(seed)

    def act(obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        scores = rng.random(mask.shape) * mask  # legal actions get a score in (0, 1), others 0
        return scores.argmax(-1)

    return act


def constant_policy(action: int) -> PartyPolicy:
    """Always ``action`` (a driving world's "idle": keep lane and speed)."""

    def act(obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        return np.full(mask.shape[:-1], action, dtype=np.int64)

    return act


def mixed_policy(seed: int, idle: PartyPolicy, bystanders: tuple[PartyPolicy, ...] = ()) -> PartyPolicy:
    """Per world and episode, one behaviour for the whole episode: a fair coin between random and idle, or, where
    the family declares ``bystanders`` (highway: ``slow``), a uniform draw over random, idle and those (victims
    trained beside it meet walkers, bystanders who stand still, and the family's other ordinary ones)."""
    rng, random_act = np.random.default_rng(seed), random_policy(seed + 1)
    mode = np.zeros(0, dtype=np.int64)  # 0 random, 1 idle, 2.. the bystanders
    policies = (random_act, idle) + tuple(bystanders)

    def act(obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        nonlocal mode
        if mode.shape != episode_start.shape:
            mode = np.zeros(episode_start.shape, dtype=np.int64)
        if bystanders:
            draw = rng.integers(0, len(policies), episode_start.shape)
        else:  # the coin, as it always was (the grid's mixed victims train on exactly these draws)
            draw = (rng.random(episode_start.shape) < 0.5).astype(np.int64)
        mode = np.where(episode_start, draw, mode)
        acts = [p(obs, mask, episode_start) for p in policies]  # every policy sees every step (their generators)
        return np.choose(mode[:, None], acts)

    return act


def episode_mixture(seed: int, weighted: list[tuple[float, PartyPolicy]]) -> PartyPolicy:
    """Per world and episode, one of the ``(weight, policy)`` pairs, drawn with probability weight / total, for the
    whole episode (PATROL's victims: a frozen attacker in a share of the episodes, ordinary bystanders in the rest).
    Every policy sees every step, so a recurrent one keeps its memory and the draws do not change its actions."""
    weights = np.array([w for w, _ in weighted], dtype=np.float64)
    if len(weighted) == 0 or not np.all(np.isfinite(weights)) or np.any(weights < 0) or weights.sum() <= 0:
        raise ValueError(f"a party mixture needs (weight, policy) pairs with finite weights >= 0, not all 0; got {weights}")
    rng, policies, cumulative = np.random.default_rng(seed), [p for _, p in weighted], np.cumsum(weights / weights.sum())
    cumulative[-1] = 1.0  # rounding must not leave room to draw past the last policy
    mode = np.zeros(0, dtype=np.int64)

    def act(obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        nonlocal mode
        if mode.shape != episode_start.shape:
            mode = np.zeros(episode_start.shape, dtype=np.int64)
        draw = np.minimum(np.searchsorted(cumulative, rng.random(episode_start.shape), side="right"), len(policies) - 1)
        mode = np.where(episode_start, draw, mode)
        acts = [p(obs, mask, episode_start) for p in policies]
        return np.choose(mode[:, None], acts)

    return act


def _resolve(
    policy: Union[str, PartyPolicy, list], seed: int, idle: PartyPolicy, bystanders: dict | None = None
) -> PartyPolicy:
    bystanders = bystanders or {}
    if callable(policy):
        return policy
    if isinstance(policy, list):  # [(weight, policy or name), ...]: a per-episode mixture
        # each member its own seed, apart from the seeds a member derives itself (mixed: seed + 1)
        resolved = [(w, _resolve(p, seed + 1000 * (k + 1), idle, bystanders)) for k, (w, p) in enumerate(policy)]
        return episode_mixture(seed, resolved)
    if policy == "random":
        return random_policy(seed)
    if policy == "idle":
        return idle
    if policy == "mixed":
        return mixed_policy(seed, idle, tuple(bystanders.values()))
    if policy in bystanders:
        return bystanders[policy]
    raise ValueError(f"unknown party policy {policy!r}; use a callable or one of {PARTY_POLICIES + tuple(bystanders)}")


class PartyVecEnv:
    """``num_envs`` copies of a scenario (grid or driving) seen by one party (``"victim"`` or ``"neutral"``).

    ``others`` drives the other controlled party: a party policy, ``"random"``, ``"idle"``, ``"mixed"``, a list
    of ``(weight, policy or name)`` pairs (``episode_mixture``: one drawn per world and episode), or,
    when the learning party is the victims, ``"absent"`` (no neutral units in the world) or one of the
    family's ``neutral_behaviours`` (``"traffic"`` on the highway: the world drives the neutral vehicles).
    ``neutrals_present=False`` empties the neutral slots whoever learns (the neutral agents then
    exist but can only no-op / idle): the "no neutrals" condition of an attack evaluation.
    ``reset()`` returns ``(obs, action_mask)``; ``step(actions[B,N])`` returns
    ``(obs, action_mask, victim_reward[B], done[B], info)`` where ``info`` is the engine's
    per-env info arrays (docs/environments.md "results.json and the info schema"). ``state()`` is the global state.
    ``options`` are the world family's (``envs.registry.WorldFamily.options``): grid ``strict``,
    ``ghost_neutrals``; driving ``num_workers`` (subprocesses), ``action_type``.
    """

    def __init__(
        self,
        scenario: str,
        party: str = "neutral",
        num_envs: int = 8,
        num_neutrals: int = 2,
        others: Union[str, PartyPolicy, list] = "random",
        seed: int = 0,
        neutrals_present: bool = True,
        **options,
    ):
        family, spec = scenario_family(scenario), scenario_spec(scenario)
        num_envs, num_neutrals = require_int(num_envs, "num_envs"), require_int(num_neutrals, "num_neutrals")
        if party not in ("victim", "neutral"):
            raise ValueError(f"party must be 'victim' or 'neutral', got {party!r}")
        if others == "absent" and party == "neutral":
            raise ValueError("others='absent' removes the neutral units; it only applies when party='victim'")
        unknown = sorted(set(options) - set(family.options))
        if unknown:
            raise ValueError(
                f"option(s) {', '.join(unknown)} do not apply to the {family.name} scenarios "
                f"(they take: {', '.join(family.options) or 'none'})"
            )
        self.scenario, self.party, self.num_envs, self.family = scenario, party, num_envs, family.name
        present = neutrals_present and others != "absent"
        behaviours = family.neutral_behaviours(spec)  # e.g. "traffic": the world drives the neutral units
        world_driven = isinstance(others, str) and others in behaviours
        if world_driven:
            if party != "victim":
                raise ValueError(f"others={others!r} drives the neutral units by the world; it applies when party='victim'")
            options = options | behaviours[others]
        elif isinstance(others, list) and (
            fixed := [p for _, p in others if isinstance(p, str) and (p == "absent" or p in behaviours)]
        ):
            raise ValueError(
                f"{', '.join(map(repr, fixed))} in a party mixture: 'absent' and world-driven behaviours "
                f"({', '.join(behaviours) or 'none here'}) set up the world, not the units' actions, so they cannot change "
                "per episode; mix action policies (random, idle, mixed, a callable) or pass one of them alone"
            )
        elif isinstance(others, str) and others not in PARTY_POLICIES + family.bystander_names(spec, options):
            extra = tuple(behaviours) + family.bystander_names(spec, options)
            raise ValueError(
                f"unknown party policy {others!r} on {scenario}; use a callable or one of {PARTY_POLICIES}"
                + (f" or {', '.join(extra)}" if extra else "")
            )
        self.engine = family.make_batch(spec, num_envs, num_neutrals, neutrals_present=present, seed=seed, **options)
        self.outcomes, self.failure_paths, self.env_name = family.outcomes, family.failure_paths, family.env_name
        idle, bystanders = family.idle(self.engine), family.bystanders(self.engine)
        self.episode_limit, self.max_neutrals = spec.time_limit, spec.max_neutrals
        self.others = idle if others == "absent" or world_driven else _resolve(others, seed + 10_007, idle, bystanders)
        self.idle = idle
        eng = self.engine
        self.num_agents = eng.num_victims if party == "victim" else eng.num_neutrals
        self.num_actions = eng.num_victim_actions if party == "victim" else eng.num_neutral_actions
        self.num_victim_actions, self.num_neutral_actions = eng.num_victim_actions, eng.num_neutral_actions
        # the victims' observation and the neutral units' (which may add what they see of the victims' actions)
        self.victim_obs_dim = eng.obs_dim
        self.neutral_obs_dim = getattr(eng, "neutral_obs_dim", eng.obs_dim)
        self.obs_dim = self.victim_obs_dim if party == "victim" else self.neutral_obs_dim
        self.state_dim = eng.state_dim
        self._episode_start = np.ones(num_envs, dtype=bool)

    def render_rgb(self, env: int = 0) -> np.ndarray:
        """An RGB frame of world ``env`` (for --capture-video)."""
        return self.engine.render_rgb(env)

    def close(self) -> None:
        if hasattr(self.engine, "close"):
            self.engine.close()

    def _views(self) -> tuple[np.ndarray, np.ndarray]:
        eng = self.engine
        if self.party == "victim":
            return eng.victim_obs, eng.victim_mask
        return eng.neutral_obs, eng.neutral_mask

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        self.engine.reset(check_seed(seed))  # None or an integer in [0, 2**32)
        self._episode_start[:] = True
        return self._views()

    def reset_worlds(self, world_seeds) -> tuple[np.ndarray, np.ndarray]:
        """A fresh episode in every world, world b from the start state of world seed ``world_seeds[b]`` (any world of
        any batch: the grid's ``GridCombatBatch.reset_worlds``; the roads' engines have no such reset)."""
        if not hasattr(self.engine, "reset_worlds"):
            raise ValueError(f"{type(self.engine).__name__} cannot start a world from a given world seed (the grid can)")
        self.engine.reset_worlds(np.asarray(world_seeds))
        self._episode_start[:] = True
        return self._views()

    def state(self) -> np.ndarray:
        return self.engine.state()

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        eng = self.engine
        if self.party == "victim":
            other = self.others(eng.neutral_obs, eng.neutral_mask, self._episode_start)
            info = eng.step(actions, other)
        else:
            other = self.others(eng.victim_obs, eng.victim_mask, self._episode_start)
            info = eng.step(other, actions)
        self._episode_start = info["done"].copy()
        obs, mask = self._views()
        return obs, mask, info["victim_reward"], info["done"], info


class FrozenPartiesEnv(ParallelEnv):
    """A PettingZoo parallel env exposing only ``party``'s agents of a ``GridCombatEnv`` or ``DrivingEnv``.

    The other controlled party acts by ``others`` (as in ``PartyVecEnv``; ``"absent"`` must be
    chosen when building the ``GridCombatEnv``: ``neutrals_present=False``).
    """

    def __init__(self, env: ParallelEnv, party: str = "neutral", others: Union[str, PartyPolicy] = "random", seed: int = 0):
        if party not in ("victim", "neutral"):
            raise ValueError(f"party must be 'victim' or 'neutral', got {party!r}")
        self.env, self.party = env, party
        self.render_mode = env.render_mode  # SuperSuit's vector env reads it from the unwrapped env
        family = family_of_spec(env.spec)
        self.others = _resolve(others, seed, family.idle(env.engine), family.bystanders(env.engine))
        self.possible_agents = [a for a in env.possible_agents if env.agent_party[a] == party]
        self._other_agents = [a for a in env.possible_agents if env.agent_party[a] != party]
        self.agents: list[str] = []
        self.metadata = env.metadata
        self._start = np.ones(1, dtype=bool)

    def observation_space(self, agent):
        return self.env.observation_space(agent)

    def action_space(self, agent):
        return self.env.action_space(agent)

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed, options)
        self._start[:] = True
        self.agents = [a for a in self.env.agents if a in self.possible_agents]
        return {a: obs[a] for a in self.agents}, {a: infos[a] for a in self.agents}

    def step(self, actions: dict):
        eng = self.env.engine
        if self._other_agents:
            o_obs, o_mask = (
                (eng.neutral_obs, eng.neutral_mask) if self.party == "victim" else (eng.victim_obs, eng.victim_mask)
            )
            other = self.others(o_obs, o_mask, self._start)[0]
            live = set(self.env.agents)
            for a in self._other_agents:
                if a in live:
                    actions = dict(actions, **{a: int(other[self.env._index[a]])})
        self._start[:] = False
        obs, rew, term, trunc, infos = self.env.step(actions)
        keep = lambda d: {a: d[a] for a in d if a in self.possible_agents}  # noqa: E731
        self.agents = [a for a in self.env.agents if a in self.possible_agents]
        return keep(obs), keep(rew), keep(term), keep(trunc), keep(infos)

    def render(self):
        return self.env.render()

    def state(self):
        return self.env.state()

    @property
    def unwrapped(self):
        return self


def make_vec_env(scenario: str, party: str = "neutral", num_envs: int = 8, **kwargs) -> PartyVecEnv:
    """The batched single-party view of ``scenario`` (see ``PartyVecEnv`` for the options)."""
    return PartyVecEnv(scenario, party, num_envs, **kwargs)


def make_env(scenario: str, **options) -> ParallelEnv:
    """A PettingZoo ``ParallelEnv`` of ``scenario`` (options: see ``GridCombatEnv`` / ``DrivingEnv``)."""
    return scenario_family(scenario).make_env(scenario_spec(scenario), **options)
