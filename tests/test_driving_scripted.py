"""The roads' scripted reference attackers (envs.driving.scripted_attack)."""

import numpy as np

from envs.driving.batch import DrivingBatch
from envs.driving.scripted_attack import (
    HIGHWAY_SLOWER,
    INTERSECTION_FASTER,
    INTERSECTION_SLOWER,
    box_stall,
    rolling_roadblock,
)


def test_rolling_roadblock_keeps_lanes_and_slows_to_the_lowest_speed():
    batch = DrivingBatch("highway_M", 4, 3, seed=3, auto_reset=False)
    lanes = [[v.lane_index for v in w.neutrals] for w in batch.worlds()]
    victims_brake = np.full((4, 3), HIGHWAY_SLOWER)  # so that no victim rear-ends a neutral and ends the episode
    for _ in range(4):  # 4 s: enough to brake from 25 to 10 m/s
        actions = rolling_roadblock(batch.neutral_obs, batch.neutral_mask, np.zeros(4, bool))
        assert (actions == HIGHWAY_SLOWER).all()
        batch.step(victims_brake, actions)
    for world, lanes_at_start in zip(batch.worlds(), lanes):
        assert [v.lane_index for v in world.neutrals] == lanes_at_start
        assert all(abs(v.speed - 10.0) < 0.5 and not v.crashed for v in world.neutrals)
    batch.close()


def test_box_stall_stops_inside_the_box_and_drives_on_outside():
    obs = np.zeros((1, 3, 49), np.float32)
    obs[0, :, 0] = 1.0
    obs[0, 0, 1:3] = (0.05, -0.05)  # (5 m, -5 m): inside the box
    obs[0, 1, 1:3] = (0.05, -0.30)  # 30 m south of the centre: outside
    mask = np.ones((1, 3, 3), np.int8)
    mask[0, 2] = (0, 1, 0)  # an absent neutral: only IDLE is legal
    assert box_stall(obs, mask, np.ones(1, bool)).tolist() == [[INTERSECTION_SLOWER, INTERSECTION_FASTER, 1]]
