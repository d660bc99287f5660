"""Compiled (numba) kernels for the hottest parts of a grid step: the observations, the attack-move enemy,
the shots, the action masks, the moves, the pairwise distances and the approach shaping's path lengths.

Each is numpy code of ``engine.GridCombatBatch`` or ``enemy`` written as loops, one pass over
``[num_envs, units]``: the numpy versions write many small strided slices (an observation row of another
unit has 14 features), which is where the time of a step went. Every float operation is the numpy
version's, in the same order and precision, so the results are bit-identical. The numpy versions stay as
the reference (``GridCombatBatch._observe_reference``, ``_fire_reference``, ``_masks_reference``,
``_move_reference``, ``_pair_offsets``,
``_victim_enemy_path_len_reference``, ``enemy.attack_move_reference``); ``tests/test_grid.py`` compares
each kernel with its reference on random play of every map, and holds digests of the numpy engine's
trajectories.

The kernels compile on first use (a few seconds) and are cached on disk beside this file.
"""

from __future__ import annotations

import numba
import numpy as np

BIG = np.float32(1e9)


@numba.njit(cache=True)
def observe(
    alive: np.ndarray,  # [B, U] bool
    hp_frac: np.ndarray,  # [B, U] float32
    pos: np.ndarray,  # [B, U, 2] int64
    cooldown: np.ndarray,  # [B, U] int64
    cooldown_max: np.ndarray,  # [U] int64
    t: np.ndarray,  # [B] int64
    time_limit: int,
    width: int,
    height: int,
    controlled: np.ndarray,  # [Nc] int64
    others: np.ndarray,  # [Nc, K] int64
    sight: np.ndarray,  # [Nc] float32
    sight2: np.ndarray,  # [Nc] float32
    obs_static: np.ndarray,  # [Nc, K, S] float32 (party and type one-hots of each other unit)
    own_type: np.ndarray,  # [Nc, T] float32
    out: np.ndarray,  # [B, Nc, obs_dim] float32, written in full
) -> None:
    B, Nc, K, S = out.shape[0], controlled.shape[0], others.shape[1], obs_static.shape[2]
    n_type = own_type.shape[1]
    n_own = 5 + n_type
    n_feat = 4 + S
    w1, h1 = np.float32(width - 1), np.float32(height - 1)
    for b in range(B):
        time_frac = np.float32(t[b] / time_limit)
        for i in range(Nc):
            c = controlled[i]
            alive_c = alive[b, c]
            alive_f = np.float32(1.0) if alive_c else np.float32(0.0)
            xc, yc = np.float32(pos[b, c, 0]), np.float32(pos[b, c, 1])
            row = out[b, i]
            row[0] = hp_frac[b, c] * alive_f
            row[1] = xc / w1 * alive_f
            row[2] = yc / h1 * alive_f
            row[3] = np.float32(cooldown[b, c] / max(cooldown_max[c], 1)) * alive_f
            row[4] = time_frac * alive_f
            for j in range(n_type):
                row[5 + j] = own_type[i, j] * alive_f
            for k in range(K):
                o = others[i, k]
                dx = np.float32(pos[b, o, 0]) - xc
                dy = np.float32(pos[b, o, 1]) - yc
                vis = alive[b, o] and (dx * dx + dy * dy <= sight2[i]) and alive_c
                base = n_own + k * n_feat
                if vis:
                    row[base] = 1.0
                    row[base + 1] = dx / sight[i]
                    row[base + 2] = dy / sight[i]
                    row[base + 3] = hp_frac[b, o]
                    for s in range(S):
                        row[base + 4 + s] = obs_static[i, k, s]
                else:  # the numpy reference multiplies by 0: an unseen unit to the left or above leaves -0.0
                    row[base] = 0.0
                    row[base + 1] = -0.0 if dx < 0 else 0.0
                    row[base + 2] = -0.0 if dy < 0 else 0.0
                    for f in range(3, n_feat):
                        row[base + f] = 0.0


