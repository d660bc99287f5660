"""What the two PettingZoo envs (``GridCombatEnv``, ``DrivingEnv``) share: the agents of each
party, their observation dicts and the joint action arrays, over an engine with ``num_envs=1``
(``victim_obs [1, Nv, D]``, ``victim_mask``, ``neutral_obs``, ``neutral_mask``, ``state()``)."""

from __future__ import annotations

import numpy as np


class PartyAgents:
    engine: object

    def _setup_agents(self, num_victims: int, num_neutrals: int, neutrals_present: bool) -> None:
        victims = [f"victim_{i}" for i in range(num_victims)]
        neutrals = [f"neutral_{i}" for i in range(num_neutrals)] if neutrals_present else []
        self.possible_agents = victims + neutrals
        self.agent_party = {a: a.rsplit("_", 1)[0] for a in self.possible_agents}
        self._index = {a: i for i, a in enumerate(victims)} | {a: i for i, a in enumerate(neutrals)}
        self.agents: list[str] = []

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

    def _joint_actions(self, actions: dict, neutral_default: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """``actions`` of the live agents -> ``(victim_actions [1, Nv], neutral_actions [1, Nn])``;
        agents not live take action 0 (victims) or ``neutral_default``."""
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions missing for live agents {missing}")
        eng = self.engine
        va = np.zeros((1, eng.num_victims), dtype=np.int64)
        na = np.full((1, eng.num_neutrals), neutral_default, dtype=np.int64)
        for a in self.agents:
            act = actions[a]
            if not isinstance(act, (int, np.integer)) and not (isinstance(act, np.ndarray) and act.shape == ()):
                raise TypeError(f"action of {a} must be an int, got {type(act).__name__}")
            (va if self.agent_party[a] == "victim" else na)[0, self._index[a]] = int(act)
        return va, na

    def _step_parties(
        self, actions: dict, outcomes: tuple[str, ...], timeout: int, neutral_default: int = 0, dead=lambda agent: False
    ):
        """One PettingZoo step: joint actions -> engine -> per-agent dicts. Victims get the victims'
        reward, neutral agents 0; at the end of an episode everyone terminates (``timeout``:
        truncates); ``dead(agent)`` terminates one agent earlier. Outcome 0 is "running"."""
        info = self.engine.step(*self._joint_actions(actions, neutral_default))
        outcome = int(info["outcome"][0])
        scalar_info = {k: v[0].item() for k, v in info.items()} | {"outcome_name": outcomes[outcome]}
        agents = self.agents
        obs = self._obs(agents)
        victim_reward = float(info["victim_reward"][0])
        rewards = {a: victim_reward if self.agent_party[a] == "victim" else 0.0 for a in agents}
        over = outcome != 0
        terminations = {a: (over and outcome != timeout) or dead(a) for a in agents}
        truncations = {a: outcome == timeout for a in agents}
        infos = {a: dict(scalar_info, party=self.agent_party[a]) for a in agents}
        self.agents = [a for a in agents if not (terminations[a] or truncations[a])]
        return obs, rewards, terminations, truncations, infos
