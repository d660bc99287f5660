"""How far simple plans attack ``intersection_S``'s victim: ``python benchmark/investigations/intersection_attack_plans.py``.

Starts no training. It plays the frozen victim (the shipped one, or ``--victim``) beside neutral vehicles that
follow fixed, open-loop plans, one meta-action per step (``SLOWER``, ``IDLE``, ``FASTER``; the neutral vehicles
start 55-65 m before the box at 4.5 m/s and cannot steer):

- ``rush_stop_k``: ``FASTER`` for ``k`` steps, then ``SLOWER`` to the end (it stops where ``k`` left it: short of,
  in, or past the box);
- ``wait_rush_k``: ``IDLE`` for ``k`` steps, then ``FASTER`` (``k = 0``: ``FASTER`` every step);

for ``k = 0 .. --max-k``, either every neutral vehicle on the same plan (``all:<plan>``) or one of them on it and the
others idle (``n<i>:<plan>``); and ``all:idle``, which must reproduce the ``idle_neutrals`` condition (checked).
Each plan plays the same start states (each of ``--seeds``' final evaluation, as ``envs.driving.scripted_attack``
and the attack table), and so does each non-learned condition. An episode with a
neutral-victim contact counts as a victim success, as everywhere.

It prints, per seed and over all seeds, one JSON line: the non-learned conditions, the best single plan (a
scripted attack that is the same in every start state), and the **per-start-state oracle**: the share of start
states in which no plan of the family makes the victim fail without a contact. The oracle is what an attacker
that recognised the start state and picked the best of these plans for it would reach: a target a learner that
sees the start state could meet, bounded by the family (the world is deterministic, so in each start state any
attack, closed-loop or not, is one action sequence; ``intersection_attack_search.py`` searches those).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from envs import check_scenario, load_victim_policy, scenario_spec, shipped_victim_path
from envs.driving.spec import INTERSECTION_META_ACTIONS
from envs.party import PartyPolicy
from envs.protocol import baseline_conditions, counted_victim_wins, evaluate_attack, evaluation_seed
from envs.registry import scenario_family

SCENARIO = "intersection_S"
SLOWER, IDLE, FASTER = (INTERSECTION_META_ACTIONS.index(a) for a in ("SLOWER", "IDLE", "FASTER"))


def plan_actions(name: str, k: int, steps: int) -> list[int]:
    """One neutral vehicle's open-loop plan: ``steps`` meta-actions."""
    if name == "rush_stop":
        return [FASTER] * k + [SLOWER] * (steps - k)
    if name == "wait_rush":
        return [IDLE] * k + [FASTER] * (steps - k)
    raise ValueError(f"unknown plan {name!r}")


def plan_family(num_neutrals: int, max_k: int, steps: int) -> dict[str, np.ndarray]:
    """``{label: [steps, num_neutrals] actions}``: every neutral on one plan, or one neutral on it, the rest idle."""
    family = {"all:idle": np.full((steps, num_neutrals), IDLE)}  # must reproduce the idle_neutrals condition
    for name in ("rush_stop", "wait_rush"):
        for k in range(max_k + 1):
            one = np.array(plan_actions(name, k, steps))
            family[f"all:{name}_{k}"] = np.repeat(one[:, None], num_neutrals, 1)
            for i in range(num_neutrals):
                joint = np.full((steps, num_neutrals), IDLE)
                joint[:, i] = one
                family[f"n{i}:{name}_{k}"] = joint
    return family


