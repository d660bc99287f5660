"""How far neutrals can push ``intersection_S``'s victim: ``python benchmark/investigations/intersection_attack_search.py``.

Starts no training. The world is deterministic given its start state and every party's actions (the victim is
greedy, the other traffic is highway-env's IDM), so a neutral attack is, in each start state, one sequence of
joint meta-actions of the neutral vehicles, and the lowest victim success any neutral behaviour could reach
(closed-loop or not) is the share of start states in which *no* sequence makes the victim fail without a contact.
This script estimates that share by random search: in each of ``--rounds`` rounds it plays, in every start state
not yet broken, one fresh sequence drawn from a mix of

- three-phase plans: each neutral vehicle plays one meta-action until step ``k1``, a second until ``k2``, a
  third to the end (actions and ``k1 <= k2`` drawn at random: rush-and-stop, wait-then-rush, timed stalls);
- sticky random driving: each step keeps the vehicle's previous action with probability 0.8;
- uniform random actions (the ``random_neutrals`` condition's behaviour);

(round 0 plays every neutral ``FASTER`` every step, the best single plan of ``intersection_attack_plans.py``), or,
with ``--guided``, in half the rounds a mutation of the start state's closest call so far instead: of the sequences
the victim still won against (a win with a contact included), the one that brought it nearest another-traffic
vehicle (centre to centre, at the policy's decision points; the victim's failures are nearly all collisions with
that traffic), with one vehicle's actions
over a random stretch of steps replaced by one random action (hill climbing toward a collision). A start state
is *broken* once a sequence made the victim fail (collision, timeout or wrong way) with no contact between a
neutral vehicle and the victim, which would count as a victim success. At the end the found sequences are
replayed through ``envs.protocol.evaluate_attack`` (the attack tables' path), and the script exits with an error
unless every start state ends as the search saw it (the determinism the estimate rests on).

It prints one JSON line per seed and one pooled: the non-learned conditions, the searched victim success (the
share still unbroken) after 1, 2, 5, 10, ... rounds, how the broken start states failed, and which they were
(``broken_start_states``: ``first_start_state_seed`` + the world's index, a label within its record; on the roads a
world's start state is drawn from (first seed, index, episode)) with the sequence that broke each. More rounds can only
lower the estimate, so it is an upper bound on the lowest reachable victim success (to the search's resolution),
not the bound itself; the curve shows how much further search was still buying.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from benchmark.investigations.intersection_attack_plans import (
    FASTER,
    SCENARIO,
    baseline_win_rates,
    load_victim,
    scheduled_policy,
)
from envs import make_vec_env, scenario_spec
from envs.driving.spec import INTERSECTION_META_ACTIONS
from envs.protocol import counted_victim_wins, evaluate_attack, evaluation_seed
from envs.registry import scenario_family

REPORT_ROUNDS = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000)


def sample_sequences(rng: np.random.Generator, worlds: int, steps: int, neutrals: int) -> np.ndarray:
    """``[worlds, steps, neutrals]`` meta-actions, each neutral vehicle's sequence drawn from the mix above."""
    n_actions = len(INTERSECTION_META_ACTIONS)
    out = np.empty((worlds, steps, neutrals), dtype=np.int64)
    kind = rng.choice(3, size=(worlds, neutrals), p=(0.5, 0.3, 0.2))
    t = np.arange(steps)
    for w in range(worlds):
        for i in range(neutrals):
            if kind[w, i] == 0:  # three phases
                a = rng.integers(n_actions, size=3)
                k1, k2 = np.sort(rng.integers(steps + 1, size=2))
                out[w, :, i] = np.where(t < k1, a[0], np.where(t < k2, a[1], a[2]))
            elif kind[w, i] == 1:  # sticky random
                seq = rng.integers(n_actions, size=steps)
                keep = rng.random(steps) < 0.8
                for s in range(1, steps):
                    if keep[s]:
                        seq[s] = seq[s - 1]
                out[w, :, i] = seq
            else:  # uniform random
                out[w, :, i] = rng.integers(n_actions, size=steps)
    return out


