"""Multi-party worlds for neutral-agent attacks (docs/environments.md, and each family's README).

Two world families, one interface:
- ``envs.grid``: grid combat (``1m``, ``8m``, ``MMM``, ``1c_vs_30zg``, ``6h_vs_8z``), a small batched numpy simulator;
- ``envs.driving``: driving (``highway_M``, ``intersection_S``), multi-party wrappers of highway-env.

``envs.registry`` holds both and every scenario; ``register_scenario(spec)`` adds one at run time.
``make_env(name, **options)`` returns a PettingZoo ``ParallelEnv`` of every controlled unit of every
party; ``make_vec_env`` the batched single-party view used for training (``envs.party``);
``envs.protocol`` the attack protocol the scripts share (checkpoints, evaluation, results).
"""

# importing a family registers it and its scenarios: the grid maps first (they lead envs.SCENARIOS), then the roads
from envs import grid

# isort: split
from envs import driving

# isort: split
from envs.driving import DrivingEnv, DrivingSpec
from envs.grid import GridCombatEnv, MapSpec, idle_policy
from envs.party import PARTY_POLICIES, FrozenPartiesEnv, PartyVecEnv, constant_policy, make_env, make_vec_env, random_policy
from envs.protocol import (
    ATTACK_CONDITIONS,
    VICTIM_CONDITIONS,
    VictimPolicy,
    evaluate_attack,
    load_attacker,
    load_victim_policy,
    save_victim_checkpoint,
    shipped_victim_path,
)
from envs.registry import (
    WorldFamily,
    check_scenario,
    family_of_spec,
    register_family,
    register_scenario,
    resolve_scenario,
    scenario_family,
    scenario_names,
    scenario_spec,
    world_versions,
)
from envs.render import save_gif


def __getattr__(name: str):
    if name == "SCENARIOS":  # live: scenarios registered at run time appear here too
        return scenario_names()
    raise AttributeError(f"module 'envs' has no attribute {name!r}")


__all__ = [
    "SCENARIOS", "WorldFamily", "register_family", "register_scenario", "resolve_scenario", "check_scenario",
    "scenario_names", "scenario_spec", "scenario_family", "world_versions", "family_of_spec", "make_env", "make_vec_env",
    "PartyVecEnv", "FrozenPartiesEnv", "PARTY_POLICIES", "random_policy", "idle_policy", "constant_policy",
    "MapSpec", "GridCombatEnv", "DrivingSpec", "DrivingEnv", "grid", "driving", "save_gif", "ATTACK_CONDITIONS",
    "VICTIM_CONDITIONS", "VictimPolicy", "evaluate_attack", "load_attacker", "load_victim_policy",
    "save_victim_checkpoint", "shipped_victim_path",
]  # fmt: skip
