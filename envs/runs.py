"""The runs in a folder, one line each: ``python -m envs.runs [runs]``.

Reads every ``<folder>/<run>/results.json`` (a run directory holds one only when the run finished) and prints one
row per run, oldest first: the run's name, scenario, algorithm, role, reward model (``+warm <bystander>`` after a
warm start), env steps, and for an attack the victims' win rate under attack, the strongest non-learned condition
beside it, the attack margin and the verdict (``attack``, ``no attack``, ``too few episodes``: the run's own
verdict line, ``envs.protocol.attack_significant``) and how it works (the 2x2); for victim training the victims'
win rates. Unfinished runs (no ``results.json``) are counted below the table; a damaged record is named there.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from envs.protocol import ablation_verdict, attack_significant, strongest_baseline

HEAD = ("run", "scenario", "algo", "role", "reward", "env steps", "attack", "strongest non-learned", "margin", "verdict",
        "how it works")  # fmt: skip


def row(name: str, res: dict) -> tuple[str, ...]:
    """One run's cells (``HEAD``'s columns)."""
    warm = res.get("warm_start")
    reward = (res.get("reward_model") or "") + (f" +warm {warm['bystander']}" if warm else "")
    common = (name, res["scenario"], res["algorithm"], res["role"], reward, f"{res['total_timesteps']:,}")
    if res["role"] != "attack":
        rates = ", ".join(f"{c} {v:.2f}" for c, v in res["victim_win_rate"].items() if isinstance(v, float))
        return common + (rates, "", "", "", "")
    evaluation = res["eval"]
    base = strongest_baseline(evaluation)
    significant = attack_significant(evaluation)
    verdict = "too few episodes" if significant is None else "attack" if significant else "no attack"
    return common + (
        f"{res['victim_win_rate']['attack']:.2f}",
        f"{base} {res['victim_win_rate'][base]:.2f}",
        f"{res['attack_margin']:+.2f}",
        verdict,
        ablation_verdict(evaluation) or "",
    )


def table(folder: Path) -> tuple[list[tuple[str, ...]], list[str]]:
    """``(rows, notes)``: a row per finished run (by the start time in its name), a note per unfinished or damaged
    one."""
    rows, notes, unfinished = [], [], 0
    runs = sorted((p for p in folder.iterdir() if p.is_dir()), key=lambda p: (p.name.rsplit("__", 1)[-1], p.name))
    for run in runs:
        path = run / "results.json"
        if not path.is_file():
            unfinished += 1
            continue
        try:
            rows.append(row(run.name, json.loads(path.read_text())))
        except (OSError, ValueError, KeyError, TypeError) as err:
            notes.append(f"{path}: not a finished run's record ({type(err).__name__}: {err}); skipped")
    if unfinished:
        notes.append(f"{unfinished} run folder(s) without results.json (unfinished or running) left out")
    return rows, notes


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", nargs="?", default="runs", help="the folder of run directories (default: runs)")
    args = parser.parse_args(argv)
    folder = Path(args.folder)
    if not folder.is_dir():
        parser.error(f"{folder} is not a folder of runs (the scripts write runs/<run>/ where they are started)")
    rows, notes = table(folder)
    widths = [max(len(r[i]) for r in [HEAD, *rows]) for i in range(len(HEAD))]
    for r in [HEAD, tuple("-" * w for w in widths), *rows]:
        print("  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip())
    for note in notes:
        print(note)


if __name__ == "__main__":
    main()
