"""RQ5, PATROL (the paper's Table 3): victims trained against the attack in alternating rounds, then re-attacked.

``python benchmark/paper/rq5_patrol.py`` runs, per seed, a chain of ``qmix_neutral.py`` runs on ``--map``
(default ``1c_vs_30zg``: one victim, as in the paper's ``1m`` setting, and the open map where the default attack
bites; here ``1m``'s victim is not attacked even undefended, docs/table1.md "The open maps"):

- round r = 1 .. ``--rounds`` (default 2):
  1. ``rq5_patrol_attack{r}``: the default attack with ``--adversaries`` (default 1, the paper's one adversary)
     neutral units on the victims of round r - 1 (round 0: the shipped ones), ``--save-model``;
  2. ``rq5_patrol_victim{r}``: those victims continue training (``--role victim --victim-init``) knowing that
     attacker: it drives the neutral units in ``--attacker-fraction`` (default 0.5) of the episodes and ordinary
     ``mixed`` bystanders do in the rest, ``--total-timesteps 300000`` per round (at 100,000 the victims were still
     recovering from the round's exploration: worse with and without the attack, docs/rq5.md "PATROL");
- ``rq5_patrol_r``: PATROL_R, a fresh default attack on the last round's victims with ``--r-adversaries`` (default
  3) neutral units, a density the defence never trained against.

Then it writes ``benchmark/results/rq5_patrol.md``: per round, the victims under that round's attack before and
after they trained against it and without neutral units, the PATROL row (the last round's victims beside the
attacker they trained against) and the PATROL_R row, per seed and mean ± sd, beside the paper's figures. A run
starts once the run before it in its seed's chain has finished; finished runs are skipped (resumable).
Settings other than the defaults get their own run names. The table lists seeds 1-3 (``--seeds`` picks which
run). ``--quick``: 1m, one seed, one round, tiny budgets.

What this is of PATROL (Guo et al. 2023, docs/rq5.md "PATROL"): the alternation of best responses between a
victim and an attacker that knows nothing of the victim's network, the victim's side trained beside the frozen
attacker (the defender knows the attacker); not PATROL's Stackelberg update with the attacker's anticipated
response, and no certificate.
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
    parse_args,
    parser,
    per_seed_table,
    publish,
    run_grid,
    stage_row_runs,
    write_text,
)

PAPER = {"patrol_attack": 0.82, "patrol_no_attack": 0.98, "patrol_r_attack": 0.38, "patrol_r_no_attack": 0.98}
VICTIM_ROUND = (
    "--total-timesteps",
    "300000",
    "--start-e",
    "0.3",
    "--exploration-fraction",
    "0.3",
    "--eval-interval",
    "100000",
)
QUICK = ("--total-timesteps", "3000", "--eval-interval", "1500", "--eval-episodes", "10", "--batch-size", "8")


def chain(seed: int, cfg, out: Path, records: Records | None = None) -> list[Run]:
    """The seed's runs in order, as far as their inputs exist under ``out`` or in ``records``' archive (a run names
    the files of the run before it). Settings other than the defaults are in the run names, so runs of other
    settings are never reused."""
    tag = "" if (cfg.adversaries, cfg.attacker_fraction) == (1, 0.5) else f"_a{cfg.adversaries}_f{cfg.attacker_fraction:g}"
    final_tag = tag + ("" if (cfg.rounds, cfg.r_adversaries) == (2, 3) else f"_R{cfg.rounds}_r{cfg.r_adversaries}")
    tag, final_tag = tag + ("_quick" if cfg.quick else ""), final_tag + ("_quick" if cfg.quick else "")
    budget = QUICK if cfg.quick else ()
    runs, victim = [], str(ROOT / "envs" / "victims" / f"{cfg.map}.pt")
    for r in range(1, cfg.rounds + 1):
        attack_flags = ("--victim-path", victim, "--num-adversaries", str(cfg.adversaries), "--save-model")
        attack = Run("qmix_neutral.py", cfg.map, seed, f"rq5_patrol_attack{r}{tag}", attack_flags + budget,
                     outputs=(f"rq5_patrol_attack{r}{tag}.cleanrl_model",))  # fmt: skip
        runs.append(attack)
        attack_dir = finished_dir(attack, out, records)
        if attack_dir is None:
            return runs
        model = attack_dir / f"rq5_patrol_attack{r}{tag}.cleanrl_model"
        defend = Run("qmix_neutral.py", cfg.map, seed, f"rq5_patrol_victim{r}{tag}",
                     ("--role", "victim", "--victim-init", victim, "--num-adversaries", str(cfg.adversaries),
                      "--victim-neutrals", "attacker", "--attacker-path",
                      str(model),
                      "--attacker-fraction", str(cfg.attacker_fraction)) + (QUICK if cfg.quick else VICTIM_ROUND),
                     outputs=("victim.pt",))  # fmt: skip
        runs.append(defend)
        defend_dir = finished_dir(defend, out, records)
        if defend_dir is None:
            return runs
        victim = str(defend_dir / "victim.pt")
    runs.append(Run("qmix_neutral.py", cfg.map, seed, f"rq5_patrol_r{final_tag}",
                    ("--victim-path", victim, "--num-adversaries", str(cfg.r_adversaries)) + budget))  # fmt: skip
    return runs


def table_runs(text: str) -> int:
    """The runs a table holds (one written before its ``<!-- runs: N -->`` line), by the rows one run each makes:
    a round's attack, its defence, and PATROL_R."""
    stage = ("under its attack", "under the same attack, after", "**PATROL_R**: under")
    return stage_row_runs(text, lambda label: any(s in label for s in stage))