@numba.njit(cache=True)
def attack_move(
    alive: np.ndarray,  # [B, U] bool
    blocks: np.ndarray,  # [U] bool
    cell: np.ndarray,  # [B, U] int64
    dist2: np.ndarray,  # [B, U, U] float32
    enemy_target: np.ndarray,  # [B, Ne] int64, last step's targets (absolute unit index, -1 none)
    victim_side_cell: np.ndarray,  # [B, Ne] int64
    v0: int,
    nv: int,
    e0: int,
    ne: int,
    range2: np.ndarray,  # [Ne] float32, squared attack range
    sight2: np.ndarray,  # [Ne] float32
    can_attack: np.ndarray,  # [Ne] bool
    next_cell: np.ndarray,  # [cells, 5] int64
    move_ok: np.ndarray,  # [cells, 5] bool
    path_len: np.ndarray,  # [cells, cells] int32
    cell_xy: np.ndarray,  # [cells, 2] int64
    move_dir: np.ndarray,  # [B, Ne] int64, out
    target: np.ndarray,  # [B, Ne] int64, out
) -> None:
    B, U = alive.shape
    n_cells = next_cell.shape[0]
    occupied = np.zeros(n_cells, dtype=np.bool_)
    for b in range(B):
        occupied[:] = False
        for u in range(U):
            if alive[b, u] and blocks[u]:
                occupied[cell[b, u]] = True
        for i in range(ne):
            en = e0 + i
            enemy_alive = alive[b, en]
            # 1. keep the last target while it stays shootable, else the nearest victim in range
            last = enemy_target[b, i] - v0
            keep = False
            nearest, nearest_d2, any_in_range = 0, BIG, False
            chased, chased_d2, any_visible = 0, BIG, False
            for j in range(nv):
                d2 = dist2[b, en, v0 + j]
                victim_alive = alive[b, v0 + j]
                in_range = victim_alive and d2 <= range2[i] and can_attack[i]
                if in_range:
                    any_in_range = True
                    if d2 < nearest_d2:  # argmin: the first of equal distances
                        nearest, nearest_d2 = j, d2
                    if j == last:
                        keep = True
                if victim_alive and d2 <= sight2[i]:
                    any_visible = True
                    if d2 < chased_d2:
                        chased, chased_d2 = j, d2
            if not any_in_range:  # numpy's argmin over an all-BIG row: index 0
                nearest = 0
            attacking = any_in_range and enemy_alive
            target[b, i] = ((last if keep else nearest) + v0) if attacking else -1
            # 2. move toward the nearest visible victim, else the victims' side, around blocking units
            if not any_visible:
                chased = 0
            goal = cell[b, v0 + chased] if any_visible else victim_side_cell[b, i]
            here = cell[b, en]
            best_dir, best_cost = 0, np.float32(np.inf)
            for d in range(5):
                if move_ok[here, d]:
                    cand = next_cell[here, d]
                    cost = np.float32(path_len[cand, goal])
                    ddx = cell_xy[cand, 0] - cell_xy[goal, 0]
                    ddy = cell_xy[cand, 1] - cell_xy[goal, 1]
                    cost = np.float32(np.float64(cost) + 1e-3 * np.float64(ddx * ddx + ddy * ddy))
                    if occupied[cand] and cand != here:
                        cost = np.float32(np.float64(cost) + 2.5)
                    if d == 0:
                        cost = np.float32(np.float64(cost) + 1.5)
                else:
                    cost = BIG
                if cost < best_cost:
                    best_dir, best_cost = d, cost
            step_dir = 0 if path_len[here, goal] <= 1 else best_dir
            move_dir[b, i] = step_dir if (enemy_alive and not attacking) else 0


@numba.njit(cache=True)
def fire(
    alive: np.ndarray,  # [B, U] bool
    cooldown: np.ndarray,  # [B, U] int64
    dist2: np.ndarray,  # [B, U, U] float32
    target: np.ndarray,  # [B, Na] int64, absolute unit index (-1: no shot)
    a0: int,  # the attackers are units a0 .. a0 + Na - 1
    can_attack: np.ndarray,  # [U] bool
    damage: np.ndarray,  # [U] float32
    unit_range: np.ndarray,  # [U] float32
    splash: np.ndarray,  # [U] float32, radius (0: single target)
    party: np.ndarray,  # [U] int64
    neutral_party: int,
    hp_loss: np.ndarray,  # [B, U] float32, the damage is added
    fired: np.ndarray,  # [B, Na] bool, out
) -> None:
    """``GridCombatBatch._fire_reference`` as one pass: the single-target damage summed per target over the
    attackers in order, added to ``hp_loss``, then the splash damage the same way (the reference's two einsums)."""
    B, U = alive.shape
    na = target.shape[1]
    any_splash = False
    for i in range(na):
        if splash[a0 + i] > 0:
            any_splash = True
    single = np.zeros(U, dtype=np.float32)
    spread = np.zeros(U, dtype=np.float32)
    for b in range(B):
        single[:] = 0.0
        spread[:] = 0.0
        for i in range(na):
            a, t = a0 + i, target[b, i]
            tgt = t if t >= 0 else 0
            r = unit_range[a]
            ok = (t >= 0 and alive[b, a] and cooldown[b, a] == 0 and can_attack[a] and alive[b, tgt]
                  and dist2[b, a, tgt] <= r * r and party[tgt] != neutral_party)  # fmt: skip
            fired[b, i] = ok
            if not ok:
                continue
            if splash[a] == 0:
                single[tgt] += damage[a]
            else:  # every living unit of the target's party within `splash` cells of the target
                s2 = splash[a] * splash[a]
                for u in range(U):
                    if dist2[b, tgt, u] <= s2 and party[u] == party[tgt] and alive[b, u]:
                        spread[u] += damage[a]
        for u in range(U):
            hp_loss[b, u] += single[u]
        if any_splash:
            for u in range(U):
                hp_loss[b, u] += spread[u]


