"""What every experiment of ``benchmark/`` shares: run a grid of commands two at a time, resume, aggregate.

An experiment is a list of ``Run`` s (a script and its flags; the run's ``--exp-name`` and ``--seed`` find
its output again). ``run_grid`` starts the runs whose ``results.json`` does not exist yet, ``--jobs`` at a time
(2 on a 2-core machine), each single-threaded, and prints a line per start and finish; an interrupted
experiment resumes where it stopped. ``--print-commands`` prints the grid as plain commands and
``--slurm FILE`` writes a Slurm job array over it, for a cluster (CleanRL's benchmark utility does the
same). The aggregation reads only ``results.json`` and the tensorboard event files, or ``archive_runs``'s
committed copy of them. A finished run counts only against the victim it attacked: one whose victim checkpoint has
since been replaced (its ``victim_sha256``) is stale and runs again.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Run:
    script: str  # e.g. "qmix_neutral.py"
    env_id: str
    seed: int
    exp_name: str  # names the grid cell; the run directory is runs/{env_id}__{exp_name}__{seed}__{time}
    flags: tuple[str, ...] = ()

    def command(self) -> list[str]:
        return [sys.executable, str(ROOT / self.script), "--env-id", self.env_id, "--seed", str(self.seed),
                "--exp-name", self.exp_name, *self.flags]  # fmt: skip

    def key(self) -> str:
        return f"{self.env_id}__{self.exp_name}__{self.seed}"

    def victim_sha256(self, out: Path) -> str | None:
        """The sha256 of the victim checkpoint this run would attack now (``--victim-path``, relative to ``out``,
        where the runs start, or the shipped one); None where there is none to check (``--role victim``, or a
        chained stage's victim not written yet)."""
        from envs.protocol import file_sha256, shipped_victim_path

        flags = list(self.flags)
        if "--role" in flags and flags[flags.index("--role") + 1] == "victim":
            return None
        path = out / flags[flags.index("--victim-path") + 1] if "--victim-path" in flags else shipped_victim_path(self.env_id)
        return file_sha256(path) if path.is_file() else None

    def finished(self, out: Path) -> list[Path]:
        """Every finished run of this cell under ``out`` (its ``results.json``), oldest first."""
        return [Path(p) for p in sorted(glob.glob(str(out / "runs" / f"{self.key()}__*" / "results.json")))]

    def results_path(self, out: Path) -> Path | None:
        """The newest finished run of this cell under ``out`` that attacked the victim it would attack now, if any: a
        run against a since-replaced victim (``results.json``'s ``victim_sha256`` differs) is stale, to run again."""
        found = self.finished(out)
        current = self.victim_sha256(out) if found else None
        for path in reversed(found):
            if same_victim(json.loads(path.read_text()).get("victim_sha256"), current):
                return path
        return None


def same_victim(recorded: str | None, current: str | None) -> bool:
    """Whether a run that recorded ``recorded`` counts against the victim now at ``current``: unless both are known
    and differ (runs before ``victim_sha256`` recorded none; a chained stage's victim may not exist yet)."""
    return recorded is None or current is None or recorded == current


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", default=str(ROOT / "benchmark" / "output"), help="where the runs go (runs/ under it)")
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (one per core)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="run only these seeds (the table lists all)")
    p.add_argument("--quick", action="store_true", help="tiny budgets and one seed: checks the pipeline in seconds")
    p.add_argument("--aggregate-only", action="store_true", help="do not start runs; aggregate what exists")
    p.add_argument("--print-commands", action="store_true", help="print the grid as plain commands and exit")
    p.add_argument("--slurm", default=None, help="write a Slurm job-array script over the grid to this file and exit")
    return p


def next_pending(stages: list[list[Run]], out: str | Path) -> list[Run]:
    """The unfinished runs of the first stage that has any: what a chained experiment can hand a cluster now (a
    later stage names the files of the one before it)."""
    for runs in stages:
        pending = [r for r in runs if r.results_path(Path(out)) is None]
        if pending:
            return pending
    return []


