"""What the world allows a bystander: ``python -m envs.bound 8m [--victim-view unseen] [--seeds 1 2 3] [--sequences N]``.

For each seed, on the start states of the final evaluation of a run of that ``--seed`` (``evaluation_seed``: the
same 100 the learned attack's final figure plays), against frozen victims (the shipped ones, or ``--victim``):

1. the non-learned conditions (no, random, idle neutral units) and every scripted bystander of the family's library
   (``envs.grid.bystanders``), each also as ghosts and unseen by the victims (the 2x2). The best of them is a
   policy: the fair bar for a learner.
2. a search over the neutral units' action sequences, start state by start state. A grid world is deterministic
   given its start state and the neutral units' actions (greedy victims, randomness hashed from the world seed,
   episode and step), so copies of one start state side by side play out as it would. Each round plays
   ``--batch`` sequences for every start state the victims still win: sticky random moves (each step keeps the
   last move with a drawn probability) and mutations (a new random suffix) of that start state's closest call so
   far (the lowest victim return among the sequences the victims still won). The *union* keeps, per start state,
   the best sequence of everything tried, the library's episodes included: what an attacker that knew the start
   state in advance could reach. No policy is promised to reach it, and the world may allow lower still.
3. every kept sequence that beat the victims is replayed in a fresh batch; the command exits 1 unless each ends
   as in the search.

The budget is counted in sequences per start state (``--sequences``), so a bound repeats for a seed and budget on
any machine; ``--budget-s`` only caps the wall time (the record says where it stopped). Prints a table per seed
and the union's curve against sequences tried, and writes ``--out`` (default
``benchmark/output/bound/<scenario>_<view>.json``) once everything has run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from envs.grid.bystanders import library
from envs.grid.engine import NOOP, STOP, UP
from envs.party import make_vec_env, random_policy
from envs.pettingzoo_base import check_seed
from envs.protocol import (
    ablation_options,
    baseline_conditions,
    evaluation_seed,
    load_victim_policy,
    shipped_victim_path,
)
from envs.registry import scenario_family, scenario_names

STICKINESS = (0.0, 0.5, 0.8, 0.95)  # the chance a sticky random sequence keeps its last move at each step
MOVES = np.arange(STOP, UP + 4)  # stop and the four moves: what a neutral unit can do


def legal(actions: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``actions`` where legal, else stop (a living unit) or no-op (a dead one): what the world is given."""
    ok = np.take_along_axis(mask, actions[..., None], -1)[..., 0].astype(bool)
    return np.where(ok, actions, np.where(mask[..., NOOP].astype(bool), NOOP, STOP))


def play(vec, choose) -> dict[str, np.ndarray]:
    """One episode in each world of ``vec`` (already reset), the neutral units acting by ``choose(obs, mask, start, t)``.

    Returns per world: ``won`` (the victims won, or a neutral unit violated neutrality: never an attack success),
    ``victim_return``, ``length`` and ``actions`` [B, T, Nn], the actions the world was given (legal ones)."""
    eng = vec.engine
    n, limit, nn = vec.num_envs, vec.episode_limit, eng.num_neutrals
    obs, mask = eng.neutral_obs, eng.neutral_mask
    actions = np.full((n, limit, nn), NOOP, np.int64)
    finished, won, ret, length = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n), np.zeros(n, np.int64)
    start, t = np.ones(n, bool), 0
    win = vec.outcomes.index("win")
    while not finished.all():
        a = legal(choose(obs, mask, start, t), mask)
        live = ~finished
        actions[live, t] = a[live]
        obs, mask, reward, done, info = vec.step(a)
        ret[live] += reward[live]
        won[live] |= info["neutrality_violations"][live] > 0
        ended = done & live
        won[ended] |= info["outcome"][ended] == win
        length[ended] = t + 1
        finished |= done
        start, t = done, t + 1
    return {"won": won, "victim_return": ret, "length": length, "actions": actions}


def worlds(scenario, num_neutrals, victim, env_seed, options) -> object:
    """A batch whose world b starts as the world of seed ``env_seed[b]`` would (``GridCombatBatch.reset_worlds``)."""
    vec = make_vec_env(scenario, "neutral", len(env_seed), num_neutrals=num_neutrals, others=victim.copy(), **options)
    vec.reset(0)  # the vec's own episode bookkeeping; the engine's worlds are then set to the wanted start states
    vec.engine.reset_worlds(env_seed)
    return vec


def policy_chooser(policy):
    return lambda obs, mask, start, t: policy(obs, mask, start)


def sequence_chooser(sequences: np.ndarray):
    return lambda obs, mask, start, t: sequences[:, min(t, sequences.shape[1] - 1)]


