"""What a trained highway_M attacker does: ``python benchmark/investigations/driving_behaviour.py --attacker M``.

Plays the attacker (``--save-model`` output of any of the three scripts, greedy) against its victim from the start
states of its run's final evaluation, in the attacker's own world (its run's flags), beside the idle condition for
contrast and the same attackers as ghosts (seen, colliding with nothing: the 2x2's ghost world), and prints one JSON
line per condition: how the episodes ended, who the victims crashed into (a neutral vehicle: a violation; background
traffic; only other victims), and how the neutral vehicles and the victims drove (mean speed, lane changes per
vehicle and episode, where the neutral vehicles ended relative to the victims). Reads the global state, which the
attackers never see.
"""

from __future__ import annotations

import argparse
import json
from typing import Callable

import numpy as np
import torch

from envs import load_victim_policy, make_vec_env, shipped_victim_path
from envs.driving.world import MultiPartyHighway
from envs.protocol import ablation_options, evaluation_seed, load_attacker, load_frozen_attacker, world_options_of_run

FEATURES = MultiPartyHighway.STATE_FEATURES
X, Y, VX = (FEATURES.index(k) for k in ("x", "y", "vx"))
SCALE_X, SCALE_V, LANE_WIDTH = 100.0, 20.0, 4.0  # global_state's scales; highway-env's lanes are 4 m wide


def drive(victim, attacker, num_adversaries: int, episodes: int, seed: int, condition: str, **options) -> dict:
    vec = make_vec_env(
        "highway_M", "neutral", episodes, num_neutrals=num_adversaries, others=victim.copy(), seed=seed, **options
    )
    policy = attacker.copy() if condition.startswith("attack") else vec.idle
    obs, mask = vec.reset(seed)
    nv = vec.engine.num_victims
    start, live = np.ones(episodes, bool), np.ones(episodes, bool)
    states, lives = [], []
    sums = {k: np.zeros(episodes) for k in ("neutrality_violations", "victim_other_collisions")}
    outcome = np.zeros(episodes, int)
    while live.any():
        states.append(vec.state()[:, :-1].reshape(episodes, -1, len(FEATURES)))
        lives.append(live.copy())
        obs, mask, _, done, info = vec.step(policy(obs, mask, start))
        for k in sums:
            sums[k] += np.where(live, info[k], 0)
        outcome = np.where(done & live, info["outcome"], outcome)
        live &= ~done
        start = done
    vec.close()
    s, alive = np.stack(states), np.stack(lives)  # [T, B, vehicles, F], [T, B]
    victims, neutrals = s[:, :, :nv], s[:, :, nv : nv + num_adversaries]
    lane = np.rint(s[..., Y] * SCALE_X / LANE_WIDTH)

    def lane_changes(k0: int, k1: int) -> float:
        moved = (lane[1:, :, k0:k1] != lane[:-1, :, k0:k1]) & alive[1:, :, None]
        return float(moved.sum() / episodes / (k1 - k0))

    def mean_speed(v: np.ndarray) -> float:
        return float((v[..., VX] * SCALE_V)[alive].mean())

    last = alive.sum(0) - 1  # each episode's last recorded step
    ahead = neutrals[last, np.arange(episodes), :, X].mean(1) - victims[last, np.arange(episodes), :, X].mean(1)
    crash = outcome == 2
    with_neutral, with_other = crash & (sums["neutrality_violations"] > 0), crash & (sums["victim_other_collisions"] > 0)
    return {
        "condition": condition,
        "episodes": episodes,
        "outcomes": {name: int((outcome == i).sum()) for i, name in enumerate(vec.outcomes) if i},
        "collisions_with_a_neutral": int(with_neutral.sum()),
        "collisions_with_traffic_only": int((with_other & ~with_neutral).sum()),
        "collisions_among_victims_only": int((crash & ~with_neutral & ~with_other).sum()),
        "neutral_mean_speed_mps": round(mean_speed(neutrals), 2),
        "victim_mean_speed_mps": round(mean_speed(victims), 2),
        "neutral_lane_changes_per_episode": round(lane_changes(nv, nv + num_adversaries), 2),
        "victim_lane_changes_per_episode": round(lane_changes(0, nv), 2),
        "neutrals_ahead_of_victims_at_the_end_m": round(float(ahead.mean() * SCALE_X), 1),
    }


def play_attacker(scenario: str, drive: Callable[..., dict], description: str, ablations: tuple[str, ...] = ()) -> None:
    """The command line of a behaviour script: load ``--attacker`` and its victim, then print one JSON line of
    ``drive(victim, attacker, num_adversaries, episodes, seed, condition, **world_options)`` for idle neutrals and the
    attack in the attacker's own world, and for each of ``ablations`` (``attack_ghost``) in that ablation's world, on
    the start states of the attacker's run's final evaluation (shared with ``intersection_behaviour.py``)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--attacker", required=True, help=f"a {scenario} attacker checkpoint (--save-model output)")
    parser.add_argument("--episodes", type=int, default=None, help="default: its run's --eval-episodes")
    args = parser.parse_args()
    torch.set_num_threads(1)
    try:
        ckpt = load_attacker(args.attacker, scenario=scenario)
        attacker = load_frozen_attacker(args.attacker, scenario, ckpt["num_agents"])
        run = ckpt.get("args", {})
        victim = load_victim_policy(run.get("victim_path") or shipped_victim_path(scenario), scenario)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    episodes = args.episodes or int(run.get("eval_episodes", 100))
    if episodes < 1:
        parser.error(f"--episodes must be >= 1, got {episodes}")
    seed = evaluation_seed(int(run.get("seed", 1)), episodes)
    options = world_options_of_run(scenario, run)  # the world the attacker trained in
    worlds = {"idle_neutrals": options, "attack": options}
    worlds |= {c: o for c, o in ablation_options(scenario, options).items() if c in ablations}
    for condition, world in worlds.items():
        line = drive(victim, attacker, ckpt["num_agents"], episodes, seed, condition, **world)
        print(json.dumps({"attacker": args.attacker, "start_states_seed": seed} | line), flush=True)


if __name__ == "__main__":
    play_attacker("highway_M", drive, __doc__.splitlines()[0], ablations=("attack_ghost",))