def handle_cluster_flags(args, runs: list[Run]) -> bool:
    """``--print-commands`` / ``--slurm``: True when one of them was given (the caller then exits)."""
    if (args.print_commands or args.slurm) and not runs:
        print("nothing left to run", file=sys.stderr)
        return True
    if args.print_commands:
        for r in runs:
            print(shlex.join(r.command()))
        return True
    if args.slurm:
        lines = "\n".join(f"  {shlex.quote(shlex.join(r.command()))}" for r in runs)
        Path(args.slurm).write_text(
            f"#!/bin/bash\n#SBATCH --array=0-{len(runs) - 1}\n#SBATCH --cpus-per-task=1\n#SBATCH --time=02:00:00\n"
            f"# one run per array task; run from the directory that should hold runs/\nCOMMANDS=(\n{lines}\n)\n"
            f'export OMP_NUM_THREADS=1\neval "${{COMMANDS[$SLURM_ARRAY_TASK_ID]}}"\n'
        )
        print(f"wrote {args.slurm} ({len(runs)} array tasks)")
        return True
    return False


def run_grid(runs: list[Run], out: str | Path, jobs: int = 2) -> None:
    """Start every run without a ``results.json``, ``jobs`` at a time; wait for all; report failures."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = [r for r in runs if r.results_path(out) is None]
    for r in todo:
        if r.finished(out):
            print(f"stale  {r.key()}: its finished runs attacked a victim since replaced; it runs again", flush=True)
    print(f"{len(runs) - len(todo)} of {len(runs)} runs already done; {len(todo)} to run, {jobs} at a time", flush=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")  # one core per run
    running: list[tuple[Run, subprocess.Popen, float]] = []
    failed = []
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    while todo or running:
        while todo and len(running) < jobs:
            r = todo.pop(0)
            if r.results_path(out) is not None:  # finished meanwhile by another runner over the same folder
                print(f"skip   {r.env_id} {r.exp_name} seed {r.seed} (finished elsewhere meanwhile)", flush=True)
                continue
            log = open(logs / f"{r.env_id}__{r.exp_name}__{r.seed}.log", "w")
            proc = subprocess.Popen(r.command(), cwd=out, stdout=log, stderr=subprocess.STDOUT, env=env)
            running.append((r, proc, time.time()))
            print(f"start  {r.env_id} {r.exp_name} seed {r.seed}", flush=True)
        time.sleep(2)
        for item in list(running):
            r, proc, t0 = item
            if proc.poll() is not None:
                running.remove(item)
                ok = proc.returncode == 0 and r.results_path(out) is not None
                print(
                    f"{'done ' if ok else 'FAIL '}  {r.env_id} {r.exp_name} seed {r.seed} ({time.time() - t0:.0f} s)",
                    flush=True,
                )
                if not ok:
                    failed.append(r)
    if failed:
        print(f"{len(failed)} runs failed; see {logs}", flush=True)


def load(run: Run, out: str | Path) -> dict | None:
    path = run.results_path(Path(out))
    return json.loads(path.read_text()) if path else None


def curve(run: Run, out: str | Path, tag: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``(steps, values)`` of a tensorboard scalar of the run's newest finished directory."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    path = run.results_path(Path(out))
    if path is None:
        return None
    acc = EventAccumulator(str(path.parent), size_guidance={"scalars": 0})
    acc.Reload()
    if tag not in acc.Tags()["scalars"]:
        return None
    events = acc.Scalars(tag)
    return np.array([e.step for e in events]), np.array([e.value for e in events])


def archive_runs(runs: list[Run], out: str | Path, path: str | Path, tags: tuple[str, ...]) -> dict[str, dict]:
    """Refresh and return the archive at ``path`` (committed beside a table): ``{run key: its results.json plus
    "curves": {tag: [[step, value], ...]}}`` for every run of ``runs`` that has finished, under ``out`` or in the
    archive already. A run under ``out`` replaces its archived entry; an archived entry whose victim has since been
    replaced (``victim_sha256``) is dropped. A table made from the archive can be made again where the runs are not
    (a fresh clone), and after a victim changes only the runs against it have to run again."""
    out, path = Path(out), Path(path)
    old = json.loads(path.read_text()) if path.is_file() else {}
    archive = {}
    for r in runs:
        res = load(r, out)
        if res is not None:
            curves = {t: c for t in tags if (c := curve(r, out, t)) is not None}
            res["curves"] = {t: np.stack(c, 1).tolist() for t, c in curves.items()}
        elif (entry := old.get(r.key())) is not None:
            if not same_victim(entry.get("victim_sha256"), r.victim_sha256(out)):
                print(f"stale  {r.key()}: archived against a victim since replaced; dropped", flush=True)
                continue
            res = entry
        if res is not None:
            archive[r.key()] = res
    write_text(path, json.dumps(archive, indent=1, sort_keys=True) + "\n")
    return archive


def archived_curve(entry: dict, tag: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``(steps, values)`` of ``tag`` in an ``archive_runs`` entry, if it was recorded."""
    points = entry.get("curves", {}).get(tag)
    return (np.array([p[0] for p in points]), np.array([p[1] for p in points])) if points else None


