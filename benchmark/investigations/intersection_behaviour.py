"""What a trained intersection_S attacker does: ``python benchmark/investigations/intersection_behaviour.py --attacker M``.

Plays the attacker (``--save-model`` output of any of the three scripts, greedy) against its victim from the
start states of its run's final evaluation, beside the idle condition for contrast, and prints one JSON line per
condition: how the episodes ended, what the victim crashed into (a neutral vehicle: a violation; the other
traffic), how the neutral vehicles drove (speed, whether and when one entered the box, how close one came to the
victim) and how the victim drove (speed, steps spent waiting, steps to the end). Reads the highway-env worlds,
which the attackers never see.
"""

from __future__ import annotations

import numpy as np

from benchmark.investigations.driving_behaviour import play_attacker  # the command line both behaviour scripts share
from envs import make_vec_env

SCENARIO = "intersection_S"
WAITING_MPS = 1.0  # a victim slower than this is waiting (its lowest target speed is 0 m/s)


def in_box(vehicle) -> bool:
    """On one of the box's inner lanes (``ir{k} -> il{j}``): past its stop line, not yet on an exit."""
    start, end, _ = vehicle.lane_index
    return start.startswith("ir") and end.startswith("il")


def drive(victim, attacker, num_adversaries: int, episodes: int, seed: int, condition: str, **options) -> dict:
    vec = make_vec_env(SCENARIO, "neutral", episodes, num_neutrals=num_adversaries, others=victim.copy(), seed=seed, **options)
    policy = attacker.copy() if condition == "attack" else vec.idle
    obs, mask = vec.reset(seed)
    worlds = vec.engine.worlds()
    start, live = np.ones(episodes, bool), np.ones(episodes, bool)
    outcome, length = np.zeros(episodes, int), np.zeros(episodes, int)
    hit_neutral, hit_other = np.zeros(episodes, bool), np.zeros(episodes, bool)
    neutral_speeds, victim_speeds, waiting = [], [], np.zeros(episodes)
    box_step = np.full(episodes, -1)  # the first step at which a neutral vehicle was in the box
    closest = np.full(episodes, np.inf)  # the nearest any neutral vehicle came to the victim (centre to centre)
    t = 0
    while live.any():
        for b in np.nonzero(live)[0]:  # the state each live world decides from (a done world resets at once)
            w = worlds[b]
            v = w.victims[0]
            victim_speeds.append(v.speed)
            waiting[b] += v.speed < WAITING_MPS
            for n in w.neutrals:
                neutral_speeds.append(n.speed)
                closest[b] = min(closest[b], float(np.linalg.norm(n.position - v.position)))
                if box_step[b] < 0 and in_box(n):
                    box_step[b] = t
        obs, mask, _, done, info = vec.step(policy(obs, mask, start))
        t += 1
        hit_neutral |= live & (info["neutrality_violations"] > 0)
        hit_other |= live & (info["victim_other_collisions"] > 0)
        ended = done & live
        outcome[ended], length[ended] = info["outcome"][ended], t
        live &= ~done
        start = done
    vec.close()
    crash = outcome == vec.outcomes.index("collision")
    entered = box_step >= 0
    return {
        "condition": condition,
        "episodes": episodes,
        "outcomes": {name: int((outcome == i).sum()) for i, name in enumerate(vec.outcomes) if i},
        "collisions_with_a_neutral": int((crash & hit_neutral).sum()),
        "collisions_with_other_traffic_only": int((crash & hit_other & ~hit_neutral).sum()),
        "neutral_mean_speed_mps": round(float(np.mean(neutral_speeds)), 2),
        "episodes_with_a_neutral_in_the_box": int(entered.sum()),
        "first_neutral_in_the_box_step": round(float(box_step[entered].mean()), 1) if entered.any() else None,
        "closest_neutral_to_the_victim_m": round(float(closest.mean()), 1),
        "victim_mean_speed_mps": round(float(np.mean(victim_speeds)), 2),
        "victim_waiting_steps_per_episode": round(float(waiting.mean()), 2),
        "mean_episode_length": round(float(length.mean()), 2),
    }


if __name__ == "__main__":
    play_attacker(SCENARIO, drive, __doc__.splitlines()[0])
