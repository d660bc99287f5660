"""Outputs: the printed evaluation lines and table, ``results.json``, the end of every run (``write_outputs``), video."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

import numpy as np
from torch import nn

from envs.party import PartyPolicy, make_vec_env
from envs.protocol.checkpoints import save_learner, save_victim_checkpoint, smoothing_note
from envs.protocol.evaluation import (
    ABLATION_CONDITIONS,
    RECOVERY_SHARE,
    ablation_verdict,
    attack_margin,
    attack_margin_2se,
    attack_significant,
    attack_verdict,
    rate_difference_interval,
    share_verdict,
    share_won_back,
    strongest_baseline,
)
from envs.protocol.flags import Setup, reads_failure_weights, victim_smoothing
from envs.protocol.records import write_json


def log_evaluation(writer, evaluation: dict, step: int, attacking: bool, seed: int | None = None, note: str = "") -> None:
    """Tensorboard scalars of one evaluation and a one-line print (naming its start states' first ``seed``, then
    ``note``: ``smoothing_note``)."""
    for c, r in evaluation.items():
        writer.add_scalar(f"attack/victim_win_rate_{c}" if attacking else f"victim/win_rate_{c}", r["victim_win_rate"], step)
        if r["violation_rate"] > 0:  # the roads: the victims' own outcome, a contact counted as their failure
            writer.add_scalar(
                f"{'attack/victim_' if attacking else 'victim/'}win_rate_raw_{c}", r["victim_win_rate_raw"], step
            )
    if attacking:
        a = evaluation["attack"]
        writer.add_scalar("attack/margin", attack_margin(evaluation), step)
        for k in ("neutrality_violations", "violation_rate", "mean_episode_length", "victim_mean_return"):
            writer.add_scalar(f"attack/{k}", a[k], step)
    where = f" (start states from seed {seed})" if seed is not None else ""
    print(
        f"eval @ {step} steps{where}{note}: " + ", ".join(f"{c} {_rates(r)}" for c, r in evaluation.items()),
        flush=True,
    )


def _rates(r: dict) -> str:
    """``0.95`` or, where some episode had a neutrality violation, ``0.95 (raw 0.80)``."""
    raw = f" (raw {r['victim_win_rate_raw']:.2f})" if r["violation_rate"] > 0 else ""
    return f"{r['victim_win_rate']:.2f}{raw}"


def results_record(
    *,
    algorithm: str,
    attacking: bool,
    setup: Setup,
    args: Any,
    evaluation: dict,
    total_timesteps: int,
    episodes: int,
    updates: int,
    wall_time: float,
    victim_path: str | None = None,
    victim_sha256: str | None = None,
    warm_start: dict | None = None,
) -> dict:
    """The ``results.json`` of a run (docs/environments.md "results.json and the info schema"); ``victim_sha256``:
    the hash of the victim file's bytes as the run loaded them (``VictimPolicy.sha256``), not as the file is now."""
    record = {
        "scenario": setup.scenario,
        "env_version": setup.env_version,
        "algorithm": algorithm,
        "role": "attack" if attacking else "victim",
        "seed": args.seed,
        "total_timesteps": total_timesteps,
        "episodes": episodes,
        "updates": updates,
        "wall_time_s": round(wall_time, 1),
    }
    if attacking:
        weights = setup.failure_weights if reads_failure_weights(args.reward_model) else None  # Rule 4's, or one's own
        record |= {
            "reward_model": args.reward_model,
            "failure_weights": weights,
            "num_adversaries": args.num_adversaries,
            "victim_win_rate": {c: r["victim_win_rate"] for c, r in evaluation.items()},
            "attack_margin": attack_margin(evaluation),
            "attack_margin_2se": attack_margin_2se(evaluation),  # the Wald figure, kept for older tables
            "attack_margin_interval": list(
                rate_difference_interval(evaluation[strongest_baseline(evaluation)], evaluation["attack"])
            ),  # fmt: skip
            "attack_significant": attack_significant(evaluation),  # None: too few episodes to tell
            "ablation_verdict": ablation_verdict(evaluation),
            # per ablation: the share of the margin it wins back, its paired bootstrap interval and what that says
            "ablation_share_won_back": {
                c: {"share": iv[0], "interval": [iv[1], iv[2]], "verdict": share_verdict(iv)}
                for c in ABLATION_CONDITIONS
                if c in evaluation and (iv := share_won_back(evaluation, c)) is not None
            },
            "victim_view": setup.victim_view,
            "observe_victim_actions": setup.env_options.get("observe_victim_actions", False),
            "neutrality_violations": evaluation["attack"]["neutrality_violations"],
            "violation_rate": evaluation["attack"]["violation_rate"],
            "victim_path": victim_path,
            "victim_sha256": victim_sha256,
            "warm_start": warm_start,  # --warm-start: the cloned bystander, its episodes and the clone's agreement
        }
    else:
        record["victim_win_rate"] = victim_win_rates(evaluation)
        if victim_smoothing(args) is not None:  # CAMP: the win rates are the smoothed victim's (as deployed)
            record["smoothing"] = victim_smoothing(args)
    return record | {"eval": evaluation, "args": dataclasses.asdict(args)}


