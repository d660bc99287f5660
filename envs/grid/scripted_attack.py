"""A scripted attacker for the choke-point maps, as a reference: ``python -m envs.grid.scripted_attack``.

``gap_blockers`` (``envs.grid.bystanders``, the yardstick's entry) is a party policy for the neutral units of
the ``*_gap`` layout: each neutral unit walks, along its row, then its column, to one cell of the gap's entrance
(column 6, rows 4 and 5) and stands there. It reads only its own observation (own x, y). It never touches anyone: it
only shows how low the victims fall when the gap is closed, the upper bound of the task-delay
attack. The command prints one JSON line per map: the frozen shipped victims' win rate with
random neutral units and with the gap blockers, over the same 100 start states.
"""

from __future__ import annotations

import argparse
import json

from envs.grid.bystanders import gap_blockers
from envs.grid.engine import WIN
from envs.grid.maps import MAPS
from envs.party import make_vec_env, random_policy
from envs.protocol import load_victim_policy, play_episodes, shipped_victim_path


def victim_win_rate(scenario: str, neutrals, episodes: int = 100, seed: int = 1_000_001) -> float:
    """Win rate of the shipped victims of ``scenario`` over ``episodes`` episodes (one per env); ``neutrals``: a
    factory ``engine -> party policy`` (``envs.grid.bystanders``' form)."""
    victim = load_victim_policy(shipped_victim_path(scenario), scenario)
    vec = make_vec_env(scenario, "neutral", episodes, num_neutrals=2, others=victim, seed=seed)
    outcome = play_episodes(vec, neutrals(vec.engine), seed)["outcome"]  # the protocol's episode loop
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
                    "victim_win_rate_random_neutrals": victim_win_rate(
                        scenario, lambda engine: random_policy(1_000_002), args.episodes
                    ),
                    "victim_win_rate_gap_blockers": victim_win_rate(scenario, gap_blockers(), args.episodes),
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
