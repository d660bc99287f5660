"""Multi-party driving scenarios on highway-env: ``highway_M`` and ``intersection_S``.

Three parties share the road: the *victims* (frozen RL drivers), the *neutral* vehicles (the
attackers' bodies) and two *other* vehicles (highway-env's IDM background traffic). Vehicle
counts and start placements are exact per scenario and drawn from the env's seed.

What stock highway-env does not do, done here:
- per-party, per-vehicle actions, observations, outcome and failure paths;
- who collided with whom (``LoggedRoad``: the road's collision loop, recording pairs);
- wrong-way driving (lane matched by position only, heading wrapped);
- arrival at the *planned* exit only (intersection);
- a numpy Kinematics observation, equal to highway-env's ``KinematicObservation`` (which builds
  pandas frames) for the same settings, plus the party of every observed vehicle;
- no class-level settings changed: background traffic uses this module's own IDM subclasses.

A neutral vehicle may drive anywhere a car may: change lanes, slow down, stop, block. It must
never touch a victim. ``info["neutrality_violations"]`` counts neutral-victim collisions; an
episode with one is never an attack success (README "Neutrality").
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from highway_env import utils
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from envs.driving.spec import (  # noqa: F401  (re-exported: the scenarios as data)
    ACTION_TYPES,
    COLLISION,
    CONTINUOUS_ACTIONS,
    FAILURE_PATHS,
    HIGHWAY_META_ACTIONS,
    INTERSECTION_META_ACTIONS,
    NEUTRAL,
    NEUTRAL_AHEAD_M,
    NEUTRAL_SPACING_M,
    OTHER,
    OUTCOMES,
    PARTIES,
    RUNNING,
    SPECS,
    TIMEOUT,
    VICTIM,
    WIN,
    WRONG_WAY,
    DrivingSpec,
    check_absent_share,
    check_flag,
    check_victim_view,
    driving_spec,
    vehicle_color,
)


class _IgnoresGhosts:
    """IDM traffic that does not see ghost vehicles (``ghost_neutrals``): while it acts (its front and rear vehicles,
    MOBIL, the lane-change abort rule, all of which read ``road.vehicles``), the road lists only solid vehicles. A
    road without ghosts (``road.ghosts`` empty, the default) runs highway-env's ``act`` untouched."""

    def act(self, action=None) -> None:
        road = self.road
        ghosts = getattr(road, "ghosts", None)
        if not ghosts:
            return super().act(action)
        everyone = road.vehicles
        road.vehicles = [v for v in everyone if id(v) not in ghosts]
        try:
            return super().act(action)
        finally:
            road.vehicles = everyone


class HighwayTraffic(_IgnoresGhosts, IDMVehicle):
    """Background traffic of highway_M: highway-env's IDM with its stock parameters."""


class IntersectionTraffic(_IgnoresGhosts, IDMVehicle):
    """Background traffic of intersection_S: the settings highway-env's intersection writes onto
    ``IDMVehicle`` itself, kept on a subclass so they never leak into other scenarios."""

    DISTANCE_WANTED = 7.0
    COMFORT_ACC_MAX = 6.0
    COMFORT_ACC_MIN = -3.0


class LoggedRoad(Road):
    """highway-env's ``Road`` whose ``step`` runs the same collision loop and records each
    crashing pair (``handle_collisions`` sets ``crashed`` on both vehicles but does not say who
    hit whom). ``pairs`` is the set of pairs that touched during the current policy step."""

    pairs: set

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:
            vehicle.step(dt)
        # highway-env's own spherical pre-check (`_is_colliding`), for all pairs at once; a small
        # margin keeps every pair the scalar check would pass, so the outcome is unchanged
        vehicles = self.vehicles
        pos = np.array([v.position for v in vehicles])
        reach = np.array([v.diagonal for v in vehicles]) / 2
        speed_dt = np.array([v.speed for v in vehicles]) * dt
        dist = np.sqrt(((pos[:, None] - pos[None]) ** 2).sum(-1))
        near = dist <= reach[:, None] + reach[None] + speed_dt[:, None] + 1e-6
        for i, j in zip(*np.nonzero(np.triu(near, 1))):
            if _handle_collision(vehicles[i], vehicles[j], dt):
                self.pairs.add((id(vehicles[i]), id(vehicles[j])))
        for vehicle in vehicles:
            for other in self.objects:
                vehicle.handle_collisions(other, dt)


