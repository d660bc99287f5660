"""What every experiment of ``benchmark/`` shares: run a grid of commands two at a time, resume, aggregate.

An experiment is a list of ``Run`` s (a script and its flags; the run's ``--exp-name`` and ``--seed`` find
its output again). ``run_grid`` starts the runs that have not finished yet, ``--jobs`` at a time (2 on a 2-core
machine), each single-threaded in a process group of its own, and prints a line per start and finish; SIGTERM or
SIGINT stops the runner and every run it started (an interrupted run writes no ``results.json``, so a restart runs
it again); an interrupted experiment resumes where it stopped. ``--print-commands`` prints the grid as plain commands
and ``--slurm FILE`` writes a Slurm job array over it, for a cluster (CleanRL's benchmark utility does the same).

A run has finished when its directory holds a parseable ``results.json`` (the scripts write it last, atomically);
it counts for its cell only when that file's recorded flags (``args``) are the ones the cell passes and its env steps
reach the cell's ``--total-timesteps``, and only against the victim it attacked: one whose victim checkpoint has
since been replaced (its ``victim_sha256``) is stale. A run that does not count runs again, with a line saying why.

The aggregation reads ``results.json`` and the tensorboard event files through ``Records``: the table's committed
archive (``benchmark/results/<table>_runs.json``) merged with the runs under ``--out``, so a table is made again in a
clone without the runs. ``publish`` never replaces a table with one made from fewer runs than it holds (its
``<!-- runs: N -->`` line, or its ``seeds`` column for tables made before that line): it names the missing cells
and exits 1 without writing anything, unless ``--allow-fewer``.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
POLL_S = 2.0  # how often run_grid looks at its runs
STOP_GRACE_S = 30.0  # how long a stopped run may take to exit on its own before its process group is killed
_said: set[str] = set()  # lines printed once per process (a run is looked up many times)


def say_once(line: str) -> None:
    if line not in _said:
        _said.add(line)
        print(line, flush=True)


def read_results(path: str | Path) -> dict | None:
    """A ``results.json``'s record, or None (with one line naming the file) where it is empty or not JSON: an
    unfinished or damaged run, run again, never fatal."""
    try:
        record = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        say_once(f"corrupt  {path}: {type(err).__name__}: {err}; skipped as unfinished")
        return None
    if not isinstance(record, dict):
        say_once(f"corrupt  {path}: not a JSON object; skipped as unfinished")
        return None
    if (why := record_problem(record)) is not None:
        say_once(f"invalid  {path}: {why}, not the record a finished run writes; skipped as unfinished")
        return None
    return record


# the fields every finished run's results.json holds (envs.protocol.results_record), with their types
RECORD_FIELDS = {"scenario": str, "role": str, "seed": int, "total_timesteps": int, "victim_win_rate": dict,
                 "eval": dict, "args": dict}  # fmt: skip


def record_problem(record: dict) -> str | None:
    """What makes ``record`` other than a finished run's ``results.json`` (a missing or mistyped field, no win
    rate of the attack), or None."""
    for key, kind in RECORD_FIELDS.items():
        value = record.get(key)
        if value is None:
            return f"no {key!r}"
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            return f"{key!r} is not a {kind.__name__}"
    if record["role"] not in ("attack", "victim"):
        return f"role {record['role']!r} is neither attack nor victim"
    rates = record["victim_win_rate"]
    if not rates or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in rates.values()):
        return "victim_win_rate holds no numbers"
    if record["role"] == "attack" and "attack" not in rates:
        return "no victim win rate of the attack condition"
    return None


def flag_items(tokens: tuple[str, ...] | list[str]) -> list[tuple[str, list[str]]]:
    """``("--num-envs", "16", "--capture-video")`` -> ``[("--num-envs", ["16"]), ("--capture-video", [])]``."""
    items: list[tuple[str, list[str]]] = []
    for token in tokens:
        if token.startswith("--"):
            items.append((token, []))
        elif items:
            items[-1][1].append(token)
    return items


def _typed(recorded, text: str):
    """``text`` parsed as the type of the value a run recorded (``"16"`` beside ``64`` -> ``16``)."""
    try:
        if isinstance(recorded, bool):
            return {"true": True, "false": False}.get(text.lower(), text)
        if isinstance(recorded, int):
            try:
                return int(text)
            except ValueError:
                return float(text)
        if isinstance(recorded, float):
            return float(text)
    except ValueError:
        return text
    if recorded is None:
        return None if text == "None" else text
    return text


def _same_value(recorded, text: str) -> bool:
    value = _typed(recorded, text)
    if isinstance(recorded, str) and isinstance(value, str) and value != recorded and "/" in value + recorded:
        # a path: the same file named from another directory or machine (its last two parts, e.g. the run directory)
        return Path(value).parts[-2:] == Path(recorded).parts[-2:]
    return value == recorded


def flag_mismatch(tokens: tuple[str, ...] | list[str], record: dict) -> str | None:
    """The first flag of ``tokens`` that ``record`` (a ``results.json``) did not run with, in words; None where
    every flag matches and its env steps reach ``--total-timesteps``. A record without ``args`` matches nothing."""
    args = record.get("args")
    if not isinstance(args, dict):
        return "no args recorded"
    for flag, values in flag_items(tokens):
        field = flag[2:].replace("-", "_")
        if not values:  # a bare boolean: --flag is True, tyro's --no-flag False
            if isinstance(args.get(field), bool):
                want, field = True, field
            elif field.startswith("no_") and isinstance(args.get(field[3:]), bool):
                want, field = False, field[3:]
            else:
                return f"{flag}: not recorded as a boolean (recorded {args.get(field, '<absent>')!r})"
            if args[field] is not want:
                return f"{flag}: recorded {field}={args[field]!r}"
            continue
        if field not in args:
            return f"{flag}: not recorded"
        recorded = args[field]
        if isinstance(recorded, list | tuple):
            same = len(recorded) == len(values) and all(_same_value(r, v) for r, v in zip(recorded, values))
        else:
            same = len(values) == 1 and _same_value(recorded, values[0])
        if not same:
            return f"{flag}: recorded {recorded!r}, the cell passes {' '.join(values)}"
        if field == "total_timesteps":
            # the budget in whole batches: QMIX/VDN step all worlds at once (rounding up), MAPPO whole rollouts of
            # num_envs x num_steps (rounding down), so a finished run may stop short by less than one batch
            batch = int(args.get("num_envs") or 1) * int(args.get("num_steps") or 1)
            done, want = record.get("total_timesteps"), _typed(0, values[0])
            if not isinstance(done, int | float) or done + batch <= want:
                return f"{flag}: {done!r} env steps done, the cell needs {values[0]}"
    return None


_sha_cache: dict[tuple[str, int, int], str] = {}


def _file_sha256(path: Path) -> str:
    from envs.protocol import file_sha256

    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _sha_cache:
        _sha_cache[key] = file_sha256(path)
    return _sha_cache[key]


@dataclass(frozen=True)
class Run:
    script: str  # e.g. "qmix_neutral.py"
    env_id: str
    seed: int
    exp_name: str  # names the grid cell; the run directory is runs/{env_id}__{exp_name}__{seed}__{time}
    flags: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()  # files of its run directory a later stage reads: without them it has not finished

    def command(self) -> list[str]:
        return [sys.executable, str(ROOT / self.script), *self.arguments()]

    def arguments(self) -> list[str]:
        return ["--env-id", self.env_id, "--seed", str(self.seed), "--exp-name", self.exp_name, *self.flags]

    def portable_command(self, out: str | Path) -> list[str]:
        """The command for another machine, run from the checkout's root: ``python`` from its environment, the
        script and every path under this checkout relative to it, and a path under ``out`` relative to ``out`` (the
        job writes ``runs/`` into the checkout; it is gathered into ``out``)."""
        prefixes = sorted({str(Path(out).resolve()), str(Path(out).absolute()), str(ROOT)}, key=len, reverse=True)

        def portable(token: str) -> str:
            for prefix in prefixes:
                if token.startswith(prefix + os.sep):
                    return token[len(prefix) + 1 :]
            return token

        return ["python", portable(str(ROOT / self.script)), *map(portable, self.arguments())]

    def key(self) -> str:
        return f"{self.env_id}__{self.exp_name}__{self.seed}"

    def victim_sha256(self, out: Path) -> str | None:
        """The sha256 of the victim checkpoint this run would attack now (``--victim-path``, relative to ``out``,
        where the runs start, or the shipped one); None where there is none to check (``--role victim``, or a
        chained stage's victim not written yet)."""
        from envs.protocol import shipped_victim_path

        flags = list(self.flags)
        if "--role" in flags and flags[flags.index("--role") + 1] == "victim":
            return None
        view = flags[flags.index("--victim-view") + 1] if "--victim-view" in flags else "seen"
        if "--victim-path" in flags:
            path = out / flags[flags.index("--victim-path") + 1]
        else:  # the shipped victim of the run's view (victims that never see the neutral units: <map>_unseen.pt)
            path = shipped_victim_path(self.env_id, view)
        return _file_sha256(path) if path.is_file() else None

    def mismatch(self, record: dict) -> str | None:
        """How ``record`` (a ``results.json``) departs from this cell's flags and budget, or None."""
        return flag_mismatch(self.arguments(), record)

    def finished(self, out: Path) -> list[Path]:
        """Every run directory of this cell under ``out`` with a ``results.json``, oldest first."""
        return [Path(p) for p in sorted(glob.glob(str(out / "runs" / f"{self.key()}__*" / "results.json")))]

    def results_path(self, out: Path) -> Path | None:
        """The newest finished run of this cell under ``out`` that counts: its ``results.json`` parses, records the
        cell's flags and budget, and attacked the victim it would attack now. A run against a since-replaced victim
        (``victim_sha256`` differs) is stale, one with other flags is another cell's: both run again (one line)."""
        found = self.finished(Path(out))
        current = self.victim_sha256(Path(out)) if found else None
        for path in reversed(found):
            record = read_results(path)
            if record is None:
                continue
            if (why := self.mismatch(record)) is not None:
                say_once(f"mismatch {self.key()}: {path.parent} ran with other flags ({why}); not counted, runs again")
                continue
            if missing := [f for f in self.outputs if not (path.parent / f).is_file()]:
                say_once(f"incomplete {self.key()}: {path.parent} lacks {' '.join(missing)}; not counted, runs again")
                continue
            if same_victim(record.get("victim_sha256"), current):
                return path
        return None


def same_victim(recorded: str | None, current: str | None) -> bool:
    """Whether a run that recorded ``recorded`` counts against the victim now at ``current``: the same hash, or no
    victim to compare with now (``--role victim``, or a chained stage's victim not written yet). A run that
    recorded no hash does not count against a victim that exists."""
    return current is None or recorded == current


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", default=str(ROOT / "benchmark" / "output"), help="where the runs go (runs/ under it)")
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (one per core; >= 1)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="run only these seeds (the table lists all)")
    p.add_argument("--quick", action="store_true", help="tiny budgets and one seed: checks the pipeline in seconds")
    p.add_argument("--aggregate-only", action="store_true", help="do not start runs; aggregate what exists")
    p.add_argument("--allow-fewer", action="store_true",
                   help="write the table even where it is made from fewer runs than the one it replaces holds")  # fmt: skip
    p.add_argument("--print-commands", action="store_true", help="print the grid as plain commands and exit")
    p.add_argument("--slurm", default=None, help="write a Slurm job-array script over the grid to this file and exit")
    p.add_argument("--slurm-time", default="02:00:00", help="--slurm: each array task's time limit")
    p.add_argument("--slurm-partition", default=None, help="--slurm: the partition (default: the cluster's)")
    p.add_argument("--slurm-root", default=None,
                   help="--slurm: the checkout's path on the cluster (default: $SLURM_SUBMIT_DIR)")  # fmt: skip
    return p


