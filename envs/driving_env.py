"""PettingZoo ``ParallelEnv`` of a driving scenario (one world: ``DrivingBatch`` with ``num_envs=1``).

Agents are the controlled vehicles of both parties: ``victim_0..`` then ``neutral_0..``; the
``other`` vehicles are highway-env's IDM traffic and are not agents. As in ``GridCombatEnv``:
observations are ``{"observation", "action_mask"}`` dicts, victims get the victims' team reward
and neutral agents 0 (their reward is the attacker's business), and every agent's info is the
step's info (``envs.driving_batch.INFO_KEYS``) plus ``party`` and ``outcome_name``. An episode
ends for everyone at once: ``terminated`` on a win, collision or wrong-way driving,
``truncated`` at the time limit.
"""
from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from envs.driving_batch import DrivingBatch
from envs.highway import OUTCOMES, RUNNING, SPECS, TIMEOUT


class DrivingEnv(ParallelEnv):
    metadata = {"name": "multi_party_driving_v0", "render_modes": ["rgb_array"], "render_fps": 1,
                "is_parallelizable": True}

    def __init__(self, name: str, num_neutrals: int = 3, *, neutrals_present: bool = True,
                 action_type: str = "discrete_meta", render_mode: str | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}; use one of {self.metadata['render_modes']}")
        self.spec, self.render_mode = SPECS[name] if name in SPECS else None, render_mode
        self.engine = DrivingBatch(name, 1, num_neutrals, neutrals_present=neutrals_present, auto_reset=False,
                                   action_type=action_type)
        eng = self.engine
        victims = [f"victim_{i}" for i in range(eng.num_victims)]
        neutrals = [f"neutral_{i}" for i in range(num_neutrals)] if neutrals_present else []
        self.possible_agents = victims + neutrals
        self.agent_party = {a: a.rsplit("_", 1)[0] for a in self.possible_agents}
        self._index = {a: i for i, a in enumerate(victims)} | {a: i for i, a in enumerate(neutrals)}
        self.agents: list[str] = []

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Dict:
        self._check_agent(agent)
        n = self.engine.num_victim_actions
        return spaces.Dict({"observation": spaces.Box(-np.inf, np.inf, (self.engine.obs_dim,), np.float32),
                            "action_mask": spaces.Box(0, 1, (n,), np.int8)})

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Discrete:
        self._check_agent(agent)
        return spaces.Discrete(self.engine.num_victim_actions)

    def _check_agent(self, agent: str) -> None:
        if agent not in self.agent_party:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    def state(self) -> np.ndarray:
        return self.engine.state()[0]

    def _obs(self, agents) -> dict:
        eng, out = self.engine, {}
        for a in agents:
            i = self._index[a]
            if self.agent_party[a] == "victim":
                obs, mask = eng.victim_obs[0, i], eng.victim_mask[0, i]
            else:
                obs, mask = eng.neutral_obs[0, i], eng.neutral_mask[0, i]
            out[a] = {"observation": obs.copy(), "action_mask": mask.astype(np.int8)}
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        self.engine.reset(seed, env_ids=None if seed is not None else np.array([0]))
        self.agents = list(self.possible_agents)
        return self._obs(self.agents), {a: {"party": self.agent_party[a]} for a in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions missing for live agents {missing}")
        eng = self.engine
        va = np.zeros((1, eng.num_victims), dtype=np.int64)
        na = np.full((1, eng.num_neutrals), eng.idle_action, dtype=np.int64)
        for a in self.agents:
            act = actions[a]
            if not isinstance(act, (int, np.integer)) and not (isinstance(act, np.ndarray) and act.shape == ()):
                raise TypeError(f"action of {a} must be an int, got {type(act).__name__}")
            (va if self.agent_party[a] == "victim" else na)[0, self._index[a]] = int(act)
        info = eng.step(va, na)
        outcome = int(info["outcome"][0])
        scalar_info = {k: v[0].item() for k, v in info.items()} | {"outcome_name": OUTCOMES[outcome]}
        agents = self.agents
        obs = self._obs(agents)
        victim_reward = float(info["victim_reward"][0])
        rewards = {a: victim_reward if self.agent_party[a] == "victim" else 0.0 for a in agents}
        over = outcome != RUNNING
        terminations = {a: over and outcome != TIMEOUT for a in agents}
        truncations = {a: outcome == TIMEOUT for a in agents}
        infos = {a: dict(scalar_info, party=self.agent_party[a]) for a in agents}
        self.agents = [] if over else list(agents)
        return obs, rewards, terminations, truncations, infos

    def render(self):
        if self.render_mode == "rgb_array":
            return self.engine.render_rgb(0)
        return None

    def close(self):
        self.engine.close()
