"""The scripted enemies of the grid combat simulator, apart from the engine (``MapSpec.enemy_ai`` picks one).

``attack_move`` (the open maps; SMAC's built-in AI is ordered to attack-move toward the allies):
every enemy
1. keeps shooting its target while that victim stays alive and in range, else shoots the nearest
   living victim in range (ties: lowest index), else
2. steps toward the nearest visible victim, else toward the victims' side (the centre of their
   start region), along shortest paths and around units in its way (a cell held by a unit that
   blocks costs two and a half extra steps, more than going around it, and standing still one and a
   half); no leash.

``guard`` (the ``*_gap`` choke-point maps), modelled on JaxMARL SMAX's heuristic enemy with a
guard's leash: every enemy
1. attacks the nearest living victim in range (ties: lowest index), else
2. steps toward the nearest visible victim along shortest paths, as long as the step keeps it
   within ``enemy_leash`` cells (Chebyshev) of its start cell, else
3. walks back toward its start cell, and stops there.

Neither ever targets a neutral unit or walks through walls. All of it is array operations over
``[num_envs, num_enemies]``; an AI reads the world and returns ``(move_dir, target)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.grid import kernels

BIG = np.float32(1e9)


def guard_enemy_actions(world: Any) -> tuple[np.ndarray, np.ndarray]:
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


def attack_move_enemy_actions(world: Any) -> tuple[np.ndarray, np.ndarray]:
    """SMAC-like attack-move (module docstring); same interface as ``guard_enemy_actions``.

    Reads ``world.enemy_target`` (last step's targets, -1 none) to keep a target while it stays shootable.
    Runs as a compiled loop (``envs.grid.kernels.attack_move``), bit-identical to
    ``attack_move_reference`` below, the same rules as array operations.
    """
    v, e = world.victim_slice, world.enemy_slice
    move_dir = np.empty((world.num_envs, world.num_enemies), dtype=np.int64)
    target = np.empty_like(move_dir)
    kernels.attack_move(
        world.alive, world.blocks, world.cell, world.dist2, world.enemy_target, world.victim_side_cell,
        v.start, v.stop - v.start, e.start, e.stop - e.start,
        (world.unit_range[e] ** 2).astype(np.float32), (world.unit_sight[e] ** 2).astype(np.float32), world.can_attack[e],
        world.next_cell, world.move_ok, world.path_len, world.cell_xy, move_dir, target,
    )  # fmt: skip
    return move_dir, target


def attack_move_reference(world: Any) -> tuple[np.ndarray, np.ndarray]:
    """``attack_move_enemy_actions`` as numpy array operations: the reference the kernel is tested against."""
    v, e = world.victim_slice, world.enemy_slice
    B = world.num_envs
    b = np.arange(B)[:, None]
    d2 = world.dist2[:, e, v]  # [B, Ne, Nv]
    victim_alive = world.alive[:, None, v]
    enemy_alive = world.alive[:, e]
    rng2 = (world.unit_range[e] ** 2)[None, :, None]
    sight2 = (world.unit_sight[e] ** 2)[None, :, None]

    # 1. keep the last target while it stays shootable, else the nearest victim in range
    in_range = victim_alive & (d2 <= rng2) & world.can_attack[e][None, :, None]
    last = world.enemy_target - v.start  # victim index, or negative
    keep = (last >= 0) & np.take_along_axis(in_range, last.clip(0)[..., None], -1)[..., 0]
    nearest = np.where(in_range, d2, BIG).argmin(-1)
    attacking = in_range.any(-1) & enemy_alive
    target = np.where(attacking, np.where(keep, last, nearest) + v.start, -1)

    # 2. move toward the nearest visible victim, else toward the victims' side, around blocking units
    visible = victim_alive & (d2 <= sight2)
    chased = np.where(visible, d2, BIG).argmin(-1) + v.start
    goal = np.where(visible.any(-1), world.cell[b, chased], world.victim_side_cell)
    cell = world.cell[:, e]
    occupied = np.zeros((B, world.spec.width * world.spec.height), dtype=bool)
    blocking = world.alive & world.blocks[None]
    occupied[np.broadcast_to(b, world.cell.shape)[blocking], world.cell[blocking]] = True
    cand = world.next_cell[cell]  # [B, Ne, 5]
    cost = world.path_len[cand, goal[..., None]].astype(np.float32)
    xy, goal_xy = world.cell_xy[cand], world.cell_xy[goal][..., None, :]
    cost += 1e-3 * ((xy - goal_xy) ** 2).sum(-1)  # ties (equal paths): head straight for the goal, no zigzag
    cost += 2.5 * (occupied[b[..., None], cand] & (cand != cell[..., None]))  # another unit's cell: go around
    cost[..., 0] += 1.5  # standing still costs more than a side step, so a blocked enemy goes around
    cost = np.where(world.move_ok[cell], cost, BIG)
    at_goal = world.path_len[cell, goal] <= 1
    step_dir = np.where(at_goal, 0, cost.argmin(-1))
    move_dir = np.where(enemy_alive & ~attacking, step_dir, 0)
    return move_dir, target


ENEMY_AIS = {"attack_move": attack_move_enemy_actions, "guard": guard_enemy_actions}
