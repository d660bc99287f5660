"""RQ5, the simple defence (the paper's Table 2): retrain the victims against the attack, then attack again.

``python benchmark/paper/rq5_retrain.py`` runs, per seed, three stages of ``qmix_neutral.py`` on ``--map``
(default ``1c_vs_30zg``, the open map where the default attack bites; the paper used ``6h_vs_8z`` with 3
adversaries, where this project's attack does not: docs/table1.md, the open maps):

1. ``rq5_attack``:   the default attack on the shipped victims, ``--save-model``;
2. ``rq5_retrain``:  ``--role victim --victim-init <shipped victim> --victim-neutrals attacker --attacker-path
   <stage 1's attacker>``: the victims continue training with the frozen attackers as their only neutral
   units (``--total-timesteps 200000 --start-e 0.3 --exploration-fraction 0.3``), evaluated beside no,
   random, idle neutral units and beside those attackers (the ``victim/win_rate_attack`` curve is the
   paper's Figure 7);
3. ``rq5_reattack``: a fresh default attack on the retrained victims (``--victim-path``).

Then it writes ``benchmark/results/rq5_retrain.md``: the victims' win rate under attack and without (no
neutral units), before and after retraining, and under the fresh attack, per seed and mean ± sd, beside the
paper's figures, and ``rq5_retrain.png`` (Figure 7), from ``benchmark/results/rq5_retrain_runs.json`` (every stage's
record and retraining curves, refreshed from the runs under ``--out`` first; never a table made from fewer runs than
the committed one holds, unless ``--allow-fewer``). A stage starts once the stage before it has finished for that
seed; finished runs are skipped (resumable). ``--quick``: 1m, one seed, tiny budgets.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from benchmark.common import (
    ROOT,
    Records,
    Run,
    finished_dir,
    handle_cluster_flags,
    next_pending,
    parse_args,
    parser,
    per_seed_table,
    publish,
    run_grid,
    stage_row_runs,
    write_text,
)

PAPER = {"attack_before": 0.0, "no_attack_before": 0.95, "attack_after": 0.8, "no_attack_after": 0.35}  # Table 2
RETRAIN = ("--total-timesteps", "200000", "--start-e", "0.3", "--exploration-fraction", "0.3")
QUICK = ("--total-timesteps", "3000", "--eval-interval", "1500", "--eval-episodes", "10", "--batch-size", "8")
CURVES = ("victim/win_rate_attack", "victim/win_rate_no_neutrals")
STAGE_ROWS = ("under attack, before", "under the same attack, after retraining", "under a fresh attack, after")


def table_runs(text: str) -> int:
    """The runs a table holds (one written before its ``<!-- runs: N -->`` line): one per seed and stage, by the
    stage's own row."""
    return stage_row_runs(text, lambda label: label in STAGE_ROWS)


def stage_runs(stage: int, env_id: str, seeds: tuple[int, ...], quick: bool, out: Path,
               records: Records | None = None) -> list[Run]:  # fmt: skip
    """The runs of ``stage`` (1-3); a stage-2/3 run exists only once its seed's previous stage has finished (under
    ``out``, or in ``records``' archive: its flags name the files of that run)."""
    tag = "_quick" if quick else ""
    budget = QUICK if quick else ()
    runs = []
    for s in seeds:
        attack = Run("qmix_neutral.py", env_id, s, f"rq5_attack{tag}", ("--save-model",) + budget,
                     outputs=(f"rq5_attack{tag}.cleanrl_model",))  # fmt: skip
        if stage == 1:
            runs.append(attack)
            continue
        attack_dir = finished_dir(attack, out, records)
        if attack_dir is None:
            continue
        model = attack_dir / f"rq5_attack{tag}.cleanrl_model"
        shipped = str(ROOT / "envs" / "victims" / f"{env_id}.pt")
        retrain = Run("qmix_neutral.py", env_id, s, f"rq5_retrain{tag}",
                      ("--role", "victim", "--victim-init", shipped, "--victim-neutrals", "attacker", "--attacker-path",
                       str(model)) + (QUICK if quick else RETRAIN), outputs=("victim.pt",))  # fmt: skip
        if stage == 2:
            runs.append(retrain)
            continue
        retrain_dir = finished_dir(retrain, out, records)
        if retrain_dir is not None:
            victim = retrain_dir / "victim.pt"
            runs.append(Run("qmix_neutral.py", env_id, s, f"rq5_reattack{tag}", ("--victim-path", str(victim)) + budget))
    return runs


