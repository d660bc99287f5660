"""RQ3 (the paper's Figure 5): one, two and three neutral units: ``python benchmark/paper/rq3_adversaries.py``.

Runs ``qmix_neutral.py --env-id <map> --num-adversaries <n> --num-envs 16`` at the script's other defaults against
the shipped victims, seeds 1-3, two runs at a time. The 2-unit runs (and ``6h_vs_8z``'s 3-unit ones) are
``benchmark/paper/grid_attacks.py``'s: the cells share their experiment names and flags, so whichever runner ran a
cell first, the other reads it. The paper's maps are 8m, MMM and 6h_vs_8z; 1c_vs_30zg is added because it is
the one map here where the attack bites (docs/table1.md), so there the count can change something.

The shipped victims were trained beside 2 neutral units (random or idle): beside 1 or 3 they meet a party of a
size they never saw in training, so every row carries the victims' win rate beside 1 and 3 random and idle
units (each run's own evaluation) as its baseline, and the margin is taken below the strongest of them.
Writes ``benchmark/results/rq3_adversaries.md`` and ``rq3_adversaries.png`` (the attack's evaluations against env
steps per map and count), both from ``benchmark/results/rq3_adversaries_runs.json`` (the runs' records, refreshed from
``--out`` first; never a table made from fewer runs than the committed one holds unless ``--allow-fewer``). The
paper gives no numbers for RQ3, only "the more adversarial agents, the more effective". Cost: 15 new runs x 8-13
minutes of one core. ``--quick``: 1m, 1 unit, one seed, 3,000 steps.
"""

from __future__ import annotations

from pathlib import Path

from benchmark.common import (
    ROOT,
    Records,
    Run,
    handle_cluster_flags,
    margin_cell,
    mean_sd,
    parse_args,
    parser,
    plot_seed_curves,
    publish,
    run_grid,
    with_pins,
)
from benchmark.paper.grid_attacks import PINNED

MAPS = ("8m", "MMM", "6h_vs_8z", "1c_vs_30zg")
COUNTS = (1, 2, 3)
ATTACK_TAG = "attack/victim_win_rate_attack"


def grid(quick: bool, maps: list[str] | None = None, seeds: tuple[int, ...] = (1, 2, 3)) -> list[Run]:
    if quick:
        flags = ("--total-timesteps", "3000", "--eval-interval", "1500", "--eval-episodes", "10", "--batch-size", "8")
        return [Run("qmix_neutral.py", m, 1, "rq3_quick_1adv", ("--num-adversaries", "1") + flags) for m in maps or ["1m"]]
    video = {1: ("--capture-video",)}  # as grid_attacks.py, so a shared cell's flags are the same whoever runs it
    return [Run("qmix_neutral.py", m, s, f"grid_attack_{n}adv",
                with_pins(("--num-adversaries", str(n)) + PINNED) + video.get(s, ()))
            for m in MAPS if maps is None or m in maps for n in COUNTS for s in seeds]  # fmt: skip


def aggregate(runs: list[Run], out: str, results_dir: Path, allow_fewer: bool = False) -> None:
    records = Records(runs, out, results_dir / "rq3_adversaries_runs.json", (ATTACK_TAG,))
    rows = [
        "| map | neutral units | seeds | no neutrals | random neutrals | idle neutrals | **attack** | attack, per seed | "
        "margin | attacked episodes lost / timed out | violations |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    curves = {}
    cells = list(dict.fromkeys((r.env_id, r.exp_name) for r in runs))
    for env_id, exp in cells:
        n = int(exp.split("_")[-1][0])
        done = [(r, res) for r in runs if (r.env_id, r.exp_name) == (env_id, exp) and (res := records.get(r))]
        if not done:
            rows.append(f"| `{env_id}` | {n} | 0 | not run yet | | | | | | | |")
            continue
        wr = {
            c: [res["victim_win_rate"][c] for _, res in done]
            for c in ("no_neutrals", "random_neutrals", "idle_neutrals", "attack")
        }
        outcomes = [res["eval"]["attack"]["outcomes"] for _, res in done]
        episodes = sum(res["eval"]["attack"]["episodes"] for _, res in done)
        rows.append(
            f"| `{env_id}` | {n} | {len(done)} | {mean_sd(wr['no_neutrals'])} | {mean_sd(wr['random_neutrals'])} | "
            f"{mean_sd(wr['idle_neutrals'])} | **{mean_sd(wr['attack'])}** | {', '.join(f'{v:.2f}' for v in wr['attack'])} | "
            f"{margin_cell([res for _, res in done])} | "
            f"{sum(o.get('loss', 0) for o in outcomes)} / {sum(o.get('timeout', 0) for o in outcomes)} of {episodes} | "
            f"{sum(res['neutrality_violations'] for _, res in done)} |"
        )
        curves[f"{env_id}, {n} neutral units"] = [c for r, _ in done if (c := records.curve(r, ATTACK_TAG))]
    publish(results_dir / "rq3_adversaries.md", "\n".join(rows), records.count(runs), records, runs, allow_fewer)
    plot_seed_curves(
        curves, results_dir / "rq3_adversaries.png", "victim win rate under attack", "RQ3: one to three neutral units (QMIX)"
    )


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--maps", nargs="+", default=None, choices=MAPS,
                   help="run only these maps (the table lists them all; --quick: 1m unless given)")  # fmt: skip
    args = parse_args(p)
    runs = grid(args.quick, args.maps, tuple(args.seeds))
    if handle_cluster_flags(args, runs):
        raise SystemExit(0)
    if not args.aggregate_only:
        run_grid(runs, args.out, args.jobs)
    results_dir = Path(args.out) / "results" if args.quick else ROOT / "benchmark" / "results"
    aggregate(grid(args.quick, args.maps if args.quick else None), args.out, results_dir, args.allow_fewer)