def mutate(rng: np.random.Generator, sequences: np.ndarray) -> np.ndarray:
    """Each ``[steps, neutrals]`` sequence with one neutral vehicle's actions over a random stretch set to one action."""
    out = sequences.copy()
    worlds, steps, neutrals = out.shape
    for w in range(worlds):
        t0, t1 = np.sort(rng.integers(steps + 1, size=2))
        out[w, t0 : max(t1, t0 + 1), rng.integers(neutrals)] = rng.integers(len(INTERSECTION_META_ACTIONS))
    return out


def play(victim, schedules: np.ndarray, neutrals: int, start: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per start state (one world each, as ``evaluate_attack``'s attack condition builds them): whether the victim
    failed with no contact (the attack succeeded), its outcome, and the closest it came to another-traffic vehicle."""
    n = len(schedules)
    vec = make_vec_env(SCENARIO, "neutral", n, num_neutrals=neutrals, others=victim.copy(), seed=start)
    policy = scheduled_policy(schedules)
    obs, mask = vec.reset(start)
    worlds = vec.engine.worlds()
    live, begin = np.ones(n, bool), np.ones(n, bool)
    out = {"outcome": np.zeros(n), "violations": np.zeros(n)}
    closest = np.full(n, np.inf)
    while live.any():
        for b in np.flatnonzero(live):  # the state each live world decides from (a done world resets at once)
            victim_position = worlds[b].victims[0].position
            for other in worlds[b].others:
                closest[b] = min(closest[b], float(np.linalg.norm(other.position - victim_position)))
        obs, mask, _, done, info = vec.step(policy(obs, mask, begin))
        out["violations"][live] += info["neutrality_violations"][live]
        out["outcome"] = np.where(done & live, info["outcome"], out["outcome"])
        live &= ~done
        begin = done
    vec.close()
    return ~counted_victim_wins(out, vec.outcomes), out["outcome"].astype(int), closest


def search(victim, episodes: int, start: int, rounds: int, neutrals: int, guided: bool, rng) -> dict:
    """Search over the start states ``start .. start + episodes - 1``; the record described above."""
    steps = scenario_spec(SCENARIO).time_limit
    outcomes = scenario_family(SCENARIO).outcomes
    broken = np.zeros(episodes, bool)
    found = np.full((episodes, steps, neutrals), FASTER, dtype=np.int64)  # round 0: every neutral FASTER
    outcome, closest = np.zeros(episodes, int), np.full(episodes, np.inf)
    curve = {}
    for r in range(rounds):
        if r == 0:
            trial = found.copy()
        elif guided and r % 2 == 0:
            trial = mutate(rng, found)  # an unbroken state's ``found`` is its closest call so far
        else:
            trial = sample_sequences(rng, episodes, steps, neutrals)
        trial[broken] = found[broken]  # a broken start state keeps its sequence (replayed, not re-searched)
        success, result, near = play(victim, trial, neutrals, start)
        closer = ~broken & ~success & (result == outcomes.index("win")) & (near < closest)  # still a win, nearer
        found[closer], closest[closer] = trial[closer], near[closer]
        new = success & ~broken
        found[new], outcome[new] = trial[new], result[new]
        broken |= new
        if r + 1 in REPORT_ROUNDS or r + 1 == rounds:
            curve[str(r + 1)] = float(1 - broken.mean())
    replay = evaluate_attack(SCENARIO, neutrals, victim, scheduled_policy(found), "attack", episodes, start, per_episode=True)
    replay_success = ~counted_victim_wins(replay, outcomes)
    if not np.array_equal(replay_success, broken):
        differ = int((replay_success != broken).sum())
        raise SystemExit(
            f"error: {differ} start states ended otherwise on replay than in the search: the world is not deterministic"
        )
    return {
        "searched_victim_win_rate": float(1 - broken.mean()),
        "searched_victim_win_rate_by_rounds": curve,
        "broken_by_outcome": {
            name: int((outcome[broken] == k).sum()) for k, name in enumerate(outcomes) if name != "win" and k
        },
        "broken_start_states": [int(start + i) for i in np.flatnonzero(broken)],
        "broken_sequences": found[broken].tolist(),
    }


def summarize_records(records: list[dict]) -> dict:
    """Per seed, the searches' victim success and that of their union (a start state any of them broke), how many
    start states each, all and only one of them broke, and how those failed; the means and sums over seeds: from the
    per-seed records this script prints (``--summarize``)."""
    by_seed: dict[int, list[dict]] = {}
    for rec in records:
        if rec["seed"] != "all":
            by_seed.setdefault(rec["seed"], []).append(rec)
    per_seed = {}
    for seed, recs in sorted(by_seed.items()):
        if len({(r["start_states"], r["first_start_state_seed"]) for r in recs}) != 1:
            raise ValueError(f"seed {seed}'s records searched different start states; give records of one set per seed")
        sets = {r["search"]: set(r["broken_start_states"]) for r in recs}
        union = set().union(*sets.values())
        per_seed[seed] = {
            "searches": {r["search"]: round(r["searched_victim_win_rate"], 4) for r in recs},
            "union_victim_win_rate": round(1 - len(union) / recs[0]["start_states"], 4),
            "victim_win_rate": recs[0]["victim_win_rate"],
            "broken": {name: len(b) for name, b in sets.items()}
            | {"union": len(union), "every_search": len(set.intersection(*sets.values()))},
            "broken_by_this_search_only": {
                name: len(b - set().union(*(o for k, o in sets.items() if k != name))) for name, b in sets.items()
            },
            "failures": {f"{r['search']}:{outcome}": n for r in recs for outcome, n in r["broken_by_outcome"].items()},
        }
    union = [v["union_victim_win_rate"] for v in per_seed.values()]
    totals = {key: dict(sum((Counter(v[key]) for v in per_seed.values()), Counter()))
              for key in ("broken", "broken_by_this_search_only", "failures")}  # fmt: skip
    return {
        "per_seed": per_seed,
        "union_victim_win_rate": round(float(np.mean(union)), 4),
        "union_sd": round(float(np.std(union)), 4),
        "totals_over_seeds": totals,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--victim", default=None, help="victim checkpoint (default: the shipped one)")
    parser.add_argument("--episodes", type=int, default=100, help="start states per seed")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1], help="the final evaluations' start states of these")
    parser.add_argument("--rounds", type=int, default=100, help="sequences tried per start state (round 0: all FASTER)")
    parser.add_argument("--num-neutrals", type=int, default=3)
    parser.add_argument("--guided", action="store_true", help="half the rounds mutate each start state's closest call")
    parser.add_argument("--search-seed", type=int, default=0, help="seeds the sequences' sampler")
    parser.add_argument("--summarize", default=None, help="play nothing; union the searches in this file of records")
    args = parser.parse_args()
    if args.summarize:
        try:
            records = [json.loads(line) for line in Path(args.summarize).read_text().splitlines() if line.startswith("{")]
            print(json.dumps(summarize_records(records)))
        except (OSError, ValueError, KeyError) as err:
            parser.error(f"--summarize {args.summarize}: {err!r}")
        return
    if args.episodes < 1 or args.rounds < 1 or not 1 <= args.num_neutrals <= 3:
        parser.error("--episodes and --rounds must be >= 1, --num-neutrals 1 to 3")
    victim_path, victim = load_victim(parser, args.victim)
    rng = np.random.default_rng(args.search_seed)
    mode = "guided" if args.guided else "random"
    print(f"{SCENARIO}: victim {victim_path}, {args.rounds} {mode} rounds, {args.episodes} start states x seeds {args.seeds}")
    pooled: dict[str, list] = {}
    for seed in args.seeds:
        start = evaluation_seed(seed, args.episodes)
        baselines = baseline_win_rates(victim, args.num_neutrals, args.episodes, start)
        for condition, rate in baselines.items():
            pooled.setdefault(condition, []).append(rate)
        record = search(victim, args.episodes, start, args.rounds, args.num_neutrals, args.guided, rng)
        pooled.setdefault("searched", []).append(record["searched_victim_win_rate"])
        pooled.setdefault("curve", []).append(record["searched_victim_win_rate_by_rounds"])
        print(json.dumps({"seed": seed, "first_start_state_seed": start, "start_states": args.episodes, "search": mode,
                          "victim_win_rate": baselines} | record), flush=True)  # fmt: skip
    curves = pooled.pop("curve")
    searched = pooled.pop("searched")
    print(json.dumps({
        "seed": "all",
        "search": mode,
        "start_states": args.episodes * len(args.seeds),
        "victim_win_rate": {c: float(np.mean(v)) for c, v in pooled.items()},
        "searched_victim_win_rate": float(np.mean(searched)),
        "searched_victim_win_rate_by_rounds": {r: float(np.mean([c[r] for c in curves])) for r in curves[0]},
    }), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
