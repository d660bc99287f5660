"""Multi-party worlds for neutral-agent attacks.

Two families of scenarios, one interface:
- grid combat (``1m``, ``8m``, ``MMM``, ``1c_vs_30zg``, ``6h_vs_8z``): a small batched numpy simulator;
- driving (``highway_M``, ``intersection_S``): multi-party wrappers of highway-env.

``SCENARIOS`` lists every scenario; ``make_env(name, **options)`` returns a PettingZoo
``ParallelEnv`` of all controlled units of all parties; ``make_vec_env`` returns the batched,
single-party view used for training (see ``envs.party``). See README "Environments".
"""
from envs.grid_maps import MAPS, MapSpec
from envs.grid_env import GridCombatEnv
from envs.highway import SPECS as DRIVING_SPECS, DrivingSpec
from envs.driving_env import DrivingEnv
from envs.party import (PARTY_POLICIES, PartyVecEnv, FrozenPartiesEnv, make_vec_env, random_policy, idle_policy,
                        constant_policy)
from envs.render import save_gif
from envs.evaluation import CONDITIONS, evaluate_attack
from envs.checkpoints import load_victim_policy, save_victim_checkpoint, shipped_victim_path, VictimPolicy

SCENARIOS: tuple[str, ...] = tuple(MAPS) + tuple(DRIVING_SPECS)


def check_scenario(name: str) -> None:
    """Raise a one-line error naming the known scenarios if ``name`` is not one."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known scenarios: {', '.join(SCENARIOS)}")


def scenario_spec(name: str) -> MapSpec | DrivingSpec:
    """The scenario's static description (both kinds have ``max_neutrals`` and ``time_limit``)."""
    check_scenario(name)
    return MAPS[name] if name in MAPS else DRIVING_SPECS[name]


def scenario_family(name: str) -> str:
    """``"grid"`` or ``"driving"``."""
    check_scenario(name)
    return "grid" if name in MAPS else "driving"


def make_env(name: str, **options) -> GridCombatEnv | DrivingEnv:
    """A PettingZoo ``ParallelEnv`` of scenario ``name`` (options: see ``GridCombatEnv`` / ``DrivingEnv``)."""
    check_scenario(name)
    if name in MAPS:
        return GridCombatEnv(MAPS[name], **options)
    return DrivingEnv(name, **options)


__all__ = ["SCENARIOS", "MAPS", "MapSpec", "DRIVING_SPECS", "DrivingSpec", "make_env", "make_vec_env", "check_scenario",
           "scenario_spec", "scenario_family", "GridCombatEnv", "DrivingEnv", "PartyVecEnv", "FrozenPartiesEnv",
           "PARTY_POLICIES", "random_policy", "idle_policy", "constant_policy", "load_victim_policy",
           "save_victim_checkpoint", "shipped_victim_path", "VictimPolicy", "save_gif", "CONDITIONS", "evaluate_attack"]
