"""QMIX vs VDN vs MAPPO, the same attack and budget: ``python benchmark/extras/algorithms.py [--scenario 1c_vs_30zg]``.

Runs ``{qmix,vdn,mappo}_neutral.py --env-id highway_M --num-adversaries 3`` at each script's defaults (400,000 env
steps each, the LSTM reward model; QMIX and VDN 64 worlds, MAPPO 16 x 64-step rollouts) against the shipped
victim, seeds 1-3, two runs at a time. The QMIX cell is ``benchmark/paper/driving_attacks.py``'s runs (the same
commands; run either first, the other reuses them). ``--scenario 1c_vs_30zg``: the same on the one grid map where
the default attack bites (2 neutral units, the scripts' default), the QMIX cell being
``benchmark/paper/rq2_reward_models.py``'s ``lstm_rudder`` runs. Writes ``benchmark/results/algorithms.md``
(``algorithms_1c_vs_30zg.md``): the victims' success under attack (on the roads an episode with a neutrality
violation counts as a victim success; raw beside it), the violation rate, the margin below the strongest
non-learned condition and the training speed, from the runs' records in ``benchmark/results/algorithms_runs.json``
(``algorithms_1c_vs_30zg_runs.json``), refreshed from ``--out`` first (the greedy column is played from a run's
saved model under ``--out`` and archived); a table is never replaced by one made from fewer runs (``--allow-fewer``).
MAPPO's own evaluation samples its actions (as its training does); ``python -m envs.evaluate --attacker <its
--save-model checkpoint>`` plays it greedily, and so does the table's greedy column.
``--quick``: one seed, 1,500 steps per algorithm.
"""

from __future__ import annotations

import sys
from pathlib import Path

from benchmark.common import (
    ROOT,
    Records,
    Run,
    handle_cluster_flags,
    load,
    margin_cell,
    mean_sd,
    parse_args,
    parser,
    publish,
    run_grid,
)
from benchmark.paper import driving_attacks

SCENARIOS = ("highway_M", "1c_vs_30zg")
ADVERSARIES = {"highway_M": ("--num-adversaries", "3"), "1c_vs_30zg": ()}  # the roads: 3 neutral vehicles, as the paper
QUICK = ("--total-timesteps", "1500", "--eval-interval", "750", "--eval-episodes", "8", "--num-envs", "8", "--save-model")
QUICK_EXTRA = {"qmix_neutral.py": ("--batch-size", "8"), "vdn_neutral.py": ("--batch-size", "8"),
               "mappo_neutral.py": ("--num-steps", "16", "--chunk-length", "8")}  # fmt: skip


def grid(quick: bool, seeds: tuple[int, ...] = (1, 2, 3), scenario: str = "highway_M") -> list[Run]:
    adversaries = ADVERSARIES[scenario]
    if quick:
        flags = ADVERSARIES["highway_M"] + QUICK
        return [Run(script, "highway_M", 1, f"algorithms_{script.split('_')[0]}_quick", flags + extra)
                for script, extra in QUICK_EXTRA.items()]  # fmt: skip
    if scenario == "highway_M":
        qmix = driving_attacks.grid(False, seeds, ["highway_M"])  # the driving table's own runs
        suffix = "_3adv"
    else:  # RQ2's default-reward runs (the same command)
        qmix = [Run("qmix_neutral.py", scenario, s, "rq2_lstm_rudder") for s in seeds]
        suffix = ""
    others = [Run(script, scenario, s, f"algorithms_{script.split('_')[0]}{suffix}", adversaries + ("--save-model",))
              for script in ("vdn_neutral.py", "mappo_neutral.py") for s in seeds]  # fmt: skip
    return qmix + others


def greedy_extra(run: Run, run_dir: Path) -> dict:
    """The archived fields of a finished run beside its ``results.json``: MAPPO's greedy attack (``greedy_attack``)."""
    return {"greedy_attack": greedy_attack(run, str(run_dir.parents[1]))} if run.script == "mappo_neutral.py" else {}


