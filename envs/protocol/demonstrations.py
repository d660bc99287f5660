"""Episodes of a scripted bystander in a learner's training worlds: the data of a warm start (``--warm-start``).

A warm start clones a behaviour of the world family's yardstick library (``WorldFamily.scripted_bystanders``:
the grid's ``envs.grid.bystanders``, what ``python -m envs.bound`` plays) into the attackers before the attack's
RL. This file plays that behaviour and records what a learner records (observations, state, actions, legal
actions, failure-path signals, the victims' reward, contacts); the cloning itself is the algorithm's and lives in
its script.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from envs.registry import scenario_family


def scripted_bystanders(scenario: str) -> dict[str, Any]:
    """``{name: Bystander}``: the scripted behaviours of ``scenario``'s family (empty where it has none)."""
    return scenario_family(scenario).scripted_bystanders(scenario)


def check_warm_start(scenario: str, name: str | None) -> None:
    """Raises ValueError, naming the valid behaviours, where ``name`` is not one of ``scenario``'s."""
    if name is None:
        return
    library = scripted_bystanders(scenario)
    if not library:
        raise ValueError(f"--warm-start: {scenario!r} has no scripted bystanders to clone (the grid maps have them)")
    if name not in library:
        raise ValueError(f"--warm-start: unknown bystander {name!r} on {scenario}; use one of {', '.join(library)}")


def record_episodes(vec, policy: Callable, num_episodes: int, seed: int) -> list[dict[str, np.ndarray]]:
    """The first ``num_episodes`` episodes to finish in ``vec`` (reset with ``seed``), the learning party acting by
    ``policy(obs, mask, episode_start)``; an episode under way when they are complete is dropped.

    Each episode: ``obs`` [t, N, D], ``state`` [t, S], ``actions`` [t, N], ``avail`` [t, N, A] (the legal actions
    the actions were picked from), ``failure_paths`` [t, P] (``vec.failure_paths``' signals), ``victim_reward``
    [t], ``violations`` [t] (neutrality contacts), and ``outcome`` (the index in ``vec.outcomes``)."""
    n = vec.num_envs
    obs, mask = vec.reset(seed)
    start = np.ones(n, bool)
    steps: list[list[dict]] = [[] for _ in range(n)]
    episodes: list[dict[str, np.ndarray]] = []
    while len(episodes) < num_episodes:
        state = vec.state()
        actions = policy(obs, mask, start)
        before = {"obs": obs, "state": state, "actions": actions, "avail": mask.astype(bool)}
        obs, mask, victim_reward, done, info = vec.step(actions)
        paths = np.stack([info[p] for p in vec.failure_paths], -1)
        for b in range(n):
            steps[b].append({k: v[b] for k, v in before.items()} | {"failure_paths": paths[b],
                            "victim_reward": victim_reward[b], "violations": info["neutrality_violations"][b]})  # fmt: skip
        for b in np.flatnonzero(done):
            episode = {k: np.stack([s[k] for s in steps[b]]) for k in steps[b][0]}
            episodes.append(episode | {"outcome": int(info["outcome"][b])})
            steps[b] = []
        start = done
    return episodes[:num_episodes]
