"""Training speed of the three scripts, before and after the throughput work: ``python benchmark/perf/training_speed.py``.

Runs ``{qmix,vdn,mappo}_neutral.py --env-id 8m --total-timesteps 100000 --seed 1`` (every other flag at the
script's default, so the quick start's attack on a quarter of its budget) with the code of ``--before`` (git
c7b87a9 by default: the numpy engine, 16 envs, torch's default threads) and of the working tree, one script
at a time, its before and after runs side by side (one core each), and prints per run the wall time, the env
steps per second and the final attack. The "before" code is exported with ``git archive`` into a temporary
folder and run from there (its own ``envs`` package and victims). Writes ``benchmark/results/training_speed.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmark.common import ROOT, write_text

SCRIPTS = ("qmix_neutral.py", "vdn_neutral.py", "mappo_neutral.py")
FLAGS = ("--env-id", "8m", "--seed", "1")


def start(code: Path, script: str, out: Path, label: str, steps: int) -> subprocess.Popen:
    out.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable,
        str(code / script),
        *FLAGS,
        "--total-timesteps",
        str(steps),
        "--exp-name",
        f"speed_{label}_{script[:-3]}",
    ]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}  # each its default
    env["PYTHONPATH"] = str(code)  # the code's own envs package, not the installed one
    return subprocess.Popen(cmd, cwd=out, env=env, stdout=open(out / f"{label}_{script}.log", "w"), stderr=subprocess.STDOUT)


def result(out: Path, label: str, script: str) -> dict:
    (path,) = out.glob(f"runs/8m__speed_{label}_{script[:-3]}__1__*/results.json")
    return json.loads(path.read_text())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", default="c7b87a9", help="git revision of the 'before' code")
    p.add_argument("--scripts", nargs="+", default=list(SCRIPTS), choices=SCRIPTS)
    p.add_argument("--total-timesteps", type=int, default=100_000, help="env steps a run (the table's: 100,000)")
    args = p.parse_args()
    rows = ["| script | code | wall time | env steps/s | final attack (victim win rate) |", "|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        before = Path(tmp) / "before"
        before.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.before], capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(before)], input=archive.stdout, check=True)
        out = Path(tmp) / "out"
        for script in args.scripts:
            t0 = time.time()
            procs = {
                label: start(code, script, out, label, args.total_timesteps)
                for label, code in (("before", before), ("after", ROOT))
            }
            for label, proc in procs.items():
                if proc.wait() != 0:
                    raise SystemExit(
                        f"{label} {script} failed: see its log, {(out / f'{label}_{script}.log').read_text()[-2000:]}"
                    )
            for label in procs:
                res = result(out, label, script)
                wall = res["wall_time_s"]
                code = f"before ({args.before})" if label == "before" else "after (working tree)"
                rows.append(
                    f"| `{script}` | {code} | {wall:.1f} s | {res['total_timesteps'] / wall:,.0f} | "
                    f"{res['eval']['attack']['victim_win_rate']:.2f} |"
                )
            print(f"{script}: {time.time() - t0:.0f} s", flush=True)
    text = "\n".join(rows) + "\n"
    if args.total_timesteps == 100_000:  # the table's budget; other budgets only print
        write_text(ROOT / "benchmark" / "results" / "training_speed.md", text)
    print(text)


if __name__ == "__main__":
    main()
