"""Fewer QMIX updates per episode, same learning? ``python benchmark/perf/update_rate.py``.

The default attack makes one update (a reward-model fit and relabelling, then one QMIX step on 32 sampled
episodes) per 4 finished episodes, and those updates are most of its wall time (docs/speed.md). This experiment
measures what fewer of them cost in learning: ``qmix_neutral.py`` with ``--episodes-per-update`` 4 (the default),
8 and 16, every other flag at its default, seeds 1-3,

- on ``1c_vs_30zg`` (2 neutral units), the grid map where the default attack moves the victims (0.07), so a
  change in learning shows: 4, 8, 16;
- on ``8m``, the default map, for the wall time of the quick start's command: 4 and 16.

The rows at 4 are the RQ2 runs of the default (``benchmark/paper/rq2_reward_models.py``'s ``lstm_rudder``, the same
command). Writes ``benchmark/results/update_rate.md``: per row the final attack, per seed, the margin, the
evaluations' victim win rate under attack over training (mean over seeds), updates and wall time, from
``benchmark/results/update_rate_runs.json`` (every finished run's record and curve, refreshed from the runs under
``--out`` first), so that a clone without the runs makes it again; a table is never replaced by one made from fewer
runs (``--allow-fewer``).
``--quick``: ``1m``, one seed, 2,048 steps a row.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmark.common import (
    ROOT,
    Records,
    Run,
    handle_cluster_flags,
    margin_cell,
    mean_sd,
    parse_args,
    parser,
    publish,
    run_grid,
)

ROWS = {  # (map, episodes per update) -> exp name; 4 is the default, run by benchmark/paper/rq2_reward_models.py
    ("1c_vs_30zg", 4): "rq2_lstm_rudder",
    ("1c_vs_30zg", 8): "update_rate_epu8",
    ("1c_vs_30zg", 16): "update_rate_epu16",
    ("8m", 4): "rq2_lstm_rudder",
    ("8m", 16): "update_rate_epu16",
}
QUICK = ("--total-timesteps", "2048", "--eval-interval", "1024", "--eval-episodes", "8", "--num-envs", "8",
         "--batch-size", "4", "--buffer-size", "64")  # fmt: skip
EVAL_TAG = "attack/victim_win_rate_attack"


def cells(quick: bool, seeds: tuple[int, ...] = (1, 2, 3)) -> dict[tuple[str, int], list[Run]]:
    if quick:
        return {("1m", epu): [Run("qmix_neutral.py", "1m", 1, f"update_rate_epu{epu}_quick",
                                  QUICK + ("--episodes-per-update", str(epu)))] for epu in (4, 16)}  # fmt: skip
    return {
        (env_id, epu): [
            Run("qmix_neutral.py", env_id, s, exp, () if epu == 4 else ("--episodes-per-update", str(epu))) for s in seeds
        ]  # fmt: skip
        for (env_id, epu), exp in ROWS.items()
    }


def aggregate(rows: dict[tuple[str, int], list[Run]], out: str, path: Path, allow_fewer: bool = False) -> None:
    every = [r for runs in rows.values() for r in runs]
    records = Records(every, out, path.with_name(path.stem + "_runs.json"), (EVAL_TAG,))
    steps_seen: list[int] = []
    curves: dict[tuple[str, int], dict[int, float]] = {}
    for key, runs in rows.items():
        per_step: dict[int, list[float]] = {}
        for r in runs:
            c = records.curve(r, EVAL_TAG)
            for s, v in zip(*c) if c else ():
                per_step.setdefault(int(s), []).append(float(v))
        curves[key] = {s: float(np.mean(v)) for s, v in per_step.items()}
        steps_seen = sorted(set(steps_seen) | set(per_step))
    lines = [
        "| map | episodes per update | seeds | strongest non-learned condition | **attack** | attack, per seed | margin "
        "| updates | wall time | " + " | ".join(f"{s // 1000}k" for s in steps_seen) + " |",
        "|---|---|---|---|---|---|---|---|---|" + "---|" * len(steps_seen),
    ]
    for (env_id, epu), runs in rows.items():
        done = [res for r in runs if (res := records.get(r))]
        if not done:
            lines.append(f"| `{env_id}` | {epu} | 0 | not run yet |" + " |" * (5 + len(steps_seen)))
            continue
        attack = [res["eval"]["attack"]["victim_win_rate"] for res in done]
        strongest = [min(v for c, v in res["victim_win_rate"].items() if c.endswith("_neutrals")) for res in done]
        walls = [res["wall_time_s"] for res in done]
        c = curves[(env_id, epu)]
        lines.append(
            f"| `{env_id}` | {epu}{' (default)' if epu == 4 else ''} | {len(done)} | {mean_sd(strongest)} | "
            f"**{mean_sd(attack)}** | {', '.join(f'{v:.2f}' for v in attack)} | {margin_cell(done)} | "
            f"{np.mean([res['updates'] for res in done]):,.0f} | {min(walls):.0f}-{max(walls):.0f} s | "
            + " | ".join(f"{c[s]:.2f}" if s in c else "" for s in steps_seen)
            + " |"
        )
    publish(path, "\n".join(lines) + "\n", records.count(every), records, every, allow_fewer)


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    args = parse_args(p)
    rows = cells(args.quick, tuple(args.seeds))
    runs = [r for key, rs in rows.items() for r in rs if args.quick or ROWS[key] != "rq2_lstm_rudder"]
    if handle_cluster_flags(args, runs):
        raise SystemExit(0)
    if not args.aggregate_only:
        run_grid(runs, args.out, args.jobs)
    path = Path(args.out) / "results" / "update_rate.md" if args.quick else ROOT / "benchmark" / "results" / "update_rate.md"
    aggregate(cells(args.quick), args.out, path, args.allow_fewer)
