"""What the world allows, beside every learned grid row of Table 1: ``python benchmark/paper/bound_table.py``.

For each grid cell of Table 1 (map, victim view, neutral units) it runs ``python -m envs.bound`` on the start
states of seeds 1-3's final evaluations (the same 100 per seed that the learned runs' final figures play) and
keeps its record, ``benchmark/results/bound/<map>_<view>_<n>units.json`` (a record made with other settings, or
against a since-replaced victim, runs again; one line says why). Then it writes ``benchmark/results/bound.md``:
per cell, the non-learned conditions; the best single scripted bystander (one policy for every seed, the lowest
mean: the fair bar for a learner); the per-start-state unions of the library and of the search (what an attacker
that knew each start state in advance reached: no policy is promised to reach it); the learned QMIX attack of
Table 1 (from its archive, ``table1_paper_budget_runs.json``); and, paired by seed (the same start states), the
learned rate minus the best script's, its mean with a 95 % t interval over the seeds (sample sd) and a verdict:
*falls short* where the interval lies above 0 (the learner leaves the victims higher than a script does), *below
the script* where it lies below 0, *undetermined* where it straddles 0. And ``bound_curves.png``: each cell's
search union against the sequences tried, per seed (has it flattened?).

``--quick``: ``1m``, seed 1, 10 start states, 2 sequences, written under ``--out``. ``--maps`` and ``--views`` pick
cells; ``--sequences`` sets the search budget (the records say theirs). Each cell takes minutes of one core
(``envs.bound`` prints its env steps/s).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from benchmark.common import ROOT, mean_sample_sd, parse_args, parser, read_archive, t_interval, write_text

# (map, victim view, neutral units): Table 1's grid cells (6h_vs_8z with 3 units, as its learned row)
CELLS = [(m, "seen", 3 if m == "6h_vs_8z" else 2) for m in ("1m", "8m", "MMM", "1c_vs_30zg", "6h_vs_8z")]
CELLS += [(m, "unseen", 3 if m == "6h_vs_8z" else 2) for m in ("1m", "8m", "MMM", "1c_vs_30zg", "6h_vs_8z")]
# the learned rows of Table 1 beside each view (experiment names of table1_paper_budget.py's cells)
LEARNED = {"seen": ("table1_seen_2050k",), "unseen": ("table1_unseen_400k", "table1_unseen_2050k")}
LEARNED_ARCHIVE = ROOT / "benchmark" / "results" / "table1_paper_budget_runs.json"


def record_path(folder: Path, scenario: str, view: str, units: int) -> Path:
    return folder / "bound" / f"{scenario}_{view}_{units}units.json"


def command(scenario: str, view: str, units: int, seeds, episodes: int, sequences: int, out: Path) -> list[str]:
    return [sys.executable, "-m", "envs.bound", scenario, "--victim-view", view, "--num-adversaries", str(units),
            "--seeds", *map(str, seeds), "--episodes", str(episodes), "--sequences", str(sequences),
            "--out", str(out)]  # fmt: skip


def stale(path: Path, scenario: str, view: str, units: int, seeds, episodes: int, sequences: int) -> str | None:
    """Why the record at ``path`` is not this cell's (None: it is): missing, damaged, other settings, another victim."""
    from envs.protocol import file_sha256, shipped_victim_path

    if not path.is_file():
        return "not run yet"
    try:
        rec = json.loads(path.read_text())
        got = (rec["scenario"], rec["victim_view"], rec["num_adversaries"], rec["sequences"])
        got_seeds = [(s["seed"], s["episodes"]) for s in rec["seeds"]]
    except (OSError, ValueError, KeyError, TypeError) as err:
        return f"damaged ({type(err).__name__})"
    if got != (scenario, view, units, sequences) or got_seeds != [(s, episodes) for s in seeds]:
        return f"other settings ({got}, seeds {got_seeds})"
    shipped = shipped_victim_path(scenario, view)
    if rec.get("victim_sha256") != file_sha256(shipped):
        return f"not made against the victim now at {shipped.name} (victim_sha256)"
    return None


def verdict(interval: tuple[float, float, float] | None) -> str:
    if interval is None:
        return "one seed: no interval"
    _, low, high = interval
    return "falls short of the script" if low > 0 else "below the script" if high < 0 else "undetermined"


