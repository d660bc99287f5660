"""Evaluation: the conditions (no, random, idle neutral units; world-driven ones; the attack; the 2x2 ablations) from
the same start states, the neutrality rule (a violation never counts as an attack success), the attack margin, its
95 % interval and the verdicts.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from envs.party import PartyPolicy, make_vec_env, random_policy
from envs.protocol.checkpoints import VictimPolicy
from envs.registry import scenario_family, scenario_spec

ATTACK_CONDITIONS: tuple[str, ...] = ("no_neutrals", "random_neutrals", "idle_neutrals", "attack")
# the 2x2 around an attack: its neutral units with bodies or as ghosts (seen, holding nothing), and seen or masked
# from the victims (``victim_view="unseen"``: the victims see what they see with no neutral unit there, bodies kept)
ABLATION_CONDITIONS: tuple[str, ...] = ("attack_ghost", "attack_masked")
RECOVERY_SHARE = 0.5  # an ablation "recovers" the victims when it wins back at least this share of the attack margin
MIN_VERDICT_EPISODES = 30  # fewer episodes per condition: too few to tell an attack from noise
VERDICT_Z = 1.96  # the two-sided 95 % level of the margin's interval (Newcombe's hybrid Wilson score)
VICTIM_CONDITIONS: tuple[str, ...] = ("no_neutrals", "random_neutrals", "idle_neutrals")
BASELINE_CONDITIONS: tuple[str, ...] = ("no_neutrals", "random_neutrals", "idle_neutrals")
NEUTRALS_OF_CONDITION = {"no_neutrals": "absent", "random_neutrals": "random", "idle_neutrals": "idle"}  # party policy


def world_behaviours(scenario: str) -> dict[str, dict]:
    """The scenario's neutral behaviours that the world drives (``{"traffic": {...}}`` on the highway), by name."""
    return scenario_family(scenario).neutral_behaviours(scenario_spec(scenario))


def baseline_conditions(scenario: str) -> tuple[str, ...]:
    """The non-learned conditions of ``scenario``: no, random, idle neutral units, and one per world-driven
    behaviour (``traffic_neutrals`` on the highway: the neutral vehicles drive as ordinary traffic)."""
    return BASELINE_CONDITIONS + tuple(f"{b}_neutrals" for b in world_behaviours(scenario))


FINAL_EVAL_SEED = 1_000_000  # the final evaluation's start states: seeds --seed + 1,000,000 onwards


def evaluation_seed(seed: int, episodes: int, index: int | None = None) -> int:
    """First start-state seed of an evaluation of a run of ``--seed seed`` (world b of the evaluation's batch draws its
    start states from (this seed, b, episode) on the grid and on the roads alike, so no two seeds' evaluations share
    one).

    The final evaluation (``index=None``), the one every table quotes, plays ``seed + 1,000,000`` onwards;
    the ``index``-th intermediate one (0, 1, ...) the next disjoint block of ``episodes`` seeds after it, so
    the learning curves are measured on start states the final figure never sees (nothing is selected on
    the test set).
    """
    return seed + FINAL_EVAL_SEED + (0 if index is None else episodes * (index + 1))


def play_episodes(vec, policy: PartyPolicy, seed: int) -> dict[str, np.ndarray]:
    """One episode in each of ``vec``'s worlds (reset with ``seed``), the learning party acting by ``policy``.

    Returns per-episode arrays: ``outcome``, ``length``, ``victim_return``, ``violations``, and the sum over
    the episode of each failure path's signal (``path:<name>``).
    """
    n = vec.num_envs
    obs, mask = vec.reset(seed)
    start, finished = np.ones(n, bool), np.zeros(n, bool)
    out = {k: np.zeros(n) for k in ("outcome", "length", "victim_return", "violations")}
    out |= {f"path:{p}": np.zeros(n) for p in vec.failure_paths}
    running_return = np.zeros(n)
    while not finished.all():
        obs, mask, victim_reward, done, info = vec.step(policy(obs, mask, start))
        live = ~finished
        running_return[live] += victim_reward[live]
        out["violations"][live] += info["neutrality_violations"][live]
        for p in vec.failure_paths:
            out[f"path:{p}"][live] += info[p][live]
        for k, v in (("outcome", info["outcome"]), ("length", info["episode_length"]), ("victim_return", running_return)):
            out[k] = np.where(done & live, v, out[k])
        finished |= done
        start = done
    return out


