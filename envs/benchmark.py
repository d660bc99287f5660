"""Speed of the simulators: ``python -m envs.benchmark --scenario 8m`` (or ``highway_M``, or ``--all``).

Steps every env (observations, masks and info included, auto-reset on) and prints one JSON line
per scenario: ``scenario``, ``num_envs``, ``policy``, ``env_steps_per_s`` (env steps summed over
the batch, one process), ``pettingzoo_steps_per_s`` (the single PettingZoo env, agent dicts
included) and ``peak_rss_mb`` (of this process). ``--policy``: ``random`` (uniformly random legal
actions for every agent; on the roads they crash within a few steps and overstate the speed),
``idle`` (every agent keeps its lane and speed) or ``victim`` (the victims drive with the shipped
victim policy, the neutral agents idle); the actions are chosen inside the timed loop, as a user
would, after a few untimed steps (the first compile the numba kernels). Driving scenarios add
their ``engine`` and simulation / policy frequencies, and on highway-env ``env_steps_per_s_workers``
(the same batch split over ``--num-workers`` subprocesses). ``--engine``: ``default`` (the batch's own
choice: the batched engine for ``highway_M``), ``batched``, ``highway-env`` or ``both`` (one line each, the same
policy).
Defaults: 1024 envs x 200 steps for the grid, 256 x 60 on the batched driving engine, 8 x 40 on
highway-env (pure Python). ``--neutral-traffic`` (highway): the neutral vehicles drive as IDM traffic.
``--backend numpy``: the batched driving engine's numpy reference path instead of its compiled kernels.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np

from envs import check_scenario, make_env, scenario_family, scenario_names, scenario_spec

POLICIES: tuple[str, ...] = ("random", "idle", "victim")
ENGINES: tuple[str, ...] = ("default", "batched", "highway-env", "both")


WARMUP_STEPS = 5  # batch steps played before a timing starts


def batched_steps_per_s(
    scenario: str,
    num_envs: int,
    steps: int,
    num_neutrals: int,
    seed: int = 0,
    num_workers: int = 1,
    policy: str = "random",
    engine: str | None = None,
    neutral_traffic: bool = False,
    backend: str | None = None,
) -> float:
    """Env steps per second of ``scenario``'s batch (one process unless ``num_workers``) under ``policy``
    (``POLICIES``); ``engine`` picks the driving engine (None: the batch's default); ``neutral_traffic``
    makes the highway's neutral vehicles IDM traffic; ``backend`` the batched driving engine's
    ``"numba"`` kernels or its ``"numpy"`` reference path."""
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; use one of {', '.join(POLICIES)}")
    options = {"num_workers": num_workers} if num_workers != 1 else {}
    if engine is not None:
        options["engine"] = engine
    if neutral_traffic:
        options["neutral_traffic"] = True
    if backend is not None:
        options["backend"] = backend
    eng = scenario_family(scenario).make_batch(scenario_spec(scenario), num_envs, num_neutrals, seed=seed, **options)
    rng = np.random.default_rng(seed)
    victim = None
    if policy == "victim":
        from envs.protocol import load_victim_policy, shipped_victim_path  # torch: only when asked

        victim = load_victim_policy(shipped_victim_path(scenario), scenario, obs_dim=eng.obs_dim)
    idle = getattr(eng, "idle_action", None)
    episode_start = np.ones(num_envs, bool)

    def step() -> None:  # actions drawn inside the timed loop (they must follow the masks), as a user would
        nonlocal episode_start
        if policy == "random":
            va = (rng.random(eng.victim_mask.shape, dtype=np.float32) * eng.victim_mask).argmax(-1)
            na = (rng.random(eng.neutral_mask.shape, dtype=np.float32) * eng.neutral_mask).argmax(-1)
        else:
            va = (
                np.full(eng.victim_mask.shape[:-1], idle)
                if victim is None
                else victim(eng.victim_obs, eng.victim_mask, episode_start)
            )
            na = np.full(eng.neutral_mask.shape[:-1], idle)
        episode_start = eng.step(va, na)["done"]

    for _ in range(WARMUP_STEPS):  # untimed: the first steps compile the numba kernels (cached on disk after)
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    rate = num_envs * steps / (time.perf_counter() - t0)
    if hasattr(eng, "close"):
        eng.close()
    return rate


def pettingzoo_steps_per_s(scenario: str, steps: int, num_neutrals: int, seed: int = 0) -> float:
    env = make_env(scenario, num_neutrals=num_neutrals)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)

    def step() -> None:
        nonlocal obs
        if not env.agents:
            obs, _ = env.reset()
        actions = {a: int((rng.random(len(obs[a]["action_mask"])) * obs[a]["action_mask"]).argmax()) for a in env.agents}
        obs, *_ = env.step(actions)

    for _ in range(WARMUP_STEPS):  # untimed, as the batched timing
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="8m", help=f"one of {', '.join(scenario_names())}")
    parser.add_argument("--all", action="store_true", help="every scenario")
    parser.add_argument(
        "--num-envs", type=int, default=None, help="default: 1024 (grid), 256 (batched driving engine), 8 (highway-env)"
    )
    parser.add_argument(
        "--steps", type=int, default=None, help="default: 200 (grid), 60 (batched driving engine), 40 (highway-env)"
    )
    parser.add_argument("--num-neutrals", type=int, default=None, help="default: 2 (grid), 3 (driving)")
    parser.add_argument("--num-workers", type=int, default=2, help="driving: subprocesses for the batched figure")
    parser.add_argument("--pettingzoo-steps", type=int, default=None, help="default: 2000 (grid), 200 (driving)")
    parser.add_argument("--policy", default="random", choices=POLICIES, help="random, idle (keep lane and speed), victim")
    parser.add_argument("--engine", default="default", choices=ENGINES, help="driving: which engine (both: one line each)")
    parser.add_argument(
        "--backend", default=None, choices=("numba", "numpy"), help="batched driving engine: kernels or numpy reference"
    )
    parser.add_argument(
        "--neutral-traffic", action="store_true", help="highway: the neutral vehicles drive as IDM traffic (actions ignored)"
    )
    args = parser.parse_args()
    for name in ("num_envs", "steps", "num_neutrals", "pettingzoo_steps", "num_workers"):
        value = getattr(args, name)
        if value is not None and value < (0 if name == "num_neutrals" else 1):
            parser.error(f"--{name.replace('_', '-')} must be >= {0 if name == 'num_neutrals' else 1}, got {value}")
    scenarios = scenario_names() if args.all else (args.scenario,)
    for s in scenarios:
        try:
            check_scenario(s)
        except ValueError as err:
            parser.error(str(err))
    for s in scenarios:
        driving = "num_workers" in scenario_family(s).options  # highway-env worlds: small batches, worker processes
        if not driving and args.policy == "idle":
            parser.error("--policy idle applies to the driving scenarios (the grid has no idle action)")
        if args.backend and not driving:
            parser.error(f"--backend applies to the batched driving engine, not {s}")
        if args.neutral_traffic and not (driving and scenario_spec(s).road == "highway"):
            parser.error(f"--neutral-traffic applies to the highway scenarios, not {s}")
        engines = [None]
        if driving:
            from envs.driving.spec import pick_engine  # the driving family's own rule

            spec = scenario_spec(s)
            wanted = {"default": [None], "both": ["batched", "highway-env"]}.get(args.engine, [args.engine])
            try:
                engines = [pick_engine(spec, "discrete_meta", e) for e in wanted]
            except ValueError as err:
                parser.error(str(err))
        for engine in engines:
            print(json.dumps(_measure(s, driving, engine, args)), flush=True)


def _measure(s: str, driving: bool, engine: str | None, args: argparse.Namespace) -> dict:
    """One JSON line of ``main``: scenario ``s`` on ``engine`` (driving) with ``args``' sizes and policy."""
    batched = engine == "batched"
    pick = lambda value, grid, drive: value if value is not None else (drive if driving else grid)  # noqa: E731
    num_envs = pick(args.num_envs, 1024, 256 if batched else 8)
    steps = pick(args.steps, 200, 60 if batched else 40)
    num_neutrals, pz_steps = pick(args.num_neutrals, 2, 3), pick(args.pettingzoo_steps, 2000, 200)
    line = {"scenario": s, "num_envs": num_envs, "num_neutrals": num_neutrals, "policy": args.policy}
    traffic = args.neutral_traffic
    backend = args.backend if batched else None
    if driving:
        line["engine"] = engine
    if backend:
        line["backend"] = backend
    if traffic:
        line["neutral_traffic"] = True
    line["env_steps_per_s"] = round(
        batched_steps_per_s(
            s, num_envs, steps, num_neutrals, policy=args.policy, engine=engine, neutral_traffic=traffic, backend=backend
        )
    )
    if driving:
        spec = scenario_spec(s)
        if not batched:  # the batched engine is one process; worker subprocesses apply to highway-env
            workers = min(args.num_workers, num_envs)
            line |= {
                "num_workers": workers,
                "env_steps_per_s_workers": round(
                    batched_steps_per_s(
                        s,
                        num_envs,
                        steps,
                        num_neutrals,
                        num_workers=workers,
                        policy=args.policy,
                        engine=engine,
                        neutral_traffic=traffic,
                    )
                ),
            }
        line |= {"simulation_hz": spec.simulation_frequency, "policy_hz": spec.policy_frequency}
    line |= {
        "pettingzoo_steps_per_s": round(pettingzoo_steps_per_s(s, pz_steps, num_neutrals)),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
    return line


if __name__ == "__main__":
    main()