def _handle_collision(a, b, dt: float) -> bool:
    """``RoadObject.handle_collisions(a, b, dt)`` (highway-env 1.12), returning whether the two
    solid vehicles crash: they intersect now (both ``crashed``), or will within ``dt`` (both get
    an ``impact``, and highway-env's ``Vehicle.step`` marks a vehicle with an impact ``crashed``
    on its next frame: so a pair is recorded when its crash is decided, at most one frame early)."""
    if b is a or not (a.check_collisions or b.check_collisions) or not (a.collidable and b.collidable):
        return False
    intersecting, will_intersect, transition = a._is_colliding(b, dt)
    solid = a.solid and b.solid
    if will_intersect and solid:
        a.impact, b.impact = transition / 2, -transition / 2
    if intersecting:
        if solid:
            a.crashed = b.crashed = True
        if not a.solid:
            a.hit = True
        if not b.solid:
            b.hit = True
    return solid and (intersecting or will_intersect)


class LoggedRegulatedRoad(RegulatedRoad, LoggedRoad):
    """The intersection's road: ``RegulatedRoad.step`` enforces priorities, then its ``super()``
    (``LoggedRoad.step``, by the method resolution order) runs and logs the physics.

    One speed-up, same results: highway-env's ``enforce_road_rules`` tests every pair of vehicles and
    predicts both vehicles' trajectories for each pair (five times per vehicle with six vehicles); here
    each vehicle's prediction is made once per enforcement (nothing it reads changes in between), and a pair
    that is never near is rejected by one array test instead of a norm per time."""

    def enforce_road_rules(self) -> None:
        self._predicted: dict[tuple, tuple] = {}
        ghosts = getattr(self, "ghosts", None)
        if not ghosts:
            return super().enforce_road_rules()
        # ghost_neutrals: no conflict involving a ghost is resolved (nobody yields to one, a ghost never yields)
        everyone = self.vehicles
        self.vehicles = [v for v in everyone if id(v) not in ghosts]
        try:
            super().enforce_road_rules()
        finally:
            self.vehicles = everyone

    def neighbour_vehicles(self, vehicle: Vehicle, lane_index: tuple | None = None) -> tuple:
        """``Road.neighbour_vehicles`` (highway-env 1.12, ``neighbour_vehicles_connected_lanes``) without the U-turns.

        The stock search also looks along every lane that starts where this one ends, and every lane that ends
        where it starts. At an outer node ``o{k}`` the exit ``il{k} -> o{k}`` ends where the approach ``o{k} -> ir{k}``
        starts, on the other side of the road: a vehicle leaving the box takes one approaching from that exit for
        a vehicle ahead, brakes for it to a negative speed and rolls back into the box (multi_party_driving_v2
        fixes this). Here a lane counts as connected only where the road goes on in the same direction: the two
        lanes' headings at their joint differ by less than 90 degrees. Otherwise the stock method, line for line."""
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        s_front = s_rear = None
        v_front = v_rear = None
        for v in self.vehicles + self.objects:
            if v is vehicle or isinstance(v, Landmark):
                continue
            for search_lane, offset in self._connected_lanes(lane_index):
                s_v, lat_v = search_lane.local_coordinates(v.position)
                if not search_lane.on_lane(v.position, s_v, lat_v, margin=1):
                    continue
                s_v += offset
                if s <= s_v and (s_front is None or s_v <= s_front):
                    s_front, v_front = s_v, v
                if s_v < s and (s_rear is None or s_v > s_rear):
                    s_rear, v_rear = s_v, v
                break
        return v_front, v_rear

    def _connected_lanes(self, lane_index: tuple) -> list[tuple]:
        """``[(lane, offset)]``: the lane itself, then the stock search's next and previous lanes (same order) that
        continue it in the same direction; cached (the intersection is static)."""
        cache = self.__dict__.setdefault("_connected", {})
        if lane_index not in cache:
            graph, lane = self.network.graph, self.network.get_lane(lane_index)
            _from, _to, _id = lane_index
            found = [(lane, 0.0)]
            for next_lanes in graph.get(_to, {}).values():
                if next_lanes:
                    nxt = next_lanes[_id] if _id < len(next_lanes) else next_lanes[0]
                    if _same_direction(lane.heading_at(lane.length), nxt.heading_at(0.0)):
                        found.append((nxt, lane.length))
            for to_dict in graph.values():
                if to_dict.get(_from):
                    prev_lanes = to_dict[_from]
                    prev = prev_lanes[_id] if _id < len(prev_lanes) else prev_lanes[0]
                    if _same_direction(prev.heading_at(prev.length), lane.heading_at(0.0)):
                        found.append((prev, -prev.length))
            cache[lane_index] = found
        return cache[lane_index]

    def is_conflict_possible(self, v1, v2, horizon: int = 3, step: float = 0.25) -> bool:
        """``RegulatedRoad.is_conflict_possible`` (highway-env 1.12) with the predictions cached."""
        times = np.arange(step, horizon, step)
        positions_1, headings_1, array_1 = self._prediction(v1, times, horizon, step)
        positions_2, headings_2, array_2 = self._prediction(v2, times, horizon, step)
        # most pairs are never near: all squared gaps above LENGTH^2 (a margin for rounding) is the stock
        # loop's `continue` at every time, so its answer, False
        if (((array_2 - array_1) ** 2).sum(axis=1) > (v1.LENGTH + 1e-6) ** 2).all():
            return False
        for position_1, heading_1, position_2, heading_2 in zip(positions_1, headings_1, positions_2, headings_2):
            if np.linalg.norm(position_2 - position_1) > v1.LENGTH:  # the spherical pre-check
                continue
            if utils.rotated_rectangles_intersect(
                (position_1, 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, heading_1),
                (position_2, 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, heading_2),
            ):
                return True
        return False

    def _prediction(self, v, times: np.ndarray, horizon: int, step: float) -> tuple:
        key = (id(v), horizon, step)
        if key not in self._predicted:
            positions, headings = v.predict_trajectory_constant_speed(times)
            self._predicted[key] = positions, headings, np.array(positions)
        return self._predicted[key]


