"""A batched engine for ``highway_M``: N worlds as numpy arrays, highway-env 1.12's physics.

``HighwayEngine(num_envs, num_neutrals)`` holds ``num_envs`` worlds of the ``highway_M`` scenario
(``envs.driving.world.MultiPartyHighway``) as arrays ``[num_envs, num_vehicles]``, vehicles in
highway-env's list order: the 3 victims, the neutral vehicles, the 2 other (IDM) vehicles. One
``step`` applies one meta-action per victim and per neutral vehicle and simulates one policy
period (5 frames of 0.2 s) for every world at once. It reproduces, in highway-env's order and
with its float64 operand order:

- the straight 3-lane road (``RoadNetwork.straight_road_network(3)``) and its closest-lane rule;
- ``MDPVehicle`` meta-actions (target speeds 10..30, lane changes) and the speed and steering
  controllers, recomputed every frame (victims and neutral vehicles);
- ``IDMVehicle`` with MOBIL lane changes, its randomised ``DELTA``, lane-change timer and abort
  rule, acting after the controlled vehicles and in list order (other traffic);
- ``Vehicle.step``'s kinematic bicycle model, action clipping and crashed-vehicle braking;
- ``RoadObject.handle_collisions`` for every pair i < j: the asymmetric spherical pre-check, the
  separating-axis test with its one-frame-ahead sweep, the impact (last pair in loop order wins)
  and ``crashed``; every pair that fired is recorded (who hit whom).

Start states come either from highway-env worlds (``load_worlds``: the same positions, speeds,
headings, lanes, targets, timers and IDM exponents) or from the engine's own seeded ``reset``,
which draws exactly what ``MultiPartyHighway.reset(seed=...)`` draws, so both give the same world.

``backend="numba"`` (the default) runs each frame and the seeded reset through the compiled
loops of ``envs.driving.kernels`` (bit for bit this module's numpy code, which stays as the
``backend="numpy"`` reference); numpy's SIMD ``tan``, ``arctan``, ``arcsin`` and ``power`` are
still called from here, between the kernels. ``neutral_traffic=True``: the neutral vehicles are
IDM traffic like the others (``MultiPartyHighway(neutral_traffic=True)``), their actions ignored.
``ghost_neutrals=True`` (``MultiPartyHighway(ghost_neutrals=True)``): no pair with a neutral vehicle is tested for
a collision, and the IDM vehicles' front / rear searches and lane-change abort rule skip the neutral vehicles.

Not covered: the continuous action type (plain ``Vehicle``s; ``DrivingBatch`` keeps highway-env
for it) and roads longer than the 15 s episode needs (``follow_road`` at x > 9997.5 m is not run).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from highway_env.road.lane import AbstractLane
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle

from envs.driving import kernels
from envs.driving.world import (
    HIGHWAY_META_ACTIONS,
    NEUTRAL,
    NEUTRAL_AHEAD_M,
    NEUTRAL_SPACING_M,
    OTHER,
    PARTIES,
    SPECS,
    VICTIM,
    DrivingSpec,
    HighwayTraffic,
    MultiPartyHighway,
    check_flag,
    driving_spec,
    vehicle_color,
)

# ------------------------------------------------------------------ constants, read from highway-env's classes
NUM_LANES = 3
LANE_WIDTH = float(AbstractLane.DEFAULT_WIDTH)
LANE_Y = np.arange(NUM_LANES) * LANE_WIDTH  # lane i runs along y = 4 i (lane 0 leftmost)
ROAD_LENGTH = 10000.0
SPEED_LIMIT = 30.0
VEHICLE_LENGTH_MARGIN = float(AbstractLane.VEHICLE_LENGTH)  # lanes extend 5 m past both ends for on_lane / reachability
HALF_LENGTH, HALF_WIDTH = Vehicle.LENGTH / 2, Vehicle.WIDTH / 2
DIAGONAL = float(np.sqrt(Vehicle.LENGTH**2 + Vehicle.WIDTH**2))
MAX_SPEED, MIN_SPEED = Vehicle.MAX_SPEED, Vehicle.MIN_SPEED
KP_A, KP_HEADING, KP_LATERAL = ControlledVehicle.KP_A, ControlledVehicle.KP_HEADING, ControlledVehicle.KP_LATERAL
MAX_STEERING = ControlledVehicle.MAX_STEERING_ANGLE
IDM = HighwayTraffic
IDM_GAP_SCALE = 2 * np.sqrt(-IDM.COMFORT_ACC_MAX * IDM.COMFORT_ACC_MIN)  # desired_gap's 2 sqrt(a b)
if IDM.POLITENESS != 0.0:  # the followers' MOBIL terms are multiplied by it and skipped here
    raise NotImplementedError("HighwayEngine assumes MOBIL politeness 0 (highway-env's default)")
LEFT, IDLE, RIGHT, FASTER, SLOWER = (
    HIGHWAY_META_ACTIONS.index(a) for a in ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")
)
# corners of a vehicle in its own frame, in RoadObject.polygon's order
CORNERS = np.array([[-1, -1], [-1, 1], [1, 1], [1, -1]], float) * [Vehicle.LENGTH / 2, Vehicle.WIDTH / 2]

# the compiled kernels carry these as literals: they must be highway-env's
_KERNEL_CONSTANTS = {
    "NUM_LANES": NUM_LANES,
    "LANE_WIDTH": LANE_WIDTH,
    "ROAD_LENGTH": ROAD_LENGTH,
    "LANE_MARGIN": VEHICLE_LENGTH_MARGIN,
    "HALF_LENGTH": HALF_LENGTH,
    "HALF_WIDTH": HALF_WIDTH,
    "MAX_SPEED": MAX_SPEED,
    "MIN_SPEED": MIN_SPEED,
    "SPEED_LIMIT": SPEED_LIMIT,
    "KP_A": KP_A,
    "COMFORT_ACC_MAX": IDM.COMFORT_ACC_MAX,
    "DISTANCE_WANTED": IDM.DISTANCE_WANTED,
    "TIME_WANTED": IDM.TIME_WANTED,
    "ACC_MAX": IDM.ACC_MAX,
    "LANE_CHANGE_DELAY": IDM.LANE_CHANGE_DELAY,
    "LANE_CHANGE_MIN_ACC_GAIN": IDM.LANE_CHANGE_MIN_ACC_GAIN,
    "LANE_CHANGE_MAX_BRAKING_IMPOSED": IDM.LANE_CHANGE_MAX_BRAKING_IMPOSED,
}
_mismatched = [k for k, v in _KERNEL_CONSTANTS.items() if getattr(kernels, k) != v]
if _mismatched or IDM_GAP_SCALE != 2 * np.sqrt(15.0) or DIAGONAL != np.sqrt(5.0**2 + 2.0**2):
    raise RuntimeError(f"envs.driving.kernels' constants differ from highway-env's: {_mismatched or 'IDM gap / diagonal'}")
BACKENDS: tuple[str, ...] = ("numba", "numpy")  # compiled kernels (default) or the numpy reference


_SPLITTER = 134217729.0  # 2**27 + 1, Veltkamp's splitting constant for float64


def _two_sum(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Knuth's TwoSum: s = fl(a + b) and the exact rounding error, s + err == a + b."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _fma(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """fl(a * b + c) with a single rounding, as a fused multiply-add computes it, in plain numpy:
    Dekker's exact product, then Boldo and Melquiond's correctly rounded sum (round-to-odd on the
    low part). Exact for this engine's magnitudes (no overflow, no underflow)."""
    p = a * b
    t = _SPLITTER * a
    ah = t - (t - a)
    al = a - ah
    t = _SPLITTER * b
    bh = t - (t - b)
    bl = b - bh
    e = ((ah * bh - p) + ah * bl + al * bh) + al * bl  # a * b == p + e exactly
    th, tl = _two_sum(c, p)
    v, verr = _two_sum(tl, e)
    # round v to odd: if inexact and its last mantissa bit is even, take the neighbour toward the error
    even = (v.view(np.int64) & 1) == 0 if isinstance(v, np.ndarray) else (np.float64(v).view(np.int64) & 1) == 0
    v = np.where((verr != 0) & even, np.nextafter(v, v + verr), v)
    return th + v


