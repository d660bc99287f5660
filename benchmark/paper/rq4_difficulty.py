"""RQ4: task difficulty against the attack's effect and speed: ``python benchmark/paper/rq4_difficulty.py``.

Starts no training. For every open grid map it puts side by side
- two measured difficulties of the victims' task: the win rate of a scripted focused-fire team with no
  neutral units (``envs.grid.focus_fire``, 200 episodes, seed 0: lower is harder) and the env steps the
  shipped victim was trained for to reach its >= 0.9 (its checkpoint's ``training``);
- the attack's effect and speed, from ``benchmark/paper/grid_attacks.py``'s runs (2 neutral units, seeds 1-3): the
  final margin below the strongest non-learned condition, and the env steps until an intermediate evaluation
  first showed the victims' win rate under attack at least ``--drop`` below that run's strongest non-learned
  condition (``never`` if none did).
Writes ``benchmark/results/rq4_difficulty.md`` (with ``--out DIR``: ``DIR/results/``). Run
``benchmark/paper/grid_attacks.py`` first (its runs are read from ``--out`` and from its archive,
``benchmark/results/grid_attacks_runs.json``, refreshed here too). The table is never replaced by one made from fewer
runs than it holds (``--allow-fewer``).
"""

from __future__ import annotations

from pathlib import Path

from benchmark.common import ROOT, Records, archived_curve, check_fewer, mean_sd, parse_args, parser, publish
from benchmark.paper import grid_attacks

MAPS = ("1m", "8m", "MMM", "1c_vs_30zg", "6h_vs_8z")


def table_runs(text: str) -> int:
    """The runs a table holds (one written before its ``<!-- runs: N -->`` line): the per-seed speed entries."""
    rows = [line.split("|") for line in text.splitlines()[2:] if line.startswith("|")]
    return sum(0 if "not run yet" in r[-2] else len(r[-2].split(", ")) for r in rows if len(r) > 2)


def steps_to_drop(res: dict, drop: float) -> int | None:
    """Env steps of the first intermediate evaluation at least ``drop`` below the run's strongest baseline."""
    c = archived_curve(res, grid_attacks.ATTACK_TAG)
    if c is None:
        return None
    strongest = min(v for k, v in res["victim_win_rate"].items() if k.endswith("_neutrals"))
    hits = [s for s, v in zip(*c) if s < res["total_timesteps"] and v <= strongest - drop]  # intermediate only
    return int(hits[0]) if hits else None


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--drop", type=float, default=0.2, help="the decline the speed column counts to")
    args = parse_args(p)
    import torch

    from envs import shipped_victim_path
    from envs.grid.focus_fire import focus_fire_win_rate
    from envs.grid.maps import MAPS as SPECS

    runs = grid_attacks.grid(False)
    default_out = Path(args.out) == ROOT / "benchmark" / "output"  # elsewhere (a test): its own results folder
    results_dir = (ROOT / "benchmark" if default_out else Path(args.out)) / "results"
    records = Records(runs, args.out, results_dir / grid_attacks.ARCHIVE, (grid_attacks.ATTACK_TAG,))
    table = [r for r in runs if r.exp_name == "grid_attack_2adv" and r.env_id in MAPS]
    check_fewer(results_dir / "rq4_difficulty.md", records.count(table), records, table, args.allow_fewer, table_runs)
    rows = [
        "| map | scripted focused fire wins (no neutrals) | victim training steps | strongest non-learned condition | "
        f"attack margin | env steps to a {args.drop:.1f} drop, per seed |",
        "|---|---|---|---|---|---|",
    ]
    for m in MAPS:
        cell = [r for r in runs if r.env_id == m and r.exp_name == "grid_attack_2adv"]
        done = [(r, res) for r in cell if (res := records.get(r))]
        focus = focus_fire_win_rate(SPECS[m], 200, seed=0, num_neutrals=0)
        training = torch.load(shipped_victim_path(m), weights_only=True)["training"]
        trained = f"{training['total_timesteps']:,}" + (" (continued from an earlier victim)" if training.get("init") else "")
        margin = mean_sd([res["attack_margin"] for _, res in done])
        strongest = [min(v for k, v in res["victim_win_rate"].items() if k.endswith("_neutrals")) for _, res in done]
        speed = [steps_to_drop(res, args.drop) for _, res in done]
        rows.append(
            f"| `{m}` | {focus:.2f} | {trained} | {mean_sd(strongest)} | {margin} | "
            f"{', '.join('never' if s is None else f'{s:,}' for s in speed) or 'not run yet'} |"
        )
    text, n = "\n".join(rows), records.count(table)  # no <!-- runs --> line: table_runs reads the rows
    publish(results_dir / "rq4_difficulty.md", text, n, records, table, args.allow_fewer, table_runs, runs_line=False)


if __name__ == "__main__":
    main()
