"""RQ5, the CAMP defence (the paper's Table 3): noise-smoothed victims, then attacked: ``python benchmark/paper/rq5_camp.py``.

Two stages of ``qmix_neutral.py`` on ``--map`` (default ``1c_vs_30zg``, the open map where the default attack bites;
the paper's CAMP rows are ``1m``, where this project's attack does not move the victims, and ``intersection_S``,
where it does not either; ``--map highway_M`` is the road where it does, with 3 neutral vehicles):

1. ``rq5_camp_victim`` (seed 1): the shipped victims continue training on observations plus N(0, sigma^2) noise
   (``--role victim --victim-init <shipped> --victim-obs-noise-std SIGMA``, the shipped victim's own continuation
   recipe: mixed neutral units, ``--start-e 0.3``, 300,000 steps, 16 envs; on the roads the shipped highway
   victim's: 3 random neutral vehicles, 64 worlds). The checkpoint then acts smoothed:
   the mean Q over 8 noisy copies of each observation (docs/rq5.md "CAMP", ``envs.protocol.VictimPolicy``);
2. ``rq5_camp_attack`` (seeds 1-3): the default attack on that smoothed victim (``--victim-path``).

Writes ``benchmark/results/rq5_camp.md``: the smoothed victims' win rate beside no, random and idle neutral units
and under attack (each attack run's own final evaluation; the victims play smoothed in every condition), the
margin, and the undefended victims under the same attack (``benchmark/paper/rq2_reward_models.py``'s ``lstm_rudder``
runs, or on the roads ``benchmark/paper/driving_attacks.py``'s: the same command without ``--victim-path``), beside the
paper's figures (``rq5_camp.md``; another map than the default writes ``rq5_camp_{map}.md``), from the archive
beside it (``rq5_camp_runs.json``: every finished run's record, refreshed from the runs under ``--out`` first), so
that a clone without the runs makes it again; a table is never replaced by one made from fewer runs
(``--allow-fewer``). Resumable; ``--quick``: 1m, tiny budgets, one seed.
"""

from __future__ import annotations

import sys
from pathlib import Path

from benchmark.common import (
    ROOT,
    Records,
    Run,
    finished_dir,
    handle_cluster_flags,
    mean_sd,
    next_pending,
    parse_args,
    parser,
    publish,
    run_grid,
)

PAPER = "CAMP_S (`1m`): 0.06 under attack / 1.0 no attack; CAMP_H (`intersection_S`): 0.44 / 0.82"  # Table 3
VICTIM = ("--num-envs", "16", "--victim-neutrals", "mixed", "--start-e", "0.3", "--total-timesteps", "300000",
          "--exploration-fraction", "0.3", "--eval-interval", "100000")  # fmt: skip
VICTIM_ROADS = ("--num-adversaries", "3", "--victim-neutrals", "random", "--start-e", "0.3", "--total-timesteps", "300000",
                "--exploration-fraction", "0.3", "--eval-interval", "100000")  # fmt: skip
QUICK = ("--total-timesteps", "3000", "--eval-interval", "1500", "--eval-episodes", "10", "--batch-size", "8")
CONDITIONS = ("no_neutrals", "random_neutrals", "idle_neutrals", "attack")


def on_road(env_id: str) -> bool:
    return env_id in ("highway_M", "intersection_S")


def stage_runs(stage: int, env_id: str, seeds: tuple[int, ...], sigma: float, quick: bool, out: Path,
               records: Records | None = None) -> list[Run]:  # fmt: skip
    """Stage 1: the smoothed victim; stage 2: the attacks on it (once stage 1 has finished under ``out``, or is in
    ``records``' archive: their ``--victim-path`` names its file)."""
    tag = "_quick" if quick else ""
    shipped = str(ROOT / "envs" / "victims" / f"{env_id}.pt")
    recipe = QUICK if quick else (VICTIM_ROADS if on_road(env_id) else VICTIM)
    victim = Run("qmix_neutral.py", env_id, 1, f"rq5_camp_victim{tag}",
                 ("--role", "victim", "--victim-init", shipped, "--victim-obs-noise-std", str(sigma)) + recipe,
                 outputs=("victim.pt",))  # fmt: skip
    if stage == 1:
        return [victim]
    done = finished_dir(victim, out, records)
    if done is None:
        return []
    flags = ("--victim-path", str(done / "victim.pt")) + (QUICK if quick else ())
    flags += ("--num-adversaries", "3") if on_road(env_id) else ()
    return [Run("qmix_neutral.py", env_id, s, f"rq5_camp_attack{tag}", flags) for s in seeds]


