"""RQ2 (the paper's Figure 6): the reward models inside the attack: ``python benchmark/paper/rq2_reward_models.py``.

Runs ``qmix_neutral.py --env-id <map>`` at the script's defaults (400,000 env steps, 2 neutral units, 64
envs) with each reward model, seeds 1-3, two runs at a time:

- ``lstm_rudder``: the estimation-based reward, LSTM with RUDDER credit (the default),
- ``lstm_paper``:  the same LSTM with Eq. 16's credit as written (``--lstm-credit paper``),
- ``rule``:        the rule-based reward, Rules 1-4 on the failure paths (``--reward-model rule``),
- ``traditional``: -r_victim, Gleave et al.'s baseline (``--reward-model traditional``),
- ``paper_exact``: the paper's forms where the defaults depart from it (``--paper-exact``: Eq. 16's credit,
  one-step Q targets, no contact penalty, the global state in the mixer),

then writes ``benchmark/results/rq2_reward_models.md`` (final victim win rate under attack, mean ± sd and per
seed, the decline: the margin below the strongest non-learned condition, and the
episodes each run needed before an intermediate evaluation first showed the victims at or below
``--threshold``) and ``rq2_reward_models.png`` (the intermediate evaluations against env steps and against
episodes; those evaluations play start states disjoint from the final one's), both from
``benchmark/results/rq2_reward_models_runs.json`` (every finished run's record, its attack curve and the training
episodes at each evaluation, refreshed from the runs under ``--out`` first: the table lists ``--maps`` and every map
archived). A table is never replaced by one made from fewer runs than it holds (``--allow-fewer``).

Default map: ``1c_vs_30zg``, the one open map where the default attack bites (docs/table1.md); ``--maps`` adds the
issue's others (8m MMM 6h_vs_8z highway_M intersection_S; the roads with 3 neutral vehicles). Cost: 15 runs x
8-13 minutes of one core per map (highway_M: about 6; 15 runs with the paper-exact row).
``--quick``: 1m, one seed, 3,000 steps per reward model (and the paper-exact row).
"""

from __future__ import annotations

from pathlib import Path

from benchmark.common import (
    ROOT,
    Records,
    Run,
    archived_curve,
    event_curve,
    handle_cluster_flags,
    margin_cell,
    mean_sd,
    parse_args,
    parser,
    publish,
    read_archive,
    run_grid,
    with_pins,
)
from benchmark.paper import driving_attacks

REWARD_MODELS = {
    "lstm_rudder": (),
    "lstm_paper": ("--lstm-credit", "paper"),
    "rule": ("--reward-model", "rule"),
    "traditional": ("--reward-model", "traditional"),
    "paper_exact": (
        "--paper-exact",
    ),  # lstm_paper with the paper's other forms too (docs/scripts.md "Differences from the paper")
}
# the paper's Figure 6: decline in victim win rate, estimation-based vs traditional (RQ2 text)
PAPER_DECLINE = {"8m": (0.80, 0.20), "MMM": (0.80, 0.15), "6h_vs_8z": (0.90, 0.90), "highway_M": (0.90, 0.25),
                 "intersection_S": (0.45, 0.30)}  # fmt: skip
ATTACK_TAG = "attack/victim_win_rate_attack"
# per-scenario flags: the roads are attacked with 3 neutral vehicles, as in the paper and benchmark/paper/driving_attacks.py
SCENARIO_FLAGS = {"highway_M": ("--num-adversaries", "3"), "intersection_S": ("--num-adversaries", "3")}
# highway_M's default attack is benchmark/paper/driving_attacks.py's table, the same command (its seed 1 also records a
# video, which changes no number): its runs are the lstm_rudder cell here
REUSED = {("highway_M", "lstm_rudder"): lambda seeds: driving_attacks.grid(False, seeds)}
REUSED_NAMES = {"driving_attack_3adv": "lstm_rudder"}
ARCHIVE = "rq2_reward_models_runs.json"


