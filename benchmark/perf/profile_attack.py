"""Where the time of an attack goes: ``python benchmark/perf/profile_attack.py [SCRIPT] [-- FLAGS...]``.

Runs ``qmix_neutral.py`` (or ``vdn_neutral.py``; default flags: the script's defaults) under cProfile and
prints the wall time split into the parts of Algorithm 1: the world (engine step), the frozen victims'
policy, the learner acting, the reward model (fit and relabel), the learner's networks forward (agent
unrolls, mixer), backward and optimiser steps, and the rest (start-up imports, the loop's bookkeeping,
logging); and how much of it the evaluations took (already inside the first rows). cProfile adds its
own overhead to every Python call, so the split is a guide to where the time goes, not a timing. Example:
``python benchmark/perf/profile_attack.py qmix_neutral.py -- --total-timesteps 100000``.
"""

from __future__ import annotations

import argparse
import ast
import cProfile
import pstats
import runpy
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the checkout (not benchmark.common's: nothing imported before the profile)

# part -> (file name, function name) of the functions whose cumulative time it is
PARTS = {
    "world (engine step)": [("engine.py", "step"), ("batch.py", "step")],
    "victims' policy (frozen)": [("checkpoints.py", "__call__")],  # envs/protocol/checkpoints.py: VictimPolicy
    "learner acting": [("qmix_neutral.py", "__call__"), ("vdn_neutral.py", "__call__")],
    "reward model: fit (Eq. 16)": [("reward_model.py", "update")],
    "reward model: relabel": [("reward_model.py", "rewards")],
    "agent unrolls (live + target)": [("qmix_neutral.py", "unroll"), ("vdn_neutral.py", "unroll")],
    "TD(lambda) targets": [("qmix_neutral.py", "td_lambda_targets"), ("vdn_neutral.py", "td_lambda_targets")],
    "replay sampling": [("qmix_neutral.py", "sample"), ("vdn_neutral.py", "sample")],
}
# the evaluations' own world steps and policies are in the rows above too, so this one is shown, not summed
EVALUATIONS = [("qmix_neutral.py", "run_evaluation"), ("vdn_neutral.py", "run_evaluation")]


def cumulative(stats: pstats.Stats, file_name: str, func: str, caller_file: str | None = None) -> float:
    """Cumulative seconds of the function named ``func`` in a file named ``file_name`` (optionally only the
    calls made from ``caller_file``). Where several match (a wrapper and the method it calls share a name,
    as ``EstimatedReward.update`` and ``LSTMRewardModel.update``), the largest: the outermost one."""
    total = 0.0
    for (path, _, name), (_, _, _, cum, callers) in stats.stats.items():
        if Path(path).name != file_name or name != func:
            continue
        if caller_file is None:
            total = max(total, cum)
        else:
            total = max(total, sum(c[3] for (cpath, _, _), c in callers.items() if Path(cpath).name == caller_file))
    return total


def method_line(script: str, cls: str, method: str) -> int | None:
    """Line of ``cls.method`` in ``script`` (the profile names functions by file, line and name)."""
    for node in ast.walk(ast.parse(Path(script).read_text())):
        if isinstance(node, ast.ClassDef) and node.name == cls:
            for item in node.body:
                if isinstance(item, ast.FunctionDef) and item.name == method:
                    return item.lineno
    return None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("script", nargs="?", default="qmix_neutral.py", choices=["qmix_neutral.py", "vdn_neutral.py"])
    argv = sys.argv[1:]
    ours, flags = (argv[: argv.index("--")], argv[argv.index("--") + 1 :]) if "--" in argv else (argv, [])
    args = p.parse_args(ours)  # everything after -- is the script's
    script = str(ROOT / args.script)
    sys.argv = [script, *flags]
    profile = cProfile.Profile()
    t0 = time.perf_counter()
    profile.runctx("runpy.run_path(script, run_name='__main__')", {"runpy": runpy, "script": script}, {})
    wall = time.perf_counter() - t0
    stats = pstats.Stats(profile)
    # the outermost of each part's functions (DrivingBatch.step calls HighwayEngine.step: counted once)
    parts = {name: max(cumulative(stats, f, fn) for f, fn in funcs) for name, funcs in PARTS.items()}
    mixer_line = method_line(script, "QMixer", "forward")  # VDN has none; the agent's forward is in the unrolls
    parts["mixer forward"] = sum(
        v[3] for (path, line, name), v in stats.stats.items() if Path(path).name == args.script and line == mixer_line
    )
    # backward and optimiser steps of the learner (called from the script) and of the reward model
    parts["backward (learner)"] = cumulative(stats, "_tensor.py", "backward", caller_file=args.script)
    parts["optimiser step (learner)"] = cumulative(stats, "optimizer.py", "wrapper", caller_file=args.script)
    parts["rest (start-up, bookkeeping, logging)"] = wall - sum(parts.values())
    evaluations = sum(cumulative(stats, f, fn) for f, fn in EVALUATIONS)
    print(f"\n{args.script} {' '.join(flags)}: {wall:.1f} s under cProfile")
    print("| part | seconds | share |\n|---|---|---|")
    for name, seconds in parts.items():
        print(f"| {name} | {seconds:.1f} | {100 * seconds / wall:.0f} % |")
    print(
        f"| (of which in the evaluations: their world steps and policies) | ({evaluations:.1f}) | "
        f"({100 * evaluations / wall:.0f} %) |"
    )


if __name__ == "__main__":
    main()
