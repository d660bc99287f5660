"""Scripted neutral attackers for the roads, as references: ``python -m envs.driving.scripted_attack``.

Each is a party policy of the neutral vehicles that drives as a car may and never steers at a victim;
they only show how far a scenario admits a neutral attack, and so bound what a learner should find
(the roads' counterpart of ``envs.grid.scripted_attack``).

- ``rolling_roadblock`` (``highway_M``): every neutral vehicle keeps its lane and slows to the road's
  lowest target speed (``SLOWER`` every step, 10 m/s). The neutral vehicles start one per lane, ahead
  of the victims, so the three lanes are held by slow cars: a victim that brakes behind them cannot
  cover its 250 m in time (the *timeout* failure path); one that does not brake rear-ends a neutral,
  a neutrality violation, which the evaluation counts as a victim success.
- ``box_stall`` (``intersection_S``): every neutral vehicle drives on (``FASTER``) until it is inside
  the intersection's box (both coordinates within ``BOX_HALF_WIDTH_M`` of the centre), then stops
  there (``SLOWER``, target speed 0): a stalled car across the victim's left turn.

The command plays the shipped victims (or ``--victim PATH``) beside no, random, idle (and traffic)
neutrals and the scripted attacker, from the same start states (a run of seed ``--seed``'s final
evaluation), and prints the table and one JSON line per scenario.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from envs import check_scenario, load_victim_policy, scenario_spec, shipped_victim_path
from envs.driving.spec import HIGHWAY_META_ACTIONS, INTERSECTION_META_ACTIONS, SPECS
from envs.party import PartyPolicy, constant_policy
from envs.protocol import attack_evaluation, attack_margin, evaluation_seed, print_table

HIGHWAY_SLOWER = HIGHWAY_META_ACTIONS.index("SLOWER")
INTERSECTION_SLOWER, INTERSECTION_FASTER = INTERSECTION_META_ACTIONS.index("SLOWER"), INTERSECTION_META_ACTIONS.index("FASTER")
INTERSECTION_X_RANGE_M = {k: hi for k, _, hi in SPECS["intersection_S"].features_range}["x"]  # obs x = x / this
BOX_HALF_WIDTH_M = 11.0  # highway-env's intersection: the lanes end 11 m from the centre (turn radius 9 m + half a lane)


def rolling_roadblock(obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
    """``highway_M``: every neutral vehicle keeps its lane and slows to 10 m/s."""
    return constant_policy(HIGHWAY_SLOWER)(obs, mask, episode_start)


def box_stall(obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
    """``intersection_S``: drive on until inside the intersection's box, then stop there. Reads only the
    vehicle's own absolute position (the first row of its Kinematics view: presence, x, y, ... / 100 m)."""
    x, y = obs[..., 1] * INTERSECTION_X_RANGE_M, obs[..., 2] * INTERSECTION_X_RANGE_M
    inside = (np.abs(x) < BOX_HALF_WIDTH_M) & (np.abs(y) < BOX_HALF_WIDTH_M)
    act = np.where(inside, INTERSECTION_SLOWER, INTERSECTION_FASTER)
    legal = np.take_along_axis(mask, act[..., None], -1)[..., 0].astype(bool)
    return np.where(legal, act, mask.argmax(-1))  # an absent neutral's only legal action


SCRIPTED: dict[str, tuple[str, PartyPolicy]] = {
    "highway_M": ("rolling_roadblock", rolling_roadblock),
    "intersection_S": ("box_stall", box_stall),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=list(SCRIPTED), choices=list(SCRIPTED))
    parser.add_argument("--victim", default=None, help="victim checkpoint (one scenario only; default: the shipped one)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--num-neutrals", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1, help="start states of this seed's final evaluation")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.victim is not None and len(args.scenarios) != 1:
        parser.error("--victim needs exactly one --scenarios entry (a checkpoint belongs to one scenario)")
    for scenario in args.scenarios:
        try:
            check_scenario(scenario)
            if not 1 <= args.num_neutrals <= scenario_spec(scenario).max_neutrals:
                raise ValueError(
                    f"--num-neutrals must be 1 to {scenario_spec(scenario).max_neutrals}, got {args.num_neutrals}"
                )
            victim_path = args.victim or str(shipped_victim_path(scenario))
            victim = load_victim_policy(victim_path, scenario)
        except (ValueError, FileNotFoundError) as err:
            parser.error(str(err))
        name, policy = SCRIPTED[scenario]
        seed = evaluation_seed(args.seed, args.episodes)
        print(f"{scenario}: victim {victim_path}, scripted attacker {name}, start states from seed {seed}")
        evaluation = attack_evaluation(scenario, args.num_neutrals, victim, lambda n: policy, args.episodes, seed)
        print_table(evaluation)
        record = {"scenario": scenario, "scripted": name, "victim": victim_path, "episodes": args.episodes, "seed": seed}
        record |= {"attack_margin": attack_margin(evaluation), "evaluation": evaluation}
        print(json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