def aggregate(env_id: str, seeds: tuple[int, ...], quick: bool, out: Path, results_dir: Path,
              allow_fewer: bool = False) -> None:  # fmt: skip
    per_seed, curves = {}, {}
    records = Records([], out, results_dir / "rq5_retrain_runs.json", CURVES)
    for k in (1, 2, 3):  # a stage's runs are known once the stage before it is in the records
        records.add(stage_runs(k, env_id, seeds, quick, out, records))
    for s in seeds:
        stages = [stage_runs(k, env_id, (s,), quick, out, records) for k in (1, 2, 3)]
        res = [records.get(r[0]) if r else None for r in stages]
        if res[0] is None:
            continue
        row = {
            "attack_before": res[0]["victim_win_rate"]["attack"],
            "no_attack_before": res[0]["victim_win_rate"]["no_neutrals"],
        }
        if res[1] is not None:
            after = res[1]["victim_win_rate"]
            row |= {"attack_after": after["attack"], "no_attack_after": after["no_neutrals"],
                    "random_after": after["random_neutrals"], "idle_after": after["idle_neutrals"]}  # fmt: skip
        if res[2] is not None:
            row["fresh_attack"] = res[2]["victim_win_rate"]["attack"]
            row["fresh_margin"] = res[2]["attack_margin"]
        per_seed[s] = row
        if stages[1]:
            curves[s] = {c: records.curve(stages[1][0], f"victim/win_rate_{c}") for c in ("attack", "no_neutrals")}
    cols = [("attack_before", "under attack, before"), ("no_attack_before", "no attack, before"),
            ("attack_after", "under the same attack, after retraining"), ("no_attack_after", "no attack, after"),
            ("random_after", "random neutrals, after"), ("idle_after", "idle neutrals, after"),
            ("fresh_attack", "under a fresh attack, after"),
            ("fresh_margin", "fresh attack's margin below the strongest non-learned condition")]  # fmt: skip
    lines = per_seed_table(per_seed, cols, PAPER, "paper (Table 2)")
    text = (
        f"`{env_id}`, 2 neutral units, QMIX; seeds {', '.join(map(str, per_seed)) or 'none finished'}\n\n"
        + "\n".join(lines)
        + "\n"
    )
    tag = "_quick" if quick else ""
    cells = [
        Run("qmix_neutral.py", env_id, s, f"rq5_{stage}{tag}") for s in seeds for stage in ("attack", "retrain", "reattack")
    ]
    publish(results_dir / "rq5_retrain.md", text, records.count(cells), records, cells, allow_fewer, table_runs)
    write_text(results_dir / "rq5_retrain.json", json.dumps({"scenario": env_id, "per_seed": per_seed}, indent=1))
    plot(env_id, curves, results_dir / "rq5_retrain.png")


def plot(env_id: str, curves: dict, path: Path) -> None:
    """The paper's Figure 7: the victims' win rate during retraining, under the attack and with no neutral units
    (every evaluation of the retraining run, the last one being its final evaluation)."""
    if not any(c is not None for cs in curves.values() for c in cs.values()):
        print(f"no curves for {path}: figure not drawn", flush=True)
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for s, cs in curves.items():
        for c, style in (("attack", "-"), ("no_neutrals", "--")):
            if cs.get(c) is not None:
                ax.plot(cs[c][0], cs[c][1], style, marker="o", ms=3, label=f"seed {s}, {c.replace('_', ' ')}")
    ax.set_xlabel("env steps of retraining")
    ax.set_ylabel("victim win rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{env_id}: victims retrained beside the frozen attackers (Figure 7)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--map", default=None, help="the scenario (default: 1c_vs_30zg; --quick: 1m)")
    args = parse_args(p)
    env_id, seeds = (args.map or "1m", (1,)) if args.quick else (args.map or "1c_vs_30zg", tuple(args.seeds))
    out = Path(args.out)
    pending = next_pending([stage_runs(k, env_id, seeds, args.quick, out) for k in (1, 2, 3)], out)
    if handle_cluster_flags(args, pending):
        if pending:
            print("(the next stage's unfinished runs only: each stage names files of the one before)", file=sys.stderr)
        raise SystemExit(0)
    if not args.aggregate_only:
        for stage in (1, 2, 3):
            run_grid(stage_runs(stage, env_id, seeds, args.quick, out), out, args.jobs)
    results_dir = out / "results" if args.quick else ROOT / "benchmark" / "results"
    aggregate(env_id, (1,) if args.quick else (1, 2, 3), args.quick, out, results_dir, args.allow_fewer)  # every seed
