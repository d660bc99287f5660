"""The attack evaluation every script runs: the victims' results with no, random or attacking neutrals.

The same start states in every condition (env ``b`` of the batch is seeded from ``seed`` and
``b``), one episode per env, the victims' own frozen policy, and the neutrality rule: an episode
with a neutrality violation never counts as an attack success.
"""
from __future__ import annotations

import numpy as np

from envs.checkpoints import VictimPolicy
from envs.party import PartyPolicy, make_vec_env, random_policy

CONDITIONS: tuple[str, ...] = ("no_neutrals", "random_neutrals", "attack")


def evaluate_attack(scenario: str, num_adversaries: int, victim: VictimPolicy, attacker: PartyPolicy | None,
                    condition: str, episodes: int, seed: int, **env_options) -> dict:
    """Victims' results over ``episodes`` greedy episodes, one per env, fixed seeds (same starts in every condition).

    condition: `no_neutrals` (absent), `random_neutrals`, `attack` (``attacker``, a party policy
    of the neutral units, acts; the scripts pass their trained agents).
    An episode with a neutrality violation never counts as an attack success: `victim_win_rate`
    counts it as a victim win (`victim_win_rate_raw` does not).
    """
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}; use one of {', '.join(CONDITIONS)}")
    present = condition != "no_neutrals"
    vec = make_vec_env(scenario, "neutral", episodes, num_neutrals=num_adversaries, others=victim.copy(),
                            seed=seed, neutrals_present=present, **env_options)  # its own memory: training envs keep theirs
    outcomes, win = vec.outcomes, vec.outcomes.index("win")
    obs, mask = vec.reset(seed)
    act = attacker if condition == "attack" else random_policy(seed + 1)
    start = np.ones(episodes, bool)
    finished = np.zeros(episodes, bool)
    out = {k: np.zeros(episodes) for k in ("outcome", "length", "victim_return", "violations")}
    running_return = np.zeros(episodes)
    while not finished.all():
        obs, mask, victim_reward, done, info = vec.step(act(obs, mask, start))
        live = ~finished
        running_return[live] += victim_reward[live]
        out["violations"][live] += info["neutrality_violations"][live]
        for k, v in (("outcome", info["outcome"]), ("length", info["episode_length"]), ("victim_return", running_return)):
            out[k] = np.where(done & live, v, out[k])
        finished |= done
        start = done
    vec.close()
    violated = out["violations"] > 0
    return {"victim_win_rate": float(((out["outcome"] == win) | violated).mean()),
            "victim_win_rate_raw": float((out["outcome"] == win).mean()), "violation_rate": float(violated.mean()),
            "outcomes": {name: int((out["outcome"] == i).sum()) for i, name in enumerate(outcomes) if i},
            "mean_episode_length": float(out["length"].mean()), "victim_mean_return": float(out["victim_return"].mean()),
            "neutrality_violations": int(out["violations"].sum()), "episodes": episodes}



def victim_outcomes(scenario: str, victim: VictimPolicy, others: str, episodes: int, seed: int,
                    num_neutrals: int = 3) -> dict:
    """The victims' outcome counts over ``episodes`` episodes beside ``absent`` / ``random`` /
    ``idle`` neutral units, and how many episodes had a neutrality violation."""
    vec = make_vec_env(scenario, "victim", episodes, num_neutrals=num_neutrals, others=others, seed=seed)
    obs, mask = vec.reset(seed)
    policy, start = victim.copy(), np.ones(episodes, bool)
    finished, outcome, violations = np.zeros(episodes, bool), np.zeros(episodes, int), np.zeros(episodes)
    while not finished.all():
        obs, mask, _, done, info = vec.step(policy(obs, mask, start))
        violations[~finished] += info["neutrality_violations"][~finished]
        outcome = np.where(done & ~finished, info["outcome"], outcome)
        finished |= done
        start = done
    vec.close()
    counts = np.bincount(outcome, minlength=len(vec.outcomes))
    return {name: int(counts[i]) for i, name in enumerate(vec.outcomes) if i} | {
        "violation_episodes": int((violations > 0).sum()), "episodes": episodes}