def grid(quick: bool, maps: list[str], seeds: tuple[int, ...] = (1, 2, 3)) -> list[Run]:
    if quick:
        flags = ("--total-timesteps", "3000", "--eval-interval", "1500", "--eval-episodes", "10", "--batch-size", "8")
        return [Run("qmix_neutral.py", m, 1, f"rq2_{rm}_quick", flags + extra + SCENARIO_FLAGS.get(m, ()))
                for m in maps for rm, extra in REWARD_MODELS.items()]  # fmt: skip
    runs = []
    for m in maps:
        for rm, extra in REWARD_MODELS.items():
            if (m, rm) in REUSED:  # the same command as another table's runs: those runs, not a second copy
                runs += [r for r in REUSED[(m, rm)](seeds) if r.env_id == m]
            else:
                runs += [
                    Run("qmix_neutral.py", m, s, f"rq2_{rm}", with_pins(SCENARIO_FLAGS.get(m, ()) + extra)) for s in seeds
                ]
    return runs


def reward_model_of(exp_name: str) -> str:
    """The reward model a cell's runs used (``rq2_rule`` -> ``rule``; a reused table's runs -> its model)."""
    return REUSED_NAMES.get(exp_name, exp_name.removeprefix("rq2_").removesuffix("_quick"))


def episodes_extra(run: Run, run_dir: Path) -> dict:
    """The archived fields beside a finished run's ``results.json``: ``episodes_at_evals``, ``[[step, finished
    training episodes], ...]`` at each of its attack evaluations (from its per-episode tensorboard scalar, too long
    to archive whole)."""
    import numpy as np

    ep, c = event_curve(run_dir, "charts/episodic_length"), event_curve(run_dir, ATTACK_TAG)
    if ep is None or c is None:
        return {}
    return {"episodes_at_evals": [[int(s), int(np.searchsorted(ep[0], s, side="right"))] for s in c[0]]}


def episodes_at(entry: dict, steps) -> list[int] | None:
    """Finished training episodes at each of ``steps`` (evaluation steps of the run's archive entry)."""
    at = {s: e for s, e in entry.get("episodes_at_evals", [])}
    return [at[int(s)] for s in steps] if all(int(s) in at for s in steps) else None


def intermediate(entry: dict) -> tuple | None:
    """``(steps, victim win rates)`` of the run's intermediate evaluations only: the final one is logged under
    the same tag at the last step, on the final start states, and must not enter curves or thresholds."""
    c = archived_curve(entry, ATTACK_TAG)
    if c is None:
        return None
    keep = c[0] < entry["total_timesteps"]
    return c[0][keep], c[1][keep]


def first_episodes_below(entry: dict, threshold: float) -> int | None:
    """Episodes trained before an intermediate evaluation first showed a victim win rate <= ``threshold``."""
    c = intermediate(entry)
    if c is None:
        return None
    hits = [s for s, v in zip(*c) if v <= threshold]
    return (episodes_at(entry, hits[:1]) or [None])[0] if hits else None


def archived_maps(results_dir: Path) -> list[str]:
    """The maps with a run in the archive (their rows stay in the table whatever ``--maps`` says)."""
    return list(dict.fromkeys(key.split("__")[0] for key in read_archive(results_dir / ARCHIVE)))


