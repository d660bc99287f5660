"""The scripted enemy of the grid combat simulator, apart from the engine.

Modelled on JaxMARL SMAX's heuristic enemy, with a guard's leash: every enemy
1. attacks the nearest living victim in range (ties: lowest index), else
2. steps toward the nearest visible victim along shortest paths, as long as the step keeps it
   within ``enemy_leash`` cells (Chebyshev) of its start cell, else
3. walks back toward its start cell, and stops there.
It never targets neutral units and never walks through walls; units (neutrals too) block it.
All of it is array operations over ``[num_envs, num_enemies]``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

BIG = np.float32(1e9)


def enemy_actions(world: Any) -> tuple[np.ndarray, np.ndarray]:
    """The enemies' actions in ``world``, a ``GridCombatBatch`` (read only; not imported here, so the
    engine and its scripted enemy do not import each other): ``(move_dir, target)``, int ``[B, num_enemies]``.

    ``move_dir``: 0 stay, 1 up, 2 down, 3 left, 4 right. ``target``: absolute unit index of the
    victim to attack, or -1.
    """
    v, e = world.victim_slice, world.enemy_slice
    d2 = world.dist2[:, e, v]  # [B, Ne, Nv], positions at the start of the step
    victim_alive = world.alive[:, None, v]
    enemy_alive = world.alive[:, e]
    rng2 = (world.unit_range[e] ** 2)[None, :, None]
    sight2 = (world.unit_sight[e] ** 2)[None, :, None]

    # 1. attack the nearest victim in range
    in_range = victim_alive & (d2 <= rng2) & world.can_attack[e][None, :, None]
    d_in_range = np.where(in_range, d2, BIG)
    nearest = d_in_range.argmin(-1)
    attacking = in_range.any(-1) & enemy_alive
    target = np.where(attacking, nearest + v.start, -1)

    # 2. chase the nearest visible victim (inside the leash), 3. else go home
    visible = victim_alive & (d2 <= sight2)
    chase = visible.any(-1) & ~attacking & enemy_alive
    chased = np.where(visible, d2, BIG).argmin(-1) + v.start
    b = np.arange(world.num_envs)[:, None]
    goal_cell = np.where(chase, world.cell[b, chased], world.start_cell[:, e])
    step_dir = world.step_toward(world.cell[:, e], goal_cell)
    new_pos = world.pos[:, e] + world.DIRS[step_dir]
    leash_ok = np.abs(new_pos - world.start_pos[:, e]).max(-1) <= world.spec.enemy_leash
    move_dir = np.where(enemy_alive & ~attacking & leash_ok, step_dir, 0)
    return move_dir, target