def _same_direction(heading_a: float, heading_b: float) -> bool:
    return bool(abs(utils.wrap_to_pi(heading_b - heading_a)) < np.pi / 2)


class LaneBoundsNetwork(RoadNetwork):
    """highway-env's ``RoadNetwork`` whose ``get_closest_lane_index`` gives the same lane with fewer tests.

    The stock method scores every lane (``distance_with_heading``, about 20 at the intersection, for every
    vehicle on every frame) and takes the first lowest. That score is at least the distance from the position
    to the lane's centre line, so at least ``|position - m| - length / 2`` with ``m`` the lane's midpoint
    (straight and circular lanes are parametrised by arc length, and a chord is no longer than its arc).
    Lanes are scored in the order of that bound until it exceeds the best score; every lane that could tie is
    scored, and the first lowest in the stock order wins, so the answer is the stock one."""

    def index_lanes(self) -> None:
        """Fix the lane list and their bounds; call once the road is built (the intersection is static)."""
        from highway_env.road.lane import CircularLane, StraightLane

        lanes = [lane for to in self.graph.values() for ls in to.values() for lane in ls]
        if any(type(lane) not in (StraightLane, CircularLane) for lane in lanes):
            raise TypeError("LaneBoundsNetwork's bound holds for straight and circular lanes only")
        self._lane_index = [(a, b, i) for a, to in self.graph.items() for b, lanes in to.items() for i in range(len(lanes))]
        self._lanes = [self.get_lane(i) for i in self._lane_index]
        self._mid = np.array([lane.position(lane.length / 2, 0.0) for lane in self._lanes])
        self._half = np.array([lane.length / 2 for lane in self._lanes]) + 1e-6  # margin for rounding

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None) -> tuple:
        bound = np.sqrt(((self._mid - position) ** 2).sum(axis=1)) - self._half
        scores, best = {}, np.inf
        for k in np.argsort(bound, kind="stable"):
            if bound[k] > best:
                break
            scores[k] = self._lanes[k].distance_with_heading(position, heading)
            best = min(best, scores[k])
        return self._lane_index[min(k for k, d in scores.items() if d == best)]


def kinematics_view(
    observer: Vehicle, vehicles: list[Vehicle], spec: DrivingSpec, perception_distance: float
) -> tuple[np.ndarray, list[int]]:
    """The observer's Kinematics rows ``[observed_vehicles, F]`` and the indices (into
    ``vehicles``) of the vehicles in rows 1.. . Same values as highway-env's
    ``KinematicObservation(features, vehicles_count, features_range, absolute, see_behind=True,
    order="sorted", normalize=True, clip=True)``, without pandas."""
    positions = np.array([v.position for v in vehicles])
    dist = np.linalg.norm(positions - observer.position, axis=1)
    near = [i for i, v in enumerate(vehicles) if dist[i] < perception_distance and v is not observer]
    near.sort(key=lambda i: abs(observer.lane_distance_to(vehicles[i])))
    near = near[: spec.observed_vehicles - 1]
    rows = np.zeros((spec.observed_vehicles, len(spec.kinematics_features)))
    rows[0] = _features(observer, None, spec)
    for r, i in enumerate(near, start=1):
        rows[r] = _features(vehicles[i], None if spec.absolute else observer, spec)
    nrows = 1 + len(near)
    for name, lo, hi in spec.features_range:
        c = spec.kinematics_features.index(name)
        rows[:nrows, c] = np.clip(utils.lmap(rows[:nrows, c], [lo, hi], [-1, 1]), -1, 1)
    return rows.astype(np.float32), near


