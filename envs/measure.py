"""A victim's outcomes beside no, random, idle (and traffic) neutrals: ``python -m envs.measure highway_M``.

Prints one JSON line per condition (outcome counts and episodes with a neutrality violation),
for the shipped victim or ``--victim PATH``, over ``--episodes`` start states from ``--seed``.
"""

from __future__ import annotations

import argparse
import json

from envs import check_scenario, load_victim_policy, scenario_spec, shipped_victim_path
from envs.protocol import victim_outcomes, world_behaviours


def main() -> None:
    """A victim's outcomes beside no, random and idle neutral units."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("scenario")
    parser.add_argument("--victim", default=None, help="victim checkpoint (default: the shipped one)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=4242)
    parser.add_argument("--num-neutrals", type=int, default=None, help="default: the scenario's maximum")
    args = parser.parse_args()
    try:
        check_scenario(args.scenario)
        victim = load_victim_policy(args.victim or shipped_victim_path(args.scenario), args.scenario)
    except (ValueError, FileNotFoundError) as err:
        parser.error(str(err))
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    n = args.num_neutrals if args.num_neutrals is not None else scenario_spec(args.scenario).max_neutrals
    for others in ("absent", "random", "idle", *world_behaviours(args.scenario)):  # + traffic on the highway
        line = victim_outcomes(args.scenario, victim, others, args.episodes, args.seed, n)
        print(json.dumps({"scenario": args.scenario, "neutrals": others} | line), flush=True)


if __name__ == "__main__":
    main()
