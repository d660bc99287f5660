"""The paper's Table 1 at its budget, for both victim views, with the 2x2: ``python benchmark/paper/table1_paper_budget.py``.

Each cell runs ``qmix_neutral.py`` against the shipped victims, seeds 1-3, at the scripts' defaults (LSTM reward,
2 neutral units that observe the victims' last actions; on ``6h_vs_8z`` 3, the paper's Table 2 setting) and:

- ``seen``, 2,050,000 env steps: pymarl's SMAC budget (``t_max: 2050000``), the paper's "2 million";
- ``unseen``, 400,000 env steps: victims that never observe the neutral units (``--victim-view unseen``, stock
  SMAC's view; the shipped ``envs/victims/<map>_unseen.pt``);
- ``unseen_2050k``, 2,050,000 env steps, victims unseen, on the maps whose 400,000-step attack moved the victims by
  more than two standard errors over the seeds (``LONG_UNSEEN``);
- ``highway_M``, 3 neutral vehicles, 1,000,000 env steps: the scenario whose attack reproduces the paper, with the
  2x2 (``--no-roads`` leaves it out).

Writes ``benchmark/results/table1_paper_budget.md`` (victim win rate per condition, mean ± sd over seeds, the
margin, the ghost and masked columns and the verdict of how the attack works), ``table1_paper_budget.png`` (the
attack's evaluations against env steps, with the paper's figure marked) and the archive of the runs' records,
``table1_paper_budget_runs.json``, from which a fresh clone remakes both. ``--maps`` / ``--views`` pick cells;
``--quick`` checks the pipeline in a minute.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmark.common import (
    QMIX_PINS,
    ROOT,
    Records,
    Run,
    handle_cluster_flags,
    mean_sd,
    parse_args,
    parser,
    pin_flags,
    publish,
    run_grid,
)

PAPER = {"1m": 0.04, "8m": 0.08, "MMM": 0.0, "1c_vs_30zg": 0.10, "6h_vs_8z": 0.0, "highway_M": 0.12}  # Table 1 (6h: 2)
ADVERSARIES = {"6h_vs_8z": 3, "highway_M": 3}  # the paper's Table 2 attacks 6h_vs_8z with 3; the roads have 3
BUDGETS = {"seen": 2_050_000, "unseen": 400_000, "unseen_2050k": 2_050_000}
EVAL_INTERVALS = {"seen": 102_500, "unseen": 50_000, "unseen_2050k": 102_500}  # 20, 8 and 20 evaluations: the curves
MAPS = ("1m", "8m", "MMM", "1c_vs_30zg", "6h_vs_8z")
LONG_UNSEEN = ("1c_vs_30zg",)  # the maps whose unseen 400,000-step attack passed that test (docs/table1.md)
CONDITIONS = ("no_neutrals", "random_neutrals", "idle_neutrals", "attack", "attack_ghost", "attack_masked")
CURVE = "attack/victim_win_rate_attack"
ABLATION_CURVES = {"attack_ghost": ":", "attack_masked": "-."}  # drawn thin beside each cell's attack curve
TAGS = (CURVE,) + tuple(f"attack/victim_win_rate_{c}" for c in ABLATION_CURVES)


def victim_view(view: str) -> str:
    return "unseen" if view.startswith("unseen") else "seen"


def exp_name(view: str) -> str:
    return f"table1_{victim_view(view)}_{BUDGETS[view] // 1000}k"


def budget(exp: str) -> int:
    """The env steps a cell's experiment name records (every name here ends in ``_<thousands>k``)."""
    return int(exp.rsplit("_", 1)[1].removesuffix("k")) * 1000


ROAD_BUDGET = 1_000_000  # highway_M: the driving table's shorter --long budget


