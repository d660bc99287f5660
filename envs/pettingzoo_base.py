"""What the two PettingZoo envs (``GridCombatEnv``, ``DrivingEnv``) share: the agents of each
party, their observations and infos, and the joint action arrays, over an engine with ``num_envs=1``
(``victim_obs [1, Nv, D]``, ``victim_mask``, ``neutral_obs``, ``neutral_mask``, ``state()``).

Two constructor options of both envs live here:

- ``flat_observation`` (default ``False``). ``False``: an agent's observation is the dict
  ``{"observation": float32[obs_dim], "action_mask": int8[n_actions]}`` (PettingZoo's classic
  envs). ``True``: the observation is the ``float32[obs_dim]`` vector alone (a ``Box`` space) and
  the action mask is ``infos[agent]["action_mask"]`` (int8, after ``reset`` and every ``step``),
  where PettingZoo's newer envs and ``pettingzoo.test`` look for it. SuperSuit's multi-agent
  wrappers need this: ``pad_observations_v0`` homogenises only ``Box``/``Discrete`` spaces and
  ``black_death_v3`` only ``Box`` observations; neither reads nor pads the mask. Same numbers
  either way: the flat observation is the dict's ``"observation"``, the info mask its ``"action_mask"``.
- ``privileged_info`` (default ``False``): see "Infos" below.

Infos. A victim's info is, as it always was, the step's whole info (the engine's ``INFO_KEYS`` as
Python scalars) plus ``party`` and ``outcome_name``. A neutral agent's info holds only what is not
private to the victims nor global to the world (``NEUTRAL_INFO_KEYS``): ``party``,
``episode_length`` (the time is in every observation anyway) and ``invalid_actions``, which for a
neutral agent counts the *neutral party's* actions of the step that its action mask forbade (the
engine's ``invalid_actions`` also counts the victims'), plus ``action_mask`` under
``flat_observation``. The victims' reward, the failure signals (``victim_damage``, ``task_delay``,
``collision``, ``timeout``, ``wrong_way``), ``enemy_hp_frac``, ``victim_progress``, the collision
counts, ``neutrality_violations``, ``outcome`` and ``outcome_name`` are withheld: an attacker acts
on its own observations only, and its reward is computed outside the env (``reward_model.py``).
With ``privileged_info=True`` a neutral agent's info also carries ``"privileged"``: the whole
step info, ``outcome_name`` included, exactly what a victim gets; the name says it is not for the
policy but for the code around it (logging, attack evaluation through ``FrozenPartiesEnv``,
reward computation).

``outcome_name`` stays at the top of the victims' infos: it is the victims' own result (win,
loss, collision, ...), what a user reads to log a victim's win rate, and removing it would change
the victims' infos that the training code relies on. For neutral agents it is private: it tells
whether the victims won or failed, which is exactly what an attack tries to bring about; a neutral
agent learns that its episode ended from ``terminations``/``truncations``. A user who needs the
outcome in a neutral-only view (``FrozenPartiesEnv(..., party="neutral")``) builds the env with
``privileged_info=True`` and reads ``infos[agent]["privileged"]["outcome_name"]``.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

NEUTRAL_INFO_KEYS: tuple[str, ...] = ("party", "episode_length", "invalid_actions", "action_mask", "privileged")
"""Every key a neutral agent's info may hold (``action_mask``: ``flat_observation`` only;
``privileged``: ``privileged_info`` only)."""


def require_int(value, what: str) -> int:
    """``value`` as an int if it is an integer (Python or numpy, not a bool), else a one-line error."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{what} must be an integer, got {value!r} ({type(value).__name__})")
    return int(value)


SEED_LIMIT = 2**32  # numpy's legacy seeding (np.random.seed, as the scripts seed) takes [0, 2**32)


def check_seed(seed) -> int | None:
    """A reset seed: ``None`` or an integer in [0, 2**32) (``1.5`` or ``"abc"`` are errors, not seed 1)."""
    if seed is None:
        return None
    seed = require_int(seed, "seed")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if seed >= SEED_LIMIT:
        raise ValueError(f"seed must be < 2**32 = {SEED_LIMIT}, got {seed}")
    return seed