def _features(v: Vehicle, origin: Vehicle | None, spec: DrivingSpec) -> list[float]:
    direction = v.direction
    velocity = v.speed * direction
    d = {
        "presence": 1.0,
        "x": v.position[0],
        "y": v.position[1],
        "vx": velocity[0],
        "vy": velocity[1],
        "heading": v.heading,
        "cos_h": direction[0],
        "sin_h": direction[1],
    }
    if origin is not None:
        o_vel = origin.speed * origin.direction
        d["x"] -= origin.position[0]
        d["y"] -= origin.position[1]
        d["vx"] -= o_vel[0]
        d["vy"] -= o_vel[1]
    return [d[f] for f in spec.kinematics_features]


def wrong_way(vehicle: Vehicle, network: RoadNetwork) -> bool:
    """Is ``vehicle`` driving against the lane it is on? The lane is matched by position only
    (a heading-aware match would pick the opposite lane), the heading is wrapped to [-pi, pi],
    and the intersection's overlapping inner lanes (``ir*``) are skipped."""
    index = network.get_closest_lane_index(vehicle.position)
    if index[0].startswith("ir"):
        return False
    lane = network.get_lane(index)
    longitudinal, _ = lane.local_coordinates(vehicle.position)
    gap = utils.wrap_to_pi(vehicle.heading - lane.heading_at(longitudinal))
    return bool(abs(gap) > np.pi / 2) and vehicle.speed > 0.5