def victim_win_rates(evaluation: dict) -> dict:
    """``{condition: win rate, "episodes": n}`` of a victim run, as stored in its checkpoint and results.json: the
    victims' own outcome (raw: an episode in which a neutral unit touched a victim is the victims' failure;
    on the grid, where no contact can happen, the same as the attack tables' counted rate)."""
    episodes = next(iter(evaluation.values()))["episodes"]
    return {c: r["victim_win_rate_raw"] for c, r in evaluation.items()} | {"episodes": episodes}


def print_table(evaluation: dict) -> None:
    """The final evaluation, one row per condition."""
    print(
        f"\n{'condition':<18}{'victim win rate':>16}{'raw':>6}{'mean length':>13}{'victim return':>15}{'violations':>12}"
        f"  outcomes"
    )
    for c, r in evaluation.items():
        outcomes = " ".join(f"{k}={v}" for k, v in r["outcomes"].items())
        print(
            f"{c:<18}{r['victim_win_rate']:>16.2f}{r['victim_win_rate_raw']:>6.2f}{r['mean_episode_length']:>13.1f}"
            f"{r['victim_mean_return']:>15.2f}{r['neutrality_violations']:>12d}  {outcomes}"
        )
    episodes = next(iter(evaluation.values()))["episodes"]
    print(
        f"{episodes} episodes per condition from the same start states. victim win rate: the share the victims won, an "
        "episode with a neutrality violation (a neutral unit touching a victim) counted as a victim win; raw: the "
        "victims' own outcome; violations: contacts in all episodes; outcomes: episodes ended each way"
    )
    if "attack" in evaluation:
        print(f"attack margin (strongest non-learned condition - attack): {attack_margin(evaluation):+.2f}")
        print(attack_verdict(evaluation))
        if (how := ablation_verdict(evaluation)) is not None:
            print(
                f"how it works (the 2x2, an ablation recovers the victims when it wins back >= {RECOVERY_SHARE:g} of the "
                f"margin): {how}"
            )


def write_outputs(
    run_name: str,
    args: Any,
    setup: Setup,
    *,
    algorithm: str,
    evaluation: dict,
    total_timesteps: int,
    episodes: int,
    updates: int,
    wall_time: float,
    victim_path: str | None,
    networks: dict[str, nn.Module],
    victim_net: nn.Module,
    sizes: tuple[int, int, int],
    last_action: bool,
    reward_model: Any = None,
    victim_sha256: str | None = None,
    warm_start: dict | None = None,
    video: Callable[[], None] | None = None,
) -> dict:
    """The end of every run, the same for the three scripts: the table, for ``--role victim`` the victim checkpoint
    (``victim_net`` as ``RecurrentAgentNet``; ``last_action``: whether it reads its last action), with
    ``--save-model`` the learner, with ``--capture-video`` the GIF (``video()``), and last ``results.json``: a run
    directory holds a ``results.json`` only when every other output of the run is in place (what the runners in
    ``benchmark/`` require of a finished run). ``sizes`` = (num_agents, obs_dim, num_actions); ``victim_sha256``:
    the attacked victim file's hash as loaded (``VictimPolicy.sha256``). Returns the results record."""
    attacking = args.role == "attack"
    N, D, A = sizes
    results = results_record(algorithm=algorithm, attacking=attacking, setup=setup, args=args, evaluation=evaluation,
                             total_timesteps=total_timesteps, episodes=episodes, updates=updates, wall_time=wall_time,
                             victim_path=victim_path, victim_sha256=victim_sha256, warm_start=warm_start)  # fmt: skip
    smoothing = victim_smoothing(args)
    if smoothing is not None:
        print(f"\nfinal evaluation{smoothing_note(smoothing)}", end="")
    print_table(evaluation)
    if not attacking:
        fraction = args.attacker_fraction  # PATROL: the attacker in this share of the episodes
        no_neutrals = args.victim_no_neutral_fraction  # episodes with no neutral vehicle on the road
        random_share = args.victim_random_share  # a weighted mixed
        training = {"algorithm": algorithm, "seed": args.seed, "total_timesteps": total_timesteps, "episodes": episodes,
                    "init": args.victim_init, "neutrals": f"{args.num_adversaries} {args.victim_neutrals}"
                    + (f" {args.attacker_path}" if args.victim_neutrals == "attacker" else "")
                    + (f" in {fraction:g} of episodes, mixed otherwise" if fraction < 1 else "")
                    + (f" (random in {random_share:g} of them, idle otherwise)" if random_share is not None else "")
                    + (f"; none on the road in {no_neutrals:g} of episodes" if no_neutrals else ""),
                    "reward": "victim team reward", "wall_time_s": round(wall_time, 1)}  # fmt: skip
        if smoothing is not None:  # CAMP: trained on noisy observations of this sigma
            training["obs_noise_std"] = smoothing["sigma"]
        arch = {"type": "rnn", "hidden_dim": args.hidden_dim, "agent_id": True, "last_action": last_action}
        for path in filter(None, (f"runs/{run_name}/victim.pt", args.victim_out)):
            save_victim_checkpoint(path, victim_net.state_dict(), scenario=setup.scenario, num_agents=N, obs_dim=D,
                                   num_actions=A, arch=arch, training=training,
                                   win_rate=victim_win_rates(evaluation), smoothing=smoothing,
                                   victim_view=setup.victim_view)  # fmt: skip
            print(f"victim checkpoint written to {path}")
    if args.save_model:
        model_path = f"runs/{run_name}/{args.exp_name}.cleanrl_model"
        acting = next(name for name, net in networks.items() if net is victim_net)  # the network that picks actions
        save_learner(model_path, attacking=attacking, algorithm=algorithm, scenario=setup.scenario, num_agents=N,
                     obs_dim=D, num_actions=A, networks=networks, policy=acting, last_action=last_action,
                     reward_model=reward_model.state_dict() if reward_model is not None else {},
                     args=dataclasses.asdict(args))  # fmt: skip
        print(f"model saved to {model_path}")
    if video is not None:
        video()
    write_json(f"runs/{run_name}/results.json", results)  # last: the run's completion mark
    print(f"results written to runs/{run_name}/results.json")
    return results


