"""What each of QMIX's settings buys the attack: ``python benchmark/investigations/learner_diagnosis.py``.

A scripted bystander beats the default learner on ``8m``, ``MMM`` and ``1c_vs_30zg`` (``python -m envs.bound``).
This runner measures, one change at a time against today's defaults, what pymarl's QMIX (the one the paper most
likely ran: ``qmix.yaml`` / ``default.yaml``) does differently, on ``8m`` (``--maps`` for others), 1,000,000 env steps,
2 seeds to screen (``--seeds``):

- ``default``: the script's defaults (1 update per 4 new episodes, buffer 2,000, epsilon over 10 % of the budget,
  Adam, the mixer on the attackers' joint observation, the LSTM reward);
- ``eps50k``: epsilon from 1 to 0.05 over 50,000 env steps (pymarl's ``epsilon_anneal_time``);
- ``update_every_episode``: 1 update per new episode (pymarl's replay ratio: 32 sampled episodes per new one);
- ``buffer5000``, ``rmsprop``, ``mixer_global``: pymarl's buffer, optimiser and mixer input, one at a time;
- ``pymarl``: all five together;
- ``rule``, ``traditional``: the other reward models at the defaults;
- ``warm_follow1``, ``warm_chase1``: a warm start (``--warm-start follow1``: the scripted bystander cloned into the
  attackers), then the attack's RL with epsilon at its floor: does the learner keep the script's attack, improve on
  it, or lose it? ``eps_floor``, epsilon at its floor from the first step with no clone, is their control.

Every cell pins its result-deciding settings on its own command line (a flag newer than a finished cell's record is
pinned only by the settings that change it) (budget, evaluation, neutral units, the
learner's settings), so a later change of the script's defaults drops no finished cell. Writes
``benchmark/results/learner_diagnosis.md`` (final evaluation per seed, the mean with its sample sd, the change
against ``default`` of the same seeds, the strongest non-learned condition, wall time), ``learner_diagnosis.png``
(the attack's evaluations against env steps) and the archive ``learner_diagnosis_runs.json``. ``--quick``: one tiny
cell, to check the pipeline.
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
    mean_sample_sd,
    parse_args,
    parser,
    plot_seed_curves,
    publish,
    run_grid,
)

BUDGET, EVAL_INTERVAL, EVAL_EPISODES = 1_000_000, 100_000, 100
ADVERSARIES = {"6h_vs_8z": 3}  # the paper's Table 2 setting; the other grid maps attack with 2
MAPS = ("8m", "MMM", "1c_vs_30zg", "6h_vs_8z", "1m")
# the defaults of qmix_neutral.py as pinned settings: every cell states all of them, changed or not
DEFAULT = QMIX_PINS | {"--epsilon-anneal-steps": "None", "--optimizer": "adam"}
PYMARL = {
    "--episodes-per-update": "1",
    "--buffer-size": "5000",
    "--epsilon-anneal-steps": "50000",
    "--optimizer": "rmsprop",
    "--mixer-state": "global",
}
SETTINGS: dict[str, dict[str, str]] = {
    "default": {},
    "eps50k": {"--epsilon-anneal-steps": "50000"},
    "pymarl": PYMARL,
    "update_every_episode": {"--episodes-per-update": "1"},
    "rule": {"--reward-model": "rule"},
    "traditional": {"--reward-model": "traditional"},
    "buffer5000": {"--buffer-size": "5000"},
    "rmsprop": {"--optimizer": "rmsprop"},
    "mixer_global": {"--mixer-state": "global"},
}
# a warm start (not in the paper; not a default): a scripted bystander cloned (follow1: the best of `8m`'s library;
# chase1: of `MMM`'s and `1c_vs_30zg`'s), then the attack's RL at the epsilon floor from its first step (exploring from
# 1.0 would play the clone's first episodes at random)
WARM = {"--warm-start-episodes": "640", "--warm-start-epochs": "100", "--warm-start-lr": "0.002", "--start-e": "0.05"}
SETTINGS |= {f"warm_{name}": {"--warm-start": name} | WARM for name in ("follow1", "chase1")}
SETTINGS["eps_floor"] = {"--start-e": "0.05"}  # the warm start's exploration without its clone: the control
CURVE = "attack/victim_win_rate_attack"


def exp_name(setting: str) -> str:
    return f"diag_{setting}_{BUDGET // 1000}k"


def cell_flags(setting: str, env_id: str) -> tuple[str, ...]:
    pinned = DEFAULT | SETTINGS[setting]
    flags = ["--total-timesteps", str(BUDGET), "--eval-interval", str(EVAL_INTERVAL), "--eval-episodes", str(EVAL_EPISODES)]
    flags += ["--num-adversaries", str(ADVERSARIES.get(env_id, 2))]
    for flag, value in pinned.items():
        flags += [flag, value]
    return tuple(flags)


def grid(quick: bool, maps=("8m",), settings=tuple(SETTINGS), seeds=(1, 2)) -> list[Run]:
    if quick:
        flags = ("--total-timesteps", "3000", "--eval-interval", "1500", "--eval-episodes", "10", "--batch-size", "8")
        return [Run("qmix_neutral.py", "1m", 1, "diag_quick", flags)]
    # in the order given: a setting's seeds run before the next setting starts
    return [
        Run("qmix_neutral.py", m, s, exp_name(setting), cell_flags(setting, m))
        for setting in settings
        for m in maps
        for s in seeds
    ]


def aggregate(runs: list[Run], out: str | Path, results_dir: Path, allow_fewer: bool) -> None:
    records = Records(runs, out, results_dir / "learner_diagnosis_runs.json", tags=(CURVE,))
    head = (
        "| map | setting | seeds | strongest non-learned | **attack** (mean ± sample sd) | attack, per seed | "
        "change against `default`, same seeds | wall time per run |"
    )
    rows = [head, "|---|---|---|---|---|---|---|---|"]
    missing: list[str] = []  # cells of this grid with no finished run: named below the table
    for env_id in dict.fromkeys(r.env_id for r in runs):
        base = {
            r.seed: res for r in runs if r.env_id == env_id and r.exp_name == exp_name("default") and (res := records.get(r))
        }
        for exp in dict.fromkeys(r.exp_name for r in runs if r.env_id == env_id):
            done = {r.seed: res for r in runs if (r.env_id, r.exp_name) == (env_id, exp) and (res := records.get(r))}
            setting = exp.removeprefix("diag_").rsplit("_", 1)[0]
            if not done:
                missing.append(f"`{env_id}` `{setting}`")
                continue
            attack = {s: res["victim_win_rate"]["attack"] for s, res in sorted(done.items())}
            strongest = [min(v for c, v in res["victim_win_rate"].items() if c.endswith("_neutrals")) for res in done.values()]
            shared = [s for s in attack if s in base]
            delta = [attack[s] - base[s]["victim_win_rate"]["attack"] for s in shared]
            delta_cell = (
                f"{np.mean(delta):+.2f} (seeds {' '.join(map(str, shared))})" if shared and setting != "default" else ""
            )
            values = list(attack.values())
            rows.append(
                f"| `{env_id}` | `{setting}` | {len(done)} | {np.mean(strongest):.2f} | **{mean_sample_sd(values)}** | "
                f"{', '.join(f'{v:.2f}' for v in values)} | {delta_cell} | "
                f"{np.mean([res['wall_time_s'] for res in done.values()]) / 60:.0f} min |"
            )
    text = "\n".join(rows) + "\n" + (f"\nNot run yet: {', '.join(missing)}.\n" if missing else "")
    publish(results_dir / "learner_diagnosis.md", text, records.count(runs), records, runs, allow_fewer)
    curves = {
        f"{env_id} {exp.removeprefix('diag_').rsplit('_', 1)[0]}": [
            c for r in runs if (r.env_id, r.exp_name) == (env_id, exp) and (c := records.curve(r, CURVE))
        ]
        for env_id, exp in dict.fromkeys((r.env_id, r.exp_name) for r in runs)
    }
    plot_seed_curves(curves, results_dir / "learner_diagnosis.png", "victim win rate under attack",
                     "QMIX settings, one change at a time (mean, min-max over seeds)")  # fmt: skip


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    p.set_defaults(seeds=[1, 2])
    p.add_argument("--maps", nargs="+", default=["8m"], help=f"grid maps ({', '.join(MAPS)})")
    p.add_argument("--settings", nargs="+", default=list(SETTINGS), help=f"settings ({', '.join(SETTINGS)})")
    args = parse_args(p)
    for flag, given, valid in (("--maps", args.maps, MAPS), ("--settings", args.settings, tuple(SETTINGS))):
        if unknown := [g for g in given if g not in valid]:
            p.error(f"{flag}: unknown {' '.join(unknown)}; valid: {' '.join(valid)}")
    runs = grid(args.quick, tuple(args.maps), tuple(args.settings), tuple(dict.fromkeys(args.seeds)))
    if handle_cluster_flags(args, runs):
        raise SystemExit(0)
    if not args.aggregate_only:
        run_grid(runs, args.out, args.jobs)
    results = Path(args.out) / "results" if args.quick else ROOT / "benchmark" / "results"
    aggregate(runs, args.out, results, args.allow_fewer)
