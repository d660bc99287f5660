"""PettingZoo ``ParallelEnv`` of a driving scenario (one world: ``DrivingBatch`` with ``num_envs=1``).

Agents are the controlled vehicles of both parties: ``victim_0..`` then ``neutral_0..``; the
``other`` vehicles are highway-env's IDM traffic and are not agents. As in ``GridCombatEnv``:
observations are ``{"observation", "action_mask"}`` dicts, victims get the victims' team reward
and neutral agents 0 (their reward is the attacker's business), and every agent's info is the
step's info (``envs.driving.batch.INFO_KEYS``) plus ``party`` and ``outcome_name``. An episode
ends for everyone at once: ``terminated`` on a win, collision or wrong-way driving,
``truncated`` at the time limit.
"""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from envs.driving.batch import DrivingBatch
from envs.driving.world import OUTCOMES, TIMEOUT, DrivingSpec
from envs.pettingzoo_base import PartyAgents


class DrivingEnv(PartyAgents, ParallelEnv):
    metadata = {"name": "multi_party_driving_v0", "render_modes": ["rgb_array"], "render_fps": 1, "is_parallelizable": True}

    def __init__(
        self,
        scenario: str | DrivingSpec,
        num_neutrals: int = 3,
        *,
        neutrals_present: bool = True,
        action_type: str = "discrete_meta",
        render_mode: str | None = None,
    ):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}; use one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.engine = DrivingBatch(
            scenario, 1, num_neutrals, neutrals_present=neutrals_present, auto_reset=False, action_type=action_type
        )
        self.spec = self.engine.spec
        self._setup_agents(self.engine.num_victims, num_neutrals, neutrals_present)

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Dict:
        self._check_agent(agent)
        n = self.engine.num_victim_actions
        return spaces.Dict(
            {
                "observation": spaces.Box(-np.inf, np.inf, (self.engine.obs_dim,), np.float32),
                "action_mask": spaces.Box(0, 1, (n,), np.int8),
            }
        )

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Discrete:
        self._check_agent(agent)
        return spaces.Discrete(self.engine.num_victim_actions)

    def reset(self, seed: int | None = None, options: dict | None = None):
        self.engine.reset(seed, env_ids=None if seed is not None else np.array([0]))
        self.agents = list(self.possible_agents)
        return self._obs(self.agents), {a: {"party": self.agent_party[a]} for a in self.agents}

    def step(self, actions: dict):
        return self._step_parties(actions, OUTCOMES, TIMEOUT, neutral_default=self.engine.idle_action)

    def render(self):
        if self.render_mode == "rgb_array":
            return self.engine.render_rgb(0)
        return None

    def close(self):
        self.engine.close()