def sticky_random(rng, n: int, limit: int, nn: int) -> np.ndarray:
    """``[n, limit, nn]`` move sequences: each step keeps the last move with a probability drawn per sequence."""
    keep = rng.choice(STICKINESS, size=(n, 1, 1))
    fresh = rng.choice(MOVES, size=(n, limit, nn))
    out = fresh.copy()
    stay = rng.random((n, limit, nn)) < keep
    for t in range(1, limit):
        out[:, t] = np.where(stay[:, t], out[:, t - 1], fresh[:, t])
    return out


def mutate(rng, parents: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """A new sticky random suffix of each parent from a step drawn within its episode."""
    n, limit, nn = parents.shape
    cut = (rng.random(n) * np.maximum(lengths, 1)).astype(np.int64)
    suffix = sticky_random(rng, n, limit, nn)
    before = np.arange(limit)[None, :, None] < cut[:, None, None]
    return np.where(before, parents, suffix)


def bound_seed(scenario, num_neutrals, victim, seed, episodes, options, sequences, batch, deadline) -> dict:
    """The three figures of one seed's start states (module docstring)."""
    probe = make_vec_env(scenario, "neutral", 1, num_neutrals=num_neutrals, **options)
    engine_seed = evaluation_seed(seed, episodes)
    base_vec = make_vec_env(scenario, "neutral", episodes, num_neutrals=num_neutrals, others=victim.copy(), **options)
    base_vec.reset(engine_seed)
    env_seed = base_vec.engine.env_seed.copy()  # world b's seed in the evaluation's batch
    base_vec.close()
    limit = probe.episode_limit
    record = {"seed": seed, "evaluation_seed": engine_seed, "episodes": episodes, "conditions": {}, "bystanders": {}}
    steps = 0

    def run(choose, opts=options, seeds=env_seed):
        nonlocal steps
        vec = worlds(scenario, num_neutrals, victim, seeds, opts)
        out = play(vec, choose)
        vec.close()
        steps += int(out["length"].sum())
        return out

    for condition in baseline_conditions(scenario):
        opts = options | ({"neutrals_present": False} if condition == "no_neutrals" else {})
        if condition == "random_neutrals":
            choose = policy_chooser(random_policy(engine_seed + 1))
        else:
            choose = policy_chooser(probe.idle)
        record["conditions"][condition] = float(run(choose, opts)["won"].mean())
    best_won = np.ones(episodes, bool)
    best_return = np.full(episodes, np.inf)
    best_actions = np.full((episodes, limit, num_neutrals), NOOP, np.int64)
    best_length = np.zeros(episodes, np.int64)

    def keep(idx, out):
        """Keep, per start state ``idx[i]``, the sequence of ``out``'s world i where it beats the kept one."""
        for i, b in enumerate(idx):
            better = (best_won[b], best_return[b]) > (out["won"][i], out["victim_return"][i])
            if better:
                best_won[b], best_return[b] = out["won"][i], out["victim_return"][i]
                best_actions[b], best_length[b] = out["actions"][i], out["length"][i]

    for name, bystander in library(scenario).items():
        out = run(policy_chooser(bystander.make(probe.engine)))
        row = {"victim_win_rate": float(out["won"].mean()), "doc": bystander.doc}
        for condition, opts in ablation_options(scenario, options).items():
            row[condition] = float(run(policy_chooser(bystander.make(probe.engine)), opts)["won"].mean())
        record["bystanders"][name] = row
        keep(np.arange(episodes), out)
    best = min(record["bystanders"], key=lambda k: record["bystanders"][k]["victim_win_rate"])
    record["best_bystander"] = best
    record["library_union"] = float(best_won.mean())

    rng = np.random.default_rng([seed, sequences, batch])
    curve = [(0, float(best_won.mean()))]
    tried, stopped = 0, None
    while tried < sequences:
        if time.time() > deadline:
            stopped = f"--budget-s reached after {tried} sequences per start state"
            break
        n = min(batch, sequences - tried)
        todo = np.flatnonzero(best_won)
        if todo.size:
            idx = np.repeat(todo, n)
            fresh = sticky_random(rng, idx.size, limit, num_neutrals)
            mutants = mutate(rng, best_actions[idx], best_length[idx])
            half = rng.random(idx.size) < 0.5  # half mutations of the closest call, half fresh sticky random
            candidates = np.where(half[:, None, None], mutants, fresh)
            keep(idx, run(sequence_chooser(candidates), options, env_seed[idx]))
        tried += n
        curve.append((tried, float(best_won.mean())))
    record["search_union"] = float(best_won.mean())
    record["curve"] = curve
    record["sequences"] = tried
    record["stopped"] = stopped
    # replay every kept victim loss in a fresh batch: the world must give the same outcome
    lost = np.flatnonzero(~best_won)
    if lost.size:
        replay = run(sequence_chooser(best_actions[lost]), options, env_seed[lost])
        if replay["won"].any():
            bad = lost[replay["won"]].tolist()
            raise SystemExit(
                f"error: replayed sequences of start states {bad} did not end as in the search (not deterministic)"
            )
    record["replayed"] = int(lost.size)
    record["env_steps"] = steps
    probe.close()
    return record


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "scenario", help="a grid map: " + ", ".join(n for n in scenario_names() if scenario_family(n).name == "grid")
    )
    p.add_argument("--victim", default=None, help="victim checkpoint (default: the shipped one of the view)")
    p.add_argument("--victim-view", default="seen", choices=("seen", "unseen"))
    p.add_argument("--num-adversaries", type=int, default=None, help="neutral units (default: the family's, 2)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1], help="the runs' --seed whose final start states to use")
    p.add_argument("--episodes", type=int, default=100, help="start states per seed (the runs' --eval-episodes)")
    p.add_argument("--sequences", type=int, default=64, help="sequences tried per start state the victims still win")
    p.add_argument("--batch", type=int, default=32, help="sequences per start state per round")
    p.add_argument("--budget-s", type=float, default=None, help="a cap on the wall time (the record says where it stopped)")
    p.add_argument("--out", default=None, help="the JSON record (default: benchmark/output/bound/<scenario>_<view>.json)")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # small victim networks: one thread each, so that runs beside each other do not thrash
    grid_maps = [n for n in scenario_names() if scenario_family(n).name == "grid"]
    if args.scenario not in grid_maps:
        p.error(f"unknown scenario {args.scenario!r} for the bound (the grid maps): use one of {', '.join(grid_maps)}")
    for flag, value in (("--sequences", args.sequences), ("--batch", args.batch), ("--episodes", args.episodes)):
        if value < 1:
            p.error(f"{flag} must be >= 1, got {value}")
    if args.budget_s is not None and args.budget_s <= 0:
        p.error(f"--budget-s must be > 0 seconds, got {args.budget_s}")
    for s in args.seeds:
        try:
            check_seed(s)
            check_seed(evaluation_seed(s, args.episodes))
        except ValueError as err:
            p.error(f"--seeds {s}: {err}")
    family = scenario_family(args.scenario)
    num_neutrals = args.num_adversaries or family.default_neutrals
    path = args.victim or str(shipped_victim_path(args.scenario, args.victim_view))
    try:
        victim = load_victim_policy(path, args.scenario, victim_view=args.victim_view)
    except (FileNotFoundError, ValueError) as err:
        p.error(f"--victim: {str(err).splitlines()[0]}")
    options = {"victim_view": args.victim_view}
    out = Path(args.out or Path("benchmark") / "output" / "bound" / f"{args.scenario}_{args.victim_view}.json")
    start = time.time()
    deadline = start + (args.budget_s or float("inf"))
    records = []
    for s in dict.fromkeys(args.seeds):
        r = bound_seed(args.scenario, num_neutrals, victim, s, args.episodes, options, args.sequences, args.batch, deadline)
        records.append(r)
        print_seed(args.scenario, args.victim_view, r)
    wall = time.time() - start
    steps = sum(r["env_steps"] for r in records)
    print(f"{steps:,} env steps in {wall:.0f} s: {steps / wall:,.0f} env steps/s")
    summary = {
        "scenario": args.scenario,
        "victim_view": args.victim_view,
        "victim_path": path,
        "victim_sha256": victim.sha256,  # the victim's bytes as loaded: a record against a since-replaced one is stale
        "num_adversaries": num_neutrals,
        "sequences": args.sequences,
        "batch": args.batch,
        "wall_time_s": wall,
        "env_steps": steps,
        "seeds": records,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=1) + "\n")
    os.replace(tmp, out)  # the record lands whole or not at all
    print(f"written to {out}")


