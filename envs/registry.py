"""The one registry of world families and scenarios.

A *world family* (``grid``, ``driving``) declares once what every other part of the library
reads: its spec type, its batched engine, its PettingZoo env, its failure paths (the per-step
signals of Eq. 1-3), its outcomes, its version and its idle policy. A *scenario* (``8m``,
``highway_M``) is a spec of a family, registered under its name. Nothing outside this module
lists scenarios or branches on the family.

Users add scenarios from their own code, without editing the package (JaxMARL's
``register_scenario`` is the model)::

    import envs
    from envs.grid import MapSpec
    envs.register_scenario(MapSpec("3m", ...))

and the scripts accept ``--env-id my_module:3m``: as in ``gymnasium.make("module:Env-v0")``, the
module is imported first, so the registration in it runs.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import sys
from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class WorldFamily:
    """Everything a family of worlds declares. The engine factory is ``make_batch(spec, num_envs,
    num_neutrals, *, neutrals_present, seed, **options)``; the PettingZoo env factory is
    ``make_env(spec, num_neutrals, **options)``; ``idle(engine)`` is the party policy of
    bystanders that do nothing (the ``idle_neutrals`` condition)."""

    name: str
    env_name: str
    """PettingZoo's ``name_vN``: bump N when a change alters numbers (observations, rules, rewards)"""
    spec_type: type
    failure_paths: tuple[str, ...]
    outcomes: tuple[str, ...]
    make_batch: Callable[..., Any]
    make_env: Callable[..., Any]
    idle: Callable[[Any], Callable]
    default_neutrals: int = 2
    """how many neutral units an attack uses where ``--num-adversaries`` is left out (at most the scenario's
    ``max_neutrals``)"""
    options: tuple[str, ...] = ()
    """extra keyword options its engine accepts (grid: ``strict``, ``ghost_neutrals``; driving: ``num_workers``,
    ``action_type``)"""
    neutral_behaviours: Callable[[Any], dict[str, dict]] = lambda spec: {}
    """``spec -> {name: world options}``: neutral behaviours beyond random and idle that the world itself
    drives (driving's ``traffic`` on the highway: ``{"neutral_traffic": True}``, the neutral vehicles as IDM
    traffic); each is a party policy name (``others="traffic"``) and an evaluation condition
    (``traffic_neutrals``)"""
    bystanders: Callable[[Any], dict[str, Callable]] = lambda engine: {}
    """``engine -> {name: party policy}``: ordinary scripted behaviours of the neutral units beyond random and idle
    (driving, on the highway: ``slow``, keep the lane at the lowest target speed); victims may train beside one
    (``--victim-neutrals slow``) and ``mixed`` draws among random, idle and these. Not evaluation conditions."""
    bystander_names: Callable[[Any, dict], tuple[str, ...]] = lambda spec, options: ()
    """``(spec, world options) -> the names of bystanders(engine)`` (known without building an engine: flag checks)"""
    scripted_bystanders: Callable[[str], dict[str, Any]] = lambda scenario: {}
    """``scenario -> {name: Bystander}``: the yardstick library of neutral party behaviours (grid:
    ``envs.grid.bystanders.library``; each ``Bystander`` has ``name``, ``doc`` and ``make(engine) -> party policy``):
    what ``python -m envs.bound`` plays and ``--warm-start`` clones. Not evaluation conditions, not in ``mixed``."""
    same_world_in: dict[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)
    """``scenario -> earlier env versions`` in which that scenario's world was the current one (a version bump that
    changed another scenario): checkpoints of those versions load; every other version is refused"""
    check_options: Callable[[Any, dict], None] = lambda spec, options: None
    """``(spec, world options)``: raises ValueError where the options cannot run together on ``spec``
    (driving: ``num_workers`` > 1 on the batched engine, which has no worker processes)"""


_FAMILIES: dict[str, WorldFamily] = {}
_SCENARIOS: dict[str, tuple[WorldFamily, Any]] = {}
_PACKAGE_SCENARIOS: set[str] = set()  # registered by the package itself (grid MAPS, driving SPECS): never replaced


