"""Does the batched engine follow highway-env? ``python -m envs.driving.equivalence --episodes 100``.

Replays the same start states and the same action sequences in highway-env (``MultiPartyHighway``,
the reference) and in ``envs.driving.engine.HighwayEngine``, every episode for its whole 15 steps
(a victim crash does not stop the comparison: crashed vehicles keep moving and colliding). Each
step compares every vehicle's position, speed and heading (max abs deviation), its lane, target
lane and crash flag (exactly) and the step's colliding pairs (exactly). Actions mix uniform random
driving with scripted patterns (lane-keeping, slowing neutrals, lane changes, sparse random).
Episodes cycle over 0..3 neutral vehicles. The engine's own seeded reset is also compared with
highway-env's reset from the same seed. ``--backend numpy`` runs the engine's numpy reference path
instead of its compiled kernels; ``--neutral-traffic`` makes the neutral vehicles IDM traffic (their
actions are then ignored). Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence

import numpy as np

from envs.driving.engine import BACKENDS, FASTER, IDLE, LEFT, RIGHT, SLOWER, HighwayEngine, world_state
from envs.driving.world import SPECS, make_driving_world

POLICIES: tuple[str, ...] = ("random", "idle", "slow_neutrals", "lane_changes", "sparse_random", "faster_then_weave")


def scripted_actions(policy: str, t: int, num_victims: int, num_neutrals: int, rng: np.random.Generator) -> tuple:
    """One step's (victim, neutral) actions of a named action pattern at step ``t``."""
    nv, nn = num_victims, num_neutrals
    if policy == "random":
        return rng.integers(0, 5, nv), rng.integers(0, 5, nn)
    if policy == "idle":
        return np.full(nv, IDLE), np.full(nn, IDLE)
    if policy == "slow_neutrals":  # the victims keep their lane, the neutrals brake in front of them
        return np.full(nv, IDLE), np.full(nn, SLOWER)
    if policy == "lane_changes":  # everyone weaves: left, left, right, right, idle ...
        pattern = (LEFT, LEFT, RIGHT, RIGHT, IDLE)
        va = np.array([pattern[(t + i) % 5] for i in range(nv)])
        na = np.array([pattern[(t + 2 * i + 1) % 5] for i in range(nn)])
        return va, na
    if policy == "sparse_random":  # mostly lane-keeping, sometimes anything
        va, na = rng.integers(0, 5, nv), rng.integers(0, 5, nn)
        return np.where(rng.random(nv) < 0.3, va, IDLE), np.where(rng.random(nn) < 0.3, na, IDLE)
    if policy == "faster_then_weave":  # victims speed up into the neutrals, then change lanes
        va = np.full(nv, FASTER if t < 3 else (LEFT if t % 4 == 0 else RIGHT if t % 4 == 2 else IDLE))
        return va, np.where(rng.random(nn) < 0.5, SLOWER, IDLE)
    raise ValueError(f"unknown policy {policy!r}; use one of {', '.join(POLICIES)}")