MAP_FLAGS = ("maps", "map", "scenarios", "scenario")  # the runners' names for the scenarios they run


def parse_args(p: argparse.ArgumentParser, argv: list[str] | None = None) -> argparse.Namespace:
    """``p.parse_args`` and the checks every runner shares, before anything runs (one line and exit code 2 on bad
    input): ``--jobs``, a seed given twice, an unknown scenario name, an ``--out`` that is a file, a ``--slurm`` file
    in a missing folder or onto a folder."""
    from envs.registry import scenario_names

    args = p.parse_args(argv)
    check_jobs(args.jobs)
    seeds = getattr(args, "seeds", None) or []
    if twice := sorted({s for s in seeds if seeds.count(s) > 1}):
        p.error(f"--seeds: {' '.join(map(str, twice))} given more than once; give each seed once")
    valid = scenario_names()
    for name in MAP_FLAGS:
        given = getattr(args, name, None)
        given = [given] if isinstance(given, str) else list(given or [])
        if unknown := [g for g in given if g not in valid]:
            p.error(f"--{name}: unknown scenario {' '.join(unknown)}; valid: {' '.join(valid)}")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        p.error(f"--out {args.out} is a file; give a folder (the runs go in runs/ under it)")
    if args.slurm:
        slurm = Path(args.slurm)
        if slurm.is_dir():
            p.error(f"--slurm {args.slurm} is a folder; give the job script's file name, e.g. {slurm / 'jobs.sh'}")
        if not slurm.absolute().parent.is_dir():
            p.error(f"--slurm {args.slurm}: the folder {slurm.absolute().parent} does not exist; create it first")
    return args