def _detect_dot2() -> str:
    """How ``np.dot`` sums a 2-vector product on this machine: OpenBLAS's FMA kernels compute
    fma(a1, b1, a0 * b0); other builds a0 * b0 + a1 * b1. highway-env's dot products (IDM gaps,
    collision tests) are matched to the last bit only if the engine does the same."""
    rng = np.random.default_rng(12345)
    a, b = rng.normal(size=(64, 2)) * 37.0, rng.normal(size=(64, 2))
    got = np.array([np.dot(x, y) for x, y in zip(a, b)])
    if (got == _fma(a[:, 1], b[:, 1], a[:, 0] * b[:, 0])).all():
        return "fma"
    if (got == a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]).all():
        return "plain"
    return "unknown"  # neither: the engine sums plainly and may differ from highway-env in the last bits


DOT2_MODE = _detect_dot2()


def _dot2(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """``np.dot((a0, a1), (b0, b1))`` elementwise, rounded as this machine's ``np.dot`` rounds it."""
    if DOT2_MODE == "fma":
        return _fma(a1, b1, a0 * b0)
    return a0 * b0 + a1 * b1


def _min4(a: np.ndarray) -> np.ndarray:
    """``a.min(-1)`` for a last axis of 4 (numpy's reduction over a tiny inner axis is ~20x slower)."""
    return np.minimum(np.minimum(a[..., 0], a[..., 1]), np.minimum(a[..., 2], a[..., 3]))


def _max4(a: np.ndarray) -> np.ndarray:
    """``a.max(-1)`` for a last axis of 4."""
    return np.maximum(np.maximum(a[..., 0], a[..., 1]), np.maximum(a[..., 2], a[..., 3]))


def _dot2_plain(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """a0 b0 + a1 b1 with plain rounding: within a few ulps of ``_dot2``, for decisions with a margin."""
    return a0 * b0 + a1 * b1


# plain and exact rounding differ by ~1e-12 m at these coordinates (< 1e4 m); a decision further
# than this from its threshold is the same under both
ROUNDING_MARGIN = 1e-9


def _not_zero(x: np.ndarray, eps: float = 1e-2) -> np.ndarray:
    """``utils.not_zero`` elementwise."""
    return np.where(np.abs(x) > eps, x, np.where(x >= 0, eps, -eps))


def _wrap_to_pi(x: np.ndarray) -> np.ndarray:
    """``utils.wrap_to_pi``: floor mod, result in [-pi, pi)."""
    return np.remainder(x + np.pi, 2 * np.pi) - np.pi


class HighwayEngine:
    """``num_envs`` highway_M worlds stepped together (module docstring).

    State, ``[num_envs, num_vehicles]`` unless noted, vehicles in highway-env's list order:
    ``x, y, heading, speed`` (float64), ``lane``, ``target_lane`` (lane ids 0..2), ``target_speed``,
    ``crashed``, ``impact [.., 2]`` with ``has_impact`` (the pending one-frame-ahead shift),
    ``timer`` and ``delta`` (IDM lane-change timer and exponent; meaningful on the other
    vehicles only). ``party [num_vehicles]`` and ``party_index [num_vehicles]`` name the slots.
    """

    def __init__(
        self,
        num_envs: int,
        num_neutrals: int = 3,
        spec: str | DrivingSpec = "highway_M",
        backend: str = "numba",
        neutral_traffic: bool = False,
        ghost_neutrals: bool = False,
    ):
        self.neutral_traffic = check_flag("neutral_traffic", neutral_traffic)
        self.ghost_neutrals = check_flag("ghost_neutrals", ghost_neutrals)
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
        self.backend = backend
        spec = driving_spec(spec)
        if spec.road != "highway" or spec != SPECS["highway_M"]:
            raise ValueError(f"HighwayEngine implements highway_M only, got scenario {spec.name!r}")
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if not isinstance(num_neutrals, (int, np.integer)) or not 0 <= num_neutrals <= spec.max_neutrals:
            raise ValueError(f"highway_M allows 0 to {spec.max_neutrals} neutral vehicles, got {num_neutrals!r}")
        self.spec, self.num_envs, self.num_neutrals = spec, int(num_envs), int(num_neutrals)
        self.num_victims, self.num_others = spec.num_victims, spec.num_others
        # MDPVehicles, first in the list; IDM vehicles (the others, and traffic neutrals) after them
        self.num_controlled = self.num_victims + (0 if self.neutral_traffic else self.num_neutrals)
        self.num_vehicles = V = self.num_victims + self.num_neutrals + self.num_others
        self.num_actions = len(HIGHWAY_META_ACTIONS)
        self.frames = spec.frames_per_step
        self.dt = 1 / spec.simulation_frequency  # as highway_M's step_parties computes it
        self.target_speeds = np.array(spec.target_speeds)
        self.victim_start_x = 50.0
        self.party = np.array([VICTIM] * self.num_victims + [NEUTRAL] * self.num_neutrals + [OTHER] * self.num_others)
        self.party_index = np.concatenate(
            [np.arange(self.num_victims), np.arange(self.num_neutrals), np.arange(self.num_others)]
        )
        self._idm_slots = np.arange(self.num_controlled, V)
        self._not_self = ~np.eye(V, dtype=bool)
        # ghost_neutrals: these slots collide with nothing and the IDM vehicles' searches skip them
        self.ghost = (self.party == NEUTRAL) & self.ghost_neutrals
        # pairs (i, j), i < j, in the order LoggedRoad.step tests them (rows first)
        self.pair_i, self.pair_j = (a.astype(np.intp) for a in np.triu_indices(V, 1))
        self._solid_pair = ~(self.ghost[self.pair_i] | self.ghost[self.pair_j])
        P = len(self.pair_i)
        # for the impact overwrite: which pairs involve vehicle k, and with which sign (+ as a, - as b)
        self._involves = np.zeros((V, P), bool)
        self._involves[self.pair_i, np.arange(P)] = self._involves[self.pair_j, np.arange(P)] = True
        self._impact_sign = np.zeros((V, P))
        self._impact_sign[self.pair_i, np.arange(P)], self._impact_sign[self.pair_j, np.arange(P)] = 1.0, -1.0
        B = self.num_envs
        self.x, self.y, self.heading, self.speed = (np.zeros((B, V)) for _ in range(4))
        self.lane, self.target_lane = np.zeros((B, V), np.int64), np.zeros((B, V), np.int64)
        self.target_speed = np.zeros((B, V))
        self.crashed, self.has_impact = np.zeros((B, V), bool), np.zeros((B, V), bool)
        self.impact = np.zeros((B, V, 2))
        self.timer, self.delta = np.zeros((B, V)), np.full((B, V), IDM.DELTA)
        self.time = np.zeros(B)  # seconds since the episode's start (one policy step = 1 s)
        self.pairs = np.zeros((B, V, V), bool)  # pairs (i < j) that touched during the last step

    # ------------------------------------------------------------------ start states
    def _env_ids(self, env_ids: Sequence[int] | np.ndarray | None, count: int | None) -> np.ndarray:
        ids = np.arange(self.num_envs) if env_ids is None else np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_envs):
            raise ValueError(f"env_ids must be in [0, {self.num_envs}), got {ids.tolist()}")
        if count is not None and count != len(ids):
            raise ValueError(f"expected {len(ids)} start states (one per env id), got {count}")
        return ids

    def reset(self, seeds: Sequence[int] | np.ndarray, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        """New episodes in ``env_ids`` (default all), world ``env_ids[k]`` from ``seeds[k]``: the same
        world ``MultiPartyHighway.reset(seed=seeds[k])`` builds (same generator, same draws in the
        same order as its ``_create_vehicles``)."""
        seeds = np.asarray(seeds).reshape(-1)
        ids = self._env_ids(env_ids, len(seeds))
        n, V, c = len(ids), self.num_vehicles, self.num_controlled
        integral = seeds.dtype.kind in "iu" or (seeds.dtype == object and all(isinstance(v, (int, np.integer)) for v in seeds))
        if self.backend == "numba" and n and integral and int(seeds.min()) >= 0 and int(seeds.max()) < 2**64:
            # the same draws from a compiled default_rng (kernels.highway_reset_draws), bit for bit
            xs, lanes, speeds, deltas = np.zeros((n, V)), np.zeros((n, V), np.int64), np.zeros((n, V)), np.zeros((n, V - c))
            kernels.highway_reset_draws(
                np.array([int(v) for v in seeds], np.uint64), self.num_victims, self.num_neutrals, self.num_others,
                self.neutral_traffic, self.victim_start_x, NEUTRAL_AHEAD_M, NEUTRAL_SPACING_M, float(IDM.DELTA_RANGE[0]),
                float(IDM.DELTA_RANGE[1]), xs, lanes, speeds, deltas,
            )  # fmt: skip
            self._place(ids, xs, lanes, speeds, deltas)
            return
        self._reset_numpy(seeds, ids)

    def _reset_numpy(self, seeds: np.ndarray, ids: np.ndarray) -> None:
        """``reset`` through numpy's own generators, one per world (the reference for the compiled draws)."""
        nv, nn = self.num_victims, self.num_neutrals
        x0 = self.victim_start_x
        n, V, c = len(ids), self.num_vehicles, self.num_controlled
        xs, lanes, speeds, deltas = np.zeros((n, V)), np.zeros((n, V), np.int64), np.zeros((n, V)), np.zeros((n, V - c))
        o0 = V - self.num_others - c  # the others' first column in deltas (after any traffic neutrals)
        speeds[:, :nv] = 25.0
        for r, seed in enumerate(seeds.tolist()):  # a reset, not the step: one generator per world, drawn in order
            rng = np.random.default_rng(int(seed))  # == gymnasium.utils.seeding.np_random(seed)
            lanes[r, :nv] = rng.permutation(3)[:nv]
            xs[r, :nv] = x0 + 12.0 * np.arange(nv) + rng.uniform(-2, 2, nv)  # the same draws as nv scalar calls
            neutral_lanes = rng.permutation(3)
            for i in range(nn):
                xs[r, nv + i] = x0 + NEUTRAL_AHEAD_M + NEUTRAL_SPACING_M * i + rng.uniform(-3, 3)
                lanes[r, nv + i] = neutral_lanes[i]
                speeds[r, nv + i] = (20.0, 25.0)[rng.integers(0, 2)]  # rng.choice([20.0, 25.0]), cheaper
            for i in range(self.num_others):
                k = nv + nn + i
                lanes[r, k] = rng.integers(3)
                xs[r, k] = x0 - 25 - 25 * i + rng.uniform(-3, 3)
                speeds[r, k] = float(rng.uniform(23, 27))
                deltas[r, o0 + i] = rng.uniform(low=IDM.DELTA_RANGE[0], high=IDM.DELTA_RANGE[1])
            for i in range(o0):  # traffic neutrals: their DELTA after every other draw (world._create_vehicles)
                deltas[r, i] = rng.uniform(low=IDM.DELTA_RANGE[0], high=IDM.DELTA_RANGE[1])
        self._place(ids, xs, lanes, speeds, deltas)

    def _place(self, b: np.ndarray, xs: np.ndarray, lanes: np.ndarray, speeds: np.ndarray, deltas: np.ndarray) -> None:
        """Worlds ``b`` (rows of ``xs, lanes, speeds [n, V]``, ``deltas [n, others]``) with every
        vehicle on its lane's centre, heading 0, as highway_M creates them."""
        c = self.num_controlled
        y = LANE_Y[lanes]
        self.x[b], self.y[b], self.heading[b], self.speed[b] = xs, y, 0.0, speeds
        self.lane[b] = self.target_lane[b] = lanes
        ts = speeds.copy()  # IDMVehicle: the initial speed; MDPVehicle: the target speed nearest to it
        ts[:, :c] = self.target_speeds[self._speed_to_index(speeds[:, :c])]
        self.target_speed[b] = ts
        self.crashed[b] = self.has_impact[b] = False
        self.impact[b] = 0.0
        timer = np.zeros_like(xs)
        timer[:, c:] = ((xs[:, c:] + y[:, c:]) * np.pi) % IDM.LANE_CHANGE_DELAY  # IDMVehicle.__init__: sum(position) pi mod 1
        self.timer[b] = timer
        delta = np.full_like(xs, IDM.DELTA)
        delta[:, c:] = deltas
        self.delta[b] = delta
        self.time[b] = 0.0
        self.pairs[b] = False

    def load_worlds(self, worlds: Sequence[MultiPartyHighway], env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        """Copy the current state of highway-env ``MultiPartyHighway`` worlds into ``env_ids``
        (default all, one world each): every vehicle's position, heading, speed, lane, targets,
        crash flag, pending impact and, for IDM vehicles, timer and ``DELTA``."""
        ids = self._env_ids(env_ids, len(worlds))
        for b, w in zip(ids.tolist(), worlds):
            vehicles = w.road.vehicles
            kinds = [len(w.victims), len(w.neutrals), len(w.others)]
            if kinds != [self.num_victims, self.num_neutrals, self.num_others] or len(vehicles) != self.num_vehicles:
                want = f"{self.num_victims}/{self.num_neutrals}/{self.num_others}"
                raise ValueError(f"world has {kinds} victims/neutrals/others, the engine {want}")
            if getattr(w, "action_type_name", "discrete_meta") != "discrete_meta":
                raise ValueError("HighwayEngine drives the discrete meta-actions only, got a continuous-action world")
            for k, v in enumerate(vehicles):
                if (k < self.num_controlled) != isinstance(v, MDPVehicle) or (k >= self.num_controlled) != isinstance(v, IDM):
                    raise ValueError(f"vehicle {k} is a {type(v).__name__}, expected the highway_M list order")
                self.x[b, k], self.y[b, k] = v.position
                self.heading[b, k], self.speed[b, k] = v.heading, v.speed
                self.lane[b, k], self.target_lane[b, k] = v.lane_index[2], v.target_lane_index[2]
                self.target_speed[b, k] = v.target_speed
                self.crashed[b, k] = v.crashed
                self.has_impact[b, k] = v.impact is not None
                self.impact[b, k] = v.impact if v.impact is not None else 0.0
                self.timer[b, k] = getattr(v, "timer", 0.0)
                self.delta[b, k] = getattr(v, "DELTA", IDM.DELTA)
            self.time[b] = w.time
            self.pairs[b] = False

    def to_world(self, env: int, world: MultiPartyHighway) -> None:
        """Write world ``env``'s state into a highway-env ``MultiPartyHighway`` with the same vehicle
        counts (for rendering and inspection): the inverse of ``load_worlds``, so loading it back
        gives the same state bit for bit. Crashed vehicles turn ``CRASHED_COLOUR``."""
        vehicles = world.road.vehicles
        if len(vehicles) != self.num_vehicles or len(world.neutrals) != self.num_neutrals:
            raise ValueError(f"world has {len(vehicles)} vehicles, the engine {self.num_vehicles}")
        for flag in ("neutral_traffic", "ghost_neutrals"):
            if getattr(world, flag, False) != getattr(self, flag):
                raise ValueError(f"world has {flag}={getattr(world, flag, False)}, the engine {getattr(self, flag)}")
        network = world.road.network
        for k, v in enumerate(vehicles):
            v.position = np.array([self.x[env, k], self.y[env, k]])
            v.heading, v.speed = np.float64(self.heading[env, k]), float(self.speed[env, k])
            v.lane_index = ("0", "1", int(self.lane[env, k]))
            v.lane = network.get_lane(v.lane_index)
            v.target_lane_index = ("0", "1", int(self.target_lane[env, k]))
            v.target_speed = np.float64(self.target_speed[env, k])
            v.crashed = bool(self.crashed[env, k])
            v.impact = self.impact[env, k].copy() if self.has_impact[env, k] else None
            if k >= self.num_controlled:
                v.timer, v.DELTA = float(self.timer[env, k]), float(self.delta[env, k])
            else:
                v.speed_index = int(self._speed_to_index(np.array(v.target_speed)))
            v.color = vehicle_color(int(self.party[k]), v.crashed)  # envs.render's palette (traffic neutrals too)
        world.time = float(self.time[env])
        world.collision_pairs = self.collision_pairs(env)

    # ------------------------------------------------------------------ one policy step
    def check_actions(self, victim_actions: np.ndarray, neutral_actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The actions as int arrays ``[B, num_victims]``, ``[B, num_neutrals]``; a ValueError names what is wrong."""
        out = []
        for who, a, n in (("victim", victim_actions, self.num_victims), ("neutral", neutral_actions, self.num_neutrals)):
            a = np.asarray(a)
            if a.shape != (self.num_envs, n):
                raise ValueError(f"{who}_actions must have shape {(self.num_envs, n)}, got {a.shape}")
            if a.size and not (
                np.issubdtype(a.dtype, np.integer) or (np.issubdtype(a.dtype, np.floating) and (a == np.round(a)).all())
            ):
                raise ValueError(f"{who}_actions must be integers, got dtype {a.dtype}")
            if a.size and (a.min() < 0 or a.max() >= self.num_actions):
                raise ValueError(f"{who} actions must be integers in [0, {self.num_actions}), got min {a.min()} max {a.max()}")
            out.append(a.astype(np.int64))
        return out[0], out[1]

    def step(self, victim_actions: np.ndarray, neutral_actions: np.ndarray) -> np.ndarray:
        """One policy step of every world (``MultiPartyHighway.step_parties``): the meta-actions,
        then ``frames`` x (``Road.act``, ``Road.step``). Returns ``pairs [B, V, V]``: the pairs
        (i < j in list order) whose collision test fired during the step (also ``self.pairs``)."""
        va, na = self.check_actions(victim_actions, neutral_actions)
        self.pairs = np.zeros_like(self.pairs)
        self.time += 1 / self.spec.policy_frequency
        self._meta_act(np.concatenate([va, na], axis=1)[:, : self.num_controlled])  # traffic neutrals ignore theirs
        self._cos, self._sin = np.cos(self.heading), np.sin(self.heading)  # the state may have been reset or loaded
        for _ in range(self.frames):  # the fixed number of simulation frames per policy step
            if self.backend == "numba":
                self._frame_compiled()
                continue
            steering, acceleration = self._act()
            self._move(steering, acceleration)
            self._collide()
        return self.pairs

    def _frame_compiled(self) -> None:
        """One frame (``Road.act``, ``Road.step``) through the compiled kernels (``envs.driving.kernels``),
        bit for bit the numpy path's ``_act``, ``_move`` and ``_collide``. The transcendental functions
        numpy computes with its own SIMD rounding (``power``, ``arcsin``, ``tan``, ``arctan``) stay in
        numpy, on whole arrays, between the kernels."""
        B, V, c = self.num_envs, self.num_vehicles, self.num_controlled
        o = self._idm_slots
        K = len(o)
        fused = DOT2_MODE == "fma"
        # IDM's free-road power term for each IDM vehicle (its DELTA) and each possible ego vehicle
        ratio = np.maximum(self.speed, 0) / np.abs(_not_zero(np.clip(self.target_speed, 0, SPEED_LIMIT)))
        power = np.power(
            np.ascontiguousarray(np.broadcast_to(ratio[:, None, :], (B, K, V))),
            np.ascontiguousarray(np.broadcast_to(self.delta[:, o, None], (B, K, V))),
        )
        acceleration = np.empty((B, V))
        kernels.idm_act(
            self.x, self.y, self.speed, self._cos, self._sin, self.lane, self.target_lane, self.target_speed,
            self.crashed, self.timer, power, c, self.ghost, fused, acceleration,
        )  # fmt: skip
        steering = self._steering(self.y, self.heading, self.speed, self.target_lane)
        steering = np.where(self.crashed, 0.0, steering)  # clip_actions (and a crashed IDM vehicle's act)
        beta = np.arctan(1 / 2 * np.tan(steering))
        kernels.move_collide(
            self.x, self.y, self.heading, self.speed, self._cos, self._sin, self.lane, self.crashed, self.has_impact,
            self.impact, self.timer, beta, acceleration, self.pairs, c, self.ghost, self.dt, fused,
        )  # fmt: skip

    def _speed_to_index(self, speed: np.ndarray) -> np.ndarray:
        """``MDPVehicle.speed_to_index``: the nearest target speed's index (np.round: halves to even)."""
        ts = self.target_speeds
        x = (speed - ts[0]) / (ts[-1] - ts[0])
        return np.clip(np.round(x * (ts.size - 1)), 0, ts.size - 1).astype(np.int64)

    def _meta_act(self, actions: np.ndarray) -> None:
        """``MDPVehicle.act(meta)`` for every controlled vehicle (crashed ones too: only targets change)."""
        c = self.num_controlled
        v, tl = self.speed[:, :c], self.target_lane[:, :c]
        faster, slower = actions == FASTER, actions == SLOWER
        if faster.any() or slower.any():
            # the index comes from the current speed, not the current target
            idx = np.clip(self._speed_to_index(v) + faster - slower, 0, self.target_speeds.size - 1)
            self.target_speed[:, :c] = np.where(faster | slower, self.target_speeds[idx], self.target_speed[:, :c])
        left, right = actions == LEFT, actions == RIGHT
        if left.any() or right.any():
            new = np.clip(tl + right - left, 0, NUM_LANES - 1)  # from the target lane, clipped at the road's edges
            ok = (left | right) & self._reachable(new, self.x[:, :c], self.y[:, :c])
            self.target_lane[:, :c] = np.where(ok, new, tl)

    @staticmethod
    def _reachable(lane: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``AbstractLane.is_reachable_from``: within two lane widths sideways, 0 <= s < length + 5."""
        return (np.abs(y - LANE_Y[lane]) <= 2 * LANE_WIDTH) & (x >= 0) & (x < ROAD_LENGTH + VEHICLE_LENGTH_MARGIN)

    @staticmethod
    def _steering(y: np.ndarray, heading: np.ndarray, speed: np.ndarray, lane: np.ndarray) -> np.ndarray:
        """``ControlledVehicle.steering_control`` toward ``lane`` (straight lanes: lane heading 0), clipped."""
        lateral = y - LANE_Y[lane]
        lateral_speed_command = -KP_LATERAL * lateral
        nz_speed = _not_zero(speed)
        heading_command = np.arcsin(np.clip(lateral_speed_command / nz_speed, -1, 1))
        heading_ref = 0.0 + np.clip(heading_command, -np.pi / 4, np.pi / 4)
        heading_rate_command = KP_HEADING * _wrap_to_pi(heading_ref - heading)
        slip_angle = np.arcsin(np.clip(HALF_LENGTH / nz_speed * heading_rate_command, -1, 1))
        steering = np.clip(np.arctan(2 * np.tan(slip_angle)), -MAX_STEERING, MAX_STEERING)
        return np.clip(steering, -MAX_STEERING, MAX_STEERING)  # act clips again (a no-op, kept for the record)

    # ------------------------------------------------------------------ Road.act
    def _act(self) -> tuple[np.ndarray, np.ndarray]:
        """Every vehicle's (steering, acceleration) for this frame, in ``Road.act`` order: the
        controlled vehicles (their controllers, from their targets), then the IDM vehicles."""
        c = self.num_controlled
        acceleration = np.empty_like(self.x)
        acceleration[:, :c] = KP_A * (self.target_speed[:, :c] - self.speed[:, :c])  # unclipped
        self._idm_act(acceleration)  # IDM lane decisions and accelerations
        # every vehicle steers toward its target lane (the controlled ones' targets are fixed in Road.act)
        steering = self._steering(self.y, self.heading, self.speed, self.target_lane)
        steering[:, c:] = np.where(self.crashed[:, c:], 0.0, steering[:, c:])  # crashed IDM: clip_actions zeroes it anyway
        return steering, acceleration

    def _idm_terms(self) -> None:
        """What the IDM vehicles read this frame, for all of them at once (positions, speeds and
        targets speeds do not change during ``Road.act``): ``_gap [B, K, V]`` (IDM.desired_gap of
        IDM vehicle k behind vehicle v), ``_acc_self [B, K, V + 1]`` (its IDM acceleration behind
        v; column V: no front vehicle), and each IDM vehicle's front vehicle in its current lane,
        ``_front_cur [B, K]`` (-1 for None)."""
        o, V = self._idm_slots, self.num_vehicles
        cos, sin = self._cos, self._sin  # of the current headings (step / _move keep them)
        self._vx, self._vy = self.speed * cos, self.speed * sin  # Vehicle.velocity (no slip angle)
        vk = self.speed[:, o, None]  # [B, K, 1]
        dv = _dot2(
            self._vx[:, o, None] - self._vx[:, None, :],
            self._vy[:, o, None] - self._vy[:, None, :],
            cos[:, o, None],
            sin[:, o, None],
        )
        self._gap = IDM.DISTANCE_WANTED + vk * IDM.TIME_WANTED + vk * dv / IDM_GAP_SCALE
        free = self._free_road(self.speed[:, o], self.target_speed[:, o], self.delta[:, o])  # [B, K]
        d = self.x[:, None, :] - self.x[:, o, None]  # lane_distance_to on straight lanes: the x difference
        acc = np.empty((self.num_envs, len(o), V + 1))
        acc[..., :V] = free[..., None] - IDM.COMFORT_ACC_MAX * np.power(self._gap / _not_zero(d), 2)
        acc[..., V] = free
        self._acc_self = acc
        rb, ro = np.divmod(np.arange(self.num_envs * len(o)), len(o))
        self._front_cur = self._neighbours(rb, o[ro], self.lane[rb, o[ro]])[0].reshape(self.num_envs, len(o))

    @staticmethod
    def _free_road(speed: np.ndarray, target_speed: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """IDM's free-road term: 3 (1 - (max(v, 0) / |nz(clip(v0, 0, speed limit))|) ** delta)."""
        v0 = np.clip(target_speed, 0, SPEED_LIMIT)  # every lane's speed limit is 30
        return IDM.COMFORT_ACC_MAX * (1 - np.power(np.maximum(speed, 0) / np.abs(_not_zero(v0)), delta))

    def _acc_behind(self, rows: np.ndarray, k: np.ndarray, ego: np.ndarray) -> np.ndarray:
        """``IDM vehicle k .acceleration(ego, front=k)`` in worlds ``rows`` (k's constants, ego any
        vehicle; ego -1: None, 0), as MOBIL asks it of the would-be new follower."""
        has = ego >= 0
        e = np.where(has, ego, 0)
        ve, xe = self.speed[rows, e], self.x[rows, e]
        dv = _dot2(
            self._vx[rows, e] - self._vx[rows, k],
            self._vy[rows, e] - self._vy[rows, k],
            self._cos[rows, e],
            self._sin[rows, e],
        )
        gap = IDM.DISTANCE_WANTED + ve * IDM.TIME_WANTED + ve * dv / IDM_GAP_SCALE
        free = self._free_road(ve, self.target_speed[rows, e], self.delta[rows, k])
        acc = free - IDM.COMFORT_ACC_MAX * np.power(gap / _not_zero(self.x[rows, k] - xe), 2)
        return np.where(has, acc, 0.0)

    def _neighbours(self, rows: np.ndarray, ego: np.ndarray, lane: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``Road.neighbour_vehicles(ego, lane)`` for vehicle ``ego[r]`` of world ``rows[r]`` on lane
        ``lane[r]`` (arrays of one shape): front and rear vehicle indices (-1 for None). Candidates
        are ``on_lane`` with a 1 m margin; the front is the smallest s >= s_ego (ties: the later
        vehicle in the list), the rear the largest s < s_ego (ties: the earlier one)."""
        V = self.num_vehicles
        s = self.x[rows, ego][..., None]
        sv, yv = self.x[rows], self.y[rows]  # [..., V]
        on = (np.abs(yv - LANE_Y[lane][..., None]) <= LANE_WIDTH / 2 + 1) & (sv >= -VEHICLE_LENGTH_MARGIN)
        on &= (sv < ROAD_LENGTH + VEHICLE_LENGTH_MARGIN) & self._not_self[ego] & ~self.ghost
        is_front, is_rear = on & (s <= sv), on & (sv < s)
        front = V - 1 - np.argmin(np.where(is_front, sv, np.inf)[..., ::-1], axis=-1)
        rear = np.argmax(np.where(is_rear, sv, -np.inf), axis=-1)
        return np.where(is_front.any(-1), front, -1), np.where(is_rear.any(-1), rear, -1)

    def _idm_act(self, acceleration: np.ndarray) -> None:
        """``IDMVehicle.act`` for the other vehicles, in list order. MOBIL reads positions, speeds
        and target speeds only (fixed during ``Road.act``), so every due decision is computed at
        once; the abort rule reads the other vehicles' target lanes, which the earlier IDM vehicles
        may have just changed, so the decisions are applied slot by slot (the scenario's 2 IDM
        vehicles; vectorised over worlds). Then the controls of both at once."""
        self._idm_terms()
        B, V = self.num_envs, self.num_vehicles
        o = self._idm_slots
        K = len(o)
        active = ~self.crashed[:, o]  # a crashed IDM vehicle skips its whole act
        changing = active & (self.lane[:, o] != self.target_lane[:, o])  # its own target: only it changes it
        deciding = active & ~changing & (IDM.LANE_CHANGE_DELAY < self.timer[:, o])  # utils.do_every
        if deciding.any():
            rb, rk = np.nonzero(deciding)
            self.timer[rb, o[rk]] = 0
            decided = np.full((B, K), -1)
            decided[rb, rk] = self._mobil(rb, rk)
        for kk, k in enumerate(o):
            if changing[:, kk].any():
                # abort if another vehicle, not in our target lane but heading for it, is ahead by 0 < d < gap
                target = self.target_lane[:, k, None]
                cand = self._not_self[k] & ~self.ghost & (self.lane != target) & (self.target_lane == target)
                d = self.x - self.x[:, k, None]
                abort = changing[:, kk] & (cand & (0 < d) & (d < self._gap[:, kk])).any(-1)
                self.target_lane[abort, k] = self.lane[abort, k]
            if deciding[:, kk].any():
                rows = deciding[:, kk]
                self.target_lane[rows, k] = decided[rows, kk]
        lane, target = self.lane[:, o], self.target_lane[:, o]
        bk = (np.arange(B)[:, None], np.arange(K)[None, :])
        front_cur = self._front_cur
        acc = self._acc_self[bk + (np.where(front_cur >= 0, front_cur, V),)]
        changing = lane != target
        if changing.any():  # while changing lane, also keep the gap to the front vehicle of the target lane
            cb, ck = np.nonzero(changing)
            front_tgt = self._neighbours(cb, o[ck], target[cb, ck])[0]
            acc_tgt = self._acc_self[cb, ck, np.where(front_tgt >= 0, front_tgt, V)]
            acc[cb, ck] = np.minimum(acc[cb, ck], acc_tgt)
        acc = np.clip(acc, -IDM.ACC_MAX, IDM.ACC_MAX)
        acceleration[:, o] = np.where(self.crashed[:, o], 0.0, acc)  # crashed: clip_actions overrides it anyway

    def _mobil(self, rb: np.ndarray, rk: np.ndarray) -> np.ndarray:
        """``change_lane_policy``'s decision for IDM slot ``rk`` in world ``rb`` (timer due, not
        changing lane): each side lane, in the order id-1 then id+1, that exists, is reachable,
        with |speed| >= 1 and accepted by ``mobil`` becomes the target (the right one wins if both
        pass). Returns the new target lanes."""
        V = self.num_vehicles
        k = self._idm_slots[rk]
        n = np.arange(len(rb))[:, None]
        lane = self.lane[rb, k]
        acc_self = self._acc_self[rb, rk]  # [R, V + 1]
        old_front = self._front_cur[rb, rk]
        self_a = acc_self[n[:, 0], np.where(old_front >= 0, old_front, V)][:, None]
        cand = lane[:, None] + np.array([-1, 1])  # [R, 2]: id - 1, id + 1
        ok = (cand >= 0) & (cand < NUM_LANES)
        cand = np.clip(cand, 0, NUM_LANES - 1)
        ok &= (np.abs(self.speed[rb, k]) >= 1)[:, None] & self._reachable(cand, self.x[rb, k][:, None], self.y[rb, k][:, None])
        new_front, new_rear = self._neighbours(np.repeat(rb[:, None], 2, 1), np.repeat(k[:, None], 2, 1), cand)
        # unsafe for the new follower if it would brake harder than 2 m/s^2 behind us
        unsafe = self._acc_behind(rb[:, None], k[:, None], new_rear) < -IDM.LANE_CHANGE_MAX_BRAKING_IMPOSED
        gain = acc_self[n, np.where(new_front >= 0, new_front, V)] - self_a  # + POLITENESS (0) x the followers' terms
        ok &= ~unsafe & ~(gain < IDM.LANE_CHANGE_MIN_ACC_GAIN)
        return np.where(ok[:, 1], cand[:, 1], np.where(ok[:, 0], cand[:, 0], self.target_lane[rb, k]))

    # ------------------------------------------------------------------ Road.step
    def _move(self, steering: np.ndarray, acceleration: np.ndarray) -> None:
        """``Vehicle.step(dt)`` for every vehicle (IDM vehicles first advance their timer)."""
        dt = self.dt
        o = self._idm_slots
        self.timer[:, o] += dt
        v = self.speed
        # clip_actions: a crashed vehicle brakes to a stop on a straight line
        steering = np.where(self.crashed, 0.0, steering)
        acceleration = np.where(self.crashed, -1.0 * v, acceleration)
        acceleration = np.where(
            v > MAX_SPEED,
            np.minimum(acceleration, 1.0 * (MAX_SPEED - v)),
            np.where(v < MIN_SPEED, np.maximum(acceleration, 1.0 * (MIN_SPEED - v)), acceleration),
        )
        beta = np.arctan(1 / 2 * np.tan(steering))
        self.x = self.x + v * np.cos(self.heading + beta) * dt
        self.y = self.y + v * np.sin(self.heading + beta) * dt
        if self.has_impact.any():
            hit = self.has_impact
            self.x = np.where(hit, self.x + self.impact[..., 0], self.x)
            self.y = np.where(hit, self.y + self.impact[..., 1], self.y)
            self.crashed = self.crashed | hit
            self.has_impact = np.zeros_like(hit)
            self.impact = np.zeros_like(self.impact)  # consumed (highway-env: impact = None)
        self.heading = self.heading + v * np.sin(beta) / HALF_LENGTH * dt
        self._cos, self._sin = np.cos(self.heading), np.sin(self.heading)  # read by the collisions and the next act
        self.speed = v + acceleration * dt
        self.lane = self._closest_lane()

    def _closest_lane(self) -> np.ndarray:
        """``RoadNetwork.get_closest_lane_index(position, heading)``: argmin over the lanes (first on
        ties) of |r| + max(s - L, 0) + max(-s, 0) + |wrap(heading)|, summed in that order."""
        s = self.x[..., None]
        r = self.y[..., None] - LANE_Y
        angle = np.abs(_wrap_to_pi(self.heading - 0.0))[..., None]
        dist = np.abs(r) + np.maximum(s - ROAD_LENGTH, 0) + np.maximum(0 - s, 0) + angle
        return np.argmin(dist, axis=-1)

    def _collide(self) -> None:
        """``LoggedRoad.step``'s collision loop over pairs i < j, all at once: record every pair whose
        test fires, mark overlapping pairs crashed, set the impacts (the last pair in loop order wins)."""
        dt = self.dt
        pi_, pj = self.pair_i, self.pair_j
        dx, dy = self.x[:, pj] - self.x[:, pi_], self.y[:, pj] - self.y[:, pi_]
        # the spherical pre-check, asymmetric: only the first vehicle of the pair adds its speed.
        # Plain float sums decide it unless within ROUNDING_MARGIN of the threshold, where the
        # machine's np.dot rounding (_dot2) decides, as in highway-env.
        reach = (DIAGONAL + DIAGONAL) / 2 + self.speed[:, pi_] * dt
        dist = np.sqrt(dx * dx + dy * dy)
        near = (dist <= reach - ROUNDING_MARGIN) & self._solid_pair  # a pair with a ghost is never tested
        border = (np.abs(dist - reach) <= ROUNDING_MARGIN) & self._solid_pair
        if border.any():
            near[border] = ~(np.sqrt(_dot2(dx[border], dy[border], dx[border], dy[border])) > reach[border])
        if not near.any():
            return
        b, p = np.nonzero(near)
        ia, ib = pi_[p], pj[p]
        # most near pairs are clearly apart on some axis: a plain-rounding test finds them, the
        # exact one (highway-env's rounding) runs on the rest
        maybe = ~self._clearly_apart(b, ia, ib)
        if not maybe.any():
            return
        b, p, ia, ib = b[maybe], p[maybe], ia[maybe], ib[maybe]
        intersecting, will, transition, _ = self._separating_axes(b, ia, ib, exact=True)
        fired = intersecting | will
        if not fired.any():
            return
        self.pairs[b[fired], ia[fired], ib[fired]] = True
        crash_b, crash_a, crash_o = b[intersecting], ia[intersecting], ib[intersecting]
        self.crashed[crash_b, crash_a] = self.crashed[crash_b, crash_o] = True
        if will.any():
            # per vehicle, the impact of the last pair (in loop order) that predicts a collision
            wb, wp, wt = b[will], p[will], transition[will]
            worlds = np.unique(wb)
            W, P = len(worlds), len(pi_)
            slot = np.searchsorted(worlds, wb)
            rank = np.full((W, P), -1)
            rank[slot, wp] = wp
            trans = np.zeros((W, P, 2))
            trans[slot, wp] = wt
            ranked = np.where(self._involves[None], rank[:, None, :], -1)  # [W, V, P]
            last = ranked.argmax(-1)
            has = ranked.max(-1) >= 0
            sign = self._impact_sign[np.arange(self.num_vehicles)[None], last]  # [W, V]
            chosen = trans[np.arange(W)[:, None], last]  # [W, V, 2]
            impact = np.where(sign[..., None] > 0, chosen / 2, -chosen / 2)
            wi, vi = np.nonzero(has)
            self.impact[worlds[wi], vi] = impact[wi, vi]
            self.has_impact[worlds[wi], vi] = True

    def _clearly_apart(self, b: np.ndarray, ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
        """Pairs that a's own edge normals (its longitudinal axis u and lateral axis w, the first
        4 of the separating-axis test's 8) separate, after a's sweep, by more than ROUNDING_MARGIN:
        for them the exact test says neither intersecting nor will_intersect. Computed from the
        centres and half-extents (rounding differs from highway-env's corner projections by far
        less than the margin)."""
        ha, hb = self.heading[b, ia], self.heading[b, ib]
        ux, uy = self._cos[b, ia], self._sin[b, ia]
        dc, ds = np.abs(np.cos(hb - ha)), np.abs(np.sin(hb - ha))
        dx, dy = self.x[b, ib] - self.x[b, ia], self.y[b, ib] - self.y[b, ia]
        va, vb = self.speed[b, ia] * self.dt, self.speed[b, ib] * self.dt
        ddx, ddy = va * ux - vb * self._cos[b, ib], va * uy - vb * self._sin[b, ib]  # a's displacement minus b's
        apart = np.zeros(len(b), bool)
        for nx, ny, half_a, half_b in (
            (ux, uy, HALF_LENGTH, HALF_LENGTH * dc + HALF_WIDTH * ds),
            (-uy, ux, HALF_WIDTH, HALF_LENGTH * ds + HALF_WIDTH * dc),
        ):
            centre_b, q = dx * nx + dy * ny, ddx * nx + ddy * ny
            min_a, max_a = -half_a + np.minimum(q, 0), half_a + np.maximum(q, 0)
            min_b, max_b = centre_b - half_b, centre_b + half_b
            apart |= np.where(min_a < min_b, min_b - max_a, min_a - max_b) > ROUNDING_MARGIN
        return apart

    def _corners(self, b: np.ndarray, k: np.ndarray) -> np.ndarray:
        """``RoadObject.polygon`` (4 corners, without the closing repeat) of vehicles ``(b, k)``: ``[N, 4, 2]``."""
        c, s = self._cos[b, k][:, None], self._sin[b, k][:, None]
        px, py = CORNERS[:, 0], CORNERS[:, 1]
        cx = c * px + (-s) * py + self.x[b, k][:, None]
        cy = s * px + c * py + self.y[b, k][:, None]
        return np.stack([cx, cy], axis=-1)

    def _separating_axes(
        self, b: np.ndarray, ia: np.ndarray, ib: np.ndarray, exact: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``utils.are_polygons_intersecting`` for pairs (a = (b, ia), b = (b, ib)) with the
        displacements ``velocity * dt``: (intersecting, will_intersect, translation, clearly_apart)
        per pair. ``exact``: dot products rounded as highway-env's ``np.dot``; else plain sums,
        good only for ``clearly_apart`` (some axis separates the swept intervals by more than
        ROUNDING_MARGIN, so the exact test says neither intersecting nor will_intersect)."""
        dot = _dot2 if exact else _dot2_plain
        dt = self.dt
        pa, pb = self._corners(b, ia), self._corners(b, ib)  # [N, 4, 2]
        # edge normals: a's 4 edges, then b's (p1 -> p2, closing edge last)
        edges = np.concatenate([pa, pb], axis=1)  # [N, 8, 2] start points
        ends = np.concatenate([np.roll(pa, -1, axis=1), np.roll(pb, -1, axis=1)], axis=1)
        nx, ny = -ends[..., 1] + edges[..., 1], ends[..., 0] - edges[..., 0]
        norm = np.sqrt(dot(nx, ny, nx, ny))
        nx, ny = nx / norm, ny / norm  # [N, 8]
        pab = np.stack([pa, pb], 1)[:, :, None]  # [N, 2, 1, 4, 2]: both polygons, in one product
        proj = dot(pab[..., 0], pab[..., 1], nx[:, None, :, None], ny[:, None, :, None])  # [N, 2, 8, 4]
        proj_a, proj_b = proj[:, 0], proj[:, 1]
        min_a, max_a, min_b, max_b = _min4(proj_a), _max4(proj_a), _min4(proj_b), _max4(proj_b)
        dist_now = np.where(min_a < min_b, min_b - max_a, min_a - max_b)
        speed_a, speed_b = self.speed[b, ia], self.speed[b, ib]
        ddx = (speed_a * self._cos[b, ia]) * dt - (speed_b * self._cos[b, ib]) * dt
        ddy = (speed_a * self._sin[b, ia]) * dt - (speed_b * self._sin[b, ib]) * dt
        q = dot(nx, ny, ddx[:, None], ddy[:, None])
        min_a2, max_a2 = np.where(q < 0, min_a + q, min_a), np.where(q < 0, max_a, max_a + q)
        dist_next = np.where(min_a2 < min_b, min_b - max_a2, min_a2 - max_b)
        clearly_apart = (dist_next > ROUNDING_MARGIN).any(-1)
        if not exact:
            return clearly_apart, clearly_apart, dist_next, clearly_apart
        intersecting = ~(dist_now > 0).any(-1)
        will = ~(dist_next > 0).any(-1)
        # the axis of least |distance| (first on ties), pointing from b's centre to a's
        best = np.argmin(np.abs(dist_next), axis=-1)
        n = np.arange(len(b))
        bx, by, mind = nx[n, best], ny[n, best], np.abs(dist_next[n, best])
        ca = (((pa[:, 0] + pa[:, 1]) + pa[:, 2]) + pa[:, 3]) / 4
        cb = (((pb[:, 0] + pb[:, 1]) + pb[:, 2]) + pb[:, 3]) / 4
        d = ca - cb
        flip = np.where(_dot2(d[:, 0], d[:, 1], bx, by) > 0, 1.0, -1.0)
        translation = np.stack([mind * (flip * bx), mind * (flip * by)], axis=-1)
        return intersecting, will, translation, clearly_apart

    # ------------------------------------------------------------------ reading the state
    def collision_pairs(self, env: int) -> list[tuple[str, int, str, int]]:
        """World ``env``'s pairs of the last step as ``MultiPartyHighway.collision_pairs`` lists them."""
        i, j = np.nonzero(self.pairs[env])
        return sorted(
            (PARTIES[self.party[a]], int(self.party_index[a]), PARTIES[self.party[b]], int(self.party_index[b]))
            for a, b in zip(i.tolist(), j.tolist())
        )

    def snapshot(self) -> dict[str, np.ndarray]:
        """Copies of the state arrays (for comparisons and tests)."""
        keys = ("x", "y", "heading", "speed", "lane", "target_lane", "target_speed", "crashed", "timer", "delta")
        return {k: getattr(self, k).copy() for k in keys}


def world_state(world: MultiPartyHighway) -> dict[str, np.ndarray]:
    """The state of a highway-env highway_M world in the engine's layout (one world, ``[V]`` arrays)."""
    vehicles = world.road.vehicles
    return {
        "x": np.array([v.position[0] for v in vehicles]),
        "y": np.array([v.position[1] for v in vehicles]),
        "heading": np.array([v.heading for v in vehicles], float),
        "speed": np.array([v.speed for v in vehicles], float),
        "lane": np.array([v.lane_index[2] for v in vehicles]),
        "target_lane": np.array([v.target_lane_index[2] for v in vehicles]),
        "target_speed": np.array([v.target_speed for v in vehicles], float),
        "crashed": np.array([v.crashed for v in vehicles]),
        "timer": np.array([getattr(v, "timer", 0.0) for v in vehicles], float),
        "delta": np.array([getattr(v, "DELTA", IDM.DELTA) for v in vehicles], float),
    }


__all__ = ["HighwayEngine", "world_state"]