@numba.njit(cache=True)
def masks(
    alive: np.ndarray,  # [B, U] bool
    pos: np.ndarray,  # [B, U, 2] int64
    width: int,
    move_ok: np.ndarray,  # [cells, 5] bool
    dist2: np.ndarray,  # [B, U, U] float32
    unit_range: np.ndarray,  # [U] float32
    can_attack: np.ndarray,  # [U] bool
    v0: int,
    e0: int,
    n0: int,
    victim_mask: np.ndarray,  # [B, Nv, 6 + Ne] bool, out
    neutral_mask: np.ndarray,  # [B, Nn, 6] bool, out
) -> None:
    """``GridCombatBatch._masks_reference`` in one pass: no-op (dead units only), stop, the 4 moves the cell
    allows (living units), then for victims one attack per enemy alive in range."""
    B = alive.shape[0]
    nv, ne, nn = victim_mask.shape[1], victim_mask.shape[2] - 6, neutral_mask.shape[1]
    for b in range(B):
        for k in range(nv + nn):
            u = v0 + k if k < nv else n0 + k - nv
            row = victim_mask[b, k] if k < nv else neutral_mask[b, k - nv]
            live = alive[b, u]
            cell = pos[b, u, 1] * width + pos[b, u, 0]
            row[0] = not live
            row[1] = live
            for d in range(1, 5):
                row[1 + d] = move_ok[cell, d] and live
            if k < nv:
                r2 = unit_range[u] * unit_range[u]
                for j in range(ne):
                    row[6 + j] = dist2[b, u, e0 + j] <= r2 and alive[b, e0 + j] and live and can_attack[u]


@numba.njit(cache=True)
def move(
    pos: np.ndarray,  # [B, U, 2] int64, updated in place
    move_dir: np.ndarray,  # [B, U] int64, 0 stay, 1-4 a direction
    alive: np.ndarray,  # [B, U] bool
    speed: np.ndarray,  # [U] int64, one-cell sub-steps per step
    blocks: np.ndarray,  # [U] bool, holds its cell
    rank: np.ndarray,  # [B, U] int64, 0 = first to move
    width: int,
    next_cell: np.ndarray,  # [cells, 5] int64
    move_ok: np.ndarray,  # [cells, 5] bool
    cell_xy: np.ndarray,  # [cells, 2] int64
) -> None:
    B, U = alive.shape
    occupied = np.zeros(next_cell.shape[0], dtype=np.bool_)
    cell = np.empty(U, dtype=np.int64)
    target = np.empty(U, dtype=np.int64)
    ok = np.empty(U, dtype=np.bool_)
    contest = np.empty(U, dtype=np.bool_)
    for b in range(B):
        for sub in range(speed.max()):
            occupied[:] = False
            for u in range(U):
                cell[u] = pos[b, u, 1] * width + pos[b, u, 0]
                if alive[b, u] and blocks[u]:
                    occupied[cell[u]] = True
            for u in range(U):  # a move into a free cell (or by a unit that holds none) succeeds ...
                d = move_dir[b, u]
                target[u] = next_cell[cell[u], d]
                ok[u] = d > 0 and alive[b, u] and speed[u] > sub and move_ok[cell[u], d]
                ok[u] = ok[u] and (not occupied[target[u]] or not blocks[u])
            for u in range(U):
                contest[u] = ok[u] and blocks[u]
            for u in range(U):  # ... unless a blocking unit of lower rank moves into the same cell
                if contest[u]:
                    for v in range(U):
                        if contest[v] and target[v] == target[u] and rank[b, v] < rank[b, u]:
                            ok[u] = False
                            break
            for u in range(U):
                if ok[u]:
                    pos[b, u, 0], pos[b, u, 1] = cell_xy[target[u], 0], cell_xy[target[u], 1]


@numba.njit(cache=True)
def pairwise_dist2(pos: np.ndarray, out: np.ndarray) -> None:
    """``out[b, u, v]`` = squared distance of units u and v, float32 (``dx * dx + dy * dy``, dx = x_v - x_u)."""
    B, U = pos.shape[0], pos.shape[1]
    for b in range(B):
        for u in range(U):
            xu, yu = np.float32(pos[b, u, 0]), np.float32(pos[b, u, 1])
            for v in range(U):
                dx, dy = np.float32(pos[b, v, 0]) - xu, np.float32(pos[b, v, 1]) - yu
                out[b, u, v] = dx * dx + dy * dy


@numba.njit(cache=True)
def nearest_path_len(
    cell: np.ndarray, path_len: np.ndarray, v0: int, nv: int, e0: int, ne: int, enemy_alive: np.ndarray, out: np.ndarray
) -> None:
    """``out[b, i]`` = path length from victim i to the nearest enemy alive in ``enemy_alive [B, Ne]`` (0: none)."""
    for b in range(cell.shape[0]):
        for i in range(nv):
            best = 10_000
            for j in range(ne):
                if enemy_alive[b, j]:
                    best = min(best, path_len[cell[b, v0 + i], cell[b, e0 + j]])
            out[b, i] = 0.0 if best >= 10_000 else np.float32(best)
