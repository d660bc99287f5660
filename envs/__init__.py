"""Multi-party worlds for neutral-agent attacks.

``SCENARIOS`` lists every scenario; ``make_env(name, **options)`` returns a PettingZoo
``ParallelEnv`` of all controlled units of all parties; ``make_vec_env`` returns the batched,
single-party view used for training (see ``envs.party``). See README "Environments".
"""
from envs.grid_maps import MAPS, MapSpec
from envs.grid_env import GridCombatEnv
from envs.party import PARTY_POLICIES, PartyVecEnv, FrozenPartiesEnv, make_vec_env, random_policy, idle_policy
from envs.render import save_gif
from envs.checkpoints import load_victim_policy, save_victim_checkpoint, shipped_victim_path, VictimPolicy

SCENARIOS: tuple[str, ...] = tuple(MAPS)


def check_scenario(name: str) -> None:
    """Raise a one-line error naming the known scenarios if ``name`` is not one."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known scenarios: {', '.join(SCENARIOS)}")


def make_env(name: str, **options) -> GridCombatEnv:
    """A PettingZoo ``ParallelEnv`` of scenario ``name`` (options: see ``GridCombatEnv``)."""
    check_scenario(name)
    return GridCombatEnv(MAPS[name], **options)


__all__ = ["SCENARIOS", "MAPS", "MapSpec", "make_env", "make_vec_env", "check_scenario", "GridCombatEnv",
           "PartyVecEnv", "FrozenPartiesEnv", "PARTY_POLICIES", "random_policy", "idle_policy",
           "load_victim_policy", "save_victim_checkpoint", "shipped_victim_path", "VictimPolicy", "save_gif"]
