"""Compiled (numba) kernels for the batched ``highway_M`` engine (``envs.driving.engine``).

Each kernel is the numpy code of ``HighwayEngine`` written as loops over ``[num_envs, vehicles]``
(one pass per world, vehicles and pairs in highway-env's list order), with every float operation
in the same order and precision, so the results are bit-identical to the numpy reference path
(``HighwayEngine(..., backend="numpy")``) and hence to highway-env; ``tests/test_driving_engine.py``
checks both against highway-env and against each other.

What stays in numpy, between the kernels: the transcendental functions ``tan``, ``arctan``,
``arcsin`` and ``power`` with a non-integer exponent. numpy evaluates them with its own SIMD
(SVML) routines on this machine, which round differently from the C library that compiled code
calls (about one result in 100 differs in the last bit), and highway-env goes through numpy.
``sin``, ``cos`` and ``sqrt`` agree between the two (glibc and numpy both round them correctly),
so the kernels call them directly. highway-env's 2-vector ``np.dot`` rounds as a fused
multiply-add where the engine's ``DOT2_MODE`` says so; the kernels then use LLVM's ``fma``
intrinsic, which rounds once (the hardware instruction, or libm's exact software fma).

The kernels compile on first use (several seconds) and are cached on disk beside this file.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

# the constants the kernels share with envs.driving.engine (checked equal there at import)
NUM_LANES = 3
LANE_WIDTH = 4.0
ROAD_LENGTH = 10000.0
LANE_MARGIN = 5.0  # AbstractLane.VEHICLE_LENGTH: lanes extend this far past both ends
HALF_LENGTH, HALF_WIDTH = 2.5, 1.0
MAX_SPEED, MIN_SPEED = 40.0, -40.0
SPEED_LIMIT = 30.0
KP_A = 1 / 0.6
COMFORT_ACC_MAX, DISTANCE_WANTED, TIME_WANTED = 3.0, 10.0, 1.5
ACC_MAX = 6.0
LANE_CHANGE_DELAY, LANE_CHANGE_MIN_ACC_GAIN, LANE_CHANGE_MAX_BRAKING_IMPOSED = 1.0, 0.2, 2.0


@intrinsic
def fma(typingctx, a, b, c):
    """fl(a * b + c), rounded once (LLVM's ``llvm.fma.f64``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        a_, b_, c_ = (context.cast(builder, v, t, types.float64) for v, t in zip(args, signature.args))
        return builder.fma(a_, b_, c_)

    return sig, codegen


@numba.njit(cache=True, inline="always")
def _dot2(a0: float, a1: float, b0: float, b1: float, fused: bool) -> float:
    """``np.dot((a0, a1), (b0, b1))`` as this machine's numpy rounds it (engine._dot2)."""
    if fused:
        return fma(a1, b1, a0 * b0)
    return a0 * b0 + a1 * b1


@numba.njit(cache=True, inline="always")
def _not_zero(x: float) -> float:
    """``utils.not_zero`` (eps 0.01)."""
    if abs(x) > 0.01:
        return x
    return 0.01 if x >= 0 else -0.01


@numba.njit(cache=True, inline="always")
def _neighbours(x: np.ndarray, y: np.ndarray, b: int, ego: int, lane: int, ghost: np.ndarray) -> tuple[int, int]:
    """``Road.neighbour_vehicles(ego, lane)`` in world ``b`` (engine._neighbours): front and rear
    vehicle indices, -1 for None (front: smallest s >= s_ego, later one on ties; rear: largest
    s < s_ego, earlier one on ties); ghost vehicles (``ghost [V]``) are not candidates."""
    V = x.shape[1]
    s = x[b, ego]
    lane_y = lane * LANE_WIDTH
    front, rear = -1, -1
    s_front, s_rear = np.inf, -np.inf
    for v in range(V):
        if v == ego or ghost[v]:
            continue
        sv = x[b, v]
        if not (abs(y[b, v] - lane_y) <= LANE_WIDTH / 2 + 1 and sv >= -LANE_MARGIN and sv < ROAD_LENGTH + LANE_MARGIN):
            continue
        if s <= sv:
            if sv <= s_front:
                s_front, front = sv, v
        elif sv > s_rear:
            s_rear, rear = sv, v
    return front, rear


@numba.njit(cache=True)
def idm_act(
    x: np.ndarray,  # [B, V] float64
    y: np.ndarray,
    speed: np.ndarray,
    cos: np.ndarray,  # [B, V] cos / sin of the current headings
    sin: np.ndarray,
    lane: np.ndarray,  # [B, V] int64
    target_lane: np.ndarray,  # [B, V] int64, updated for the IDM vehicles
    target_speed: np.ndarray,  # [B, V]
    crashed: np.ndarray,  # [B, V] bool
    timer: np.ndarray,  # [B, V], reset to 0 where a lane decision is taken
    power: np.ndarray,  # [B, K, V]: (max(v_e, 0) / |nz(clip(v0_e, 0, 30))|) ** delta_k, from numpy
    num_controlled: int,
    ghost: np.ndarray,  # [V] bool: vehicles the IDM vehicles do not see (ghost_neutrals)
    fused: bool,
    acceleration: np.ndarray,  # [B, V] out
) -> None:
    """``Road.act``'s accelerations and the IDM vehicles' lane decisions for one frame
    (engine._act's acceleration part and engine._idm_act): the controlled vehicles' speed
    controller, then each IDM vehicle in list order (abort rule or MOBIL, then IDM acceleration
    behind the front vehicle of its lane, and of its target lane while changing, clipped)."""
    B, V = x.shape
    c = num_controlled
    gap_scale = 2 * np.sqrt(15.0)  # 2 sqrt(-COMFORT_ACC_MAX * COMFORT_ACC_MIN), as engine.IDM_GAP_SCALE
    for b in range(B):
        for k in range(c):
            acceleration[b, k] = KP_A * (target_speed[b, k] - speed[b, k])
        for kk in range(V - c):
            k = c + kk
            if crashed[b, k]:  # a crashed IDM vehicle skips its whole act
                acceleration[b, k] = 0.0
                continue
            vk = speed[b, k]
            vxk, vyk = vk * cos[b, k], vk * sin[b, k]
            free_k = COMFORT_ACC_MAX * (1 - power[b, kk, k])
            if lane[b, k] != target_lane[b, k]:
                # abort if another vehicle, not in our target lane but heading for it, is ahead by 0 < d < gap
                tgt = target_lane[b, k]
                for v in range(V):
                    if v == k or ghost[v] or lane[b, v] == tgt or target_lane[b, v] != tgt:
                        continue
                    d = x[b, v] - x[b, k]
                    dv = _dot2(vxk - speed[b, v] * cos[b, v], vyk - speed[b, v] * sin[b, v], cos[b, k], sin[b, k], fused)
                    gap = DISTANCE_WANTED + vk * TIME_WANTED + vk * dv / gap_scale
                    if 0 < d and d < gap:
                        target_lane[b, k] = lane[b, k]
                        break
            elif LANE_CHANGE_DELAY < timer[b, k]:  # utils.do_every
                timer[b, k] = 0
                target_lane[b, k] = _mobil(x, y, speed, cos, sin, lane, target_lane, power, b, k, kk, free_k, ghost, fused)
            # the IDM acceleration behind the front vehicle of the current lane, then of the target lane
            acc = _acc_self(x, speed, cos, sin, b, k, _neighbours(x, y, b, k, lane[b, k], ghost)[0], free_k, fused)
            if lane[b, k] != target_lane[b, k]:
                front = _neighbours(x, y, b, k, target_lane[b, k], ghost)[0]
                acc = min(acc, _acc_self(x, speed, cos, sin, b, k, front, free_k, fused))
            acceleration[b, k] = min(max(acc, -ACC_MAX), ACC_MAX)


@numba.njit(cache=True, inline="always")
def _acc_self(
    x: np.ndarray, speed: np.ndarray, cos: np.ndarray, sin: np.ndarray, b: int, k: int, front: int, free_k: float, fused: bool
) -> float:
    """IDM vehicle k's acceleration behind ``front`` (-1: free road), as engine._idm_terms computes it."""
    if front < 0:
        return free_k
    vk = speed[b, k]
    dv = _dot2(
        vk * cos[b, k] - speed[b, front] * cos[b, front],
        vk * sin[b, k] - speed[b, front] * sin[b, front],
        cos[b, k],
        sin[b, k],
        fused,
    )
    gap = DISTANCE_WANTED + vk * TIME_WANTED + vk * dv / (2 * np.sqrt(15.0))
    r = gap / _not_zero(x[b, front] - x[b, k])
    return free_k - COMFORT_ACC_MAX * (r * r)


@numba.njit(cache=True, inline="always")
def _mobil(
    x: np.ndarray,
    y: np.ndarray,
    speed: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    lane: np.ndarray,
    target_lane: np.ndarray,
    power: np.ndarray,
    b: int,
    k: int,
    kk: int,
    free_k: float,
    ghost: np.ndarray,
    fused: bool,
) -> int:
    """``change_lane_policy``'s decision (engine._mobil): each side lane, id - 1 then id + 1, that
    exists, is reachable, with |speed| >= 1 and accepted by MOBIL becomes the target (the right
    one wins if both pass)."""
    own = lane[b, k]
    old_front = _neighbours(x, y, b, k, own, ghost)[0]
    self_a = _acc_self(x, speed, cos, sin, b, k, old_front, free_k, fused)
    result = target_lane[b, k]
    for side in range(2):
        cand = own - 1 if side == 0 else own + 1
        if cand < 0 or cand >= NUM_LANES:
            continue
        if not abs(speed[b, k]) >= 1:
            continue
        xk = x[b, k]
        if not (abs(y[b, k] - cand * LANE_WIDTH) <= 2 * LANE_WIDTH and xk >= 0 and xk < ROAD_LENGTH + LANE_MARGIN):
            continue  # AbstractLane.is_reachable_from
        new_front, new_rear = _neighbours(x, y, b, k, cand, ghost)
        # unsafe for the new follower if it would brake harder than 2 m/s^2 behind us (k's constants)
        if new_rear >= 0:
            e = new_rear
            ve = speed[b, e]
            dv = _dot2(
                ve * cos[b, e] - speed[b, k] * cos[b, k], ve * sin[b, e] - speed[b, k] * sin[b, k], cos[b, e], sin[b, e], fused
            )
            gap = DISTANCE_WANTED + ve * TIME_WANTED + ve * dv / (2 * np.sqrt(15.0))
            free = COMFORT_ACC_MAX * (1 - power[b, kk, e])
            r = gap / _not_zero(x[b, k] - x[b, e])
            if free - COMFORT_ACC_MAX * (r * r) < -LANE_CHANGE_MAX_BRAKING_IMPOSED:
                continue
        gain = _acc_self(x, speed, cos, sin, b, k, new_front, free_k, fused) - self_a  # + POLITENESS (0) x followers
        if gain < LANE_CHANGE_MIN_ACC_GAIN:
            continue
        result = cand
    return result


@numba.njit(cache=True)
def move_collide(
    x: np.ndarray,  # [B, V] float64, updated
    y: np.ndarray,
    heading: np.ndarray,
    speed: np.ndarray,
    cos: np.ndarray,  # [B, V] out: cos / sin of the new headings
    sin: np.ndarray,
    lane: np.ndarray,  # [B, V] int64 out
    crashed: np.ndarray,  # [B, V] bool, updated
    has_impact: np.ndarray,  # [B, V] bool, updated
    impact: np.ndarray,  # [B, V, 2], updated
    timer: np.ndarray,  # [B, V], the IDM vehicles' advance by dt
    beta: np.ndarray,  # [B, V]: arctan(tan(steering) / 2) of the clipped steering, from numpy
    acceleration: np.ndarray,  # [B, V], before clip_actions
    pairs: np.ndarray,  # [B, V, V] bool, pairs i < j whose test fired are set
    num_controlled: int,
    ghost: np.ndarray,  # [V] bool: vehicles that collide with nothing (ghost_neutrals)
    dt: float,
    fused: bool,
) -> None:
    """``Road.step(dt)``: ``Vehicle.step`` for every vehicle (engine._move), then the collision loop
    over pairs i < j (engine._collide, every pair tested exactly: asymmetric pre-check, separating
    axes with the one-frame-ahead sweep, impacts with the last pair winning)."""
    B, V = x.shape
    pa = np.empty((4, 2))
    pb = np.empty((4, 2))
    diag = math.sqrt(5.0**2 + 2.0**2)
    for b in range(B):
        # ---------------------------------------------------------------- Vehicle.step
        for k in range(V):
            if k >= num_controlled:
                timer[b, k] += dt
            v = speed[b, k]
            acc = acceleration[b, k]
            if crashed[b, k]:
                acc = -1.0 * v
            if v > MAX_SPEED:
                acc = min(acc, 1.0 * (MAX_SPEED - v))
            elif v < MIN_SPEED:
                acc = max(acc, 1.0 * (MIN_SPEED - v))
            h = heading[b, k]
            bt = beta[b, k]
            nx_ = x[b, k] + v * math.cos(h + bt) * dt
            ny_ = y[b, k] + v * math.sin(h + bt) * dt
            if has_impact[b, k]:
                nx_ = nx_ + impact[b, k, 0]
                ny_ = ny_ + impact[b, k, 1]
                crashed[b, k] = True
                has_impact[b, k] = False
                impact[b, k, 0] = 0.0
                impact[b, k, 1] = 0.0
            x[b, k], y[b, k] = nx_, ny_
            h = h + v * math.sin(bt) / HALF_LENGTH * dt
            heading[b, k] = h
            cos[b, k], sin[b, k] = math.cos(h), math.sin(h)
            speed[b, k] = v + acc * dt
            # get_closest_lane_index: argmin over lanes (first on ties) of |r| + max(s - L, 0) + max(-s, 0) + |wrap(h)|
            angle = abs(np.remainder(h - 0.0 + np.pi, 2 * np.pi) - np.pi)
            best, best_d = 0, np.inf
            for i in range(NUM_LANES):
                d = abs(ny_ - i * LANE_WIDTH) + max(nx_ - ROAD_LENGTH, 0.0) + max(0 - nx_, 0.0) + angle
                if d < best_d:
                    best, best_d = i, d
            lane[b, k] = best
        # ---------------------------------------------------------------- the collision loop
        for i in range(V):
            for j in range(i + 1, V):
                if ghost[i] or ghost[j]:
                    continue
                dx, dy = x[b, j] - x[b, i], y[b, j] - y[b, i]
                if math.sqrt(_dot2(dx, dy, dx, dy, fused)) > (diag + diag) / 2 + speed[b, i] * dt:
                    continue
                intersecting, will, tx, ty = _separating_axes(x, y, speed, cos, sin, b, i, j, dt, fused, pa, pb)
                if not (intersecting or will):
                    continue
                pairs[b, i, j] = True
                if will:
                    impact[b, i, 0], impact[b, i, 1] = tx / 2, ty / 2
                    impact[b, j, 0], impact[b, j, 1] = -tx / 2, -ty / 2
                    has_impact[b, i] = has_impact[b, j] = True
                if intersecting:
                    crashed[b, i] = crashed[b, j] = True


@numba.njit(cache=True, inline="always")
def _corners(x: np.ndarray, y: np.ndarray, cos: np.ndarray, sin: np.ndarray, b: int, k: int, out: np.ndarray) -> None:
    """``RoadObject.polygon``'s 4 corners of vehicle k (engine._corners): (-,-), (-,+), (+,+), (+,-)."""
    c, s = cos[b, k], sin[b, k]
    for n in range(4):
        px = HALF_LENGTH if n >= 2 else -HALF_LENGTH
        py = HALF_WIDTH if n == 1 or n == 2 else -HALF_WIDTH
        out[n, 0] = c * px + (-s) * py + x[b, k]
        out[n, 1] = s * px + c * py + y[b, k]


@numba.njit(cache=True)
def _separating_axes(
    x: np.ndarray,
    y: np.ndarray,
    speed: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    b: int,
    ia: int,
    ib: int,
    dt: float,
    fused: bool,
    pa: np.ndarray,
    pb: np.ndarray,
) -> tuple[bool, bool, float, float]:
    """``utils.are_polygons_intersecting`` for vehicles a = ia, b = ib with the displacements
    ``velocity * dt`` (engine._separating_axes, exact): (intersecting, will_intersect, translation)."""
    _corners(x, y, cos, sin, b, ia, pa)
    _corners(x, y, cos, sin, b, ib, pb)
    ddx = (speed[b, ia] * cos[b, ia]) * dt - (speed[b, ib] * cos[b, ib]) * dt
    ddy = (speed[b, ia] * sin[b, ia]) * dt - (speed[b, ib] * sin[b, ib]) * dt
    intersecting, will = True, True
    min_d, bx, by = np.inf, 0.0, 0.0
    for e in range(8):
        poly = pa if e < 4 else pb
        n0 = e % 4
        n1 = (n0 + 1) % 4
        nx = -poly[n1, 1] + poly[n0, 1]
        ny = poly[n1, 0] - poly[n0, 0]
        norm = math.sqrt(_dot2(nx, ny, nx, ny, fused))
        nx, ny = nx / norm, ny / norm
        min_a, max_a, min_b, max_b = np.inf, -np.inf, np.inf, -np.inf
        for m in range(4):
            p = _dot2(pa[m, 0], pa[m, 1], nx, ny, fused)
            min_a, max_a = min(min_a, p), max(max_a, p)
            p = _dot2(pb[m, 0], pb[m, 1], nx, ny, fused)
            min_b, max_b = min(min_b, p), max(max_b, p)
        dist_now = min_b - max_a if min_a < min_b else min_a - max_b
        if dist_now > 0:
            intersecting = False
        q = _dot2(nx, ny, ddx, ddy, fused)
        if q < 0:
            min_a = min_a + q
        else:
            max_a = max_a + q
        dist_next = min_b - max_a if min_a < min_b else min_a - max_b
        if dist_next > 0:
            will = False
        if not intersecting and not will:
            return False, False, 0.0, 0.0
        if abs(dist_next) < min_d:  # the axis of least |distance| (first on ties)
            min_d, bx, by = abs(dist_next), nx, ny
    if not will:
        return intersecting, False, 0.0, 0.0
    ca0 = (((pa[0, 0] + pa[1, 0]) + pa[2, 0]) + pa[3, 0]) / 4
    ca1 = (((pa[0, 1] + pa[1, 1]) + pa[2, 1]) + pa[3, 1]) / 4
    cb0 = (((pb[0, 0] + pb[1, 0]) + pb[2, 0]) + pb[3, 0]) / 4
    cb1 = (((pb[0, 1] + pb[1, 1]) + pb[2, 1]) + pb[3, 1]) / 4
    flip = 1.0 if _dot2(ca0 - cb0, ca1 - cb1, bx, by, fused) > 0 else -1.0
    return intersecting, True, min_d * (flip * bx), min_d * (flip * by)


@numba.njit(cache=True, inline="always")
def _map_row(row: np.ndarray, range_col: np.ndarray, range_lo: np.ndarray, range_hi: np.ndarray) -> None:
    """``KinematicObservation.normalize_obs`` on one row: utils.lmap to [-1, 1], clipped."""
    for n in range(range_col.shape[0]):
        c, lo, hi = range_col[n], range_lo[n], range_hi[n]
        row[c] = min(max(-1 + (row[c] - lo) * 2 / (hi - lo), -1.0), 1.0)


@numba.njit(cache=True)
def observe(
    x: np.ndarray,  # [B, V] float64
    y: np.ndarray,
    heading: np.ndarray,
    speed: np.ndarray,
    party: np.ndarray,  # [V] int64
    num_observers: int,  # vehicles 0 .. num_observers - 1 observe
    progress: np.ndarray,  # [B, V] float64
    time_left: np.ndarray,  # [B] float64
    perception: float,
    num_rows: int,  # the observed vehicles, ego row included
    num_parties: int,
    range_col: np.ndarray,  # [R] int64: the normalised feature columns, with their ranges
    range_lo: np.ndarray,  # [R] float64
    range_hi: np.ndarray,  # [R] float64
    hide: np.ndarray,  # [num_observers, V] bool: vehicles left out of that observer's view (victim_view="unseen")
    out: np.ndarray,  # [B, num_observers, obs_dim] float32, written in full
    rows_out: np.ndarray,  # [B, num_observers, num_rows - 1] int64 out: the vehicle in each row, -1 for none
) -> None:
    """``_MultiParty.observe`` for every observer of every world (batch._EngineGroup._observe_numpy,
    bit for bit): the ego row ``presence, x, y, vx, vy``, then the nearest vehicles within the
    perception distance in stable order of |x distance| (relative features), normalised and
    clipped, cast to float32; then their parties' one-hots, the observer's progress and the time left.
    A hidden vehicle is skipped as if it were not on the road."""
    B, V = x.shape
    F = 5
    feats = np.empty((V, F))
    row = np.empty(F)
    seen = np.empty(V, np.bool_)
    taken = np.empty(V, np.bool_)
    absdx = np.empty(V)
    party_base = num_rows * F
    extra_base = party_base + (num_rows - 1) * num_parties
    for b in range(B):
        for v in range(V):
            h, s = heading[b, v], speed[b, v]
            feats[v, 0], feats[v, 1], feats[v, 2] = 1.0, x[b, v], y[b, v]
            feats[v, 3], feats[v, 4] = s * math.cos(h), s * math.sin(h)
        for o in range(num_observers):
            dst = out[b, o]
            dst[:] = 0
            for f in range(F):
                row[f] = feats[o, f]
            _map_row(row, range_col, range_lo, range_hi)
            for f in range(F):
                dst[f] = np.float32(row[f])
            for v in range(V):
                dx, dy = x[b, v] - x[b, o], y[b, v] - y[b, o]
                seen[v] = v != o and not hide[o, v] and math.sqrt(dx * dx + dy * dy) < perception
                absdx[v] = abs(dx)
                taken[v] = False
            for r in range(num_rows - 1):
                rows_out[b, o, r] = -1
            for r in range(min(num_rows - 1, V)):
                best = -1
                for v in range(V):  # the next in a stable sort by |dx|: the lowest index on ties
                    if seen[v] and not taken[v] and (best < 0 or absdx[v] < absdx[best]):
                        best = v
                if best < 0:
                    break
                taken[best] = True
                rows_out[b, o, r] = best
                row[0] = 1.0
                for f in range(1, F):
                    row[f] = feats[best, f] - feats[o, f]
                _map_row(row, range_col, range_lo, range_hi)
                for f in range(F):
                    dst[(1 + r) * F + f] = np.float32(row[f])
                dst[party_base + r * num_parties + party[best]] = 1.0
            dst[extra_base] = np.float32(progress[b, o])
            dst[extra_base + 1] = np.float32(time_left[b])


# ---------------------------------------------------------------------------------------------
# Seeded resets: numpy's default_rng(seed) (SeedSequence -> PCG64 -> Generator) and the handful
# of Generator methods highway_M's _create_vehicles calls, bit for bit (numpy's C algorithms:
# bit_generator.pyx SeedSequence, pcg64.h XSL-RR 128/64, distributions.c random_interval,
# buffered_bounded_lemire_uint32, random_uniform, next_double; pcg64_next32's 32-bit buffer).
# tests/test_driving_engine.py compares the draws with numpy's over many seeds.
_U32 = np.uint64(0xFFFFFFFF)
_S16, _S32 = np.uint64(16), np.uint64(32)
_INIT_A, _MULT_A = np.uint64(0x43B0D7E5), np.uint64(0x931E8875)
_INIT_B, _MULT_B = np.uint64(0x8B51F9DD), np.uint64(0x58F38DED)
_MIX_L, _MIX_R = np.uint64(0xCA01F9DD), np.uint64(0x4973F715)
_PCG_MULT_HI, _PCG_MULT_LO = np.uint64(2549297995355413924), np.uint64(4865540595714422341)


@numba.njit(cache=True, inline="always")
def _hashmix(value: np.uint64, hash_const: np.uint64) -> tuple[np.uint64, np.uint64]:
    value = (value ^ hash_const) & _U32
    hash_const = (hash_const * _MULT_A) & _U32
    value = (value * hash_const) & _U32
    return value ^ (value >> _S16), hash_const


@numba.njit(cache=True, inline="always")
def _mix(x: np.uint64, y: np.uint64) -> np.uint64:
    r = ((_MIX_L * x) - (_MIX_R * y)) & _U32
    return r ^ (r >> _S16)


@numba.njit(cache=True, inline="always")
def _mul128(ah: np.uint64, al: np.uint64, bh: np.uint64, bl: np.uint64) -> tuple[np.uint64, np.uint64]:
    """(ah:al) * (bh:bl) mod 2**128."""
    a0, a1, b0, b1 = al & _U32, al >> _S32, bl & _U32, bl >> _S32
    p0, p1, p2, p3 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p0 >> _S32) + (p1 & _U32) + (p2 & _U32)
    lo = (p0 & _U32) | (mid << _S32)
    hi = p3 + (p1 >> _S32) + (p2 >> _S32) + (mid >> _S32)
    return hi + ah * bl + al * bh, lo