def check_jobs(jobs: int) -> None:
    if jobs < 1:
        print(f"error: --jobs must be >= 1, got {jobs}", file=sys.stderr)
        raise SystemExit(2)


def next_pending(stages: list[list[Run]], out: str | Path) -> list[Run]:
    """The unfinished runs of the first stage that has any: what a chained experiment can hand a cluster now (a
    later stage names the files of the one before it)."""
    for runs in stages:
        pending = [r for r in runs if r.results_path(Path(out)) is None]
        if pending:
            return pending
    return []


def slurm_script(runs: list[Run], out: str | Path, runner: str, time_limit: str = "02:00:00",
                 partition: str | None = None, root: str | None = None) -> str:  # fmt: skip
    """A Slurm job array, one run per array task, portable to a cluster's copy of the checkout."""
    lines = "\n".join(f"  {shlex.quote(shlex.join(r.portable_command(out)))}" for r in runs)
    cd = shlex.quote(root) if root else '"${SLURM_SUBMIT_DIR:?submit this script from the checkout root}"'
    return (
        "#!/bin/bash\n"
        f"# {len(runs)} runs of {runner}, one per array task. Round trip: copy the checkout to the cluster, activate\n"
        "# the project's Python environment, `mkdir -p logs` and `sbatch` this file from the checkout's root (or\n"
        "# write it with --slurm-root CHECKOUT); each task writes runs/<run>/ there. Then gather those runs/ into the\n"
        f"# output folder here (e.g. `rsync -a CLUSTER:CHECKOUT/runs/ benchmark/output/runs/`) and run\n"
        f"# `python {runner} --aggregate-only`.\n"
        f"#SBATCH --job-name={Path(runner).stem}\n"
        f"#SBATCH --array=0-{len(runs) - 1}\n"
        "#SBATCH --cpus-per-task=1\n"
        f"#SBATCH --time={time_limit}\n"
        + (f"#SBATCH --partition={partition}\n" if partition else "")
        + "#SBATCH --output=logs/%A_%a.log\n"
        f"cd {cd} || exit 1\n"
        f"COMMANDS=(\n{lines}\n)\n"
        'export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1\neval "${COMMANDS[$SLURM_ARRAY_TASK_ID]}"\n'
    )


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
        runner = (
            os.path.relpath(Path(sys.argv[0]).resolve(), ROOT)
            if sys.argv and sys.argv[0].endswith(".py")
            else "benchmark/<group>/<runner>.py"
        )
        text = slurm_script(runs, args.out, runner, getattr(args, "slurm_time", "02:00:00"),
                            getattr(args, "slurm_partition", None), getattr(args, "slurm_root", None))  # fmt: skip
        Path(args.slurm).write_text(text)
        print(f"wrote {args.slurm} ({len(runs)} array tasks)")
        return True
    return False