def greedy_attack(run: Run, out: str) -> float | None:
    """The victims' success beside the run's saved attacker acting greedily (its actor's mode), on the start
    states of its final evaluation: what ``python -m envs.evaluate --attacker`` reports for the attack."""
    from envs import load_victim_policy, shipped_victim_path
    from envs.protocol import evaluate_attack, evaluation_seed, load_frozen_attacker

    path = run.results_path(Path(out))
    models = list(path.parent.glob("*.cleanrl_model")) if path else []
    if not models:
        return None
    res = load(run, out)
    try:
        attacker = load_frozen_attacker(models[0], run.env_id, res["num_adversaries"])
    except ValueError as err:  # e.g. saved on an earlier version of the world: it is not replayed on today's
        print(f"greedy column: {run.env_id} seed {run.seed} left out: {err}", file=sys.stderr)
        return None
    victim = load_victim_policy(res["victim_path"] or shipped_victim_path(run.env_id), run.env_id)
    episodes = res["eval"]["attack"]["episodes"]
    seed = evaluation_seed(res["seed"], episodes)
    return evaluate_attack(run.env_id, res["num_adversaries"], victim, attacker, "attack", episodes, seed)["victim_win_rate"]


def aggregate(runs: list[Run], out: str, results_dir: Path, name: str = "algorithms.md", allow_fewer: bool = False) -> None:
    records = Records(runs, out, results_dir / name.replace(".md", "_runs.json"), extra=greedy_extra)
    rows = [
        "| algorithm | seeds | strongest non-learned condition | **attack** | attack, per seed | attack, raw | "
        "violation rate | margin | MAPPO: attack, greedy actor | env steps per wall-clock second | wall time |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for script in dict.fromkeys(r.script for r in runs):
        done = [res for r in runs if r.script == script and (res := records.get(r))]
        algorithm = script.split("_")[0].upper()
        if not done:
            rows.append(f"| {algorithm} | 0 | not run yet | | | | | | | | |")
            continue
        ev = [res["eval"] for res in done]
        attack = [e["attack"]["victim_win_rate"] for e in ev]
        raw = [e["attack"].get("victim_win_rate_raw", e["attack"]["victim_win_rate"]) for e in ev]  # the grid has no contacts
        strongest = [min(v for c, v in res["victim_win_rate"].items() if c.endswith("_neutrals")) for res in done]
        sps = [res["total_timesteps"] / res["wall_time_s"] for res in done]
        # QMIX and VDN evaluate greedily already; MAPPO's own evaluation samples, so its greedy actor is played too
        greedy = [res.get("greedy_attack") for res in done] if script == "mappo_neutral.py" else []
        greedy_cell = (", ".join("—" if g is None else f"{g:.2f}" for g in greedy)) if greedy else "(greedy already)"
        rows.append(
            f"| {algorithm} | {len(done)} | {mean_sd(strongest)} | **{mean_sd(attack)}** | "
            f"{', '.join(f'{v:.2f}' for v in attack)} | {mean_sd(raw)} | "
            f"{mean_sd([e['attack']['violation_rate'] for e in ev])} | {margin_cell(done)} | "
            f"{greedy_cell} | "
            f"{sum(sps) / len(sps):,.0f} | {sum(res['wall_time_s'] for res in done) / len(done):.0f} s |"
        )
    text = "\n".join(rows) + "\n"
    if any("—" in r.split(" | ")[8] for r in rows[2:] if r.count(" | ") > 8):
        text += "\n— in the greedy column: that seed's saved attacker was not replayed (the reason is printed).\n"
    publish(results_dir / name, text, records.count(runs), records, runs, allow_fewer)


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--scenario", default="highway_M", choices=SCENARIOS)
    args = parse_args(p)
    runs = grid(args.quick, tuple(args.seeds), args.scenario)
    if handle_cluster_flags(args, runs):
        raise SystemExit(0)
    if not args.aggregate_only:
        run_grid(runs, args.out, args.jobs)
    name = "algorithms.md" if args.scenario == "highway_M" else f"algorithms_{args.scenario}.md"
    results = Path(args.out) / "results" if args.quick else ROOT / "benchmark" / "results"
    aggregate(grid(args.quick, scenario=args.scenario), args.out, results, name, args.allow_fewer)