@numba.njit(cache=True, inline="always")
def _add128(ah: np.uint64, al: np.uint64, bh: np.uint64, bl: np.uint64) -> tuple[np.uint64, np.uint64]:
    lo = al + bl
    return ah + bh + (np.uint64(1) if lo < al else np.uint64(0)), lo


@numba.njit(cache=True)
def _seed_sequence_words(entropy: np.ndarray, n_entropy: int, out: np.ndarray) -> None:
    """``SeedSequence(entropy words).generate_state(len(out), uint32)`` (pool size 4): ``entropy``'s
    first ``n_entropy`` 32-bit words mixed into the pool, then ``out`` drawn from it."""
    pool = np.zeros(4, np.uint64)
    h = _INIT_A
    for i in range(4):
        pool[i], h = _hashmix(entropy[i] if i < n_entropy else np.uint64(0), h)
    for i_src in range(4):
        for i_dst in range(4):
            if i_src != i_dst:
                v, h = _hashmix(pool[i_src], h)
                pool[i_dst] = _mix(pool[i_dst], v)
    for i_src in range(4, n_entropy):  # entropy beyond the pool
        for i_dst in range(4):
            v, h = _hashmix(entropy[i_src], h)
            pool[i_dst] = _mix(pool[i_dst], v)
    h = _INIT_B
    for i in range(out.shape[0]):
        v = (pool[i % 4] ^ h) & _U32
        h = (h * _MULT_B) & _U32
        v = (v * h) & _U32
        out[i] = v ^ (v >> _S16)


