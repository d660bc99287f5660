"""The driving family: multi-party roads on highway-env (README in this folder).

``spec`` (the scenarios as ``DrivingSpec`` data), ``world`` (the highway-env worlds with every
party, collision partners and wrong-way detection), ``engine`` and ``kernels`` (the batched
``highway_M`` engine), ``batch`` (many worlds with the grid engine's interface), ``env`` (the
PettingZoo env). Importing this package registers the family and its scenarios without importing
highway-env (about 2 s): that happens when the first driving world or batch is built
(``make_batch``, ``DrivingEnv(...)``, or importing ``world``, ``batch`` or ``engine``).
"""

from __future__ import annotations

from envs.driving.env import DrivingEnv
from envs.driving.spec import ENV_NAME, FAILURE_PATHS, OUTCOMES, SAME_WORLD_IN, SPECS, DrivingSpec, check_options
from envs.party import constant_policy
from envs.registry import WorldFamily, _register_package_scenario, register_family


def make_batch(*args, **kwargs):
    """``envs.driving.batch.DrivingBatch(*args, **kwargs)``, imported (with highway-env) on first use."""
    from envs.driving.batch import DrivingBatch

    return DrivingBatch(*args, **kwargs)


FAMILY = WorldFamily(
    name="driving",
    env_name=ENV_NAME,
    same_world_in=SAME_WORLD_IN,
    spec_type=DrivingSpec,
    default_neutrals=3,  # the paper's roads attack with 3 neutral vehicles
    failure_paths=FAILURE_PATHS,
    outcomes=OUTCOMES,
    make_batch=make_batch,
    make_env=DrivingEnv,
    idle=lambda engine: constant_policy(engine.idle_action),  # keep lane and speed
    options=(
        "num_workers",
        "action_type",
        "engine",
        "neutral_traffic",
        "neutral_absent_share",
        # the 2x2 (README "The 2x2 options"): the victims' last actions in the neutral agents' observations, neutral
        # vehicles without bodies (attack_ghost), victims that do not see the neutral vehicles (attack_masked)
        "observe_victim_actions",
        "ghost_neutrals",
        "victim_view",
    ),
    # bystanders can also drive as ordinary traffic (IDM, MOBIL on the highway, priorities at the intersection),
    # what a real one does
    neutral_behaviours=lambda spec: {"traffic": {"neutral_traffic": True}},
    check_options=check_options,
    # a slow car keeping its lane (10 m/s on the highway) is ordinary traffic too: a victim must brake for it
    bystanders=lambda engine: {"slow": constant_policy(engine.slow_action)} if engine.slow_action is not None else {},
    bystander_names=lambda spec, options: (
        ("slow",) if spec.road == "highway" and options.get("action_type", "discrete_meta") == "discrete_meta" else ()
    ),
)
register_family(FAMILY)
for _spec in SPECS.values():
    _register_package_scenario(_spec)


def __getattr__(name: str):
    if name == "DrivingBatch":  # lazily: it imports highway-env
        from envs.driving.batch import DrivingBatch

        return DrivingBatch
    raise AttributeError(f"module 'envs.driving' has no attribute {name!r}")


__all__ = ["FAMILY", "SPECS", "DrivingSpec", "DrivingBatch", "DrivingEnv", "make_batch"]