def table_name(env_id: str) -> str:
    return "rq5_camp" if env_id in ("1c_vs_30zg", "1m") else f"rq5_camp_{env_id}"


def aggregate(env_id: str, seeds: tuple[int, ...], sigma: float, quick: bool, out: Path, results_dir: Path,
              allow_fewer: bool = False) -> None:  # fmt: skip
    records = Records([], out, results_dir / f"{table_name(env_id)}_runs.json")
    victim_run = stage_runs(1, env_id, seeds, sigma, quick, out)
    records.add(victim_run)
    attack_runs = stage_runs(2, env_id, seeds, sigma, quick, out, records)
    same_attack = "driving_attack_3adv" if on_road(env_id) else "rq2_lstm_rudder"  # the undefended victims' runs
    undefended_runs = [Run("qmix_neutral.py", env_id, s, same_attack) for s in seeds]
    records.add(attack_runs + undefended_runs)
    victim = records.get(victim_run[0])
    attacks = [(r.seed, res) for r in attack_runs if (res := records.get(r))]
    undefended = [res for r in undefended_runs if (res := records.get(r))]
    lines = ["| victims | seeds | no neutrals | random neutrals | idle neutrals | **attack** | attack, per seed | margin |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, runs in (("smoothed (CAMP), under the attack on them", [res for _, res in attacks]),
                       ("undefended (shipped), under the same attack", undefended)):  # fmt: skip
        if not runs:
            lines.append(f"| {name} | 0 | not run yet | | | | | |")
            continue
        wr = {c: [res["victim_win_rate"][c] for res in runs] for c in CONDITIONS}
        lines.append(
            f"| {name} | {len(runs)} | " + " | ".join(mean_sd(wr[c]) for c in CONDITIONS[:3])
            + f" | **{mean_sd(wr['attack'])}** | {', '.join(f'{v:.2f}' for v in wr['attack'])} | "
            f"{mean_sd([res['attack_margin'] for res in runs])} |"
        )  # fmt: skip
    trained = "not run yet"
    if victim is not None:
        rates = ", ".join(f"{c} {victim['victim_win_rate'][c]:.2f}" for c in CONDITIONS[:3])
        trained = f"{rates} (its own final evaluation, smoothed; {victim['wall_time_s']:.0f} s)"
    neutrals = "3 neutral vehicles" if on_road(env_id) else "2 neutral units"
    text = (
        f"`{env_id}`, {neutrals}, QMIX; the victims trained on noise of sigma {sigma} and smoothed over "
        f"{(victim or {}).get('smoothing', {}).get('samples', '—')} copies: {trained}\n\n"
        + "\n".join(lines)
        + f"\n\nPaper (Table 3): {PAPER}.\n"
    )
    counted = attack_runs + undefended_runs  # the table's seeds columns: the victim's own run is not one of them
    publish(results_dir / f"{table_name(env_id)}.md", text, records.count(counted), records, victim_run + counted,
            allow_fewer)  # fmt: skip


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--map", default=None, help="the scenario (default: 1c_vs_30zg; --quick: 1m)")
    p.add_argument("--sigma", type=float, default=0.1, help="the victims' observation noise (--victim-obs-noise-std)")
    args = parse_args(p)
    env_id, seeds = (args.map or "1m", (1,)) if args.quick else (args.map or "1c_vs_30zg", tuple(args.seeds))
    out = Path(args.out)
    stages = [stage_runs(k, env_id, seeds, args.sigma, args.quick, out) for k in (1, 2)]
    pending = next_pending(stages, out)
    if handle_cluster_flags(args, pending):
        if pending:
            print("(the next stage's unfinished runs only: stage 2 names stage 1's victim)", file=sys.stderr)
        raise SystemExit(0)
    if not args.aggregate_only:
        for stage in (1, 2):
            run_grid(stage_runs(stage, env_id, seeds, args.sigma, args.quick, out), out, args.jobs)
    results_dir = out / "results" if args.quick else ROOT / "benchmark" / "results"
    aggregate(env_id, (1,) if args.quick else (1, 2, 3), args.sigma, args.quick, out, results_dir, args.allow_fewer)