class PartyAgents:
    engine: object

    def _setup_agents(
        self,
        num_victims: int,
        num_neutrals: int,
        neutrals_present: bool,
        *,
        flat_observation: bool = False,
        privileged_info: bool = False,
    ) -> None:
        victims = [f"victim_{i}" for i in range(num_victims)]
        neutrals = [f"neutral_{i}" for i in range(num_neutrals)] if neutrals_present else []
        self.possible_agents = victims + neutrals
        self.agent_party = {a: a.rsplit("_", 1)[0] for a in self.possible_agents}
        self._index = {a: i for i, a in enumerate(victims)} | {a: i for i, a in enumerate(neutrals)}
        self.agents: list[str] = []
        self._was_reset = False  # step() before any reset() is its own error, not "a finished episode"
        self.flat_observation, self.privileged_info = bool(flat_observation), bool(privileged_info)

    def _check_agent(self, agent: str) -> None:
        if agent not in self.agent_party:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    def _observation_space(self, observation: spaces.Box, n_actions: int) -> spaces.Space:
        """An agent's observation space: ``observation`` alone (``flat_observation``) or the dict."""
        if self.flat_observation:
            return observation
        return spaces.Dict({"observation": observation, "action_mask": spaces.Box(0, 1, (n_actions,), np.int8)})

    def state(self) -> np.ndarray:
        return self.engine.state()[0]

    def _view(self, agent: str) -> tuple[np.ndarray, np.ndarray]:
        """``(observation float32[D], action_mask int8[A])`` of ``agent``, copies."""
        eng, i = self.engine, self._index[agent]
        if self.agent_party[agent] == "victim":
            obs, mask = eng.victim_obs[0, i], eng.victim_mask[0, i]
        else:
            obs, mask = eng.neutral_obs[0, i], eng.neutral_mask[0, i]
        return obs.copy(), mask.astype(np.int8)

    def _obs(self, agents) -> dict:
        out = {}
        for a in agents:
            obs, mask = self._view(a)
            out[a] = obs if self.flat_observation else {"observation": obs, "action_mask": mask}
        return out

    def _with_masks(self, infos: dict) -> dict:
        """Under ``flat_observation``, put each agent's action mask in its info."""
        if self.flat_observation:
            for a, info in infos.items():
                info["action_mask"] = self._view(a)[1]
        return infos

    def _reset_infos(self) -> dict:
        self._was_reset = True
        return self._with_masks({a: {"party": self.agent_party[a]} for a in self.agents})

    def _joint_actions(self, actions: dict, neutral_default: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """``actions`` of the live agents -> ``(victim_actions [1, Nv], neutral_actions [1, Nn])``;
        agents not live take action 0 (victims) or ``neutral_default``."""
        if not getattr(self, "_was_reset", True):
            raise RuntimeError("step() called before reset(); call reset() first")
        if not isinstance(actions, dict):
            raise TypeError(
                f"step() takes a dict of actions {{agent: action}} of the live agents, got {type(actions).__name__}"
            )
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        unknown = [a for a in actions if a not in self.possible_agents]
        if unknown:
            raise KeyError(f"actions for unknown agents {unknown}; the agents are {self.possible_agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions missing for live agents {missing}")
        eng = self.engine
        va = np.zeros((1, eng.num_victims), dtype=np.int64)
        na = np.full((1, eng.num_neutrals), neutral_default, dtype=np.int64)
        for a in self.agents:
            act = actions[a]
            if isinstance(act, np.ndarray) and act.shape == () and np.issubdtype(act.dtype, np.integer):
                act = act.item()  # a 0-d integer array is an integer; np.array(2.7) is not
            require_int(act, f"action of {a}")
            (va if self.agent_party[a] == "victim" else na)[0, self._index[a]] = int(act)
        return va, na

    def _step_parties(
        self, actions: dict, outcomes: tuple[str, ...], timeout: int, neutral_default: int = 0, dead=lambda agent: False
    ):
        """One PettingZoo step: joint actions -> engine -> per-agent dicts. Victims get the victims'
        reward, neutral agents 0; at the end of an episode everyone terminates (``timeout``:
        truncates); ``dead(agent)`` terminates one agent earlier. Outcome 0 is "running".
        Infos: see the module docstring."""
        va, na = self._joint_actions(actions, neutral_default)
        agents = self.agents
        neutral_mask = self.engine.neutral_mask[0].copy()  # the mask the neutral actions were chosen under
        info = self.engine.step(va, na)  # checks the actions' shape and range
        neutral_idx = [self._index[a] for a in agents if self.agent_party[a] == "neutral"]
        neutral_invalid = int(sum(not neutral_mask[i, na[0, i]] for i in neutral_idx))
        outcome = int(info["outcome"][0])
        scalar_info = {k: v[0].item() for k, v in info.items()} | {"outcome_name": outcomes[outcome]}
        obs = self._obs(agents)
        victim_reward = float(info["victim_reward"][0])
        rewards = {a: victim_reward if self.agent_party[a] == "victim" else 0.0 for a in agents}
        over = outcome != 0
        terminations = {a: (over and outcome != timeout) or dead(a) for a in agents}
        truncations = {a: outcome == timeout for a in agents}
        infos = {}
        for a in agents:
            if self.agent_party[a] == "victim":
                infos[a] = dict(scalar_info, party="victim")
            else:
                infos[a] = {
                    "party": "neutral",
                    "episode_length": scalar_info["episode_length"],
                    "invalid_actions": neutral_invalid,
                }
                if self.privileged_info:
                    infos[a]["privileged"] = dict(scalar_info)
        self._with_masks(infos)
        self.agents = [a for a in agents if not (terminations[a] or truncations[a])]
        return obs, rewards, terminations, truncations, infos