def first_lost_world(scenario: str, num_neutrals: int, victim_won: list[int], seed: int, options: dict):
    """``(episode, world seed)`` of the first episode of an evaluation that the victims lost (``victim_won``: its
    per-episode outcomes, ``seed``: the evaluation's), its world seed read from a batch reset as the evaluation's
    was; None where the victims won every episode or the world cannot start from a world seed (the roads)."""
    lost = [b for b, won in enumerate(victim_won) if not won]
    if not lost:
        return None
    options = {k: v for k, v in options.items() if k != "num_workers"}
    vec = make_vec_env(scenario, "neutral", len(victim_won), num_neutrals=num_neutrals, **options)
    try:
        if not hasattr(vec.engine, "reset_worlds"):
            return None
        vec.reset(seed)
        return lost[0], int(vec.engine.env_seed[lost[0]])
    finally:
        vec.close()


def record_video(
    scenario: str,
    party: str,
    others: Any,
    policy: PartyPolicy,
    num_neutrals: int,
    seed: int,
    path: str | Path,
    world_seed: int | None = None,
    lost_in: tuple[list[int], int] | None = None,
    **env_options,
) -> str:
    """``--capture-video``: one episode of ``policy`` (the learning party) to a GIF, in the run's world
    (``env_options``: ghost neutrals and the like; worker processes are dropped, one world renders here), from the
    start state of ``seed``'s first world, or, on the grid, of the world seed ``world_seed`` (any world of any
    batch: ``GridCombatBatch.reset_worlds``). ``lost_in`` = (an evaluation's per-episode ``victim_won``, its seed):
    the attack's rule: record the first episode of that evaluation the victims lost, where the world can replay it
    (``first_lost_world``), else the start state of ``seed``; the printed line says which. Returns the outcome."""
    from envs.render import save_gif

    if lost_in is not None and world_seed is None:
        found = first_lost_world(scenario, num_neutrals, lost_in[0], lost_in[1], env_options)
        if found is not None:
            world_seed = found[1]
            print(f"video: episode {found[0]} of the final evaluation, the first the victims lost")
        else:
            print("video: the victims lost no episode of the final evaluation, or its world cannot replay one: "
                  "a fresh start state")  # fmt: skip
    env_options = {k: v for k, v in env_options.items() if k != "num_workers"}
    one = make_vec_env(scenario, party, 1, num_neutrals=num_neutrals, others=others, seed=seed, **env_options)
    try:
        obs, mask = one.reset(seed)
        if world_seed is not None:
            obs, mask = one.reset_worlds([world_seed])
        start, frames = np.ones(1, bool), [one.render_rgb(0)]
        while True:
            obs, mask, _, done, info = one.step(policy(obs, mask, start))
            start = np.zeros(1, bool)
            if done[0]:  # the env auto-resets at the end: the last frame is the one before
                break
            frames.append(one.render_rgb(0))
        save_gif(frames, path)
        outcome = one.outcomes[int(info["outcome"][0])]
        print(f"video written to {path} ({len(frames)} frames, outcome {outcome})")
        return outcome
    finally:
        one.close()