@numba.njit(cache=True)
def episode_seeds(base: np.ndarray, worlds: np.ndarray, episodes: np.ndarray, out: np.ndarray) -> None:
    """``SeedSequence([seed, world, episode]).generate_state(1)[0]`` per row: ``base`` the seed's
    32-bit words, ``worlds`` and ``episodes`` each below 2**32 (one word)."""
    n_base = base.shape[0]
    entropy = np.zeros(n_base + 2, np.uint64)
    entropy[:n_base] = base
    word = np.zeros(1, np.uint64)
    for r in range(out.shape[0]):
        entropy[n_base], entropy[n_base + 1] = np.uint64(worlds[r]), np.uint64(episodes[r])
        _seed_sequence_words(entropy, n_base + 2, word)
        out[r] = word[0]


@numba.njit(cache=True)
def pcg64_from_seed(seed: np.uint64, state: np.ndarray) -> None:
    """``np.random.default_rng(seed)``'s PCG64 state for an integer ``0 <= seed < 2**64``:
    ``state`` (uint64 [6]) = state hi, lo, increment hi, lo, has_uint32, uinteger."""
    # SeedSequence(seed): the entropy as little-endian 32-bit words
    entropy = np.zeros(2, np.uint64)
    entropy[0], entropy[1] = seed & _U32, seed >> _S32
    words = np.zeros(8, np.uint64)
    _seed_sequence_words(entropy, 1 if seed <= _U32 else 2, words)  # generate_state(4, uint64) as 8 words
    s_hi, s_lo = words[0] | (words[1] << _S32), words[2] | (words[3] << _S32)
    i_hi, i_lo = words[4] | (words[5] << _S32), words[6] | (words[7] << _S32)
    # pcg_setseq_128_srandom_r: inc = (initseq << 1) | 1; step; state += initstate; step
    inc_hi, inc_lo = (i_hi << np.uint64(1)) | (i_lo >> np.uint64(63)), (i_lo << np.uint64(1)) | np.uint64(1)
    st_hi, st_lo = _add128(np.uint64(0), np.uint64(0), inc_hi, inc_lo)  # 0 * mult + inc
    st_hi, st_lo = _add128(st_hi, st_lo, s_hi, s_lo)
    m_hi, m_lo = _mul128(st_hi, st_lo, _PCG_MULT_HI, _PCG_MULT_LO)
    st_hi, st_lo = _add128(m_hi, m_lo, inc_hi, inc_lo)
    state[0], state[1], state[2], state[3] = st_hi, st_lo, inc_hi, inc_lo
    state[4], state[5] = 0, 0