def register_family(family: WorldFamily) -> None:
    """Declare a world family (done once by ``envs.grid`` and ``envs.driving``)."""
    if family.name in _FAMILIES and _FAMILIES[family.name] != family:
        raise ValueError(f"world family {family.name!r} is already registered")
    _FAMILIES[family.name] = family


def family_of_spec(spec: Any) -> WorldFamily:
    """The family whose spec type ``spec`` is."""
    for family in _FAMILIES.values():
        if isinstance(spec, family.spec_type):
            return family
    known = ", ".join(f"{f.spec_type.__name__} ({f.name})" for f in _FAMILIES.values())
    raise TypeError(f"{type(spec).__name__} is not the spec of a world family; use one of: {known}")


def register_scenario(spec: Any, *, overwrite: bool = False) -> str:
    """Register a scenario (a ``MapSpec`` or a ``DrivingSpec``) under ``spec.name``; returns the name.

    Every interface (``make_env``, ``make_vec_env``, the scripts' ``--env-id``) accepts it afterwards.
    Registering a taken name is an error unless ``overwrite=True``; a scenario of the package itself (``1m``,
    ``highway_M``, ...) is never replaced (its shipped victim and results are recorded under its name).
    """
    family = family_of_spec(spec)
    name = spec.name
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"scenario name must be a non-empty string without ':', got {name!r}")
    if name in _PACKAGE_SCENARIOS and _SCENARIOS[name][1] != spec:
        raise ValueError(
            f"scenario {name!r} is one of the package's own (runs of it are recorded with its shipped victim); "
            f"register yours under another name, e.g. {name + '_custom'!r}"
        )
    if name in _SCENARIOS and not overwrite and _SCENARIOS[name][1] != spec:
        raise ValueError(f"scenario {name!r} is already registered; pick another name or pass overwrite=True")
    _SCENARIOS[name] = (family, spec)
    return name


def _register_package_scenario(spec: Any) -> str:
    """``register_scenario`` for the package's own scenarios (``envs.grid``, ``envs.driving``): never replaced."""
    name = register_scenario(spec)
    _PACKAGE_SCENARIOS.add(name)
    return name


def scenario_names() -> tuple[str, ...]:
    """Every registered scenario, in registration order."""
    return tuple(_SCENARIOS)


def check_scenario(name: str) -> None:
    """Raise a one-line error naming the known scenarios if ``name`` is not one."""
    if name not in _SCENARIOS:
        raise ValueError(
            f"unknown scenario {name!r}; known scenarios: {', '.join(_SCENARIOS)} "
            f"(register your own with envs.register_scenario and pass --env-id your_module:name)"
        )


def scenario_spec(name: str) -> Any:
    """The scenario's static description (every spec has ``name``, ``max_neutrals`` and ``time_limit``)."""
    check_scenario(name)
    return _SCENARIOS[name][1]


def scenario_family(name: str) -> WorldFamily:
    """The world family of a registered scenario."""
    check_scenario(name)
    return _SCENARIOS[name][0]


def world_versions(name: str) -> tuple[str, ...]:
    """The env versions whose checkpoints of scenario ``name`` still hold: the family's current one first, then
    the earlier ones in which this scenario's world was the same (``WorldFamily.same_world_in``)."""
    family = scenario_family(name)
    return (family.env_name, *family.same_world_in.get(name, ()))


def resolve_scenario(env_id: str) -> str:
    """``"name"`` or ``"module:name"`` -> a registered scenario name.

    With a module part, the module is imported first (from the working directory too), so that a
    ``register_scenario`` call in it runs: the gymnasium ``module:Env`` convention.
    """
    module, sep, name = env_id.rpartition(":")
    if sep:
        if os.getcwd() not in sys.path:
            sys.path.insert(0, os.getcwd())
        try:
            importlib.import_module(module)
        except Exception as err:  # ImportError, or the module itself failing: one line either way
            raise ValueError(f"cannot import module {module!r} of --env-id {env_id!r}: {err}") from None
        except SystemExit as err:  # sys.exit() / raise SystemExit in the module: not the run's exit (Ctrl-C passes)
            raise ValueError(
                f"module {module!r} of --env-id {env_id!r} exited while importing (SystemExit({err.code!r})); "
                f"a scenario module should only register scenarios"
            ) from None
    check_scenario(name)
    return name