def grid(quick: bool, maps=MAPS, views=tuple(BUDGETS), seeds=(1, 2, 3), roads: bool = True) -> list[Run]:
    if quick:
        flags = ("--total-timesteps", "3000", "--eval-interval", "1500", "--eval-episodes", "10", "--batch-size", "8")
        return [Run("qmix_neutral.py", m, 1, "table1_quick", flags) for m in (maps if maps is not MAPS else ["1m"])]
    runs = []
    for view in views:
        for m in maps if view != "unseen_2050k" else [m for m in maps if m in LONG_UNSEEN]:
            for s in seeds:
                flags = ["--total-timesteps", str(BUDGETS[view]), "--eval-interval", str(EVAL_INTERVALS[view])]
                flags += ["--victim-view", "unseen"] if victim_view(view) == "unseen" else []
                flags += ["--num-adversaries", str(ADVERSARIES.get(m, 2)), "--eval-episodes", "100", *pin_flags(QMIX_PINS)]
                flags += ["--capture-video", "--save-model"] if s == 1 else []  # seed 1: the GIF and the attacker
                runs.append(Run("qmix_neutral.py", m, s, exp_name(view), tuple(flags)))
    for s in seeds if roads else ():  # the one scenario that reproduces the paper, with the 2x2 (victims see)
        flags = ["--num-adversaries", "3", "--total-timesteps", str(ROAD_BUDGET), "--eval-interval", str(ROAD_BUDGET // 10)]
        flags += ["--eval-episodes", "100", *pin_flags(QMIX_PINS)]
        flags += ["--capture-video", "--save-model"] if s == 1 else []
        runs.append(Run("qmix_neutral.py", "highway_M", s, f"table1_highway_{ROAD_BUDGET // 1000}k", tuple(flags)))
    for s in seeds if "8m" in maps and "seen" in views else ():  # RQ2 at the paper's budget: -r_victim against Eq. 16
        flags = ["--total-timesteps", str(BUDGETS["seen"]), "--eval-episodes", "100", "--num-adversaries", "2"]
        flags += pin_flags(QMIX_PINS | {"--reward-model": "traditional"})
        runs.append(Run("qmix_neutral.py", "8m", s, "rq2_traditional_2050k", (*flags, "--eval-interval", "102500")))
    return runs


def pooled(results: list[dict]) -> dict:
    """One evaluation from several seeds' final ones: each condition's mean win rate over its summed episodes."""
    conditions = [c for c in results[0]["eval"] if all(c in r["eval"] for r in results)]
    return {
        c: {
            "victim_win_rate": float(np.mean([r["eval"][c]["victim_win_rate"] for r in results])),
            "victim_win_rate_raw": float(np.mean([r["eval"][c]["victim_win_rate_raw"] for r in results])),
            "episodes": sum(r["eval"][c]["episodes"] for r in results),
        }
        for c in conditions
    }


def aggregate(runs: list[Run], records: Records, results_dir: Path, allow_fewer: bool) -> None:
    from envs.protocol import ablation_verdict, attack_significant

    head = (
        "| map | reward | victims see neutrals | env steps | seeds | no neutrals | random neutrals | idle neutrals | "
        "**attack** | attack, per seed | ghost | masked | margin (significant) | how it works, per seed | "
        "how it works, pooled | first evaluation <= 0.5, per seed | paper |"
    )
    rows = [head, "|" + "---|" * head.count(" | ") + "---|"]
    cells = list(dict.fromkeys((r.env_id, r.exp_name) for r in runs))
    curves = {}
    for env_id, exp in cells:
        done = [res for r in runs if (r.env_id, r.exp_name) == (env_id, exp) and (res := records.get(r))]
        view = "unseen" if "unseen" in exp else "seen"
        steps = budget(exp)
        if not done:
            reward = "traditional" if "traditional" in exp else "lstm"
            rows.append(
                f"| `{env_id}` | {reward} | {view} | {steps:,} | 0 | not run |" + " |" * 11 + f" {PAPER.get(env_id, '')} |"
            )
            continue
        wr = {c: [res["victim_win_rate"][c] for res in done if c in res["victim_win_rate"]] for c in CONDITIONS}
        raw_masked = [res["eval"]["attack_masked"]["victim_win_rate_raw"] for res in done if "attack_masked" in res["eval"]]
        masked = mean_sd(wr["attack_masked"])
        if raw_masked and raw_masked != wr["attack_masked"]:  # the roads: masked victims touch the neutral vehicles
            masked += f" (raw {mean_sd(raw_masked)})"
        significant = [attack_significant(res["eval"]) for res in done]
        margins = mean_sd([res["attack_margin"] for res in done])
        verdicts = ", ".join(ablation_verdict(res["eval"]) or "no attack" for res in done)
        pool = pooled(done)
        row_verdict = ablation_verdict(pool) or ("no attack" if attack_significant(pool) is False else "—")
        cell = [r for r in runs if (r.env_id, r.exp_name) == (env_id, exp)]
        firsts = []
        for r in cell:
            if (c := records.curve(r, CURVE)) is not None:
                below = np.flatnonzero(c[1] <= 0.5)
                firsts.append(f"{int(c[0][below[0]]):,}" if below.size else "never")
        rows.append(
            f"| `{env_id}` | {done[0]['reward_model']} | {view} | {done[0]['total_timesteps']:,} | {len(done)} | "
            f"{mean_sd(wr['no_neutrals'])} | "
            f"{mean_sd(wr['random_neutrals'])} | {mean_sd(wr['idle_neutrals'])} | **{mean_sd(wr['attack'])}** | "
            f"{', '.join(f'{v:.2f}' for v in wr['attack'])} | {mean_sd(wr['attack_ghost'])} | "
            f"{masked} | {margins} ({sum(bool(s) for s in significant)} of {len(done)}) | "
            f"{verdicts} | {row_verdict} | {', '.join(firsts) or '—'} | {PAPER.get(env_id, '')} |"
        )
        for tag in TAGS if "traditional" not in exp else (CURVE,):
            series = [c for r in cell if (c := records.curve(r, tag))]
            if series:
                name = tag.removeprefix("attack/victim_win_rate_")
                curves[(env_id, f"victims {view}, {done[0]['reward_model']}, {steps:,} steps", name)] = series
    legend = (
        "\nVictim win rate, final evaluation (100 episodes per condition from the same start states), mean ± sd over "
        "seeds. *ghost*: the trained attackers as ghost neutral units (seen, holding no cell); *masked*: the same "
        "attackers with bodies, the victims seeing what they see with no neutral unit there (only for victims that "
        "see the neutral units). *margin*: the strongest non-learned condition minus the attack; *significant*: the "
        "lower end of its 95 % interval (Newcombe's hybrid score) above 0. *how it works*: an ablation recovers the "
        "victims when it wins back at least half of the margin; misleading = masked recovers and ghost does not, "
        "physical = ghost recovers and masked does not, both = either does, neither = neither does; *pooled*: the "
        "same rule on the seeds' mean rates over their summed episodes. On the roads a contact counts as a victim win "
        "(never an attack success); *raw* is the victims' own outcome, which the verdict reads for the ablations; "
        "`highway_M`'s margin is also below its traffic neutrals. *first evaluation <= 0.5*: the env step of the first "
        "evaluation during training (each on its own start states) at which the victims won at most half of the "
        "attacked episodes, the paper's RQ2 yardstick; *never* within the budget.\n"
    )
    publish(results_dir / "table1_paper_budget.md", "\n".join(rows) + "\n" + legend, records.count(runs), records, runs,
            allow_fewer)  # fmt: skip
    if curves:
        plot(curves, results_dir / "table1_paper_budget.png")
    else:
        print("no learning curves recorded yet: the figure is not written")


def remake(quick: bool, out: str | Path, results_dir: Path, allow_fewer: bool = False, maps=MAPS) -> None:
    """The whole table and figure from the runs under ``out`` merged with the archive in ``results_dir`` (``maps``:
    the ``--quick`` table's)."""
    every = grid(quick, maps if quick else MAPS)
    records = Records(every, out, results_dir / "table1_paper_budget_runs.json", TAGS)
    aggregate(every, records, results_dir, allow_fewer)


def plot(curves: dict, path: Path) -> None:
    """One panel per cell: the attack's intermediate evaluations (mean over seeds, min-max band), the same attackers
    as ghosts (dotted) and masked (dash-dot), the paper's figure dashed grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    cells = list(dict.fromkeys((env_id, cell) for env_id, cell, _ in curves))
    cols = min(4, len(cells))
    rows = -(-len(cells) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 2.5 * rows), squeeze=False, sharey=True)
    for k, (ax, (env_id, cell)) in enumerate(zip(axes.flat, cells)):
        seeds = max(len(curves.get((env_id, cell, c), ())) for c in ("attack", *ABLATION_CURVES))
        if k + cols >= len(cells):  # the lowest panel of its column
            ax.set_xlabel("env steps", fontsize=8)
        for condition in ("attack", *ABLATION_CURVES):
            if (series := curves.get((env_id, cell, condition))) is None:
                continue
            n = min(len(s[0]) for s in series)
            steps, values = series[0][0][:n], np.stack([s[1][:n] for s in series])
            style = "-" if condition == "attack" else ABLATION_CURVES[condition]
            ax.plot(steps, values.mean(0), style, color="C0", lw=1.6 if condition == "attack" else 1, label=condition)
            if condition == "attack":
                ax.fill_between(steps, values.min(0), values.max(0), color="C0", alpha=0.2)
        if env_id in PAPER:
            ax.axhline(PAPER[env_id], color="grey", linestyle="--", linewidth=1, label="paper")
        ax.set_title(f"{env_id}\n{cell} ({seeds} seeds)", fontsize=8)
        ax.set_ylim(-0.02, 1.02)
        ax.tick_params(labelsize=7)
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1e6:g}M" if x >= 1e6 else f"{x / 1e3:g}k"))
    for ax in axes.flat[len(cells) :]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_ylabel("victim win rate", fontsize=8)
    legend = {}  # every style once, from whichever panel has it
    for ax in axes.flat:
        legend.update(zip(*reversed(ax.get_legend_handles_labels())))
    labels, handles = list(legend), list(legend.values())
    fig.legend(handles, labels, loc="lower right", fontsize=8, ncol=len(labels))
    fig.suptitle("QMIX attack: evaluations during training, per cell (band: lowest to highest seed)", fontsize=10)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--maps", nargs="+", default=None, choices=MAPS, help="run only these maps (--quick: 1m unless given)")
    p.add_argument("--views", nargs="+", default=list(BUDGETS), choices=tuple(BUDGETS), help="run only these views")
    p.add_argument("--no-roads", action="store_true", help="leave out the highway_M cell")
    args = parse_args(p)
    maps = tuple(args.maps) if args.maps else MAPS
    runs = grid(args.quick, maps, tuple(args.views), tuple(args.seeds), roads=not args.no_roads)
    if handle_cluster_flags(args, runs):
        raise SystemExit(0)
    if not args.aggregate_only:
        run_grid(runs, args.out, args.jobs)
    results_dir = Path(args.out) / "results" if args.quick else ROOT / "benchmark" / "results"
    remake(args.quick, args.out, results_dir, args.allow_fewer, maps)