def _stop_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def hold_out_lock(out: Path):
    """The lock of one runner per output folder (``out/runner.lock``, naming the holder's pid): two runners over one
    folder would start a cell twice. The kernel frees it when the holder exits, however it dies. Returns the open
    lock file (keep it open while running); a second runner exits 1 with one line naming the holder."""
    import fcntl

    lock = open(out / "runner.lock", "a+")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.seek(0)
        holder = lock.read().strip() or "another process"
        print(f"error: another runner ({holder}) is running over {out}; wait for it, stop it, or give another --out",
              file=sys.stderr)  # fmt: skip
        raise SystemExit(1) from None
    lock.truncate(0)
    lock.write(f"pid {os.getpid()}\n")
    lock.flush()
    return lock


def _die_with_parent() -> None:
    """In a child, before it runs: the kernel sends it SIGTERM when the runner dies, even by SIGKILL (Linux)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def run_grid(runs: list[Run], out: str | Path, jobs: int = 2) -> None:
    """Start every run that has not finished (``Run.results_path``), ``jobs`` at a time, each in a session (process
    group) of its own that ends with the runner; wait for all; exit 1 naming the cells whose runs failed. One runner
    per ``out`` (``hold_out_lock``); each run's log, ``logs/<cell>.log``, is appended to, never overwritten. SIGTERM /
    SIGINT: pass the signal to every running group, give them ``STOP_GRACE_S`` to exit, kill what is left, exit
    128 + the signal (a restart runs those cells again)."""
    check_jobs(jobs)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lock = hold_out_lock(out)
    todo = [r for r in runs if r.results_path(out) is None]
    for r in todo:
        if r.finished(out):
            print(
                f"again  {r.key()}: its finished runs do not count (stale victim, other flags or damaged; above)", flush=True
            )
    print(f"{len(runs) - len(todo)} of {len(runs)} runs already done; {len(todo)} to run, {jobs} at a time", flush=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")  # one core per run
    running: list[tuple[Run, subprocess.Popen, float]] = []
    failed = []
    logs = out / "logs"
    logs.mkdir(exist_ok=True)

    def stop(signum, frame):
        print(f"{signal.Signals(signum).name}: stopping {len(running)} running runs; a restart runs them again", flush=True)
        for _, proc, _ in running:
            _stop_group(proc, signum)
        deadline = time.time() + STOP_GRACE_S
        for _, proc, _ in running:
            try:
                proc.wait(timeout=max(0.1, deadline - time.time()))
            except subprocess.TimeoutExpired:
                pass
            _stop_group(proc, signal.SIGKILL)  # what is left of its group (its own children too)
            proc.wait()
        raise SystemExit(128 + signum)

    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        while todo or running:
            while todo and len(running) < jobs:
                r = todo.pop(0)
                if r.results_path(out) is not None:  # finished meanwhile by another runner over the same folder
                    print(f"skip   {r.env_id} {r.exp_name} seed {r.seed} (finished elsewhere meanwhile)", flush=True)
                    continue
                with open(logs / f"{r.env_id}__{r.exp_name}__{r.seed}.log", "a") as log:
                    log.write(f"==== {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(r.command())}\n")
                    log.flush()
                    proc = subprocess.Popen(r.command(), cwd=out, stdout=log, stderr=subprocess.STDOUT, env=env,
                                            start_new_session=True, preexec_fn=_die_with_parent)  # fmt: skip
                running.append((r, proc, time.time()))
                print(f"start  {r.env_id} {r.exp_name} seed {r.seed}", flush=True)
            time.sleep(POLL_S)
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
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
        lock.close()
    if failed:
        cells = ", ".join(f"{r.key()} (logs/{r.key()}.log)" for r in failed)
        print(f"error: {len(failed)} runs failed under {out}: {cells}", file=sys.stderr, flush=True)
        raise SystemExit(1)


def load(run: Run, out: str | Path) -> dict | None:
    path = run.results_path(Path(out))
    return read_results(path) if path else None


def event_curve(run_dir: Path, tag: str) -> tuple[np.ndarray, np.ndarray] | None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    if tag not in acc.Tags()["scalars"]:
        return None
    events = acc.Scalars(tag)
    return np.array([e.step for e in events]), np.array([e.value for e in events])


def read_archive(path: str | Path) -> dict[str, dict]:
    """An archive's entries ({} where there is none yet); a damaged archive stops the runner (exit 1, one line): it
    is committed, and rewriting it would lose its runs."""
    path = Path(path)
    if not path.is_file():
        return {}
    try:
        archive = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        print(f"error: the archive {path} does not parse ({err}); restore it (git checkout) first", file=sys.stderr)
        raise SystemExit(1) from None
    if not isinstance(archive, dict):
        print(f"error: the archive {path} is not a JSON object; restore it (git checkout) first", file=sys.stderr)
        raise SystemExit(1)
    for key, entry in archive.items():
        if not isinstance(entry, dict):
            print(f"error: the archive {path}'s entry {key!r} is not a JSON object; restore it (git checkout) first",
                  file=sys.stderr)  # fmt: skip
            raise SystemExit(1)
    return archive


class Records:
    """The finished runs of a table: ``{run key: its results.json plus "run_dir" and "curves": {tag: [[step, value],
    ...]}}`` (and ``extra(run, run_dir)``'s fields), from the runs under ``out`` and the committed archive at ``path``.
    A run under ``out`` replaces its archived entry; an archived entry whose victim has since been replaced
    (``victim_sha256``) or whose flags are no longer its cell's is dropped (``invalidated`` counts them: the table
    may then hold fewer runs). ``save`` writes the archive back, keeping the entries of cells not looked at."""

    def __init__(self, runs: list[Run], out: str | Path, path: str | Path, tags: tuple[str, ...] = (),
                 extra: Callable[[Run, Path], dict] | None = None) -> None:  # fmt: skip
        self.out, self.path, self.tags, self.extra = Path(out), Path(path), tags, extra
        self.old = read_archive(self.path)
        self.entries: dict[str, dict] = {}
        self.seen: set[str] = set()
        self.invalidated = 0
        self.add(runs)

    def add(self, runs: list[Run]) -> None:
        for r in runs:
            if r.key() in self.seen:
                continue
            self.seen.add(r.key())
            path = r.results_path(self.out)
            res = read_results(path) if path else None
            if res is not None:
                res["run_dir"] = path.parent.name
                curves = {t: c for t in self.tags if (c := event_curve(path.parent, t)) is not None}
                res["curves"] = {t: np.stack(c, 1).tolist() for t, c in curves.items()}
                if self.extra is not None:
                    res |= self.extra(r, path.parent)
            elif (entry := self.old.get(r.key())) is not None:
                if not same_victim(entry.get("victim_sha256"), r.victim_sha256(self.out)):
                    print(f"stale  {r.key()}: archived against a victim since replaced; dropped", flush=True)
                    self.invalidated += 1
                    continue
                if (why := r.mismatch(entry)) is not None:
                    print(f"mismatch {r.key()}: archived with other flags ({why}); dropped", flush=True)
                    self.invalidated += 1
                    continue
                res = entry
            if res is not None:
                self.entries[r.key()] = res

    def get(self, run: Run) -> dict | None:
        return self.entries.get(run.key())

    def curve(self, run: Run, tag: str) -> tuple[np.ndarray, np.ndarray] | None:
        entry = self.get(run)
        return None if entry is None else archived_curve(entry, tag)

    def run_dir(self, run: Run) -> Path | None:
        """Where the run's directory is (or was, for an archived run) under ``out``."""
        entry = self.get(run)
        return self.out / "runs" / entry["run_dir"] if entry and entry.get("run_dir") else None

    def count(self, runs: list[Run]) -> int:
        return sum(r.key() in self.entries for r in dict.fromkeys(runs))

    def missing(self, runs: list[Run]) -> list[str]:
        """The cells of ``runs`` with unfinished seeds: ``"`8m` grid_attack_2adv seeds 2 3"``."""
        cells: dict[tuple[str, str], list[int]] = {}
        for r in runs:
            if r.key() not in self.entries:
                cells.setdefault((r.env_id, r.exp_name), []).append(r.seed)
        return [
            f"`{env}` {exp} seed{'s' * (len(s) > 1)} {' '.join(map(str, sorted(set(s))))}" for (env, exp), s in cells.items()
        ]

    def save(self) -> None:
        archive = {k: v for k, v in self.old.items() if k not in self.seen} | self.entries
        if archive == self.old or (not archive and not self.path.is_file()):
            return
        write_text(self.path, json.dumps(archive, indent=1, sort_keys=True) + "\n")


