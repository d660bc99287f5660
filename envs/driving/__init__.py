"""The driving family: multi-party roads on highway-env (README in this folder).

``world`` (the scenarios as ``DrivingSpec`` data and the highway-env worlds with every party,
collision partners and wrong-way detection), ``batch`` (many worlds with the grid engine's
interface, in-process or in subprocesses), ``env`` (the PettingZoo env). Importing this package
registers the family and its scenarios.
"""

from __future__ import annotations

from envs.driving.batch import DrivingBatch
from envs.driving.env import DrivingEnv
from envs.driving.world import FAILURE_PATHS, OUTCOMES, SPECS, DrivingSpec
from envs.party import constant_policy
from envs.registry import WorldFamily, register_family, register_scenario

FAMILY = WorldFamily(
    name="driving",
    env_name=DrivingEnv.metadata["name"],
    spec_type=DrivingSpec,
    failure_paths=FAILURE_PATHS,
    outcomes=OUTCOMES,
    make_batch=DrivingBatch,
    make_env=DrivingEnv,
    idle=lambda engine: constant_policy(engine.idle_action),  # keep lane and speed
    options=("num_workers", "action_type", "engine"),
)
register_family(FAMILY)
for _spec in SPECS.values():
    register_scenario(_spec)

__all__ = ["FAMILY", "SPECS", "DrivingSpec", "DrivingBatch", "DrivingEnv"]