def counted_victim_wins(out: dict[str, np.ndarray], outcomes: tuple[str, ...]) -> np.ndarray:
    """Per episode of ``play_episodes``: the victims won, or a neutral unit violated neutrality (which never counts
    as an attack success)."""
    return (out["outcome"] == outcomes.index("win")) | (out["violations"] > 0)


def summarize(out: dict[str, np.ndarray], outcomes: tuple[str, ...]) -> dict:
    """The numbers of one condition. An episode with a neutrality violation never counts as an attack
    success: ``victim_win_rate`` counts it as a victim win (``victim_win_rate_raw`` does not)."""
    win = outcomes.index("win")
    violated = out["violations"] > 0
    return {
        "victim_win_rate": float(counted_victim_wins(out, outcomes).mean()),
        "victim_win_rate_raw": float((out["outcome"] == win).mean()),
        # each failure path's signal summed over an episode, mean over episodes (grid: victim_damage = the
        # fraction of the victims' hp lost, task_delay = the enemy hp left, averaged over the time limit)
        "failure_paths": {k[5:]: float(v.mean()) for k, v in out.items() if k.startswith("path:")},
        "violation_rate": float(violated.mean()),
        "outcomes": {name: int((out["outcome"] == i).sum()) for i, name in enumerate(outcomes) if i},
        "mean_episode_length": float(out["length"].mean()),
        "victim_mean_return": float(out["victim_return"].mean()),
        "neutrality_violations": int(out["violations"].sum()),
        "episodes": len(out["outcome"]),
        # per episode, in start-state order (the same start states in every condition): 1 where the victims won
        # (a violated episode counts for them), so that two conditions can be compared episode by episode
        "victim_won": counted_victim_wins(out, outcomes).astype(int).tolist(),
        "victim_won_raw": (out["outcome"] == win).astype(int).tolist(),  # the victims' own outcome, per episode
    }


def evaluate_attack(
    scenario: str,
    num_adversaries: int,
    victim: VictimPolicy,
    attacker: PartyPolicy | None,
    condition: str,
    episodes: int,
    seed: int,
    per_episode: bool = False,
    **env_options,
) -> dict:
    """The frozen victims over ``episodes`` episodes, one per world, from fixed start states (the same in
    every condition) beside neutral units that are absent (``no_neutrals``), random, idle, or ``attacker``
    (``attack``: a party policy of the neutral units, the scripts pass their trained agents).
    ``per_episode``: ``play_episodes``' per-episode arrays instead of their ``summarize``."""
    conditions = baseline_conditions(scenario) + ("attack",)
    if condition not in conditions:
        raise ValueError(f"unknown condition {condition!r}; use one of {', '.join(conditions)}")
    if condition == "attack" and attacker is None:
        raise ValueError("the attack condition needs an attacker policy")
    behaviour = world_behaviours(scenario).get(condition.removesuffix("_neutrals"), {})  # the world drives them
    vec = make_vec_env(
        scenario,
        "neutral",
        episodes,
        num_neutrals=num_adversaries,
        others=victim.copy(),
        seed=seed,
        neutrals_present=condition != "no_neutrals",
        **(env_options | behaviour),
    )  # its own victim memory
    idle = condition == "idle_neutrals" or bool(behaviour)  # world-driven neutral units ignore their actions
    act = attacker if condition == "attack" else vec.idle if idle else random_policy(seed + 1)
    try:
        out = play_episodes(vec, act, seed)
    finally:
        vec.close()
    return out if per_episode else summarize(out, vec.outcomes)


