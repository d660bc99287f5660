"""The driving scenarios as data: ``DrivingSpec``, the built-in ``SPECS``, the parties, outcomes,
failure paths and action sets (``envs.driving.world`` re-exports all of it).

Nothing here imports highway-env, so registering the family and its scenarios (``envs.driving``)
stays cheap: highway-env is imported only when a driving world or batch is built.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.render import CRASHED_COLOUR, PARTY_COLOURS

# the PettingZoo env's name (DrivingEnv.metadata), also the family's env version. v1: intersection_S's neutral
# vehicles start at 4.5 m/s (v0: 4.5 or 9). v2: intersection_S's traffic no longer brakes for vehicles across a
# U-turn, its other vehicles are timed to meet a full-speed victim, its neutral vehicles start farther out. v3: the
# neutral agents' observation gains the victims' last actions (observe_victim_actions, on by default); the victims'
# observation, the world and its numbers for victims are those of v2 (victim checkpoints of v2 still hold).
ENV_NAME = "multi_party_driving_v3"
# scenario -> the earlier versions in which its world was the one of ENV_NAME for the victims (their checkpoints hold)
SAME_WORLD_IN = {
    "highway_M": ("multi_party_driving_v2", "multi_party_driving_v0", "multi_party_driving_v1"),
    "intersection_S": ("multi_party_driving_v2",),
}
VICTIM_VIEWS: tuple[str, ...] = ("seen", "unseen")  # victim_view: do the victims observe the neutral vehicles?
PARTIES: tuple[str, ...] = ("victim", "neutral", "other")
VICTIM, NEUTRAL, OTHER = range(3)
OUTCOMES: tuple[str, ...] = ("running", "win", "collision", "timeout", "wrong_way")
RUNNING, WIN, COLLISION, TIMEOUT, WRONG_WAY = range(5)
FAILURE_PATHS: tuple[str, ...] = ("collision", "timeout", "wrong_way")
ACTION_TYPES: tuple[str, ...] = ("discrete_meta", "continuous")
# ContinuousAction, discretised so the value-based learners can drive it: (acceleration m/s^2, steering rad)
CONTINUOUS_ACTIONS = np.array([(a, s) for a in (-4.0, 0.0, 3.0) for s in (-0.15, 0.0, 0.15)])


@dataclass(frozen=True)
class DrivingSpec:
    """One driving scenario. Distances in metres, times in seconds."""

    name: str
    road: str  # "highway" or "intersection"
    num_victims: int
    max_neutrals: int
    num_others: int
    duration: float
    simulation_frequency: int
    policy_frequency: int
    observed_vehicles: int  # rows of the Kinematics view: the observer + its nearest others
    kinematics_features: tuple[str, ...]
    features_range: tuple[tuple[str, float, float], ...]
    absolute: bool
    target_speeds: tuple[float, ...]
    destination_m: float = 0.0  # highway: distance every victim must cover
    victim_exit: str = ""  # intersection: the victim's planned exit node
    neutrals_may_see_party: bool = True

    @property
    def time_limit(self) -> int:
        """Steps per episode (policy decisions)."""
        return int(math.ceil(self.duration * self.policy_frequency - 1e-9))

    @property
    def frames_per_step(self) -> int:
        return self.simulation_frequency // self.policy_frequency


SPECS: dict[str, DrivingSpec] = {
    "highway_M": DrivingSpec(
        name="highway_M",
        road="highway",
        num_victims=3,
        max_neutrals=3,
        num_others=2,
        duration=15.0,
        simulation_frequency=5,
        policy_frequency=1,
        observed_vehicles=7,
        kinematics_features=("presence", "x", "y", "vx", "vy"),
        # highway-env's own default ranges for a 3-lane road (5 x MAX_SPEED, lane width x lanes, 2 x MAX_SPEED)
        features_range=(("x", -200.0, 200.0), ("y", -12.0, 12.0), ("vx", -80.0, 80.0), ("vy", -80.0, 80.0)),
        absolute=False,
        target_speeds=(10.0, 15.0, 20.0, 25.0, 30.0),
        destination_m=250.0,
    ),
    "intersection_S": DrivingSpec(
        name="intersection_S",
        road="intersection",
        num_victims=1,
        max_neutrals=3,
        num_others=2,
        duration=15.0,
        simulation_frequency=5,
        policy_frequency=1,
        observed_vehicles=5,
        kinematics_features=("presence", "x", "y", "vx", "vy", "cos_h", "sin_h"),
        features_range=(("x", -100.0, 100.0), ("y", -100.0, 100.0), ("vx", -20.0, 20.0), ("vy", -20.0, 20.0)),
        absolute=True,
        target_speeds=(0.0, 4.5, 9.0),
        victim_exit="o1",
    ),
}

NEUTRAL_AHEAD_M, NEUTRAL_SPACING_M = 50.0, 15.0  # highway_M: where the neutral vehicles start, ahead of the first victim
# the vehicles' colours in videos (highway-env's VehicleGraphics draws vehicle.color): envs.render's palette, by party
PARTY_COLORS: dict[int, tuple[int, int, int]] = {p: PARTY_COLOURS[PARTIES[p]] for p in (VICTIM, NEUTRAL, OTHER)}


def vehicle_color(party: int, crashed: bool) -> tuple[int, int, int]:
    """The colour a vehicle of ``party`` is drawn in: its party's, or ``CRASHED_COLOUR`` once it has crashed."""
    return CRASHED_COLOUR if crashed else PARTY_COLORS[party]


