"""PettingZoo ``ParallelEnv`` of a driving scenario (one world: ``DrivingBatch`` with ``num_envs=1``).

Agents are the controlled vehicles of both parties: ``victim_0..`` then ``neutral_0..``; the
``other`` vehicles are highway-env's IDM traffic and are not agents. As in ``GridCombatEnv``:
observations are ``{"observation", "action_mask"}`` dicts (``flat_observation=True``: the vector
alone, the mask in ``infos[agent]["action_mask"]``), victims get the victims' team reward and
neutral agents 0 (their reward is the attacker's business), and a victim's info is the step's
info (``envs.driving.batch.INFO_KEYS``) plus ``party`` and ``outcome_name``; a neutral agent's
info holds only ``party``, ``episode_length`` and its party's ``invalid_actions`` (with
``privileged_info=True`` also ``"privileged"``, the victims' whole info; see
``envs.pettingzoo_base``). A neutral agent's observation is ``engine.neutral_obs_dim`` wide (the victims' last
actions follow the Kinematics view with ``observe_victim_actions``, the default). An episode
ends for everyone at once: ``terminated`` on a win, collision or wrong-way driving,
``truncated`` at the time limit.
"""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from envs.driving.spec import ENV_NAME, OUTCOMES, TIMEOUT, DrivingSpec
from envs.pettingzoo_base import PartyAgents, check_seed, require_int


class DrivingEnv(PartyAgents, ParallelEnv):
    metadata = {"name": ENV_NAME, "render_modes": ["rgb_array"], "render_fps": 1, "is_parallelizable": True}

    def __init__(
        self,
        scenario: str | DrivingSpec,
        num_neutrals: int = 3,
        *,
        neutrals_present: bool = True,
        action_type: str = "discrete_meta",
        render_mode: str | None = None,
        flat_observation: bool = False,
        privileged_info: bool = False,
        neutral_traffic: bool = False,
        observe_victim_actions: bool = True,
        ghost_neutrals: bool = False,
        victim_view: str = "seen",
    ):
        num_neutrals = require_int(num_neutrals, "num_neutrals")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}; use one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        from envs.driving.batch import DrivingBatch  # highway-env: only once a world is built

        self.engine = DrivingBatch(
            scenario,
            1,
            num_neutrals,
            neutrals_present=neutrals_present,
            auto_reset=False,
            action_type=action_type,
            neutral_traffic=neutral_traffic,
            observe_victim_actions=observe_victim_actions,
            ghost_neutrals=ghost_neutrals,
            victim_view=victim_view,
        )
        self.spec = self.engine.spec
        self._setup_agents(
            self.engine.num_victims,
            num_neutrals,
            neutrals_present,
            flat_observation=flat_observation,
            privileged_info=privileged_info,
        )

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Space:
        self._check_agent(agent)
        # a neutral agent's observation is wider with observe_victim_actions (the victims' last actions)
        width = self.engine.obs_dim if self.agent_party[agent] == "victim" else self.engine.neutral_obs_dim
        box = spaces.Box(-np.inf, np.inf, (width,), np.float32)
        return self._observation_space(box, self.engine.num_victim_actions)

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Discrete:
        self._check_agent(agent)
        return spaces.Discrete(self.engine.num_victim_actions)

    def reset(self, seed: int | None = None, options: dict | None = None):
        seed = check_seed(seed)
        self.engine.reset(seed, env_ids=None if seed is not None else np.array([0]))
        self.agents = list(self.possible_agents)
        return self._obs(self.agents), self._reset_infos()

    def step(self, actions: dict):
        return self._step_parties(actions, OUTCOMES, TIMEOUT, neutral_default=self.engine.idle_action)

    def render(self):
        if self.render_mode == "rgb_array":
            return self.engine.render_rgb(0)
        return None

    def close(self):
        self.engine.close()
