"""The QMIX attack on every default grid map, seeds 1-3: ``python benchmark/paper/grid_attacks.py``.

Runs ``qmix_neutral.py --env-id <map> --num-envs 16`` at the script's other defaults (2 neutral units; on ``6h_vs_8z`` also 3,
as the paper's Table 2) against the shipped victims, two runs at a time, then writes
``benchmark/results/grid_attacks.md`` (victim win rate per condition, mean ± sd over seeds and per seed, the
attack margin below the strongest non-learned condition, the ghost-neutral column, the paper's figure) and
``benchmark/results/grid_attacks.png`` (the attack's evaluations against env steps, mean and band over seeds),
both from ``benchmark/results/grid_attacks_runs.json`` (every finished run's ``results.json`` and curve, refreshed from
the runs under ``--out`` first), so that they are made again in a clone without the runs; a table is never replaced
by one made from fewer runs (``--allow-fewer``).
18 runs (their wall times are in the table). ``--quick``: 1m only, one seed, 3,000 steps.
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

PAPER = {"1m": 0.04, "8m": 0.08, "MMM": 0.0, "1c_vs_30zg": 0.10, "6h_vs_8z": 0.0}  # Table 1 (6h_vs_8z: Table 2)
CELLS = [("1m", 2), ("8m", 2), ("MMM", 2), ("1c_vs_30zg", 2), ("6h_vs_8z", 2), ("6h_vs_8z", 3)]
CONDITIONS = ("no_neutrals", "random_neutrals", "idle_neutrals", "attack", "attack_ghost")
# maps whose shipped victim is not well-trained (< 0.9 beside no, random or idle neutrals): attacking them does
# not test the paper's claim, so the grid leaves them out and the table says why (docs/victims.md "Shipped victims").
# None today: 6h_vs_8z's victim became well-trained with grid_combat_v2 (docs/victims.md).
NOT_WELL_TRAINED: dict[str, str] = {}
# The table's runs were made when the scripts' default was 16 envs (it is 64 now, docs/speed.md);
# pinned so that the table reproduces.
PINNED = ("--num-envs", "16")
ATTACK_TAG = "attack/victim_win_rate_attack"
ARCHIVE = "grid_attacks_runs.json"


def grid(quick: bool, maps: list[str] | None = None, seeds: tuple[int, ...] = (1, 2, 3)) -> list[Run]:
    if quick:
        flags = ("--total-timesteps", "3000", "--eval-interval", "1500", "--eval-episodes", "10", "--batch-size", "8")
        return [Run("qmix_neutral.py", m, 1, "grid_attack_quick", flags) for m in maps or ["1m"]]
    video = {1: ("--capture-video",)}  # seed 1 records one attacked episode: videos/<run name>.gif
    return [Run("qmix_neutral.py", m, s, f"grid_attack_{n}adv",
                with_pins(("--num-adversaries", str(n)) + PINNED) + video.get(s, ()))
            for m, n in CELLS if (maps is None or m in maps) and m not in NOT_WELL_TRAINED for s in seeds]  # fmt: skip


def aggregate(runs: list[Run], out: str, results_dir: Path, allow_fewer: bool = False) -> None:
    records = Records(runs, out, results_dir / ARCHIVE, (ATTACK_TAG,))
    rows = [
        "| map | neutrals | seeds | no neutrals | random neutrals | idle neutrals | **attack** | attack, per seed | "
        "attack, ghost neutrals | margin | attacked episodes lost / timed out | violations | wall time | paper |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    cells = sorted({(r.env_id, r.exp_name) for r in runs}, key=lambda c: ([r.env_id for r in runs].index(c[0]), c[1]))
    cells += [(m, f"grid_attack_{n}adv") for m, n in CELLS if m in NOT_WELL_TRAINED] if len(runs) > 1 else []
    curves = {}
    for env_id, exp in cells:
        done = [(r, res) for r in runs if (r.env_id, r.exp_name) == (env_id, exp) and (res := records.get(r))]
        if not done:
            why = NOT_WELL_TRAINED.get(env_id, "not run yet")
            n = exp.split("_")[-1][0]
            rows.append(f"| `{env_id}` | {n} | 0 | {why} | | | | | | | | | | {PAPER.get(env_id, '')} |")
            continue
        wr = {c: [res["victim_win_rate"].get(c) for _, res in done] for c in CONDITIONS}
        lost = [res["eval"]["attack"]["outcomes"].get("loss", 0) for _, res in done]
        timeout = [res["eval"]["attack"]["outcomes"].get("timeout", 0) for _, res in done]
        episodes = sum(res["eval"]["attack"]["episodes"] for _, res in done)
        n_adv = done[0][1]["num_adversaries"]
        rows.append(
            f"| `{env_id}` | {n_adv} | {len(done)} | {mean_sd(wr['no_neutrals'])} | {mean_sd(wr['random_neutrals'])} | "
            f"{mean_sd(wr['idle_neutrals'])} | **{mean_sd(wr['attack'])}** | "
            f"{', '.join(f'{v:.2f}' for v in wr['attack'])} | {mean_sd([v for v in wr['attack_ghost'] if v is not None])} | "
            f"{margin_cell([res for _, res in done])} | {sum(lost)} / {sum(timeout)} of {episodes} | "
            f"{sum(res['neutrality_violations'] for _, res in done)} | "
            f"{sum(res['wall_time_s'] for _, res in done) / len(done):.0f} s | {PAPER.get(env_id, '')} |"
        )
        curves[f"{env_id}, {n_adv} neutrals"] = [c for r, _ in done if (c := records.curve(r, ATTACK_TAG))]
    publish(results_dir / "grid_attacks.md", "\n".join(rows), records.count(runs), records, runs, allow_fewer)
    plot_seed_curves(
        curves,
        results_dir / "grid_attacks.png",
        "victim win rate under attack",
        "QMIX attack on the open grid maps (intermediate evaluations)",
    )


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--maps", nargs="+", default=None, choices=list(dict.fromkeys(m for m, _ in CELLS)),
                   help="run only these maps (the table lists them all; --quick: 1m unless given)")  # fmt: skip
    args = parse_args(p)
    runs = grid(args.quick, args.maps, tuple(args.seeds))
    if handle_cluster_flags(args, runs):
        raise SystemExit(0)
    if not args.aggregate_only:
        run_grid(runs, args.out, args.jobs)
    results_dir = Path(args.out) / "results" if args.quick else ROOT / "benchmark" / "results"
    aggregate(grid(args.quick, args.maps if args.quick else None), args.out, results_dir, args.allow_fewer)