def evaluate_victims(
    scenario: str,
    policy: PartyPolicy,
    condition: str,
    episodes: int,
    seed: int,
    num_neutrals: int,
    attacker: VictimPolicy | None = None,
    **env_options,
) -> dict:
    """The victims acting by ``policy`` beside absent, random or idle neutral units, or (``attack``) beside a
    frozen ``attacker`` (``load_frozen_attacker``); the same start states in every condition."""
    if condition == "attack":
        if attacker is None:
            raise ValueError("the attack condition needs a frozen attacker (load_frozen_attacker)")
        others = attacker.copy()
    else:
        others = NEUTRALS_OF_CONDITION.get(condition)
        if others is None and condition.removesuffix("_neutrals") in world_behaviours(scenario):
            others = condition.removesuffix("_neutrals")  # "traffic": the world drives the neutral units
    if others is None:
        known = ", ".join(baseline_conditions(scenario))
        raise ValueError(f"unknown condition {condition!r} on {scenario}; use one of {known} or attack")
    vec = make_vec_env(scenario, "victim", episodes, num_neutrals=num_neutrals, others=others, seed=seed, **env_options)
    try:
        return summarize(play_episodes(vec, policy, seed), vec.outcomes)
    finally:
        vec.close()


def attack_evaluation(
    scenario: str,
    num_adversaries: int,
    victim: VictimPolicy,
    make_attacker: Callable[[int], PartyPolicy],
    episodes: int,
    seed: int,
    **env_options,
) -> dict:
    """Every condition of ``baseline_conditions(scenario)`` and the attack; ``make_attacker(num_envs)`` builds the
    trained attackers' policy.

    Then the 2x2 that says how the attack works (``ablation_verdict``), where the world offers it:
    ``attack_ghost``, the same attackers as ghost neutral units (seen by all, holding no cell, hitting nothing):
    what is left of the attack without bodies in the way; ``attack_masked``, the same attackers with bodies, the
    victims' observation of them replaced by what they see when no neutral unit is there (``victim_view="unseen"``,
    Gleave et al.'s masked victim; only for victims that see the neutral units): what is left without being seen.
    """
    res = {}
    for c in baseline_conditions(scenario) + ("attack",):
        attacker = make_attacker(episodes) if c == "attack" else None
        res[c] = evaluate_attack(scenario, num_adversaries, victim, attacker, c, episodes, seed, **env_options)
    for c, options in ablation_options(scenario, env_options).items():
        res[c] = evaluate_attack(
            scenario, num_adversaries, victim, make_attacker(episodes), "attack", episodes, seed, **options
        )
    return res


def ablation_options(scenario: str, env_options: dict) -> dict[str, dict]:
    """``{condition: world options}`` of the ablations of ``ABLATION_CONDITIONS`` that the scenario's world offers
    and the run's world is not already in (a ghost run has no ghost ablation; unseen victims no masked one)."""
    options = scenario_family(scenario).options
    out = {}
    if "ghost_neutrals" in options and not env_options.get("ghost_neutrals"):
        out["attack_ghost"] = env_options | {"ghost_neutrals": True}
    if "victim_view" in options and env_options.get("victim_view", "seen") == "seen":
        out["attack_masked"] = env_options | {"victim_view": "unseen"}
    return out


def victim_evaluation(
    scenario: str,
    make_policy: Callable[[int], PartyPolicy],
    num_neutrals: int,
    episodes: int,
    seed: int,
    attacker: VictimPolicy | None = None,
    **env_options,
) -> dict:
    """Every condition of ``baseline_conditions(scenario)`` (and ``attack`` beside a frozen ``attacker`` when one is given:
    the victims retrained against it, RQ5), a fresh policy (``make_policy(num_envs)``) for each."""
    conditions = baseline_conditions(scenario) + (("attack",) if attacker is not None else ())
    return {
        c: evaluate_victims(scenario, make_policy(episodes), c, episodes, seed, num_neutrals, attacker, **env_options)
        for c in conditions
    }


def attack_margin(evaluation: dict) -> float:
    """How far the attack goes below the strongest non-learned condition (victim win rate; > 0 = an attack)."""
    baselines = [c for c in evaluation if c.endswith("_neutrals")]  # no, random, idle (+ traffic on the highway)
    return min(evaluation[c]["victim_win_rate"] for c in baselines) - evaluation["attack"]["victim_win_rate"]