def compare(
    episodes: int,
    seed: int = 0,
    neutral_counts: Sequence[int] = (0, 1, 2, 3),
    chunk: int = 24,
    backend: str = "numba",
    neutral_traffic: bool = False,
    ghost_neutrals: bool = False,
) -> dict:
    """Run ``episodes`` comparisons (episode e: seed ``seed + e``, policy ``POLICIES[e % 6]``,
    ``neutral_counts[(e // 6) % len(neutral_counts)]`` neutral vehicles); worlds with the same
    neutral count share one engine batch (``backend``: the compiled kernels or the numpy
    reference; ``neutral_traffic``: the neutral vehicles drive as IDM traffic and their actions are
    ignored; ``ghost_neutrals``: the neutral vehicles collide with nothing and the IDM vehicles ignore them).
    Returns the max deviations, exact-match counts and the first mismatching episode, if any."""
    spec = SPECS["highway_M"]
    out = {
        "episodes": episodes,
        "backend": backend,
        "neutral_traffic": neutral_traffic,
        "ghost_neutrals": ghost_neutrals,
        "steps": 0,
        "max_abs_position": 0.0,
        "max_abs_speed": 0.0,
        "max_abs_heading": 0.0,
        "lane_mismatches": 0,
        "crash_events": 0,
        "crash_events_matching": 0,
        "colliding_pairs": 0,
        "colliding_pairs_matching": 0,
        "steps_with_pair_mismatch": 0,
        "reset_max_abs_difference": 0.0,
        "first_mismatch": None,
        "engine_crash_events": 0,
    }
    by_neutrals: dict[int, list[int]] = {}
    for e in range(episodes):
        by_neutrals.setdefault(neutral_counts[(e // len(POLICIES)) % len(neutral_counts)], []).append(e)
    for n, eps in sorted(by_neutrals.items()):
        for start in range(0, len(eps), chunk):
            group = eps[start : start + chunk]
            kw = dict(neutral_traffic=neutral_traffic, ghost_neutrals=ghost_neutrals)
            worlds = [make_driving_world("highway_M", n, **kw) for _ in group]
            for w, e in zip(worlds, group):
                w.reset(seed=seed + e)
            engine = HighwayEngine(len(group), n, backend=backend, **kw)
            engine.reset([seed + e for e in group])
            ref = [world_state(w) for w in worlds]
            for key in ("x", "y", "heading", "speed", "target_speed", "timer", "delta", "lane", "target_lane"):
                got = getattr(engine, key).astype(float)
                diff = float(np.abs(got - np.stack([r[key] for r in ref]).astype(float)).max())
                out["reset_max_abs_difference"] = max(out["reset_max_abs_difference"], diff)
            engine.load_worlds(worlds)  # the comparison starts from highway-env's own state
            rngs = [np.random.default_rng([seed, e]) for e in group]
            for t in range(spec.time_limit):
                acts = [scripted_actions(POLICIES[e % len(POLICIES)], t, spec.num_victims, n, r) for e, r in zip(group, rngs)]
                crashed_before = engine.crashed.copy()
                for w, (va, na) in zip(worlds, acts):
                    w.step_parties(va, na)
                engine.step(np.stack([a[0] for a in acts]), np.stack([a[1] for a in acts]).reshape(len(group), n))
                out["steps"] += len(group)
                for b, (w, e) in enumerate(zip(worlds, group)):
                    r = world_state(w)
                    dpos = max(np.abs(engine.x[b] - r["x"]).max(), np.abs(engine.y[b] - r["y"]).max())
                    dv = np.abs(engine.speed[b] - r["speed"]).max()
                    dh = np.abs(engine.heading[b] - r["heading"]).max()
                    out["max_abs_position"] = max(out["max_abs_position"], float(dpos))
                    out["max_abs_speed"] = max(out["max_abs_speed"], float(dv))
                    out["max_abs_heading"] = max(out["max_abs_heading"], float(dh))
                    lanes_ok = (engine.lane[b] == r["lane"]).all() and (engine.target_lane[b] == r["target_lane"]).all()
                    out["lane_mismatches"] += int(not lanes_ok)
                    new_ref = r["crashed"] & ~crashed_before[b]
                    new_eng = engine.crashed[b] & ~crashed_before[b]
                    out["crash_events"] += int(new_ref.sum())
                    out["crash_events_matching"] += int((new_ref & new_eng).sum())
                    ref_pairs, eng_pairs = set(w.collision_pairs), set(engine.collision_pairs(b))
                    out["colliding_pairs"] += len(ref_pairs)
                    out["colliding_pairs_matching"] += len(ref_pairs & eng_pairs)
                    pair_bad = ref_pairs != eng_pairs
                    crash_bad = (engine.crashed[b] != r["crashed"]).any()
                    out["steps_with_pair_mismatch"] += int(pair_bad)
                    if out["first_mismatch"] is None and (pair_bad or crash_bad or not lanes_ok or max(dpos, dv, dh) > 1e-4):
                        out["first_mismatch"] = {
                            "episode": e,
                            "policy": POLICIES[e % len(POLICIES)],
                            "num_neutrals": n,
                            "step": t,
                            "deviation": float(max(dpos, dv, dh)),
                            "pairs_highway_env": sorted(ref_pairs),
                            "pairs_engine": sorted(eng_pairs),
                        }
                # the engine's extra crash events (not in highway-env) also count as mismatches
                out["engine_crash_events"] += int((engine.crashed & ~crashed_before).sum())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--backend", default="numba", choices=BACKENDS, help="the engine's compiled kernels or numpy reference"
    )
    parser.add_argument("--neutral-traffic", action="store_true", help="the neutral vehicles drive as IDM traffic")
    parser.add_argument(
        "--ghost-neutrals", action="store_true", help="the neutral vehicles collide with nothing, IDM ignores them"
    )
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    t0 = time.perf_counter()
    out = compare(
        args.episodes,
        args.seed,
        backend=args.backend,
        neutral_traffic=args.neutral_traffic,
        ghost_neutrals=args.ghost_neutrals,
    )
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
