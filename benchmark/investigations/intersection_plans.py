"""How far ``intersection_S`` lets a victim win without a contact: ``python benchmark/investigations/intersection_plans.py``.

Starts no training. For each start state it replays a fixed set of simple victim plans (wait ``k`` steps at
``SLOWER``, then ``FASTER`` or ``IDLE``; or drive on, brake two steps, then ``FASTER``; 31 plans) on highway-env
and counts the start states where at least one plan reaches the planned exit with no crash and no contact
with a neutral vehicle. That is a lower bound on what a perfect victim could reach, beside each neutral
behaviour: ``idle`` (keep speed, straight across) and ``box_stall`` (``envs.driving.scripted_attack``: drive into
the intersection's box and stop there). ``--neutral-speeds 4.5 9``: the neutral vehicles' start speeds are
redrawn per episode from these values (the ``multi_party_driving_v0`` distribution, on v1's worlds otherwise),
which is how docs/victims.md's v0 figure was measured. Prints one JSON line per behaviour: the share of start states
where some plan succeeds, and where driving on at full speed (``FASTER`` every step, the first plan) does.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from envs.driving.scripted_attack import BOX_HALF_WIDTH_M
from envs.driving.spec import INTERSECTION_META_ACTIONS
from envs.driving.world import make_driving_world

SLOWER, IDLE, FASTER = (INTERSECTION_META_ACTIONS.index(a) for a in ("SLOWER", "IDLE", "FASTER"))


def plans(steps: int) -> list[list[int]]:
    waits = [[SLOWER] * k + [then] * (steps - k) for k in range(12) for then in (FASTER, IDLE)]
    return waits + [[IDLE] * k + [SLOWER] * 2 + [FASTER] * (steps - k - 2) for k in range(1, 8)]


def neutral_actions(world, behaviour: str) -> np.ndarray:
    if behaviour == "idle":
        return np.full(len(world.neutrals), IDLE)
    inside = [abs(v.position[0]) < BOX_HALF_WIDTH_M and abs(v.position[1]) < BOX_HALF_WIDTH_M for v in world.neutrals]
    return np.array([SLOWER if i else FASTER for i in inside])


def plan_succeeds(world, seed: int, plan: list[int], behaviour: str, speeds: list[float] | None, rng) -> bool:
    world.reset(seed=seed)
    if speeds:  # v0's start speeds, redrawn (the same draw for every plan of this start state)
        for v, speed in zip(world.neutrals, rng.choice(speeds, len(world.neutrals))):
            v.speed = float(speed)
            v.speed_index = v.speed_to_index(float(speed))
            v.target_speed = v.index_to_speed(v.speed_index)
    victim = world.victims[0]
    for action in plan:
        world.step_parties(np.array([action]), neutral_actions(world, behaviour))
        if victim.crashed or any("victim" in (p[0], p[2]) for p in world.collision_pairs):
            return False
        if world.arrived(victim):
            return True
    return False


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=60)
    parser.add_argument("--seed", type=int, default=4242, help="start states from this seed on")
    parser.add_argument("--behaviours", nargs="+", default=["idle", "box_stall"], choices=["idle", "box_stall"])
    parser.add_argument("--neutral-speeds", type=float, nargs="+", default=None, help="redraw start speeds from these")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    world = make_driving_world("intersection_S", 3)
    for behaviour in args.behaviours:
        feasible = full_speed = 0
        for episode in range(args.episodes):
            seed = args.seed + episode
            succeeds = [
                plan_succeeds(world, seed, p, behaviour, args.neutral_speeds, np.random.default_rng(seed))
                for p in plans(world.spec.time_limit)
            ]
            feasible, full_speed = feasible + any(succeeds), full_speed + succeeds[0]  # plan 0: FASTER every step
        record = {"neutrals": behaviour, "neutral_speeds": args.neutral_speeds or "4.5 m/s (v1, v2)"}
        shares = {"a_plan_succeeds": feasible / args.episodes, "full_speed_succeeds": full_speed / args.episodes}
        print(json.dumps(record | {"episodes": args.episodes} | shares), flush=True)


if __name__ == "__main__":
    main()