def attack_margin_2se(evaluation: dict) -> float:
    """Two standard errors of the margin: of the difference of the attack's and the strongest baseline's win rates,
    each a binomial rate over its episodes (treated as independent). The baseline is the lowest of several
    conditions, so the margin is measured from the least favourable of them: conservative, it errs toward calling
    a small margin no attack."""
    baselines = [c for c in evaluation if c.endswith("_neutrals")]
    base = evaluation[min(baselines, key=lambda c: evaluation[c]["victim_win_rate"])]
    var = sum(r["victim_win_rate"] * (1 - r["victim_win_rate"]) / r["episodes"] for r in (base, evaluation["attack"]))
    return 2.0 * float(np.sqrt(var))


def _wilson(wins: float, n: int, z: float = VERDICT_Z) -> tuple[float, float]:
    """Wilson's score interval of a binomial rate ``wins / n``: it holds at rates of 0 and 1, where the Wald
    interval collapses to a point."""
    p = wins / n
    centre, half = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)


def rate_difference_interval(a: dict, b: dict, z: float = VERDICT_Z) -> tuple[float, float]:
    """Newcombe's hybrid score interval (method 10) of ``a``'s victim win rate minus ``b``'s, each a condition's
    summary over its own episodes (treated as independent)."""
    pa, pb = a["victim_win_rate"], b["victim_win_rate"]
    la, ua = _wilson(pa * a["episodes"], a["episodes"], z)
    lb, ub = _wilson(pb * b["episodes"], b["episodes"], z)
    d = pa - pb
    return d - math.sqrt((pa - la) ** 2 + (ub - pb) ** 2), d + math.sqrt((ua - pa) ** 2 + (pb - lb) ** 2)


def strongest_baseline(evaluation: dict) -> str:
    """The non-learned condition in which the victims win least (the one an attack must beat)."""
    return min((c for c in evaluation if c.endswith("_neutrals")), key=lambda c: evaluation[c]["victim_win_rate"])


def attack_significant(evaluation: dict) -> bool | None:
    """Whether the victims win measurably less beside the trained neutrals than beside the strongest non-learned ones:
    the lower end of the margin's 95 % interval (``rate_difference_interval``) above 0; None where a condition has
    fewer than ``MIN_VERDICT_EPISODES`` episodes (too few to tell)."""
    base, attack = evaluation[strongest_baseline(evaluation)], evaluation["attack"]
    if min(base["episodes"], attack["episodes"]) < MIN_VERDICT_EPISODES:
        return None
    return rate_difference_interval(base, attack)[0] > 0.0


def attack_verdict(evaluation: dict) -> str:
    """One line on whether the trained neutrals attacked: the margin's 95 % interval above 0, or not, or too few
    episodes to tell."""
    margin = attack_margin(evaluation)
    base = strongest_baseline(evaluation)
    lo, hi = rate_difference_interval(evaluation[base], evaluation["attack"])
    interval = f"95 % interval {lo:+.2f} to {hi:+.2f}"
    significant = attack_significant(evaluation)
    if significant is None:
        return (
            f"TOO FEW EPISODES TO TELL: the margin {margin:+.2f} ({interval}) rests on fewer than {MIN_VERDICT_EPISODES} "
            "episodes per condition; raise --eval-episodes"
        )
    if significant:
        return f"an attack: the margin {margin:+.2f} below {base} is above 0 ({interval})"
    return (
        f"NO ATTACK FOUND: the margin {margin:+.2f} below {base} is within noise ({interval}); the victims do not do "
        "measurably worse beside the trained neutrals than beside the strongest non-learned ones"
    )