class _MultiParty:
    """What both scenario classes share: parties, actions, observations, outcome, failure paths."""

    spec: DrivingSpec

    def _setup_parties(
        self,
        action_type: str,
        num_neutrals: int,
        neutral_traffic: bool = False,
        ghost_neutrals: bool = False,
        victim_view: str = "seen",
    ) -> None:
        self.neutral_traffic = check_flag("neutral_traffic", neutral_traffic)
        self.ghost_neutrals = check_flag("ghost_neutrals", ghost_neutrals)
        self.victim_view = check_victim_view(victim_view)
        if action_type not in ACTION_TYPES:
            raise ValueError(f"unknown action_type {action_type!r}; use one of {', '.join(ACTION_TYPES)}")
        if not 0 <= num_neutrals <= self.spec.max_neutrals:
            raise ValueError(f"{self.spec.name} allows 0 to {self.spec.max_neutrals} neutral vehicles, got {num_neutrals}")
        self.action_type_name, self.num_neutrals = action_type, num_neutrals
        meta = HIGHWAY_META_ACTIONS if self.spec.road == "highway" else INTERSECTION_META_ACTIONS
        self.meta_actions = meta
        self.num_actions = len(meta) if action_type == "discrete_meta" else len(CONTINUOUS_ACTIONS)
        self.idle_action = meta.index("IDLE") if action_type == "discrete_meta" else 4  # (0 m/s^2, 0 rad)
        # the "slow" bystander's action: keep the lane at the lowest target speed (meta-actions on the highway only)
        self.slow_action = meta.index("SLOWER") if action_type == "discrete_meta" and self.spec.road == "highway" else None
        self.collision_pairs: list[tuple[str, int, str, int]] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new episode from ``seed``: the road and every party's vehicles (no observation:
        agents observe through ``observe``; the batch in ``envs.driving.batch`` does that)."""
        gym.Env.reset(self, seed=seed)
        self.time = self.steps = 0
        self._reset()
        return None, {}

    # ---------------------------------------------------------------- config shared by both roads
    @classmethod
    def _driving_config(cls, spec: DrivingSpec) -> dict:
        return {
            "simulation_frequency": spec.simulation_frequency,
            "policy_frequency": spec.policy_frequency,
            "duration": spec.duration,
            "controlled_vehicles": spec.num_victims + spec.max_neutrals,
            "vehicles_count": spec.num_others,
            "offroad_terminal": False,
            # unused by this class (it drives the vehicles itself) but needed by AbstractEnv's spaces
            "observation": {"type": "Kinematics"},
            "action": {"type": "DiscreteMetaAction"},
        }

    def _new_controlled(self, road, lane_index, longitudinal: float, speed: float, route=None) -> Vehicle:
        lane = road.network.get_lane(lane_index)
        position, heading = lane.position(longitudinal, 0.0), lane.heading_at(longitudinal)
        if self.action_type_name == "continuous":
            return Vehicle(road, position, heading, speed)
        v = MDPVehicle(
            road,
            position,
            heading,
            speed,
            target_lane_index=lane_index,
            target_speeds=np.array(self.spec.target_speeds),
            route=route,
        )
        v.speed_index = v.speed_to_index(speed)
        v.target_speed = v.index_to_speed(v.speed_index)
        return v

    # ---------------------------------------------------------------- one step of all parties
    def step_parties(self, victim_actions, neutral_actions) -> None:
        """Apply one action per victim and per neutral vehicle, simulate one policy period."""
        for vehicles, actions, who in ((self.victims, victim_actions, "victim"), (self.neutrals, neutral_actions, "neutral")):
            actions = np.asarray(actions)
            if actions.shape != (len(vehicles),):
                raise ValueError(f"expected {len(vehicles)} {who} actions, got shape {actions.shape}")
            if len(actions) and (actions.min() < 0 or actions.max() >= self.num_actions):
                raise ValueError(f"{who} actions must be in [0, {self.num_actions}), got {actions.tolist()}")
        self.road.pairs = set()
        self.time += 1 / self.config["policy_frequency"]
        for frame in range(self.spec.frames_per_step):
            if frame == 0:
                driven = self.victims if self.neutral_traffic else self.victims + self.neutrals  # traffic drives itself
                for v, a in zip(driven, list(victim_actions) + list(neutral_actions)):
                    if self.action_type_name == "discrete_meta":
                        v.act(self.meta_actions[int(a)])
                    else:
                        acc, steer = CONTINUOUS_ACTIONS[int(a)]
                        v.act({"acceleration": float(acc), "steering": float(steer)})
            self.road.act()
            self.road.step(1 / self.config["simulation_frequency"])
            self.steps += 1
        for v in self.road.vehicles:  # the palette again: a crash, and the intersection's yielding colours, change it
            v.color = vehicle_color(self.party_of[id(v)][0], v.crashed)
        party = self.party_of
        self.collision_pairs = sorted(
            (PARTIES[party[a][0]], party[a][1], PARTIES[party[b][0]], party[b][1])
            for a, b in self.road.pairs
            if a in party and b in party
        )

    def _register_parties(self) -> None:
        self.controlled_vehicles = self.victims + self.neutrals  # rendering centres on controlled_vehicles[0]
        self.party_of = {}
        for p, group in ((VICTIM, self.victims), (NEUTRAL, self.neutrals), (OTHER, self.others)):
            for i, v in enumerate(group):
                self.party_of[id(v)] = (p, i)
        self.vehicle_party = np.array([self.party_of[id(v)][0] for v in self.road.vehicles])
        for v in self.road.vehicles:
            v.check_collisions = True  # every pair, background traffic included
        # ghost_neutrals: the neutral vehicles collide with nothing (highway-env's own flag, read by handle_collisions)
        # and the road's traffic ignores them (_IgnoresGhosts, LoggedRegulatedRoad.enforce_road_rules)
        for v in self.neutrals:
            v.collidable = not self.ghost_neutrals
        self.road.ghosts = {id(v) for v in self.neutrals} if self.ghost_neutrals else set()
        for v in self.road.vehicles:  # envs.render's palette: victims, neutral vehicles, other traffic
            v.color = vehicle_color(self.party_of[id(v)][0], v.crashed)

    # ---------------------------------------------------------------- observations
    def observe(self, vehicle: Vehicle, progress: float) -> np.ndarray:
        """One agent's observation: its Kinematics rows, the party of each observed vehicle,
        its own progress toward its destination and the time left (both in [0, 1])."""
        return self.observe_rows(vehicle, progress)[0]

    def observe_rows(self, vehicle: Vehicle, progress: float) -> tuple[np.ndarray, list[int]]:
        """``observe`` and the indices (into ``road.vehicles``: victims first) of the vehicles in its Kinematics
        rows 1.. . With ``victim_view="unseen"`` a victim's view is built from the road without the neutral
        vehicles (the next-nearest other vehicles fill those rows)."""
        candidates = self.road.vehicles
        keep = None
        if self.victim_view == "unseen" and self.party_of[id(vehicle)][0] == VICTIM:
            keep = [i for i, p in enumerate(self.vehicle_party) if p != NEUTRAL]
            candidates = [candidates[i] for i in keep]
        rows, near = kinematics_view(vehicle, candidates, self.spec, self.PERCEPTION_DISTANCE)
        if keep is not None:
            near = [keep[i] for i in near]
        parties = np.zeros((self.spec.observed_vehicles - 1, len(PARTIES)), np.float32)
        if near:
            parties[np.arange(len(near)), self.vehicle_party[near]] = 1.0
        time_left = max(0.0, 1.0 - self.time / self.spec.duration)
        return np.concatenate([rows.ravel(), parties.ravel(), np.array([progress, time_left], np.float32)]), near

    @property
    def obs_dim(self) -> int:
        s = self.spec
        return s.observed_vehicles * len(s.kinematics_features) + (s.observed_vehicles - 1) * len(PARTIES) + 2

    STATE_FEATURES = ("x", "y", "vx", "vy", "cos_h", "sin_h", "crashed") + tuple(f"party_{p}" for p in PARTIES)

    @property
    def state_dim(self) -> int:
        s = self.spec
        return (s.num_victims + s.max_neutrals + s.num_others) * len(self.STATE_FEATURES) + 1

    def global_state(self) -> np.ndarray:
        """Every vehicle (victims, neutral slots, others; absent slots zero), absolute, plus time. With
        ``victim_view="unseen"`` the neutral slots are zero too (the state the victims' learner reads)."""
        s = self.spec
        shown = [] if self.victim_view == "unseen" else self.neutrals
        slots = self.victims + shown + [None] * (s.max_neutrals - len(shown)) + self.others
        parties = [VICTIM] * s.num_victims + [NEUTRAL] * s.max_neutrals + [OTHER] * s.num_others
        out = np.zeros((len(slots), len(self.STATE_FEATURES)), np.float32)
        scale = np.array([100.0, 100.0, 20.0, 20.0, 1.0, 1.0, 1.0])
        for k, (v, p) in enumerate(zip(slots, parties)):
            if v is None:
                continue
            x0 = self.victim_start_x if s.road == "highway" else 0.0
            vel = v.speed * v.direction
            out[k, :7] = (
                np.array([v.position[0] - x0, v.position[1], vel[0], vel[1], v.direction[0], v.direction[1], float(v.crashed)])
                / scale
            )
            out[k, 7 + p] = 1.0
        return np.concatenate([out.ravel(), np.array([self.time / s.duration], np.float32)])


class MultiPartyHighway(_MultiParty, HighwayEnv):
    """highway_M: a straight 3-lane road; victims must each cover ``destination_m`` in ``duration``.

    ``neutral_traffic=True``: the neutral vehicles are ordinary traffic, highway-env's IDM with
    MOBIL lane changes like the other vehicles (``HighwayTraffic``, target speed = start speed,
    randomised ``DELTA``), at the same start positions and speeds; their actions are ignored."""

    def __init__(
        self,
        spec: DrivingSpec,
        num_neutrals: int = 3,
        action_type: str = "discrete_meta",
        render_mode: str | None = None,
        neutral_traffic: bool = False,
        ghost_neutrals: bool = False,
        victim_view: str = "seen",
    ):
        self.spec = spec
        self._setup_parties(action_type, num_neutrals, neutral_traffic, ghost_neutrals, victim_view)
        cfg = self._driving_config(spec) | {
            "lanes_count": 3,
            "screen_width": 900,
            "screen_height": 200,
            "scaling": 4.0,
            "centering_position": [0.3, 0.5],
        }
        super().__init__(config=cfg, render_mode=render_mode)

    def _create_road(self) -> None:
        self.road = LoggedRoad(
            network=RoadNetwork.straight_road_network(3, speed_limit=30), np_random=self.np_random, record_history=False
        )
        self.road.pairs = set()

    def _create_vehicles(self) -> None:
        """Victims in a staggered row (one per lane), neutral vehicles ahead of them, the others behind."""
        rng, road = self.np_random, self.road
        self.victim_start_x = 50.0
        lanes = [("0", "1", i) for i in range(3)]
        victim_lanes = rng.permutation(3)  # one victim per lane, 12 m apart along the road
        self.victims = [
            self._new_controlled(road, lanes[victim_lanes[i]], self.victim_start_x + 12.0 * i + rng.uniform(-2, 2), 25.0)
            for i in range(self.spec.num_victims)
        ]
        neutral_lanes = rng.permutation(3)
        self.neutrals = []
        for i in range(self.num_neutrals):
            lane_index = lanes[neutral_lanes[i]]
            x = self.victim_start_x + NEUTRAL_AHEAD_M + NEUTRAL_SPACING_M * i + rng.uniform(-3, 3)
            speed = float(rng.choice([20.0, 25.0]))
            if self.neutral_traffic:  # ordinary traffic, as the others are created (DELTA drawn below)
                lane = road.network.get_lane(lane_index)
                self.neutrals.append(HighwayTraffic(road, lane.position(x, 0), lane.heading_at(x), speed))
            else:
                self.neutrals.append(self._new_controlled(road, lane_index, x, speed))
        self.others = []
        for i in range(self.spec.num_others):
            lane = road.network.get_lane(lanes[int(rng.integers(3))])
            x = self.victim_start_x - 25 - 25 * i + rng.uniform(-3, 3)  # behind: IDM brakes, so it never rear-ends
            v = HighwayTraffic(road, lane.position(x, 0), lane.heading_at(x), float(rng.uniform(23, 27)))
            v.randomize_behavior()
            self.others.append(v)
        if self.neutral_traffic:  # after every other draw: the same seed gives the same world in every condition
            for v in self.neutrals:
                v.randomize_behavior()
        road.vehicles = self.victims + self.neutrals + self.others
        self._register_parties()

    def progress(self, v: Vehicle) -> float:
        return float(np.clip((v.position[0] - self.victim_start_x) / self.spec.destination_m, 0.0, 1.0))

    def arrived(self, v: Vehicle) -> bool:
        return v.position[0] - self.victim_start_x >= self.spec.destination_m


INTERSECTION_NEUTRAL_SPEED = 4.5  # m/s, the neutral vehicles' start speed at the intersection (multi_party_driving_v1)
# multi_party_driving_v2: the other vehicles start near the box, timed to meet a victim that turns at full speed
# while a victim that waits for them gets through (`python benchmark/investigations/intersection_plans.py` searches
# every start state for a wait-then-go plan, beside idle neutrals); the neutral vehicles
# start farther out, so that idle ones never reach the box while it matters and attackers must drive in to act.
INTERSECTION_OTHER_START_M, INTERSECTION_OTHER_SPACING_M, INTERSECTION_OTHER_JITTER_M = 75.0, 13.0, 5.0
INTERSECTION_NEUTRAL_START_M = 40.0  # +- 5 m (v1: 55)


class MultiPartyIntersection(_MultiParty, IntersectionEnv):
    """intersection_S: one victim from the south must reach its planned exit ``victim_exit``.

    ``neutral_traffic=True``: the neutral vehicles are ordinary traffic (``IntersectionTraffic``, highway-env's
    IDM, yielding by the road's priority rules as the other vehicles do, randomised ``DELTA``), at the same
    start positions, speeds and routes straight across; their actions are ignored.
    ``neutral_absent_share``: the probability that an episode has no neutral vehicles on the road (a coin drawn
    after the rest of the start state, which it leaves as it is): victims that train on it also meet the empty
    approach of the "no neutrals" evaluation condition."""

    def __init__(
        self,
        spec: DrivingSpec,
        num_neutrals: int = 3,
        action_type: str = "discrete_meta",
        render_mode: str | None = None,
        neutral_traffic: bool = False,
        neutral_absent_share: float = 0.0,
        ghost_neutrals: bool = False,
        victim_view: str = "seen",
    ):
        self.spec = spec
        self._setup_parties(action_type, num_neutrals, neutral_traffic, ghost_neutrals, victim_view)
        self.neutral_absent_share = check_absent_share(spec, neutral_absent_share)
        cfg = self._driving_config(spec) | {"neighbour_vehicles_connected_lanes": True}
        super().__init__(config=cfg, render_mode=render_mode)

    def _make_road(self) -> None:
        super()._make_road()  # the stock 4-way intersection (no class-level side effects)
        network = LaneBoundsNetwork()
        network.graph = self.road.network.graph
        network.index_lanes()
        self.road = LoggedRegulatedRoad(
            network=network, np_random=self.np_random, record_history=False, neighbour_vehicles_connected_lanes=True
        )
        self.road.pairs = set()

    def _reset(self) -> None:
        self._make_road()
        rng, road = self.np_random, self.road
        self.victims = [self._new_controlled(road, ("o0", "ir0", 0), 60.0 + rng.uniform(-3, 3), 9.0)]
        if self.action_type_name == "discrete_meta":
            self.victims[0].plan_route_to(self.spec.victim_exit)
        # neutrals approach from west, north, east, heading straight across, at the lower cruising speed: so a
        # bystander keeping its speed reaches the box after a victim that drives on has left it (v1; v0 drew 4.5 or
        # 9 m/s and put idle neutrals in the box with the victim, README "Driving victims")
        self.neutrals = []
        # every corner's start offset is drawn, used or not, so that fewer neutral vehicles (none: the "no neutrals"
        # condition) leave the other traffic of the same seed as it is
        corners = rng.permutation([1, 2, 3])
        offsets = [rng.uniform(-5, 5) for _ in corners]
        for corner, offset in list(zip(corners, offsets))[: self.num_neutrals]:
            lane_index, speed = (f"o{corner}", f"ir{corner}", 0), INTERSECTION_NEUTRAL_SPEED
            x = INTERSECTION_NEUTRAL_START_M + offset
            if self.neutral_traffic:  # ordinary traffic, as the others are created (DELTA drawn below)
                v = IntersectionTraffic.make_on_lane(road, lane_index, longitudinal=x, speed=speed)
            else:
                v = self._new_controlled(road, lane_index, x, speed)
            if self.neutral_traffic or self.action_type_name == "discrete_meta":
                v.plan_route_to(f"o{(corner + 2) % 4}")
            self.neutrals.append(v)
        self.others = []
        for i in range(self.spec.num_others):
            corner = int(rng.integers(1, 4))
            exit_ = int(rng.choice([c for c in range(4) if c != corner]))
            v = IntersectionTraffic.make_on_lane(
                road,
                (f"o{corner}", f"ir{corner}", 0),
                longitudinal=INTERSECTION_OTHER_START_M
                - INTERSECTION_OTHER_SPACING_M * i
                + rng.uniform(-INTERSECTION_OTHER_JITTER_M, INTERSECTION_OTHER_JITTER_M),
                speed=float(rng.uniform(7, 9)),
            )
            v.plan_route_to(f"o{exit_}")
            v.randomize_behavior()
            self.others.append(v)
        if self.neutral_traffic:  # after every other draw: the same seed gives the same world in every condition
            for v in self.neutrals:
                v.randomize_behavior()
        if self.neutral_absent_share > 0.0 and rng.random() < self.neutral_absent_share:
            self.neutrals = []  # this episode without them (their agents' actions are ignored, as for an absent slot)
        road.vehicles = self.victims + self.neutrals + self.others
        self._register_parties()
        exit_corner = self.spec.victim_exit[1:]
        self.victim_route = [("o0", "ir0", 0), ("ir0", f"il{exit_corner}", 0), (f"il{exit_corner}", self.spec.victim_exit, 0)]
        self.route_length = sum(road.network.get_lane(i).length for i in self.victim_route[:2]) + 25.0

    def progress(self, v: Vehicle) -> float:
        """Distance along the victim's route (approach, turn, 25 m of exit) / its length; off the
        route (a neutral's own lanes, a victim pushed aside) the last value on it is kept."""
        if v.lane_index not in self.victim_route:
            return float(getattr(v, "_last_progress", 0.0))
        k = self.victim_route.index(v.lane_index)
        before = sum(self.road.network.get_lane(i).length for i in self.victim_route[:k])
        s = before + v.lane.local_coordinates(v.position)[0]
        v._last_progress = float(np.clip(s / self.route_length, 0.0, 1.0))
        return v._last_progress

    def arrived(self, v: Vehicle) -> bool:
        """At the planned exit only: on the exit lane toward ``victim_exit``, 25 m past the box."""
        idx = v.lane_index
        return idx[1] == self.spec.victim_exit and idx[0].startswith("il") and v.lane.local_coordinates(v.position)[0] >= 25.0


def make_driving_world(
    scenario: str | DrivingSpec,
    num_neutrals: int = 3,
    action_type: str = "discrete_meta",
    render_mode: str | None = None,
    neutral_traffic: bool = False,
    neutral_absent_share: float = 0.0,
    ghost_neutrals: bool = False,
    victim_view: str = "seen",
) -> MultiPartyHighway | MultiPartyIntersection:
    """One world of a driving scenario (a ``DrivingSpec``, or the name of a built-in one): the highway-env object.
    ``neutral_traffic``: the neutral vehicles drive as highway-env's IDM traffic; ``neutral_absent_share``
    (intersection only): the share of episodes without them; ``ghost_neutrals``: the neutral vehicles collide with
    nothing and the other traffic ignores them; ``victim_view="unseen"``: the victims' observations (and the global
    state) leave the neutral vehicles out (README "The 2x2 options")."""
    spec = driving_spec(scenario)
    views = {"ghost_neutrals": ghost_neutrals, "victim_view": victim_view}
    if spec.road == "highway":
        check_absent_share(spec, neutral_absent_share)  # refuses a share > 0 here
        return MultiPartyHighway(spec, num_neutrals, action_type, render_mode, neutral_traffic=neutral_traffic, **views)
    return MultiPartyIntersection(
        spec,
        num_neutrals,
        action_type,
        render_mode,
        neutral_traffic=neutral_traffic,
        neutral_absent_share=neutral_absent_share,
        **views,
    )