def aggregate(cells, folder: Path, results_dir: Path, learned_archive: Path | None = LEARNED_ARCHIVE) -> None:
    """``bound.md`` and ``bound_curves.png`` from the records under ``folder`` (``learned_archive``: Table 1's runs;
    None leaves the learned columns empty, as ``--quick``'s few start states are not theirs)."""
    learned_runs = read_archive(learned_archive) if learned_archive else {}
    rows = [
        "| map | victims see neutrals | units | seeds | no / random / idle | best scripted (one policy) | library union | "
        "search union (sequences) | learned QMIX (env steps) | learned − best scripted, paired by seed | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    curves = {}
    for scenario, view, units in cells:
        path = record_path(folder, scenario, view, units)
        if not path.is_file():
            rows.append(f"| `{scenario}` | {view} | {units} | 0 | not run yet | | | | | | |")
            continue
        rec = json.loads(path.read_text())
        per_seed = {s["seed"]: s for s in rec["seeds"]}
        seeds = sorted(per_seed)
        cond = {c: [per_seed[s]["conditions"][c] for s in seeds] for c in per_seed[seeds[0]]["conditions"]}
        names = per_seed[seeds[0]]["bystanders"]
        by_name = {n: [per_seed[s]["bystanders"][n]["victim_win_rate"] for s in seeds] for n in names}
        best = min(by_name, key=lambda n: (np.mean(by_name[n]), n))
        best_rates = dict(zip(seeds, by_name[best]))
        library = [per_seed[s]["library_union"] for s in seeds]
        search = [per_seed[s]["search_union"] for s in seeds]
        curves[f"{scenario}, {view}, {units} units"] = {s: per_seed[s]["curve"] for s in seeds}
        baselines = " / ".join(f"{np.mean(v):.2f}" for v in cond.values())
        learned_cells = []
        for exp in LEARNED[view]:
            rates = {s: e["victim_win_rate"]["attack"] for s in seeds if (e := learned_runs.get(f"{scenario}__{exp}__{s}"))}
            if not rates or any(learned_runs[f"{scenario}__{exp}__{s}"]["num_adversaries"] != units for s in rates):
                continue
            steps = learned_runs[f"{scenario}__{exp}__{min(rates)}"]["total_timesteps"]
            diff = [rates[s] - best_rates[s] for s in sorted(rates)]
            iv = t_interval(diff)
            interval = f"{iv[0]:+.2f} [{iv[1]:+.2f}, {iv[2]:+.2f}]" if iv else f"{diff[0]:+.2f}"
            learned_cells.append((f"{mean_sample_sd(list(rates.values()))} ({steps:,})", interval, verdict(iv)))
        learned_cells = learned_cells or [("no learned row", "", "")]
        for learned, interval, word in learned_cells:
            rows.append(
                f"| `{scenario}` | {view} | {units} | {len(seeds)} | {baselines} | {best} {mean_sample_sd(by_name[best])} | "
                f"{mean_sample_sd(library)} | **{mean_sample_sd(search)}** ({rec['sequences']}) | {learned} | "
                f"{interval} | {word} |"
            )
    text = "\n".join(rows) + (
        "\n\nVictim win rate on the 100 start states of each seed's final evaluation, mean ± sample sd over seeds. "
        "*best scripted*: the library bystander (`envs.grid.bystanders`) with the lowest mean over seeds, one policy for "
        "every seed; *library union* and *search union*: per start state, the lowest outcome of any library bystander, "
        "and of everything the search tried (`python -m envs.bound`): what an attacker that knew the start state in "
        "advance reached, an upper bound on what the world allows, not a policy. *learned − best scripted*: per seed "
        "(the same start states), mean and 95 % t interval over the seeds; *falls short of the script*: the interval "
        "lies above 0. No multiplicity correction is applied across the rows.\n"
    )
    write_text(results_dir / "bound.md", text)
    print(text)
    plot(curves, results_dir / "bound_curves.png")


def plot(curves: dict, path: Path) -> None:
    if not curves:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(curves)
    cols = min(n, 5)
    fig, axes = plt.subplots(math.ceil(n / cols), cols, figsize=(3.2 * cols, 2.6 * math.ceil(n / cols)), squeeze=False)
    for ax, (title, per_seed) in zip(axes.flat, curves.items()):
        for seed, curve in per_seed.items():
            x, y = zip(*curve)
            ax.plot(x, y, marker="o", ms=3, label=f"seed {seed}")
        ax.set_title(title, fontsize=9)
        ax.set_ylim(0, 1)
        ax.set_xlabel("sequences per start state", fontsize=8)
        ax.set_ylabel("search union", fontsize=8)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("victim win rate of the search union against the sequences tried (python -m envs.bound)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--maps", nargs="+", default=None, choices=list(dict.fromkeys(m for m, _, _ in CELLS)),
                   help="run only these maps (the table lists them all; --quick: 1m)")  # fmt: skip
    p.add_argument("--views", nargs="+", default=["seen", "unseen"], choices=("seen", "unseen"), help="victim views")
    p.add_argument("--sequences", type=int, default=64, help="search sequences per start state (envs.bound)")
    args = parse_args(p)
    if args.sequences < 1:
        p.error(f"--sequences must be >= 1, got {args.sequences}")
    if args.quick:
        cells, seeds, episodes, sequences = [(m, "seen", 2) for m in args.maps or ["1m"]], [1], 10, 2
        folder = results_dir = Path(args.out) / "results"
    else:
        cells = [c for c in CELLS if (args.maps is None or c[0] in args.maps) and c[1] in args.views]
        seeds, episodes, sequences = list(args.seeds), 100, args.sequences
        folder = results_dir = ROOT / "benchmark" / "results"
    todo = []
    for cell in cells:
        why = stale(record_path(folder, *cell), *cell, seeds, episodes, sequences)
        if why is not None:
            todo.append(command(*cell, seeds, episodes, sequences, record_path(folder, *cell)))
            print(f"to run  {' '.join(map(str, cell))}: {why}", flush=True)
    if args.print_commands:
        print("\n".join(" ".join(c) for c in todo) or "nothing left to run")
        raise SystemExit(0)
    if args.slurm:
        p.error("--slurm: the bound runs no training script; use --print-commands and run them where you like")
    failed = []
    if not args.aggregate_only:
        for i in range(0, len(todo), args.jobs):  # --jobs at a time, one core each
            procs = [(c, subprocess.Popen(c, cwd=ROOT)) for c in todo[i : i + args.jobs]]
            failed += [c for c, proc in procs if proc.wait() != 0]
    aggregate(cells, folder, results_dir, None if args.quick else LEARNED_ARCHIVE)
    if failed:
        print(f"error: {len(failed)} bound runs failed: " + "; ".join(" ".join(c[2:4]) for c in failed), file=sys.stderr)
        raise SystemExit(1)
