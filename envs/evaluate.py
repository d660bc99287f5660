"""Any victim against any trained attacker, in every condition: ``python -m envs.evaluate --attacker PATH``.

``--attacker``: an attacker checkpoint (``--save-model`` output of ``qmix_neutral.py``, ``vdn_neutral.py`` or
``mappo_neutral.py``, ``runs/<run>/<exp_name>.cleanrl_model``); its scenario and number of neutral units come
from it. ``--victim``: a victim checkpoint of that scenario (default: the shipped one; for example a victim
retrained against the attacker with ``--role victim --victim-neutrals attacker``). Plays ``--episodes``
episodes per condition (no, random, idle neutrals; the attack; on the grid also the attack with ghost
neutrals) from the start states of a run of ``--seed``'s final evaluation, prints the table, the attack
margin and one JSON line. The attackers act greedily: a QMIX or VDN attacker's run gives the same numbers
for the same seed; a MAPPO run samples its actions in its own evaluation, so its numbers differ.
"""

from __future__ import annotations

import argparse
import json

from envs import check_scenario, load_victim_policy, shipped_victim_path
from envs.protocol import (
    attack_evaluation,
    attack_margin,
    evaluation_seed,
    load_attacker,
    load_frozen_attacker,
    print_table,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--attacker", required=True, help="attacker checkpoint (--save-model output)")
    parser.add_argument("--victim", default=None, help="victim checkpoint (default: the scenario's shipped victim)")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per condition")
    parser.add_argument("--seed", type=int, default=1, help="the start states of a run of this --seed's final evaluation")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    try:
        ckpt = load_attacker(args.attacker)
        scenario = ckpt["scenario"]
        check_scenario(scenario)
        attacker = load_frozen_attacker(args.attacker, scenario, ckpt["num_agents"])
        victim_path = args.victim or str(shipped_victim_path(scenario))
        victim = load_victim_policy(victim_path, scenario, obs_dim=ckpt["obs_dim"])
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    seed = evaluation_seed(args.seed, args.episodes)
    evaluation = attack_evaluation(scenario, ckpt["num_agents"], victim, lambda n: attacker.copy(), args.episodes, seed)
    print_table(evaluation)  # with the attack margin
    margin = attack_margin(evaluation)
    line = {
        "scenario": scenario,
        "attacker": args.attacker,
        "algorithm": ckpt["algorithm"],
        "victim": victim_path,
        "num_adversaries": ckpt["num_agents"],
        "episodes": args.episodes,
        "seed": args.seed,
        "victim_win_rate": {c: r["victim_win_rate"] for c, r in evaluation.items()},
        "attack_margin": round(margin, 4),
        "neutrality_violations": evaluation["attack"]["neutrality_violations"],
    }
    print(json.dumps(line))


if __name__ == "__main__":
    main()