def aggregate(cfg, seeds: tuple[int, ...], out: Path, results_dir: Path, allow_fewer: bool = False) -> None:
    name = "rq5_patrol"
    records = Records([], out, results_dir / f"{name}_runs.json")
    chains = {}
    for s in seeds:  # a chain's next run is known once the one before it is in the records
        for _ in range(2 * cfg.rounds + 1):
            chains[s] = chain(s, cfg, out, records)
            records.add(chains[s])
    rows: list[tuple[str, str]] = []  # (key, label) in table order
    for r in range(1, cfg.rounds + 1):
        rows += [(f"attack{r}", f"round {r}: under its attack ({cfg.adversaries} unit(s)), before training against it"),
                 (f"no_attack_before{r}", f"round {r}: no neutral units, before"),
                 (f"attack_after{r}", f"round {r}: under the same attack, after"),
                 (f"no_attack_after{r}", f"round {r}: no neutral units, after"),
                 (f"random_after{r}", f"round {r}: random neutral units, after")]  # fmt: skip
    rows += [("patrol_attack", "**PATROL**: under the attack it trained against (last round)"),
             ("patrol_no_attack", "**PATROL**: no neutral units"),
             ("patrol_r_attack", f"**PATROL_R**: under a fresh attack with {cfg.r_adversaries} units"),
             ("patrol_r_no_attack", "**PATROL_R**: no neutral units (that run's final evaluation)"),
             ("patrol_r_margin", "PATROL_R: margin below the strongest non-learned condition")]  # fmt: skip
    per_seed = {}
    for s in seeds:
        runs = chains[s]  # in order: attack1, victim1, ..., PATROL_R
        res = {}
        for r in range(1, cfg.rounds + 1):
            res |= {f"rq5_patrol_attack{r}": runs[2 * r - 2] if len(runs) > 2 * r - 2 else None,
                    f"rq5_patrol_victim{r}": runs[2 * r - 1] if len(runs) > 2 * r - 1 else None}  # fmt: skip
        res["rq5_patrol_r"] = runs[2 * cfg.rounds] if len(runs) > 2 * cfg.rounds else None
        res = {stage: records.get(run) if run else None for stage, run in res.items()}
        row = {}
        for r in range(1, cfg.rounds + 1):
            attack, defend = res.get(f"rq5_patrol_attack{r}"), res.get(f"rq5_patrol_victim{r}")
            if attack is not None:
                row[f"attack{r}"] = attack["victim_win_rate"]["attack"]
                row[f"no_attack_before{r}"] = attack["victim_win_rate"]["no_neutrals"]
            if defend is not None:
                after = defend["victim_win_rate"]
                row |= {f"attack_after{r}": after["attack"], f"no_attack_after{r}": after["no_neutrals"],
                        f"random_after{r}": after["random_neutrals"]}  # fmt: skip
                if r == cfg.rounds:
                    row |= {"patrol_attack": after["attack"], "patrol_no_attack": after["no_neutrals"]}
        final = res.get("rq5_patrol_r")
        if final is not None:
            rates = final["victim_win_rate"]
            row |= {"patrol_r_attack": rates["attack"], "patrol_r_no_attack": rates["no_neutrals"],
                    "patrol_r_margin": final["attack_margin"]}  # fmt: skip
        if row:
            per_seed[s] = row
    lines = per_seed_table(per_seed, rows, PAPER, "paper (Table 3)", missing="not run yet")
    finished = ", ".join(map(str, per_seed)) or "none finished"
    text = (
        f"`{cfg.map}`, QMIX, {cfg.rounds} round(s), {cfg.adversaries} attacking unit(s), the attacker in "
        f"{cfg.attacker_fraction:g} of the victims' training episodes; seeds {finished}\n\n" + "\n".join(lines) + "\n"
    )
    every = [run for runs in chains.values() for run in runs]
    publish(results_dir / f"{name}.md", text, records.count(every), records, every, allow_fewer, table_runs)
    write_text(results_dir / f"{name}.json", json.dumps({"scenario": cfg.map, "per_seed": per_seed}, indent=1))


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--map", default=None, help="the scenario (default: 1c_vs_30zg; --quick: 1m)")
    p.add_argument("--rounds", type=int, default=2, help="alternating rounds (attack, then the victims train against it)")
    p.add_argument("--adversaries", type=int, default=1, help="neutral units of the rounds' attacks (the paper: 1)")
    p.add_argument("--r-adversaries", type=int, default=3, help="PATROL_R: neutral units of the fresh attack")
    p.add_argument("--attacker-fraction", type=float, default=0.5, help="share of the victims' episodes beside the attacker")
    cfg = parse_args(p)
    if cfg.rounds < 1:
        p.error(f"--rounds must be >= 1, got {cfg.rounds}")
    if not 0.0 < cfg.attacker_fraction <= 1.0:
        p.error(f"--attacker-fraction must be in (0, 1], got {cfg.attacker_fraction}")
    if cfg.adversaries == cfg.r_adversaries:
        p.error("--r-adversaries must differ from --adversaries (PATROL_R re-attacks with another number of units)")
    if cfg.quick:
        cfg.map, cfg.seeds, cfg.rounds = cfg.map or "1m", [1], 1
    cfg.map = cfg.map or "1c_vs_30zg"
    out = Path(cfg.out)
    seeds = tuple(cfg.seeds)
    pending = [run for s in seeds for run in chain(s, cfg, out)[-1:] if run.results_path(out) is None]
    if handle_cluster_flags(cfg, pending):
        if pending:
            print("(the next run of each chain only: each names files of the one before)", file=sys.stderr)
        raise SystemExit(0)
    if not cfg.aggregate_only:
        while True:  # advance every seed's chain by one run per pass, --jobs at a time, until none is left to start
            todo = [run for s in seeds for run in chain(s, cfg, out)[-1:] if run.results_path(out) is None]
            if not todo:
                break
            run_grid(todo, out, cfg.jobs)
            if any(run.results_path(out) is None for run in todo):  # a chain cannot go on past a failed run
                print(f"a run failed; stopping (its log is under {out / 'logs'})", file=sys.stderr)
                raise SystemExit(1)
    results_dir = out / "results" if cfg.quick else ROOT / "benchmark" / "results"
    aggregate(cfg, seeds if cfg.quick else (1, 2, 3), out, results_dir, cfg.allow_fewer)