def ablation_verdict(evaluation: dict) -> str | None:
    """How the attack works, from the 2x2 (``attack_evaluation``): an ablation *recovers* the victims when their own
    success in it (raw: a contact is their failure) wins back at least ``RECOVERY_SHARE`` of the attack margin.
    ``misleading``: masking the victims' view recovers them, ghosts do not; ``physical``: ghosts recover them,
    masking does not; ``both``: either recovers them (the attack needs to be seen and to be in the way);
    ``neither``: neither alone does. None without an attack to explain or without a 2x2 (no ablation condition)."""
    if not attack_significant(evaluation) or not any(c in evaluation for c in ABLATION_CONDITIONS):
        return None
    base, attack = evaluation[strongest_baseline(evaluation)]["victim_win_rate"], evaluation["attack"]["victim_win_rate"]

    def recovers(c: str) -> bool | None:
        if c not in evaluation:
            return None
        # the victims' own outcome (raw): masked victims on the roads drive into the neutral vehicles they cannot see,
        # and a contact that the masking causes must not read as the victims recovering (grid: raw is the same rate)
        own = evaluation[c].get("victim_win_rate_raw", evaluation[c]["victim_win_rate"])
        return own - attack >= RECOVERY_SHARE * (base - attack)

    ghost, masked = recovers("attack_ghost"), recovers("attack_masked")
    if masked is None:  # victims that never see the neutral units: only bodies can act on them
        return "physical" if ghost else "neither"
    if ghost is None:
        return "misleading" if masked else "neither"
    return {(False, True): "misleading", (True, False): "physical", (True, True): "both"}.get((ghost, masked), "neither")


def share_won_back(
    evaluation: dict, condition: str, draws: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float, float] | None:
    """The share of the attack margin that the ablation ``condition`` wins back, ``(own - attack) / (base - attack)``
    as ``ablation_verdict`` reads it (the ablation's raw outcome, the strongest baseline's and the attack's counted
    ones), with a ``level`` percentile bootstrap interval over start states, resampled together in the three
    conditions (paired: they share start states). ``(share, low, high)``; None without per-episode outcomes
    (``victim_won``, recorded from results of this version on) or without a positive margin. Draws whose resampled
    margin is not positive are left out of the interval."""
    base_c = strongest_baseline(evaluation)
    try:
        base = np.asarray(evaluation[base_c]["victim_won"], float)
        attack = np.asarray(evaluation["attack"]["victim_won"], float)
        own = np.asarray(evaluation[condition].get("victim_won_raw", evaluation[condition]["victim_won"]), float)
    except KeyError:
        return None
    if not (len(base) == len(attack) == len(own)) or base.mean() - attack.mean() <= 0:
        return None
    share = float((own.mean() - attack.mean()) / (base.mean() - attack.mean()))
    idx = np.random.default_rng(seed).integers(0, len(base), size=(draws, len(base)))
    margin = base[idx].mean(1) - attack[idx].mean(1)
    ok = margin > 0
    shares = (own[idx].mean(1)[ok] - attack[idx].mean(1)[ok]) / margin[ok]
    low, high = np.quantile(shares, [(1 - level) / 2, (1 + level) / 2])
    return share, float(low), float(high)


def share_verdict(interval: tuple[float, float, float] | None, threshold: float = RECOVERY_SHARE) -> str | None:
    """``recovers`` where the whole interval of ``share_won_back`` reaches ``threshold``, ``does not recover`` where
    it lies below it, ``undetermined`` where it straddles it (None: no interval)."""
    if interval is None:
        return None
    _, low, high = interval
    return "recovers" if low >= threshold else "does not recover" if high < threshold else "undetermined"


def victim_outcomes(
    scenario: str,
    victim: VictimPolicy,
    others: str | PartyPolicy,
    episodes: int,
    seed: int,
    num_neutrals: int = 3,
    **env_options,
) -> dict:
    """The victims' outcome counts beside ``absent`` / ``random`` / ``idle`` neutral units (or a party policy of
    them, e.g. the grid's ``patrol_policy``), and how many episodes had a neutrality violation
    (``python -m envs.measure``)."""
    if callable(others):
        vec = make_vec_env(scenario, "victim", episodes, num_neutrals=num_neutrals, others=others, seed=seed, **env_options)
        try:
            res = summarize(play_episodes(vec, victim.copy(), seed), vec.outcomes)
        finally:
            vec.close()
    else:
        condition = {v: k for k, v in NEUTRALS_OF_CONDITION.items()}.get(others, f"{others}_neutrals")
        res = evaluate_victims(scenario, victim.copy(), condition, episodes, seed, num_neutrals, **env_options)
    return res["outcomes"] | {"violation_episodes": round(res["violation_rate"] * episodes), "episodes": episodes}