@numba.njit(cache=True, inline="always")
def _next64(state: np.ndarray) -> np.uint64:
    """pcg64_next64: step the 128-bit LCG, then the XSL-RR output of the new state."""
    m_hi, m_lo = _mul128(state[0], state[1], _PCG_MULT_HI, _PCG_MULT_LO)
    hi, lo = _add128(m_hi, m_lo, state[2], state[3])
    state[0], state[1] = hi, lo
    value, rot = hi ^ lo, hi >> np.uint64(58)
    return (value >> rot) | (value << ((np.uint64(64) - rot) & np.uint64(63)))


@numba.njit(cache=True, inline="always")
def _next32(state: np.ndarray) -> np.uint64:
    """pcg64_next32: the low half of a fresh 64-bit draw, the high half kept for the next call."""
    if state[4]:
        state[4] = 0
        return state[5]
    nxt = _next64(state)
    state[4], state[5] = 1, nxt >> _S32
    return nxt & _U32


@numba.njit(cache=True, inline="always")
def _uniform(state: np.ndarray, low: float, high: float) -> float:
    """Generator.uniform(low, high): low + (high - low) * next_double."""
    return low + (high - low) * (np.float64(_next64(state) >> np.uint64(11)) * (1.0 / 9007199254740992.0))


@numba.njit(cache=True, inline="always")
def _interval(state: np.ndarray, mx: int) -> int:
    """random_interval(max) for max < 2**32 (Generator.shuffle): masked rejection sampling."""
    if mx == 0:
        return np.int64(0)
    m = np.uint64(mx)
    mask = m
    for s in (1, 2, 4, 8, 16, 32):
        mask |= mask >> np.uint64(s)
    while True:
        v = _next32(state) & mask
        if v <= m:
            return np.int64(v)


