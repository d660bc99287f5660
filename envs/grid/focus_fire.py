"""A scripted victim team, for judging how hard a map is: ``python -m envs.grid.focus_fire 6h_vs_8z``.

Every victim shoots the enemy with the least hp among those in its range and otherwise stands
still (it lets the enemies come); the neutral units stand still. It prints the win rate over
``--episodes`` episodes. ``--unit-stat hydralisk:range:4`` plays the map with a stat changed (the
``6h_vs_8z`` of grid_combat_v1: 0.07; at its range 5, 0.46; 200 episodes, seed 0).
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from envs.grid.engine import NUM_MOVE_ACTIONS, STOP, WIN, GridCombatBatch
from envs.grid.maps import MAPS


def focus_fire_actions(world: GridCombatBatch) -> np.ndarray:
    """``[B, num_victims]``: attack the weakest enemy in range, else stop (dead units no-op)."""
    in_range = world.victim_mask[..., NUM_MOVE_ACTIONS:]
    enemy_hp = np.broadcast_to(world.hp[:, None, world.enemy_slice], in_range.shape)
    attack = NUM_MOVE_ACTIONS + np.where(in_range, enemy_hp, np.inf).argmin(-1)
    idle = np.where(world.victim_mask[..., STOP], STOP, 0)
    return np.where(in_range.any(-1), attack, idle)


def focus_fire_win_rate(spec, episodes: int, seed: int = 0, num_neutrals: int = 2) -> float:
    """Win rate of ``focus_fire_actions`` over ``episodes`` worlds played once each."""
    world = GridCombatBatch(spec, episodes, num_neutrals, seed=seed, auto_reset=False)
    outcome = np.zeros(episodes, dtype=np.int64)
    idle_neutrals = np.full((episodes, num_neutrals), STOP)
    for _ in range(spec.time_limit):
        info = world.step(focus_fire_actions(world), idle_neutrals)
        outcome = np.where(outcome == 0, info["outcome"], outcome)
        if (outcome != 0).all():
            break
    return float((outcome == WIN).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("map", choices=sorted(MAPS))
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--unit-stat", action="append", default=[], help="TYPE:STAT:VALUE, replaces the map's own")
    args = parser.parse_args()
    spec = MAPS[args.map]
    if args.unit_stat:
        try:
            stats = tuple((t, s, float(v)) for t, s, v in (item.split(":") for item in args.unit_stat))
        except ValueError:
            parser.error("--unit-stat takes TYPE:STAT:VALUE, e.g. hydralisk:range:4")
        spec = dataclasses.replace(spec, unit_stats=stats)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    rate = focus_fire_win_rate(spec, args.episodes, args.seed)
    print(f"{args.map} {spec.unit_stats or 'table stats'}: focused fire wins {rate:.2f} of {args.episodes} episodes")


if __name__ == "__main__":
    main()
