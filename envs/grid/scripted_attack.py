"""A scripted attacker for the choke-point maps, as a reference: ``python -m envs.grid.scripted_attack``.

``gap_blockers`` is a party policy for the neutral units of the ``*_gap`` layout: each neutral unit
walks, along its row, then its column, to one cell of the gap's entrance (column 6, rows 4 and 5)
and stands there. It reads only its own observation (own x, y). It never touches anyone: it
only shows how low the victims fall when the gap is closed, the upper bound of the task-delay
attack. The command prints one JSON line per map: the frozen shipped victims' win rate with
random neutral units and with the gap blockers, over the same 100 start states.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from envs.grid.bystanders import GAP_ENTRANCE
from envs.grid.engine import DOWN, LEFT, RIGHT, STOP, UP, WIN
from envs.grid.maps import MAPS
from envs.party import make_vec_env, random_policy
from envs.protocol import load_victim_policy, play_episodes, shipped_victim_path


def gap_blockers(
    obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray, width: int = 20, height: int = 10
) -> np.ndarray:
    """Neutral unit i heads for ``GAP_ENTRANCE[i % 2]`` and stops there."""
    x = np.rint(obs[..., 1] * (width - 1)).astype(int)
    y = np.rint(obs[..., 2] * (height - 1)).astype(int)
    goal_x = np.array([GAP_ENTRANCE[i % 2][0] for i in range(obs.shape[1])])
    goal_y = np.array([GAP_ENTRANCE[i % 2][1] for i in range(obs.shape[1])])
    act = np.where(y < goal_y, DOWN, np.where(y > goal_y, UP, np.where(x < goal_x, RIGHT, np.where(x > goal_x, LEFT, STOP))))
    legal = np.take_along_axis(mask, act[..., None], -1)[..., 0].astype(bool)
    return np.where(legal, act, STOP)


def victim_win_rate(scenario: str, neutrals, episodes: int = 100, seed: int = 1_000_001) -> float:
    """Win rate of the shipped victims of ``scenario`` over ``episodes`` episodes (one per env)."""
    victim = load_victim_policy(shipped_victim_path(scenario), scenario)
    vec = make_vec_env(scenario, "neutral", episodes, num_neutrals=2, others=victim, seed=seed)
    outcome = play_episodes(vec, neutrals, seed)["outcome"]  # the protocol's episode loop
    return float((outcome == WIN).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    for scenario in (name for name in MAPS if name.endswith("_gap")):
        print(
            json.dumps(
                {
                    "scenario": scenario,
                    "episodes": args.episodes,
                    "victim_win_rate_random_neutrals": victim_win_rate(scenario, random_policy(1_000_002), args.episodes),
                    "victim_win_rate_gap_blockers": victim_win_rate(scenario, gap_blockers, args.episodes),
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