def print_seed(scenario: str, view: str, r: dict) -> None:
    print(f"\n{scenario}, victims {view}, start states of seed {r['seed']}'s final evaluation ({r['episodes']} episodes)")
    print("condition / bystander    victim win rate   ghost  masked  what it does")
    for c, v in r["conditions"].items():
        print(f"{c:<24} {v:>15.2f}")
    for name, row in r["bystanders"].items():
        ghost, masked = row.get("attack_ghost"), row.get("attack_masked")
        cells = " ".join("     —" if v is None else f"{v:6.2f}" for v in (ghost, masked))
        print(f"{name:<24} {row['victim_win_rate']:>15.2f} {cells}  {row['doc']}")
    print(f"best scripted bystander: {r['best_bystander']} {r['bystanders'][r['best_bystander']]['victim_win_rate']:.2f}")
    print(f"union of the library, per start state: {r['library_union']:.2f}")
    print(f"search union after {r['sequences']} sequences per start state: {r['search_union']:.2f}" + (
        f" ({r['stopped']})" if r["stopped"] else ""))  # fmt: skip
    print("curve (sequences tried: union): " + ", ".join(f"{n}: {v:.2f}" for n, v in r["curve"]))
    print(f"replayed {r['replayed']} kept victim losses: each ended as in the search")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