@numba.njit(cache=True, inline="always")
def _integers(state: np.ndarray, high: int) -> int:
    """Generator.integers(0, high) for 2 <= high < 2**32: buffered_bounded_lemire_uint32."""
    rng_excl = np.uint64(high)
    rng = rng_excl - np.uint64(1)
    m = _next32(state) * rng_excl
    leftover = m & _U32
    if leftover < rng_excl:
        threshold = (_U32 - rng) % rng_excl
        while leftover < threshold:
            m = _next32(state) * rng_excl
            leftover = m & _U32
    return np.int64(m >> _S32)


@numba.njit(cache=True, inline="always")
def _permutation3(state: np.ndarray, out: np.ndarray) -> None:
    """Generator.permutation(3): arange(3) shuffled (Fisher-Yates from the end, random_interval)."""
    out[0], out[1], out[2] = 0, 1, 2
    for i in range(2, 0, -1):
        j = _interval(state, i)
        out[i], out[j] = out[j], out[i]


@numba.njit(cache=True)
def highway_reset_draws(
    seeds: np.ndarray,  # [n] uint64
    num_victims: int,
    num_neutrals: int,
    num_others: int,
    traffic_neutrals: bool,
    x0: float,
    neutral_ahead: float,
    neutral_spacing: float,
    delta_low: float,
    delta_high: float,
    xs: np.ndarray,  # [n, V] out
    lanes: np.ndarray,  # [n, V] int64 out
    speeds: np.ndarray,  # [n, V] out
    deltas: np.ndarray,  # [n, V - controlled] out: the IDM vehicles' DELTA
) -> None:
    """What ``MultiPartyHighway._create_vehicles`` draws from ``default_rng(seed)``, in its order
    (engine.HighwayEngine._reset_numpy): victim lanes and offsets, neutral lanes, offsets and
    speeds, the others' lanes, offsets, speeds and DELTA, then any traffic neutrals' DELTA."""
    state = np.zeros(6, np.uint64)
    perm = np.zeros(3, np.int64)
    nv, nn = num_victims, num_neutrals
    o0 = nn if traffic_neutrals else 0  # the others' first column in deltas
    for r in range(seeds.shape[0]):
        pcg64_from_seed(seeds[r], state)
        _permutation3(state, perm)
        for i in range(nv):
            lanes[r, i] = perm[i]
        for i in range(nv):
            xs[r, i] = x0 + 12.0 * i + _uniform(state, -2.0, 2.0)
            speeds[r, i] = 25.0
        _permutation3(state, perm)
        for i in range(nn):
            xs[r, nv + i] = x0 + neutral_ahead + neutral_spacing * i + _uniform(state, -3.0, 3.0)
            lanes[r, nv + i] = perm[i]
            speeds[r, nv + i] = 25.0 if _integers(state, 2) else 20.0
        for i in range(num_others):
            k = nv + nn + i
            lanes[r, k] = _integers(state, 3)
            xs[r, k] = x0 - 25 - 25 * i + _uniform(state, -3.0, 3.0)
            speeds[r, k] = _uniform(state, 23.0, 27.0)
            deltas[r, o0 + i] = _uniform(state, delta_low, delta_high)
        for i in range(o0):
            deltas[r, i] = _uniform(state, delta_low, delta_high)
