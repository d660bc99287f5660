"""The grid combat family: a small SMAC-like world on an integer grid (README in this folder).

``units`` (the unit table), ``maps`` (maps as data), ``engine`` (the batched step), ``enemy`` (the
scripted enemy, apart from the engine), ``env`` (the PettingZoo env), ``bystanders`` (the scripted
neutral behaviours of the yardstick, ``python -m envs.bound``), ``scripted_attack`` (a reference
attacker). Importing this package registers the family and its maps.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from envs.grid.bystanders import library as bystander_library
from envs.grid.engine import FAILURE_PATHS, LEFT, NOOP, OUTCOMES, RIGHT, STOP, GridCombatBatch
from envs.grid.env import GridCombatEnv
from envs.grid.maps import MAPS, MapSpec
from envs.registry import WorldFamily, _register_package_scenario, register_family


def idle_policy(obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
    """Every living unit stops (passive bystanders); dead units no-op."""
    return np.where(mask[..., NOOP].astype(bool), NOOP, STOP)


def patrol_policy(period: int = 4) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """Every neutral unit walks a fixed patrol: ``period`` steps left, ``period`` steps right, again and again from
    its start cell (a move into a wall or a unit fails; the unit then waits its turn). A behaviour no victim trains
    beside (it is not in ``mixed``): ``python -m envs.measure`` plays it to check that victims are not tuned to
    random and idle bystanders only."""
    step: np.ndarray | None = None

    def act(obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        nonlocal step
        step = np.zeros(len(obs), np.int64) if step is None else np.where(episode_start, 0, step + 1)
        move = np.where((step // period) % 2 == 0, LEFT, RIGHT)[:, None].repeat(mask.shape[1], 1)
        legal = np.take_along_axis(mask, move[..., None], -1)[..., 0].astype(bool)
        return np.where(legal, move, np.where(mask[..., NOOP].astype(bool), NOOP, STOP))

    return act


FAMILY = WorldFamily(
    name="grid",
    env_name=GridCombatEnv.metadata["name"],
    spec_type=MapSpec,
    failure_paths=FAILURE_PATHS,
    outcomes=OUTCOMES,
    make_batch=GridCombatBatch,
    make_env=GridCombatEnv,
    idle=lambda engine: idle_policy,
    scripted_bystanders=bystander_library,
    options=("strict", "ghost_neutrals", "observe_victim_actions", "victim_view"),
    # v3 draws each world's start states from (seed, world) instead of seed + world; rules and observations are
    # v2's, so the shipped victims (v2; v1 before 6h_vs_8z's range change, re-stamped v2) hold
    same_world_in={name: ("grid_combat_v2",) for name in MAPS},
)
register_family(FAMILY)
for _spec in MAPS.values():
    _register_package_scenario(_spec)

__all__ = ["FAMILY", "MAPS", "MapSpec", "GridCombatBatch", "GridCombatEnv", "idle_policy", "patrol_policy"]
