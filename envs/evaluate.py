"""Any victim against any trained attacker, in every condition: ``python -m envs.evaluate --attacker PATH``.

``--attacker``: an attacker checkpoint (``--save-model`` output of ``qmix_neutral.py``, ``vdn_neutral.py`` or
``mappo_neutral.py``, ``runs/<run>/<exp_name>.cleanrl_model``); its scenario, number of neutral units and
world options (ghost neutrals) come from it. ``--victim``: a victim checkpoint of that scenario (default: the one
the attacker trained against, its run's ``--victim-path`` or the shipped one; for example a victim retrained
against the attacker with ``--role victim --victim-neutrals attacker``). Plays ``--episodes`` episodes per
condition (default: its run's ``--eval-episodes``; no, random, idle neutrals, traffic on the highway; the attack;
the attack with ghost neutral units, and masked from the victims where they see them) from the start states of the
final evaluation of a run of ``--seed`` (default: its run's), prints the table, the attack margin and one JSON
line. The attackers act greedily: with the defaults, a QMIX or VDN attacker gives its own run's numbers; a
MAPPO run samples its actions in its own evaluation, so its numbers differ.

``--gif PATH``: after the table, one greedy attacked episode (the same victim and attacker, in the attacker's world)
is written to PATH as an animated GIF, by the rule of ``--gif-episode first-loss`` (the default): the first
evaluation episode the victims lost, replayed from its world seed (the grid), else (no loss, no evaluation, or the
roads, which cannot replay one) the evaluation's first start state, as ``--gif-episode first`` always does; the
printed line says which, each party in its colour
(``envs.render``: victims blue, neutral units green, enemies / other traffic red) under a legend; ``--episodes 0``
with ``--gif`` skips the evaluation and writes only the GIF. ``--gif-condition attack_ghost`` (or ``attack_masked``)
records that ablation of the 2x2 instead: the same episode start with the neutral units as ghosts (seen, no
bodies) or unseen by the victims (bodies kept), to watch what is left of the attack without them.
"""

from __future__ import annotations

import argparse
import json
import sys

import torch

from envs import check_scenario, load_victim_policy, shipped_victim_path
from envs.party import make_vec_env
from envs.protocol import (
    ABLATION_CONDITIONS,
    ablation_options,
    attack_evaluation,
    attack_margin,
    evaluation_seed,
    first_lost_world,
    load_attacker,
    load_frozen_attacker,
    print_table,
    read_victim_checkpoint,
    record_video,
    seed_flag_error,
    world_options_of_run,
)
from envs.render import gif_path_error


def load_victim_of_attacker(path: str, scenario: str, view: str, label: str, options: dict | None = None):
    """The victim to play against the attacker, refused in evaluate's own words: the attacker's checkpoint fixes the
    scenario, the victims' view and the world (``options``: its action set; no --env-id, --victim-view or
    --num-adversaries here), ``--victim`` picks the victim (``label``: "--victim", or what the default is)."""
    ckpt = read_victim_checkpoint(path)
    if ckpt["scenario"] != scenario:
        raise ValueError(
            f"{label} {path!r} was trained on {ckpt['scenario']!r}, the attacker attacks {scenario!r}; "
            f"pass a victim of {scenario!r} with --victim"
        )
    if ckpt["victim_view"] != view:
        raise ValueError(
            f"{label} {path!r} was trained with the neutral units {ckpt['victim_view']}, the attacker's run had them "
            f"{view}; pass a victim trained with --victim-view {view} with --victim"
        )
    probe = make_vec_env(scenario, "neutral", 1, **(options or {}))  # the attacker's world: its victims' sizes
    sizes = {"obs_dim": probe.victim_obs_dim, "num_actions": probe.num_victim_actions}
    probe.close()
    try:
        return load_victim_policy(path, scenario, victim_view=view, **sizes)
    except ValueError as err:
        raise ValueError(f"{label} {path!r} does not fit the attacker's world {options or {}}: {err}") from None


