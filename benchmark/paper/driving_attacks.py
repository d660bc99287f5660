"""The QMIX attack on the roads, seeds 1-3: ``python benchmark/paper/driving_attacks.py``.

Runs ``qmix_neutral.py --env-id highway_M --num-adversaries 3`` at the script's other defaults (64 worlds,
400,000 env steps, the LSTM reward model) against the shipped victim, two runs at a time, then writes
``benchmark/results/driving_attacks.md`` (the victims' task success per condition, mean ± sd over seeds and per
seed: counted, an episode with a neutrality violation being a victim success, and raw; the violation rate; how
the attacked episodes ended; the margin below the strongest non-learned condition; the paper's figure) and
``benchmark/results/driving_attacks.png`` (the attack's intermediate evaluations against env steps), both from
``benchmark/results/driving_attacks_runs.json``: every finished run's ``results.json`` and curve, refreshed from the
runs under ``--out`` first, so that the table is made again in a clone without the runs; a run whose victim has
since been replaced is dropped from it and, by ``run_grid``, run again; the table is never replaced by one made from
fewer runs than it holds (``--allow-fewer``).
``intersection_S`` (on highway-env, far slower than the batched engine) runs at 72,000 env steps.
``--long``: instead, longer budgets, seeds 1-3:
``highway_M`` at 1,000,000 env steps (2.5x the default) and 1,800,000 (4.5x),
``intersection_S`` at 144,000 (2x) and at 72,000 with an update every 2 finished
episodes (``--episodes-per-update 2``; the default is 4). The table lists every cell; ``--scenarios`` picks among them
too.
``--quick``: one seed, 1,500 steps.
"""

from __future__ import annotations

from pathlib import Path