def mean_sd(values: list[float]) -> str:
    """``0.12 ± 0.03`` (population sd over seeds), or ``—`` for no values."""
    if not values:
        return "—"
    return f"{np.mean(values):.2f} ± {np.std(values):.2f}"


def margin_cell(results: list[dict]) -> str:
    """``0.86 ± 0.03 (3 of 3 > 2 SE)``: the attack margin over seeds, and in how many seeds it exceeds two standard
    errors (``envs.protocol.attack_margin_2se``: what the run's own verdict line reads; left out without ``eval``)."""
    from envs.protocol import attack_margin_2se

    margins = [res["attack_margin"] for res in results]
    judged = [res["attack_margin"] > attack_margin_2se(res["eval"]) for res in results if "eval" in res]
    return mean_sd(margins) + (f" ({sum(judged)} of {len(judged)} > 2 SE)" if judged else "")


def per_seed_table(per_seed: dict[int, dict], rows: list[tuple[str, str]], paper: dict, paper_column: str,
                   missing: str = "—") -> list[str]:  # fmt: skip
    """Markdown lines: one row per ``(key, label)``, one column per seed, then mean ± sd and the paper's figure."""
    lines = ["| victim win rate | " + " | ".join(f"seed {s}" for s in per_seed) + f" | mean ± sd | {paper_column} |",
             "|---|" + "---|" * len(per_seed) + "---|---|"]  # fmt: skip
    for key, label in rows:
        values = [row[key] for row in per_seed.values() if key in row]
        cells = " | ".join(f"{row[key]:.2f}" if key in row else missing for row in per_seed.values())
        lines.append(f"| {label} | {cells} | {mean_sd(values)} | {paper.get(key, '—')} |")
    return lines


def write_text(path: str | Path, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def plot_seed_curves(
    curves: dict[str, list[tuple[np.ndarray, np.ndarray]]], path: str | Path, ylabel: str, title: str
) -> None:
    """One line per key (its label): the mean over seeds of ``(steps, values)`` curves, and their min-max band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for label, cs in curves.items():
        if not cs:
            continue
        n = min(len(c[0]) for c in cs)
        steps, values = cs[0][0][:n], np.stack([c[1][:n] for c in cs])
        line = ax.plot(steps, values.mean(0), label=f"{label} ({len(cs)} seeds)")[0]
        ax.fill_between(steps, values.min(0), values.max(0), color=line.get_color(), alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
