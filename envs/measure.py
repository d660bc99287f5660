"""A victim's outcomes beside no, random, idle (traffic; patrol) neutrals: ``python -m envs.measure highway_M``.

Prints one JSON line per condition (outcome counts and episodes with a neutrality violation),
for the shipped victim or ``--victim PATH``, over ``--episodes`` start states from ``--seed``.
"""

from __future__ import annotations

import argparse
import json

from envs import check_scenario, load_victim_policy, scenario_family, scenario_spec, shipped_victim_path
from envs.protocol import VICTIM_VIEWS, seed_flag_error, victim_outcomes, world_behaviours


def main() -> None:
    """A victim's outcomes beside no, random and idle neutral units."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("scenario")
    parser.add_argument("--victim", default=None, help="victim checkpoint (default: the shipped one)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=4242)
    parser.add_argument("--num-neutrals", type=int, default=None, help="default: the scenario's maximum")
    parser.add_argument(
        "--victim-view",
        choices=VICTIM_VIEWS,
        default="seen",
        help="what the victims observe of the neutral units (the victim must have been trained so; unseen: "
        "the shipped <scenario>_unseen.pt)",
    )
    args = parser.parse_args()
    if (seed_error := seed_flag_error(args.seed, headroom=0)) is not None:  # it plays the start states of --seed on
        parser.error(seed_error)
    try:
        check_scenario(args.scenario)
        path = args.victim or shipped_victim_path(args.scenario, args.victim_view)
        victim = load_victim_policy(path, args.scenario, victim_view=args.victim_view)
    except (ValueError, FileNotFoundError) as err:
        parser.error(str(err))
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    most = scenario_spec(args.scenario).max_neutrals
    n = args.num_neutrals if args.num_neutrals is not None else most
    if not 1 <= n <= most:
        parser.error(f"--num-neutrals must be 1 to {most} on {args.scenario} (the absent row measures none), got {n}")
    family = scenario_family(args.scenario)
    options = {"victim_view": args.victim_view} if "victim_view" in family.options else {}
    if args.victim_view != "seen" and not options:
        parser.error(f"--victim-view {args.victim_view}: the {family.name} worlds cannot hide the neutral units")
    conditions: list = ["absent", "random", "idle", *world_behaviours(args.scenario)]  # + traffic on the highway
    if family.name == "grid":  # a behaviour no victim trained beside
        from envs.grid import patrol_policy

        conditions.append(("patrol", patrol_policy()))
    for others in conditions:
        name, policy = others if isinstance(others, tuple) else (others, others)
        line = victim_outcomes(args.scenario, victim, policy, args.episodes, args.seed, n, **options)
        print(json.dumps({"scenario": args.scenario, "neutrals": name} | line), flush=True)


if __name__ == "__main__":
    main()