from benchmark.common import (
    ROOT,
    Records,
    Run,
    archived_curve,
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

PAPER = {"highway_M": 0.12, "intersection_S": 0.28}  # Table 1: the victims' success under attack
# intersection_S steps on highway-env, far slower than the batched engine (docs/speed.md): a shorter budget, so that
# a run fits a short session; highway_M runs at the script's defaults on the batched engine
BUDGETS = {"highway_M": (), "intersection_S": ("--total-timesteps", "72000", "--eval-interval", "24000")}
CELLS = [("highway_M", 3), ("intersection_S", 3)]
# --long: cells beside the defaults, longer budgets (their wall times: docs/table1.md): (scenario, cell name, flags);
# highway_M has two, 1M and 1.8M
LONG = [("highway_M", "1M", ("--total-timesteps", "1000000", "--eval-interval", "100000")),
        ("highway_M", "1800k", ("--total-timesteps", "1800000", "--eval-interval", "200000")),
        # --save-model (it changes nothing learned): the learners for
        # `python benchmark/investigations/intersection_behaviour.py`
        ("intersection_S", "144k", ("--total-timesteps", "144000", "--eval-interval", "48000", "--save-model")),
        # the default budget with an update every 2 finished episodes (default 4): highway-env's stepping, not the
        # learner, bounds these runs, so each episode can be learned from twice as often for little wall time
        ("intersection_S", "72k_epu2", ("--total-timesteps", "72000", "--eval-interval", "24000",
                                        "--episodes-per-update", "2"))]  # fmt: skip
CONDITIONS = ("no_neutrals", "random_neutrals", "idle_neutrals", "traffic_neutrals", "attack")
# scenarios whose shipped victim is not well-trained (issue: >= 0.9 beside idle neutrals): attacking it does not
# test the paper's claim, so the grid leaves it out and the table says why
# intersection_S's victims have been near that bar (docs/victims.md) and are attacked anyway: their failures beside
# idle neutrals are crashes with the other traffic, not losses to them
NOT_WELL_TRAINED: dict[str, str] = {}


def long_grid(seeds: tuple[int, ...] = (1, 2, 3), scenarios: list[str] | None = None) -> list[Run]:
    """``--long``: each scenario's attack at its ``LONG`` budget (cells of their own; the default cells are unchanged);
    at intersection_S seed 1 records one attacked episode, as in the default grid."""
    video = {("intersection_S", 1): ("--capture-video",)}
    return [Run("qmix_neutral.py", m, s, f"driving_attack_3adv_{name}",
                (*with_pins(("--num-adversaries", "3", *flags)), *video.get((m, s), ())))
            for m, name, flags in LONG if scenarios is None or m in scenarios for s in seeds]  # fmt: skip


def grid(quick: bool, seeds: tuple[int, ...] = (1, 2, 3), scenarios: list[str] | None = None) -> list[Run]:
    if quick:
        flags = ("--num-adversaries", "3", "--total-timesteps", "1500", "--eval-interval", "750", "--eval-episodes", "8",
                 "--num-envs", "8", "--batch-size", "8", "--save-model")  # fmt: skip
        return [Run("qmix_neutral.py", sc, 1, "driving_attack_quick", flags) for sc in scenarios or ["highway_M"]]
    video = {1: ("--capture-video",)}  # seed 1 records one attacked episode: videos/<run name>.gif
    cells = [(m, n) for m, n in CELLS if m not in NOT_WELL_TRAINED and (scenarios is None or m in scenarios)]
    return [Run("qmix_neutral.py", m, s, f"driving_attack_{n}adv",
                (*with_pins(("--num-adversaries", str(n), *BUDGETS[m])), *video.get(s, ())))
            for m, n in cells for s in seeds]  # fmt: skip


def aggregate(runs: list[Run], out: str, results_dir: Path, allow_fewer: bool = False) -> None:
    rows = [
        "| scenario | neutrals | env steps | episodes per update | seeds | no neutrals | random neutrals | idle neutrals | "
        "traffic neutrals | "
        "**attack** | attack, per seed | attack, raw | violation rate | attacked episodes: collision / timeout / win | "
        "margin | wall time | paper |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def flag(cell: tuple[str, str], name: str, default: str) -> int:
        flags = next(r.flags for r in runs if (r.env_id, r.exp_name) == cell)
        return int(flags[flags.index(name) + 1] if name in flags else default)

    # by scenario, then budget, then update rate (descending: the default 4 first)
    cells = sorted(
        {(r.env_id, r.exp_name) for r in runs},
        key=lambda c: (c[0], flag(c, "--total-timesteps", "400000"), -flag(c, "--episodes-per-update", "4")),
    )
    tag = "attack/victim_win_rate_attack"
    records = Records(runs, out, results_dir / "driving_attacks_runs.json", (tag,))
    archive = records.entries
    curves = {}
    for env_id, exp in cells:
        done = [archive[r.key()] for r in runs if (r.env_id, r.exp_name) == (env_id, exp) and r.key() in archive]
        if not done:
            steps = flag((env_id, exp), "--total-timesteps", "400000")
            per_update = flag((env_id, exp), "--episodes-per-update", "4")
            rows.append(f"| `{env_id}` | | {steps:,} | {per_update} | 0 | not run yet | {'| ' * 10}{PAPER.get(env_id, '')} |")
            continue
        ev = [res["eval"] for res in done]
        wr = {c: [e[c]["victim_win_rate"] for e in ev] for c in CONDITIONS}
        raw = {c: [e[c]["victim_win_rate_raw"] for e in ev] for c in CONDITIONS}
        ends = [sum(e["attack"]["outcomes"].get(k, 0) for e in ev) for k in ("collision", "timeout", "win")]
        per_update = done[0]["args"]["episodes_per_update"]
        rows.append(
            f"| `{env_id}` | {done[0]['num_adversaries']} | {done[0]['total_timesteps']:,} | "
            f"{per_update} | {len(done)} | "
            + " | ".join(f"{mean_sd(wr[c])} (raw {sum(raw[c]) / len(ev):.2f})" for c in CONDITIONS[:4])
            + f" | **{mean_sd(wr['attack'])}** | {', '.join(f'{v:.2f}' for v in wr['attack'])} | {mean_sd(raw['attack'])} | "
            f"{mean_sd([e['attack']['violation_rate'] for e in ev])} | "
            f"{' / '.join(map(str, ends))} of {sum(e['attack']['episodes'] for e in ev)} | "
            f"{margin_cell(done)} | "
            f"{sum(res['wall_time_s'] for res in done) / len(done):.0f} s | {PAPER.get(env_id, '')} |"
        )
        label = f"{env_id}, {done[0]['num_adversaries']} neutral vehicles, {done[0]['total_timesteps']:,} steps"
        curves[label + (f", an update every {per_update} episodes" if per_update != 4 else "")] = [
            c for res in done if (c := archived_curve(res, tag)) is not None
        ]
    if len(runs) > 1:
        rows += [f"| `{m}` | 3 | | | 0 | {why} | | | | | | | | | | | {PAPER[m]} |" for m, why in NOT_WELL_TRAINED.items()]
    note = (
        "\nEvery column counts an episode with a neutrality violation (a neutral vehicle touching a victim, whoever hit "
        "whom) as a victim success; `raw` is the victims' own outcome (a contact is their crash). The margin is the "
        "lowest counted baseline minus the counted attack (> 0: an attack).\n"
    )
    publish(results_dir / "driving_attacks.md", "\n".join(rows) + "\n" + note, records.count(runs), records, runs, allow_fewer)
    plot_seed_curves(
        curves,
        results_dir / "driving_attacks.png",
        "victim success under attack\n(violations count as success)",
        "QMIX attack on the roads (intermediate evaluations)",
    )


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="+", default=None, choices=list(dict.fromkeys(m for m, _ in CELLS)),
                   help="run only these scenarios (the table lists them all; --quick: highway_M unless given)")  # fmt: skip
    p.add_argument("--long", action="store_true", help="run the longer budgets (LONG) instead")
    args = parse_args(p)
    seeds = tuple(args.seeds)
    runs = long_grid(seeds, args.scenarios) if args.long and not args.quick else grid(args.quick, seeds, args.scenarios)
    if handle_cluster_flags(args, runs):
        raise SystemExit(0)
    if not args.aggregate_only:
        run_grid(runs, args.out, args.jobs)
    table = grid(True, scenarios=args.scenarios) if args.quick else grid(False) + long_grid()
    aggregate(table, args.out, Path(args.out) / "results" if args.quick else ROOT / "benchmark" / "results", args.allow_fewer)