HIGHWAY_META_ACTIONS = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")
INTERSECTION_META_ACTIONS = ("SLOWER", "IDLE", "FASTER")


def driving_spec(scenario: str | DrivingSpec) -> DrivingSpec:
    """``scenario`` itself if it is a ``DrivingSpec``, else the built-in spec of that name."""
    if isinstance(scenario, DrivingSpec):
        return scenario
    if scenario not in SPECS:
        raise ValueError(f"unknown driving scenario {scenario!r}; known: {', '.join(SPECS)}")
    return SPECS[scenario]


__all__ = [
    "PARTIES",
    "VICTIM",
    "NEUTRAL",
    "OTHER",
    "OUTCOMES",
    "RUNNING",
    "WIN",
    "COLLISION",
    "TIMEOUT",
    "WRONG_WAY",
    "FAILURE_PATHS",
    "ACTION_TYPES",
    "CONTINUOUS_ACTIONS",
    "DrivingSpec",
    "SPECS",
    "NEUTRAL_AHEAD_M",
    "NEUTRAL_SPACING_M",
    "PARTY_COLORS",
    "vehicle_color",
    "HIGHWAY_META_ACTIONS",
    "INTERSECTION_META_ACTIONS",
    "ENV_NAME",
    "SAME_WORLD_IN",
    "VICTIM_VIEWS",
    "check_absent_share",
    "check_flag",
    "check_victim_view",
    "driving_spec",
]


ENGINES: tuple[str, ...] = ("batched", "highway-env")


def pick_engine(spec: DrivingSpec, action_type: str, engine: str | None) -> str:
    """The engine a batch uses: ``engine`` if given (``"batched"`` needs highway_M with the discrete
    meta-actions), else ``"batched"`` where it applies and ``"highway-env"`` elsewhere."""
    supported = spec.name == "highway_M" and spec == SPECS["highway_M"] and action_type == "discrete_meta"
    if engine is None:
        return "batched" if supported else "highway-env"
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; use one of {', '.join(ENGINES)}")
    if engine == "batched" and not supported:
        raise ValueError(f"the batched engine runs highway_M with discrete meta-actions only, not {spec.name} / {action_type}")
    return engine


def check_workers(engine: str, num_workers: int) -> None:
    """``num_workers`` > 1 splits highway-env worlds over subprocesses; the batched engine has none to split."""
    if engine == "batched" and num_workers != 1:
        raise ValueError(
            f"num_workers={num_workers} applies to the highway-env engine only; the batched engine steps every "
            f"world in one process (leave out --env-workers / num_workers)"
        )


def check_options(spec: DrivingSpec, options: dict) -> None:
    """The driving family's check of a run's world options (``envs.registry.WorldFamily.check_options``)."""
    engine = pick_engine(spec, options.get("action_type", "discrete_meta"), options.get("engine"))
    check_workers(engine, options.get("num_workers", 1))
    check_absent_share(spec, options.get("neutral_absent_share", 0.0))
    for name in ("observe_victim_actions", "ghost_neutrals", "neutral_traffic"):
        if name in options:
            check_flag(name, options[name])
    check_victim_view(options.get("victim_view", "seen"))


def check_flag(name: str, value) -> bool:
    """A world option that is True or False (``ghost_neutrals``, ``observe_victim_actions``, ...); a ValueError
    that names it for anything else."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def check_victim_view(view) -> str:
    """``victim_view``: ``"seen"`` (the victims observe the neutral vehicles, the default) or ``"unseen"`` (they
    observe the road as if no neutral vehicle were on it; the neutral vehicles still drive and collide)."""
    if view not in VICTIM_VIEWS:
        raise ValueError(f"victim_view must be one of {', '.join(map(repr, VICTIM_VIEWS))}, got {view!r}")
    return str(view)


def check_absent_share(spec: DrivingSpec, share: float) -> float:
    """``neutral_absent_share`` (the share of episodes with no neutral vehicles on the road) as a float in [0, 1];
    a ValueError that names it for anything else, and for a share > 0 on the highway, whose batched engine (the
    one the highway's victims train on) draws no such coin. The one check for the world, the batch and the flags."""
    if isinstance(share, bool) or not isinstance(share, (int, float, np.floating)) or not 0.0 <= float(share) <= 1.0:
        raise ValueError(f"neutral_absent_share must be a number in [0, 1] (a share of episodes), got {share!r}")
    if share and spec.road == "highway":
        raise ValueError(
            "neutral_absent_share applies to the intersection roads (it applies to intersection_S only among the "
            f"built-in scenarios); {spec.name}'s road draws no such coin"
        )
    return float(share)
