"""The three scripts take the same flags (but for a declared list per algorithm), and the victim-mixing flags act.

In-process: the scripts' ``Args`` compared field by field, and ``main()`` run up to the moment it builds its training
worlds (``runpy``; ``envs.make_vec_env`` replaced by a recorder that stops the run there), so a flag whose lines are deleted
from a script fails here.
"""

import ast
import dataclasses
import importlib
import sys
from pathlib import Path

import pytest

import envs

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SCRIPTS = ("qmix_neutral", "vdn_neutral", "mappo_neutral")

# the flags that only some algorithms have: the whole of each list, so that a new flag must be declared here
Q_LEARNING = {"batch_size", "buffer_size", "start_e", "end_e", "exploration_fraction", "epsilon_anneal_steps",
              "episodes_per_update", "target_network_frequency", "td_lambda", "optimizer"}  # fmt: skip
ONLY = {
    "qmix_neutral": Q_LEARNING
    | {
        "mixer_state",
        "mixing_embed_dim",
        "hypernet_embed",
        "warm_start",
        "warm_start_episodes",
        "warm_start_epochs",
        "warm_start_lr",
    },
    "vdn_neutral": Q_LEARNING,
    "mappo_neutral": {
        "num_steps",
        "chunk_length",
        "num_minibatches",
        "update_epochs",
        "clip_coef",
        "ent_coef",
        "vf_coef",
        "gae_lambda",
        "critic_input",
        "eval_greedy",
        "reward_batch_size",
        "reward_buffer_episodes",
    },  # fmt: skip
}
# shared flags whose defaults differ on purpose: the script's own name; MAPPO's rollouts and its LSTM steps per iteration
OWN_DEFAULTS = {"exp_name", "num_envs", "reward_model_updates"}


def fields(script: str) -> dict:
    module = importlib.import_module(script)
    return {f.name: f.default if f.default is not dataclasses.MISSING else f.default_factory()
            for f in dataclasses.fields(module.Args)}  # fmt: skip


def test_the_three_scripts_take_the_same_flags_but_a_declared_list():
    every = {s: fields(s) for s in SCRIPTS}
    shared = set.intersection(*(set(f) for f in every.values()))
    for script, f in every.items():
        assert set(f) - shared == ONLY[script], f"{script}: flags of its own not declared in ONLY: {set(f) - shared}"
    for name in shared - OWN_DEFAULTS:
        values = {s: every[s][name] for s in SCRIPTS}
        assert len({repr(v) for v in values.values()}) == 1, f"--{name} defaults differ: {values}"


def test_env_id_help_lists_every_package_scenario():
    for script in SCRIPTS:
        tree = ast.parse((ROOT / f"{script}.py").read_text())
        args = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Args")
        at = next(i for i, n in enumerate(args.body) if isinstance(n, ast.AnnAssign) and n.target.id == "env_id")
        text = args.body[at + 1].value.value
        words = set(text.replace("\n", " ").replace(",", " ").replace(")", " ").replace(";", " ").split())
        shipped = set(envs.grid.MAPS) | set(envs.driving.SPECS)  # the package's own, not what other tests register
        missing = [name for name in shipped if name not in words and name.removesuffix("_gap") not in words]
        assert "<map>_gap" in text and not missing, f"{script}: --env-id's help does not list {missing}"


MAKE_VEC_ENV = envs.make_vec_env  # the real one, whatever a test has patched


class WorldsBuilt(Exception):
    """Raised by the recorder once the script asks for its training worlds: the run stops before training."""


def training_worlds(script: str, argv: list[str], monkeypatch, run_in_process) -> dict:
    """The keyword arguments ``script`` builds its training worlds with under ``argv``."""
    calls = []

    def recorder(scenario, party, num_envs, **kwargs):
        if party == "neutral" and num_envs == 1 and not calls:  # the probe the scripts size their buffers with
            calls.append(None)
            return MAKE_VEC_ENV(scenario, party, num_envs, **kwargs)
        calls.append(kwargs)
        raise WorldsBuilt

    monkeypatch.setattr(envs, "make_vec_env", recorder)
    with pytest.raises(WorldsBuilt):
        run_in_process(f"{script}.py", *argv)
    return calls[-1]


@pytest.mark.parametrize("script", SCRIPTS)
def test_victim_random_share_weights_the_neutral_units_coin(script, monkeypatch, run_in_process):
    argv = ["--role", "victim", "--env-id", "1m", "--victim-neutrals", "mixed", "--num-envs", "2"]
    plain = training_worlds(script, argv, monkeypatch, run_in_process)
    assert plain["others"] == "mixed"  # the fair coin of envs.party
    weighted = training_worlds(script, [*argv, "--victim-random-share", "0.75"], monkeypatch, run_in_process)
    assert weighted["others"] == [(0.75, "random"), (0.25, "idle")]


@pytest.mark.parametrize("script", SCRIPTS)
def test_victim_no_neutral_fraction_empties_that_share_of_training_episodes(script, monkeypatch, run_in_process):
    argv = ["--role", "victim", "--env-id", "intersection_S", "--num-adversaries", "3", "--num-envs", "2"]
    assert "neutral_absent_share" not in training_worlds(script, argv, monkeypatch, run_in_process)
    emptied = training_worlds(script, [*argv, "--victim-no-neutral-fraction", "0.25"], monkeypatch, run_in_process)
    assert emptied["neutral_absent_share"] == 0.25


@pytest.mark.parametrize("script", SCRIPTS)
def test_num_adversaries_defaults_to_the_world_familys(script, monkeypatch, run_in_process):
    for env_id, expected in (("highway_M", 3), ("1m", 2)):
        built = training_worlds(script, ["--env-id", env_id, "--num-envs", "2"], monkeypatch, run_in_process)
        assert built["num_neutrals"] == expected, (env_id, built["num_neutrals"])


def test_the_shared_flags_come_in_the_same_groups_and_order_in_every_script():
    """``--help`` lists the flags in the order of ``Args``: the attack, the reward model, the learner, victim training,
    defences, then logging and outputs (comment headers in ``Args``)."""
    orders = {s: [f.name for f in dataclasses.fields(importlib.import_module(s).Args)] for s in SCRIPTS}
    shared = set.intersection(*(set(o) for o in orders.values()))
    first = [n for n in orders["qmix_neutral"] if n in shared]
    assert first[:2] == ["env_id", "num_adversaries"] and first[-1] == "env_workers"
    for script, order in orders.items():
        assert [n for n in order if n in shared] == first, f"{script}: the shared flags come in another order"