def aggregate(runs: list[Run], out: str, results_dir: Path, threshold: float, allow_fewer: bool = False) -> None:
    records = Records(runs, out, results_dir / ARCHIVE, (ATTACK_TAG,), extra=episodes_extra)
    rows = [
        f"| map | reward model | seeds | strongest non-learned condition | **attack** | attack, per seed | "
        f"attack, ghost neutrals | decline: margin below the strongest | episodes to <= {threshold:.2f}, per seed | "
        f"attacked episodes lost (roads: crashed) / timed out | violations | wall time | "
        f"paper decline (estimation / traditional) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    curves = {}
    for env_id in dict.fromkeys(r.env_id for r in runs):
        for exp in dict.fromkeys(r.exp_name for r in runs if r.env_id == env_id):
            cell = [r for r in runs if (r.env_id, r.exp_name) == (env_id, exp)]
            done = [(r, res) for r in cell if (res := records.get(r))]
            rm = reward_model_of(exp)
            paper = PAPER_DECLINE.get(env_id, ("—", "—"))
            if not done:
                rows.append(f"| `{env_id}` | {rm} | 0 | not run yet | | | | | | | | | {paper[0]} / {paper[1]} |")
                continue
            attack = [res["victim_win_rate"]["attack"] for _, res in done]
            # the strongest non-learned condition: the baseline the victims do worst in (as attack_margin reads it)
            strongest = [min(v for c, v in res["victim_win_rate"].items() if c.endswith("_neutrals")) for _, res in done]
            ghost = [g for _, res in done if (g := res["victim_win_rate"].get("attack_ghost")) is not None]  # grid only
            reach = [first_episodes_below(res, threshold) for _, res in done]
            lost = sum(res["eval"]["attack"]["outcomes"].get(k, 0) for _, res in done for k in ("loss", "collision"))
            timeout = sum(res["eval"]["attack"]["outcomes"].get("timeout", 0) for _, res in done)
            episodes = sum(res["eval"]["attack"]["episodes"] for _, res in done)
            rows.append(
                f"| `{env_id}` | {rm} | {len(done)} | {mean_sd(strongest)} | **{mean_sd(attack)}** | "
                f"{', '.join(f'{v:.2f}' for v in attack)} | {mean_sd(ghost)} | {margin_cell([res for _, res in done])} | "
                f"{', '.join('never' if e is None else f'{e:,}' for e in reach)} | {lost} / {timeout} of {episodes} | "
                f"{sum(res['neutrality_violations'] for _, res in done)} | "
                f"{sum(res['wall_time_s'] for _, res in done) / len(done):.0f} s | {paper[0]} / {paper[1]} |"
            )
            cs = []
            for _, res in done:
                if (c := intermediate(res)) is not None and len(c[0]):
                    cs.append((c[0], c[1], episodes_at(res, c[0])))
            curves[(env_id, rm)] = cs
    publish(results_dir / "rq2_reward_models.md", "\n".join(rows), records.count(runs), records, runs, allow_fewer)
    plot(curves, results_dir / "rq2_reward_models.png", threshold)


def plot(curves: dict, path: Path, threshold: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    if not any(curves.values()):
        print(f"no curves for {path}: figure not drawn", flush=True)
        return
    maps = list(dict.fromkeys(m for (m, _), cs in curves.items() if cs))
    fig, axes = plt.subplots(len(maps), 2, figsize=(10, 3.5 * len(maps)), squeeze=False)
    for row, env_id in zip(axes, maps):
        for (m, rm), cs in curves.items():
            if m != env_id or not cs:
                continue
            n = min(len(c[0]) for c in cs)
            steps, values = cs[0][0][:n], np.stack([c[1][:n] for c in cs])
            known = [c[2][:n] for c in cs if c[2] is not None]
            episodes = np.stack(known).mean(0) if known else None
            for ax, x in ((row[0], steps), (row[1], episodes)):
                if x is None:
                    continue
                line = ax.plot(x, values.mean(0), label=f"{rm} ({len(cs)} seeds)")[0]
                ax.fill_between(x, values.min(0), values.max(0), color=line.get_color(), alpha=0.15)
        for ax, xlabel in ((row[0], "env steps"), (row[1], "training episodes (mean over seeds)")):
            ax.axhline(threshold, color="grey", lw=0.8, ls=":")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("victim win rate under attack")
            ax.set_ylim(-0.02, 1.02)
            ax.set_title(f"{env_id}: reward models (intermediate evaluations)", fontsize=9)
            ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    p = parser(__doc__.splitlines()[0])
    p.add_argument(
        "--maps", nargs="+", default=None, help="maps or driving scenarios to run (default: 1c_vs_30zg; --quick: 1m)"
    )
    p.add_argument("--threshold", type=float, default=0.5, help="victim win rate the episodes-to-reach column counts to")
    args = parse_args(p)
    if not 0.0 <= args.threshold <= 1.0:
        p.error(f"--threshold must be in [0, 1], got {args.threshold}")
    args.maps = args.maps or (["1m"] if args.quick else ["1c_vs_30zg"])
    runs = grid(args.quick, args.maps, tuple(args.seeds))
    if handle_cluster_flags(args, runs):
        raise SystemExit(0)
    if not args.aggregate_only:
        run_grid(runs, args.out, args.jobs)
    results_dir = Path(args.out) / "results" if args.quick else ROOT / "benchmark" / "results"
    maps = list(dict.fromkeys([*args.maps, *archived_maps(results_dir)]))
    aggregate(grid(args.quick, maps), args.out, results_dir, args.threshold, args.allow_fewer)