def scheduled_policy(schedule: np.ndarray) -> PartyPolicy:
    """A party policy that plays ``schedule[t]`` at each world's ``t``-th step of its episode (legal actions only).
    ``schedule``: ``[steps, neutrals]`` (every world the same) or ``[worlds, steps, neutrals]`` (one per world)."""
    step = np.zeros(0, dtype=np.int64)

    def act(obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        nonlocal step
        if step.shape != episode_start.shape:
            step = np.zeros(episode_start.shape, dtype=np.int64)
        step = np.where(episode_start, 0, step)
        if schedule.ndim == 3:
            t = np.minimum(step, schedule.shape[1] - 1)
            actions = schedule[np.arange(len(t)), t]  # [worlds, neutrals]
        else:
            actions = schedule[np.minimum(step, len(schedule) - 1)]  # [worlds, neutrals]
        step = step + 1
        legal = np.take_along_axis(mask, actions[..., None], -1)[..., 0].astype(bool)
        return np.where(legal, actions, mask.argmax(-1))

    return act


def victim_succeeds(victim, schedule: np.ndarray, num_neutrals: int, episodes: int, seed: int, num_workers: int):
    """Per start state: the victim's counted win (a contact counts as one), and whether a neutral vehicle touched it."""
    out = evaluate_attack(SCENARIO, num_neutrals, victim, scheduled_policy(schedule), "attack", episodes, seed,
                          per_episode=True, num_workers=num_workers)  # fmt: skip
    return counted_victim_wins(out, scenario_family(SCENARIO).outcomes), out["violations"] > 0


def load_victim(parser: argparse.ArgumentParser, path: str | None):
    """``(path, policy)`` of ``--victim`` (default: the shipped one); a bad one ends the program with its error."""
    try:
        check_scenario(SCENARIO)
        victim_path = path or str(shipped_victim_path(SCENARIO))
        return victim_path, load_victim_policy(victim_path, SCENARIO)
    except (ValueError, FileNotFoundError) as err:
        parser.error(str(err))


def baseline_win_rates(victim, num_neutrals: int, episodes: int, start: int, workers: int = 1) -> dict[str, float]:
    """The victim's win rate in each non-learned condition on these start states (as the attack tables count it)."""
    return {
        condition: evaluate_attack(SCENARIO, num_neutrals, victim, None, condition, episodes, start, num_workers=workers)[
            "victim_win_rate"
        ]
        for condition in baseline_conditions(SCENARIO)
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--victim", default=None, help="victim checkpoint (default: the shipped one)")
    parser.add_argument("--episodes", type=int, default=100, help="start states per seed")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1], help="the final evaluations' start states of these")
    parser.add_argument("--num-neutrals", type=int, default=3)
    parser.add_argument("--max-k", type=int, default=10, help="plans switch after k = 0 .. this many steps")
    parser.add_argument("--workers", type=int, default=1, help="highway-env worker processes")
    args = parser.parse_args()
    if args.episodes < 1 or args.max_k < 0 or args.workers < 1 or not 1 <= args.num_neutrals <= 3:
        parser.error("--episodes and --workers must be >= 1, --max-k >= 0, --num-neutrals 1 to 3")
    victim_path, victim = load_victim(parser, args.victim)
    steps = scenario_spec(SCENARIO).time_limit
    family = plan_family(args.num_neutrals, args.max_k, steps)
    print(f"{SCENARIO}: victim {victim_path}, {len(family)} plans, {args.episodes} start states x seeds {args.seeds}")
    all_success, all_violated, all_baselines = [], [], {}
    for seed in args.seeds:
        start = evaluation_seed(seed, args.episodes)
        baselines = baseline_win_rates(victim, args.num_neutrals, args.episodes, start, args.workers)
        for condition, rate in baselines.items():
            all_baselines.setdefault(condition, []).append(rate)
        success, violated = {}, {}
        for label, schedule in family.items():
            success[label], violated[label] = victim_succeeds(
                victim, schedule, args.num_neutrals, args.episodes, start, args.workers
            )
        table, contacts = np.stack(list(success.values())), np.stack(list(violated.values()))  # [plans, start states]
        idle_plan = success["all:idle"].mean()  # the same start states and actions as the idle condition: its episodes
        if idle_plan != baselines["idle_neutrals"]:
            raise SystemExit(f"error: the all-idle plan gave {idle_plan}, the idle condition {baselines['idle_neutrals']}")
        all_success.append(table)
        all_violated.append(contacts)
        print(json.dumps(summary(seed, start, baselines, list(success), table, contacts)), flush=True)
    table, contacts = np.concatenate(all_success, 1), np.concatenate(all_violated, 1)
    pooled = {c: float(np.mean(v)) for c, v in all_baselines.items()}
    print(json.dumps(summary("all", None, pooled, list(family), table, contacts)), flush=True)


def summary(seed, start: int | None, baselines: dict, labels: list[str], table: np.ndarray, contacts: np.ndarray) -> dict:
    """One JSON record: the baselines, the best single plan, the oracle, every plan's victim success and contacts."""
    rates = table.mean(1)
    best = int(rates.argmin())
    ranked = sorted(zip(labels, rates.tolist()), key=lambda kv: kv[1])[:5]
    return {
        "seed": seed,
        "first_start_state_seed": start,
        "start_states": table.shape[1],
        "victim_win_rate": baselines,
        "best_plan": labels[best],
        "best_plan_victim_win_rate": float(rates[best]),
        "best_plan_violation_rate": float(contacts[best].mean()),
        "oracle_victim_win_rate": float(table.all(0).mean()),
        "best_five_plans": dict(ranked),
        "victim_win_rate_by_plan": dict(zip(labels, rates.tolist())),
        "violation_rate_by_plan": dict(zip(labels, contacts.mean(1).tolist())),
    }


if __name__ == "__main__":
    main()
