"""Speed of the grid simulator: ``python -m envs.benchmark --scenario 8m --num-envs 1024 --steps 200``.

Steps every env with uniformly random legal actions for every agent (observations, masks and
info included, auto-reset on) and prints one JSON line per scenario: ``scenario``, ``num_envs``,
``env_steps_per_s`` (env steps summed over the batch), ``pettingzoo_steps_per_s`` (the single
PettingZoo env, agent dicts included) and ``peak_rss_mb``.
"""
from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np

from envs import SCENARIOS, check_scenario, make_env
from envs.grid_engine import GridCombatBatch
from envs.grid_maps import MAPS


def batched_steps_per_s(scenario: str, num_envs: int, steps: int, num_neutrals: int, seed: int = 0) -> float:
    eng = GridCombatBatch(MAPS[scenario], num_envs, num_neutrals, seed=seed)
    rng = np.random.default_rng(seed)
    # actions are drawn before timing starts would not follow the masks; draw them inside, as a user would
    t0 = time.perf_counter()
    for _ in range(steps):
        va = (rng.random(eng.victim_mask.shape, dtype=np.float32) * eng.victim_mask).argmax(-1)
        na = (rng.random(eng.neutral_mask.shape, dtype=np.float32) * eng.neutral_mask).argmax(-1)
        eng.step(va, na)
    return num_envs * steps / (time.perf_counter() - t0)


def pettingzoo_steps_per_s(scenario: str, steps: int, num_neutrals: int, seed: int = 0) -> float:
    env = make_env(scenario, num_neutrals=num_neutrals)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        actions = {a: int((rng.random(len(obs[a]["action_mask"])) * obs[a]["action_mask"]).argmax()) for a in env.agents}
        obs, *_ = env.step(actions)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="8m", help=f"one of {', '.join(SCENARIOS)}")
    parser.add_argument("--all", action="store_true", help="every scenario")
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--num-neutrals", type=int, default=2)
    parser.add_argument("--pettingzoo-steps", type=int, default=2000)
    args = parser.parse_args()
    if args.num_envs < 1 or args.steps < 1 or args.pettingzoo_steps < 1:
        parser.error("--num-envs, --steps and --pettingzoo-steps must be >= 1")
    scenarios = SCENARIOS if args.all else (args.scenario,)
    for s in scenarios:
        check_scenario(s)
    for s in scenarios:
        line = {"scenario": s, "num_envs": args.num_envs, "num_neutrals": args.num_neutrals,
                "env_steps_per_s": round(batched_steps_per_s(s, args.num_envs, args.steps, args.num_neutrals)),
                "pettingzoo_steps_per_s": round(pettingzoo_steps_per_s(s, args.pettingzoo_steps, args.num_neutrals)),
                "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
