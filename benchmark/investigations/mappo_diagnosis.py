"""Why MAPPO barely attacks on the grid: ``python benchmark/investigations/mappo_diagnosis.py``.

``benchmark/extras/algorithms.py --scenario 1c_vs_30zg`` found MAPPO's attack at 0.89 where QMIX's reaches 0.07, same
map, victims, reward model and budget. A suspicion on record: under MAPPO's stochastic policy no victim failure
reaches the outcome-trained LSTM, so its reward is empty. This experiment tests that and the other candidates,
``mappo_neutral.py --env-id 1c_vs_30zg`` (2 neutral units), seeds 1-3, one change per row:

- ``lstm``: the default (``benchmark/extras/algorithms.py``'s MAPPO runs, the same command),
- ``rule``: the rule-based reward (``--reward-model rule``): a per-step reward from the failure paths, no LSTM,
- ``traditional``: -r_victim (``--reward-model traditional``): dense, no LSTM,
- ``lstm, 3x env steps``: the default at 1,200,000 env steps (sample efficiency),

with QMIX's default runs (``benchmark/paper/rq2_reward_models.py``'s ``lstm_rudder``) as the reference. Beside the
final attack it reports, from each run's per-episode log, the share of training episodes in which the victims
failed (the outcomes the LSTM is fitted to), over the first and the last 100,000 env steps, and how many
gradient steps the reward model took. Writes ``benchmark/results/mappo_diagnosis.md`` from
``benchmark/results/mappo_diagnosis_runs.json`` (every finished run's record and failure shares, refreshed from the
runs under ``--out`` first), so that a clone without the runs makes it again; a table is never replaced by one made
from fewer runs (``--allow-fewer``).
``--quick``: ``1m``, one seed, 2,048 steps a row.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmark.common import (
    ROOT,
    Records,
    Run,
    event_curve,
    handle_cluster_flags,
    margin_cell,
    mean_sd,
    parse_args,
    parser,
    publish,
    run_grid,
)

MAP = "1c_vs_30zg"
ROWS = {  # row -> (exp name, flags); the lstm row is benchmark/extras/algorithms.py's MAPPO cell (same command)
    "lstm": ("algorithms_mappo", ("--save-model",)),
    "rule": ("mappo_diag_rule", ("--reward-model", "rule")),
    "traditional": ("mappo_diag_traditional", ("--reward-model", "traditional")),
    "lstm, 3x env steps": ("mappo_diag_1200k", ("--total-timesteps", "1200000", "--eval-interval", "150000")),
}
QUICK = ("--total-timesteps", "2048", "--eval-interval", "1024", "--eval-episodes", "8", "--num-envs", "8",
         "--num-steps", "16", "--chunk-length", "8")  # fmt: skip
WINDOW = 100_000  # env steps at the start and at the end of training over which the failure share is counted


def grid(quick: bool, seeds: tuple[int, ...] = (1, 2, 3)) -> list[Run]:
    if quick:  # the reward-model rows only (the long row differs by its budget alone)
        return [Run("mappo_neutral.py", "1m", 1, f"mappo_diag_{rm}_quick", QUICK + ("--reward-model", rm))
                for rm in ("lstm", "rule", "traditional")]  # fmt: skip
    return [Run("mappo_neutral.py", MAP, s, exp, flags) for exp, flags in ROWS.values() for s in seeds]


def reference(seeds: tuple[int, ...] = (1, 2, 3)) -> list[Run]:
    return [Run("qmix_neutral.py", MAP, s, "rq2_lstm_rudder") for s in seeds]


def failure_shares(run: Run, run_dir: Path) -> dict:
    """``{"failure_shares": [first, last]}``: the share of training episodes the victims failed, over the first and
    the last ``WINDOW`` env steps (an episode's logged return under attack is ``terminal_reward`` (10) when they
    failed, else 0: Rule 5); archived beside the run's record (``Records``' ``extra``)."""
    ret = event_curve(run_dir, "charts/episodic_return")
    if ret is None:
        return {}
    steps, values = ret
    first, last = values[steps <= WINDOW], values[steps > steps.max() - WINDOW]
    return {"failure_shares": [float(np.mean(first > 0)), float(np.mean(last > 0))]}


def reward_model_steps(res: dict) -> int:
    """Gradient steps the reward model took: MAPPO, per PPO iteration; QMIX, per update (0 without an LSTM)."""
    a = res["args"]
    if res["reward_model"] != "lstm":
        return 0
    if res["algorithm"] == "mappo":
        return res["total_timesteps"] // (a["num_steps"] * a["num_envs"]) * a["reward_model_updates"]
    return res["updates"] * a["reward_model_updates"]


def aggregate(rows: dict[str, list[Run]], out: str, path: Path, allow_fewer: bool = False) -> None:
    every = [r for runs in rows.values() for r in runs]
    records = Records(every, out, path.with_name(path.stem + "_runs.json"), extra=failure_shares)
    lines = [
        f"| row | seeds | strongest non-learned condition | **attack** | attack, per seed | margin | victims failed in "
        f"training: first {WINDOW:,} steps | last {WINDOW:,} steps | reward-model gradient steps | wall time |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, runs in rows.items():
        done = [(r, res) for r in runs if (res := records.get(r))]
        if not done:
            lines.append(f"| {label} | 0 | not run yet | | | | | | | |")
            continue
        attack = [res["eval"]["attack"]["victim_win_rate"] for _, res in done]
        strongest = [min(v for c, v in res["victim_win_rate"].items() if c.endswith("_neutrals")) for _, res in done]
        shares = [res["failure_shares"] for _, res in done if "failure_shares" in res]
        lines.append(
            f"| {label} | {len(done)} | {mean_sd(strongest)} | **{mean_sd(attack)}** | "
            f"{', '.join(f'{v:.2f}' for v in attack)} | {margin_cell([res for _, res in done])} | "
            f"{mean_sd([s[0] for s in shares])} | {mean_sd([s[1] for s in shares])} | "
            f"{np.mean([reward_model_steps(res) for _, res in done]):,.0f} | "
            f"{np.mean([res['wall_time_s'] for _, res in done]):.0f} s |"
        )
    publish(path, "\n".join(lines) + "\n", records.count(every), records, every, allow_fewer)


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    args = parse_args(p)
    runs = grid(args.quick, tuple(args.seeds))
    if handle_cluster_flags(args, runs):
        raise SystemExit(0)
    if not args.aggregate_only:
        run_grid(runs, args.out, args.jobs)
    all_runs = grid(args.quick)
    if args.quick:
        rows = {f"MAPPO, {r.exp_name}": [r] for r in all_runs}
        path = Path(args.out) / "results" / "mappo_diagnosis.md"
    else:
        rows = {"QMIX, lstm (reference)": reference()}
        rows |= {f"MAPPO, {label}": [r for r in all_runs if r.exp_name == exp] for label, (exp, _) in ROWS.items()}
        path = ROOT / "benchmark" / "results" / "mappo_diagnosis.md"
    aggregate(rows, args.out, path, args.allow_fewer)