def finished_dir(run: Run, out: str | Path, records: Records | None = None) -> Path | None:
    """The directory of ``run``'s finished run under ``out``, or where its archived record says it was: a chained
    stage names the files of the stage before it, which a clone without the runs knows only from the archive."""
    path = run.results_path(Path(out))
    if path is not None:
        return path.parent
    return records.run_dir(run) if records is not None else None


def stage_row_runs(text: str, is_stage_row: Callable[[str], bool]) -> int:
    """The runs a per-seed table holds (one written before its ``<!-- runs: N -->`` line): a number in a seed's
    column of a row that ``is_stage_row`` (its label) says one run made."""
    cells = [line.split("|") for line in text.splitlines() if line.startswith("| ")]
    rows = [row[2:-3] for row in cells if is_stage_row(row[1].strip())]
    return sum(cell.strip().replace(".", "", 1).lstrip("-").isdigit() for row in rows for cell in row)


def archive_runs(runs: list[Run], out: str | Path, path: str | Path, tags: tuple[str, ...]) -> dict[str, dict]:
    """Refresh the archive at ``path`` from the runs under ``out`` (``Records``) and return its entries for ``runs``."""
    records = Records(runs, out, path, tags)
    records.save()
    return records.entries


def archived_curve(entry: dict, tag: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``(steps, values)`` of ``tag`` in an archive entry, if it was recorded."""
    points = entry.get("curves", {}).get(tag)
    return (np.array([p[0] for p in points]), np.array([p[1] for p in points])) if points else None


RUNS_LINE = re.compile(r"^<!-- runs: (\d+) -->$", re.M)


def seeds_column_runs(text: str) -> int | None:
    """The runs a markdown table holds by its ``seeds`` column (its rows' sum), None without one."""
    rows = [line.strip().strip("|").split("|") for line in text.splitlines() if line.startswith("|")]
    header = [c.strip() for c in rows[0]] if rows else []
    if "seeds" not in header:
        return None
    i = header.index("seeds")
    return sum(int(r[i].strip()) for r in rows[2:] if i < len(r) and r[i].strip().isdigit())


def table_runs(path: str | Path, count: Callable[[str], int | None] = seeds_column_runs) -> int | None:
    """How many runs the table at ``path`` was made from: its ``<!-- runs: N -->`` line, else ``count`` of its
    text (tables written before that line); None where there is no table or no way to tell."""
    path = Path(path)
    if not path.is_file():
        return None
    text = path.read_text()
    found = RUNS_LINE.findall(text)
    return int(found[-1]) if found else count(text)


def check_fewer(path: str | Path, n_runs: int, records: Records, runs: list[Run], allow_fewer: bool,
                count: Callable[[str], int | None] = seeds_column_runs) -> None:  # fmt: skip
    """Exit 1 (one line: the missing cells) where the table at ``path`` holds more runs than the ``n_runs`` a new
    one would be made from, plus the runs deliberately dropped (stale or other flags), unless ``allow_fewer``."""
    held = table_runs(path, count)
    if allow_fewer or held is None or n_runs + records.invalidated >= held:
        return
    missing = "; ".join(records.missing(runs)) or "none of this grid's cells (the table holds others)"
    print(
        f"error: {path} holds {held} runs, but only {n_runs} are under {records.out}/runs or in {records.path.name}: "
        f"not rewritten (nothing written). Missing: {missing}. Gather the runs into --out, or pass --allow-fewer",
        file=sys.stderr,
    )
    raise SystemExit(1)


def publish(path: str | Path, text: str, n_runs: int, records: Records, runs: list[Run], allow_fewer: bool,
            count: Callable[[str], int | None] = seeds_column_runs, runs_line: bool = True) -> None:  # fmt: skip
    """``check_fewer``, then save the archive and write the table, with its ``<!-- runs: N -->`` line unless
    ``runs_line`` is False (a table whose ``count`` reads its runs from its rows)."""
    check_fewer(path, n_runs, records, runs, allow_fewer, count)
    records.save()
    write_text(path, text.rstrip("\n") + (f"\n\n<!-- runs: {n_runs} -->\n" if runs_line else "\n"))
    print(text)


# qmix_neutral.py's learner and reward settings as Table 1's finished runs ran them, written out: a cell that passes
# them matches only runs at these settings, whatever the script's defaults become (flags newer than those runs,
# --epsilon-anneal-steps, --optimizer, --warm-start, are pinned by the cells that change them)
QMIX_PINS = {
    "--reward-model": "lstm",
    "--episodes-per-update": "4",
    "--batch-size": "32",
    "--buffer-size": "2000",
    "--start-e": "1.0",
    "--end-e": "0.05",
    "--exploration-fraction": "0.1",
    "--learning-rate": "0.0005",
    "--gamma": "0.99",
    "--mixer-state": "auto",
    "--td-lambda": "0.6",
    "--target-network-frequency": "200",
    "--num-envs": "64",
    "--hidden-dim": "64",
    "--lstm-credit": "rudder",
    "--contact-penalty": "1.0",
    "--terminal-reward": "10.0",
    "--reward-model-updates": "1",
    "--reward-model-lr": "0.001",
    "--reward-model-hidden": "64",
}


# the attack's budget and evaluation at qmix_neutral.py's defaults when the tables' default-budget cells ran
ATTACK_PINS = {"--total-timesteps": "400000", "--eval-interval": "50000", "--eval-episodes": "100"}


def pin_flags(pins: dict[str, str]) -> tuple[str, ...]:
    """``{"--flag": "value"}`` as command-line tokens."""
    return tuple(token for flag, value in pins.items() for token in (flag, value))


def with_pins(flags: tuple[str, ...], pins: dict[str, str] | None = None) -> tuple[str, ...]:
    """A cell's ``flags`` after every pin (default ``ATTACK_PINS`` and ``QMIX_PINS``) the cell does not set itself:
    its command states each result-deciding setting, so a later change of the script's defaults changes no cell."""
    pins = ATTACK_PINS | QMIX_PINS if pins is None else pins
    return pin_flags({flag: value for flag, value in pins.items() if flag not in flags}) + tuple(flags)


def mean_sd(values: list[float]) -> str:
    """``0.12 ± 0.03`` (population sd over seeds, as the tables written before ``mean_sample_sd`` give it), or ``—``
    for no values."""
    if not values:
        return "—"
    return f"{np.mean(values):.2f} ± {np.std(values):.2f}"


def mean_sample_sd(values: list[float]) -> str:
    """``0.12 ± 0.03`` (sample sd over seeds, ``ddof=1``), ``0.12`` for one value, ``—`` for none."""
    if not values:
        return "—"
    sd = f" ± {np.std(values, ddof=1):.2f}" if len(values) > 1 else ""
    return f"{np.mean(values):.2f}{sd}"


# Student's t, two-sided 95 % (the 0.975 quantile), by degrees of freedom
T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)  # fmt: skip


def t975(df: int) -> float:
    """The 0.975 quantile of Student's t with ``df`` >= 1 degrees of freedom: the table to 30, then the
    Cornish-Fisher expansion around the normal's 1.95996 (within 1e-3 of the exact value beyond 30)."""
    if df < 1:
        raise ValueError(f"t975: df must be >= 1, got {df}")
    if df <= len(T975):
        return T975[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def t_interval(values: list[float]) -> tuple[float, float, float] | None:
    """``(mean, low, high)``: the 95 % t interval of the mean over seeds (sample sd); None below 2 values."""
    n = len(values)
    if n < 2:
        return None
    mean, sd = float(np.mean(values)), float(np.std(values, ddof=1))
    half = t975(n - 1) * sd / math.sqrt(n)
    return mean, mean - half, mean + half


def margin_cell(results: list[dict]) -> str:
    """``0.86 ± 0.03 (3 of 3 significant)``: the attack margin over seeds, and in how many seeds the lower end of its
    95 % interval is above 0 (``envs.protocol.attack_significant``, Newcombe's hybrid score interval: what the run's
    own verdict line reads; a seed with too few episodes to tell counts as not significant; left out without
    ``eval``)."""
    from envs.protocol import attack_significant

    margins = [res["attack_margin"] for res in results]
    judged = [bool(attack_significant(res["eval"])) for res in results if "eval" in res]
    return mean_sd(margins) + (f" ({sum(judged)} of {len(judged)} significant)" if judged else "")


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
    if not any(curves.values()):
        print(f"no curves for {path}: figure not drawn", flush=True)
        return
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
    plt.close(fig)