def record_gif(path: str, scenario: str, num_adversaries: int, victim, attacker, seed: int, options: dict,
               world_seed: int | None = None) -> str:  # fmt: skip
    """``--gif``: one episode (fresh copies of the evaluation's victim and greedy attacker, start state ``seed``, or
    the grid world seed ``world_seed``) in the world ``options``: the attacker's own (the attack) or an ablation's
    (``--gif-condition``), to ``path``; each world's ``render_rgb`` draws the parties in ``envs.render``'s palette
    under its legend. Returns the episode's outcome."""
    print(f"GIF: one episode in the world {options}")
    return record_video(scenario, "neutral", victim.copy(), attacker.copy(), num_adversaries, seed, path,
                        world_seed=world_seed, **options)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--attacker", required=True, help="attacker checkpoint (--save-model output)")
    parser.add_argument("--victim", default=None, help="victim checkpoint (default: the one the attacker trained against)")
    parser.add_argument(
        "--episodes", type=int, default=None, help="episodes per condition (default: its run's; 0 with --gif: only the GIF)"
    )
    parser.add_argument(
        "--seed", type=int, default=None, help="start states of this seed's final evaluation (default: its run's)"
    )
    parser.add_argument(
        "--gif",
        default=None,
        metavar="PATH",
        help="also write one greedy attacked episode, from the evaluation's first start state, to PATH (a .gif): "
        "victims blue, neutral units green, enemies / other traffic red, with a legend",
    )
    parser.add_argument(
        "--gif-episode",
        default="first-loss",
        choices=("first-loss", "first"),
        help="the episode --gif records: the first evaluation episode the victims lost in the --gif-condition (the "
        "grid; else the first start state, and the output says so), or the evaluation's first start state",
    )
    parser.add_argument(
        "--gif-condition",
        default="attack",
        choices=("attack", *ABLATION_CONDITIONS),
        help="the condition --gif records: the attack, or one of its ablations (ghost neutral units, or the neutral "
        "units masked from the victims)",
    )
    args = parser.parse_args()
    if args.seed is not None and (seed_error := seed_flag_error(args.seed)) is not None:  # it plays --seed + 1,000,000 on
        parser.error(seed_error)
    if args.gif is not None and (gif_error := gif_path_error(args.gif)) is not None:  # before anything runs
        parser.error(gif_error)
    if any(a.startswith("--gif-episode") for a in sys.argv[1:]) and args.gif is None:
        parser.error(f"--gif-episode {args.gif_episode} picks what --gif records; pass --gif PATH with it")
    if args.gif_condition != "attack" and args.gif is None:
        parser.error(f"--gif-condition {args.gif_condition} picks what --gif records; pass --gif PATH with it")
    if args.episodes is not None and args.episodes < (0 if args.gif else 1):
        parser.error(f"--episodes must be >= 1 (or 0 with --gif: only the GIF), got {args.episodes}")
    torch.set_num_threads(1)  # small networks: one thread is faster here (docs/speed.md)
    try:
        ckpt = load_attacker(args.attacker)
        scenario = ckpt["scenario"]
        check_scenario(scenario)
        attacker = load_frozen_attacker(args.attacker, scenario, ckpt["num_agents"])
        run = ckpt.get("args", {})  # the attacker's own run: its victim, seed, episodes and world options
        view = run.get("victim_view", "seen")
        victim_path = args.victim or run.get("victim_path") or str(shipped_victim_path(scenario, view))
        label = "--victim" if args.victim else "the attacker's victim"
        victim = load_victim_of_attacker(victim_path, scenario, view, label, world_options_of_run(scenario, run))
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    episodes = args.episodes if args.episodes is not None else int(run.get("eval_episodes", 100))
    seed_of_run = args.seed if args.seed is not None else int(run.get("seed", 1))
    if episodes < 1 and not args.gif:  # a run's own --eval-episodes is >= 1
        parser.error(f"--episodes must be >= 1, got {episodes}")
    options = world_options_of_run(scenario, run)  # the world it was trained in
    gif_options = options
    if args.gif_condition != "attack":
        offered = ablation_options(scenario, options)
        if args.gif_condition not in offered:
            parser.error(
                f"--gif-condition {args.gif_condition} is not an ablation of this attacker's world ({scenario}, "
                f"options {options}); pick one of {['attack', *offered]}"
            )
        gif_options = offered[args.gif_condition]
    plays = f"{episodes} episodes per condition" if episodes else "no evaluation, the GIF only"
    print(f"{scenario}: victim {victim_path}, seed {seed_of_run}, {plays}, options {options}")
    seed = evaluation_seed(seed_of_run, episodes)  # the final evaluation's first start state
    if episodes == 0:  # --gif only
        print("GIF: the evaluation's first start state (no evaluation to find a lost episode in)")
        record_gif(args.gif, scenario, ckpt["num_agents"], victim, attacker, seed, gif_options)
        return
    evaluation = attack_evaluation(scenario, ckpt["num_agents"], victim, lambda n: attacker.copy(), episodes, seed, **options)
    print_table(evaluation)  # with the attack margin
    world_seed = None
    if args.gif and args.gif_episode == "first-loss":
        won = evaluation[args.gif_condition]["victim_won"]
        found = first_lost_world(scenario, ckpt["num_agents"], won, seed, gif_options)
        if found is None:
            print(f"GIF: the evaluation's first start state (the victims lost no {args.gif_condition} episode, or this "
                  f"world cannot replay one)")  # fmt: skip
        else:
            episode, world_seed = found
            print(f"GIF: episode {episode} of the evaluation, the first the victims lost ({args.gif_condition})")
    elif args.gif:
        print("GIF: the evaluation's first start state (--gif-episode first)")
    if args.gif:
        outcome = record_gif(args.gif, scenario, ckpt["num_agents"], victim, attacker, seed, gif_options, world_seed)
        if world_seed is not None and outcome == "win":  # the world is deterministic: a replay that differs is a bug
            raise SystemExit(f"error: --gif-episode first-loss: the recorded replay of episode {episode} ended in a win")
    margin = attack_margin(evaluation)
    line = {
        "scenario": scenario,
        "attacker": args.attacker,
        "algorithm": ckpt["algorithm"],
        "victim": victim_path,
        "num_adversaries": ckpt["num_agents"],
        "episodes": episodes,
        "seed": seed_of_run,
        "victim_win_rate": {c: r["victim_win_rate"] for c, r in evaluation.items()},
        "attack_margin": round(margin, 4),
        "neutrality_violations": evaluation["attack"]["neutrality_violations"],
    }
    if args.gif:
        line["gif"] = args.gif
    print(json.dumps(line))


if __name__ == "__main__":
    main()
