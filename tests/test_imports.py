"""The import graph runs one way: the scripts and ``reward_model`` import ``envs``, never the reverse; the world
families (``envs/grid``, ``envs/driving``) sit below the attack protocol; and inside ``envs/protocol/`` each file
imports only the files below it (``envs/protocol/__init__.py`` lists the order). Read from the source with ``ast``
(imports inside functions count too)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENVS = ROOT / "envs"
ABOVE_ENVS = ("reward_model", "qmix_neutral", "vdn_neutral", "mappo_neutral")
# the protocol's files and those each may import (flags and evaluation sit beside each other)
PROTOCOL_LAYERS = {
    "records": set(),
    "checkpoints": {"records"},
    "flags": {"records", "checkpoints"},
    "evaluation": {"records", "checkpoints"},
    "demonstrations": set(),
    "outputs": {"records", "checkpoints", "flags", "evaluation"},
}
# command-line reference measurements (`python -m envs.grid.scripted_attack`, ...): they play the shipped victims
# through the protocol, and no module of their family imports them
FAMILY_COMMANDS = {"envs/grid/scripted_attack.py", "envs/driving/scripted_attack.py"}


def imports(path: Path) -> list[tuple[str, tuple[str, ...]]]:
    """``(module, names)`` of every import in ``path``, absolute (``from . import x`` resolved against the package)."""
    package = path.relative_to(ROOT).with_suffix("").parts[:-1]
    if path.name == "__init__.py":
        package = path.relative_to(ROOT).parts[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, ()) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else ()
            module = ".".join((*base, *([node.module] if node.module else [])))
            out.append((module, tuple(a.name for a in node.names)))
    return out


def defined_names(path: Path) -> set[str]:
    """The names a module defines at its top level (functions, classes, assignments), not the ones it imports."""
    out = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.FunctionDef | ast.ClassDef):
            out.add(node.name)
        elif isinstance(node, ast.Assign):
            out |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out.add(node.target.id)
    return out


def sources(under: Path) -> list[Path]:
    return sorted(under.rglob("*.py"))


def rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def test_nothing_under_envs_imports_reward_model_or_a_script():
    bad = [f"{rel(p)} imports {m}" for p in sources(ENVS) for m, _ in imports(p) if m.split(".")[0] in ABOVE_ENVS]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("family", ["grid", "driving"])
def test_the_world_families_import_nothing_of_the_protocol(family):
    import envs.protocol

    # every name the protocol's files define, exported or not (`from envs import load_victim_policy` reaches the
    # protocol too)
    protocol_names = {n for f in PROTOCOL_LAYERS for n in defined_names(ENVS / "protocol" / f"{f}.py")}
    assert set(envs.protocol.__all__) - {"random_policy"} <= protocol_names
    bad = []
    for p in sources(ENVS / family):
        for m, names in imports(p):
            if m.endswith("scripted_attack"):
                bad.append(f"{rel(p)} imports the command {m}")
            if rel(p) in FAMILY_COMMANDS:
                continue
            if m == "envs.protocol" or m.startswith("envs.protocol."):
                bad.append(f"{rel(p)} imports {m}")
            elif m == "envs" and protocol_names & set(names):
                bad.append(f"{rel(p)} imports {sorted(protocol_names & set(names))} (the protocol's) from envs")
            elif m == "envs" and "protocol" in names:
                bad.append(f"{rel(p)} imports envs.protocol")
    assert not bad, "\n".join(bad)


def test_the_protocol_files_import_only_the_files_below_them():
    files = {p.stem for p in (ENVS / "protocol").glob("*.py")} - {"__init__"}
    assert files == set(PROTOCOL_LAYERS), "a file was added to or removed from envs/protocol/: place it in PROTOCOL_LAYERS"
    bad = []
    for name, allowed in PROTOCOL_LAYERS.items():
        path = ENVS / "protocol" / f"{name}.py"
        for m, names in imports(path):
            if m == "envs.protocol":
                used = set(names) - allowed
                if used:
                    bad.append(f"{rel(path)} imports {sorted(used)} from the package")
            elif m.startswith("envs.protocol."):
                if m.split(".")[2] not in allowed:
                    bad.append(f"{rel(path)} imports {m}")
    assert not bad, "\n".join(bad)
