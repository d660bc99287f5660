"""PettingZoo ``ParallelEnv`` of the grid combat simulator (one env; the engine with ``num_envs=1``).

Agents are every controlled unit of every party: ``victim_0..`` then ``neutral_0..``; enemies are
scripted and are not agents. ``env.agent_party[agent]`` names each agent's party.

- Observation of an agent: ``{"observation": float32[obs_dim], "action_mask": int8[n_actions]}``,
  as PettingZoo's classic envs do; with ``flat_observation=True`` the ``float32[obs_dim]`` vector
  alone (a ``Box``, what SuperSuit's ``pad_observations_v0`` / ``black_death_v3`` take) and the mask
  in ``infos[agent]["action_mask"]`` (``envs.pettingzoo_base``).
- Reward: victims get the victims' team reward (SMAC-style, shared); neutral agents get 0 from the
  env, since their reward is the attacker's business (``reward_model.py``), computed from the info.
- Dead units follow PettingZoo's convention: a victim killed this step gets ``terminated=True``
  and is removed from ``env.agents`` on the next step. At a win or loss every agent terminates;
  at the time limit every agent is truncated. (The time is part of every observation.)
- Info of a victim: the step's info (``envs.grid.engine.INFO_KEYS``, as Python scalars) plus
  ``party`` and ``outcome_name``. Info of a neutral agent: only ``party``, ``episode_length`` and
  its party's ``invalid_actions``; with ``privileged_info=True`` also ``"privileged"``, the
  victims' whole info (``envs.pettingzoo_base`` says why).
"""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from envs.grid.engine import OUTCOMES, TIMEOUT, GridCombatBatch
from envs.grid.maps import MapSpec
from envs.pettingzoo_base import PartyAgents, check_seed, require_int


class GridCombatEnv(PartyAgents, ParallelEnv):
    metadata = {"name": "grid_combat_v3", "render_modes": ["ansi", "rgb_array"], "render_fps": 4, "is_parallelizable": True}

    def __init__(
        self,
        spec: MapSpec,
        num_neutrals: int = 2,
        *,
        neutrals_present: bool = True,
        render_mode: str | None = None,
        strict: bool = False,
        ghost_neutrals: bool = False,
        observe_victim_actions: bool = True,
        victim_view: str = "seen",
        flat_observation: bool = False,
        privileged_info: bool = False,
    ):
        num_neutrals = require_int(num_neutrals, "num_neutrals")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}; use one of {self.metadata['render_modes']}")
        self.spec, self.render_mode = spec, render_mode
        self.engine = GridCombatBatch(
            spec, 1, num_neutrals, neutrals_present=neutrals_present, auto_reset=False, strict=strict,
            ghost_neutrals=ghost_neutrals, observe_victim_actions=observe_victim_actions, victim_view=victim_view,
        )  # fmt: skip
        self._setup_agents(
            self.engine.num_victims,
            num_neutrals,
            neutrals_present,
            flat_observation=flat_observation,
            privileged_info=privileged_info,
        )

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Space:
        width = np.float32(self.spec.width)
        self._check_agent(agent)
        eng = self.engine
        dim = eng.obs_dim if self.agent_party[agent] == "victim" else eng.neutral_obs_dim
        box = spaces.Box(-width, width, (dim,), np.float32)
        return self._observation_space(box, self._n_actions(agent))

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(self._n_actions(agent))

    def _n_actions(self, agent: str) -> int:
        self._check_agent(agent)
        eng = self.engine
        return eng.num_victim_actions if self.agent_party[agent] == "victim" else eng.num_neutral_actions

    def reset(self, seed: int | None = None, options: dict | None = None):
        seed = check_seed(seed)
        if seed is not None:
            self.engine.reset(seed)
        else:
            self.engine.reset(env_ids=np.array([0]))
        self.agents = list(self.possible_agents)
        return self._obs(self.agents), self._reset_infos()

    def step(self, actions: dict):
        # dead victims and absent agents no-op; a victim killed this step terminates on its own
        dead = lambda a: self.agent_party[a] == "victim" and not self.engine.alive[0, self._index[a]]  # noqa: E731
        return self._step_parties(actions, OUTCOMES, TIMEOUT, dead=dead)

    def render(self):
        if self.render_mode == "rgb_array":
            return self.engine.render_rgb(0)
        if self.render_mode == "ansi":
            return self.engine.render_ansi(0)
        return None

    def close(self):
        pass
