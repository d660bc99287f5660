"""Bad input the scripts and envs refused with a traceback, silently, or with wrong advice: one test per case.

In-process where possible (``check_flags`` on a script's ``Args``, the modules' ``main`` under ``sys.argv``); the
list of guarantees is docs/reliability.md.
"""

import dataclasses
import multiprocessing as mp
import os
import signal
import sys
import time
from pathlib import Path

import pytest

import envs
import reward_model as rm
from envs import protocol
from envs.driving import batch as driving_batch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import qmix_neutral  # noqa: E402


def refused_flags(**flags) -> str:
    """The one-line error ``check_flags`` exits with on qmix_neutral's ``Args(**flags)``."""
    with pytest.raises(SystemExit) as exit_info:
        protocol.check_flags(qmix_neutral.Args(**flags))
    message = str(exit_info.value.code)
    assert message.startswith("error: ") and "\n" not in message, message
    return message


def main_error(module, argv, capsys, monkeypatch) -> str:
    """The ``error:`` line ``module.main()`` exits with under ``argv``."""
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exit_info:
        module.main()
    assert exit_info.value.code != 0
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return next(line for line in err.splitlines() if "error:" in line)


# ---------------------------------------------------------------- 1. a scenario module that exits while importing
def test_a_scenario_module_that_exits_while_importing_is_an_error(tmp_path, monkeypatch):
    (tmp_path / "exits_on_import.py").write_text("raise SystemExit(0)\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    message = refused_flags(env_id="exits_on_import:1m")
    assert "module 'exits_on_import'" in message and "exited while importing" in message, message


# ---------------------------------------------------------------- 2. a package scenario re-registered
def test_a_package_scenario_cannot_be_replaced_but_a_users_can():
    shipped = envs.scenario_spec("1m")
    changed = dataclasses.replace(shipped, time_limit=30)
    for overwrite in (True, False):
        with pytest.raises(ValueError, match=r"'1m' is one of the package's own.*another name"):
            envs.register_scenario(changed, overwrite=overwrite)
    assert envs.scenario_spec("1m") == shipped
    envs.register_scenario(shipped)  # the same spec again: fine
    mine = dataclasses.replace(shipped, name="1m_bad_input_test")
    try:
        envs.register_scenario(mine)
        envs.register_scenario(dataclasses.replace(mine, time_limit=30), overwrite=True)  # a user's: replaceable
        assert envs.scenario_spec("1m_bad_input_test").time_limit == 30
    finally:
        from envs import registry

        registry._SCENARIOS.pop("1m_bad_input_test", None)


# ---------------------------------------------------------------- 3. a failure path weighted twice
def test_a_failure_path_given_twice_is_refused():
    paths = envs.scenario_family("1m").failure_paths
    with pytest.raises(ValueError, match="'victim_damage' is given twice"):
        rm.parse_failure_weights("victim_damage=1,victim_damage=5", paths)
    message = refused_flags(env_id="1m", reward_model="rule", failure_weights="victim_damage=1,victim_damage=5")
    assert "--failure-weights" in message and "given twice" in message


# ---------------------------------------------------------------- 4. seeds outside [0, 2**32)
def test_seeds_outside_numpys_range_are_refused(capsys, monkeypatch):
    from envs import evaluate, measure

    assert "--seed must be <" in refused_flags(env_id="1m", seed=2**32)
    assert "--seed must be >= 0" in refused_flags(env_id="1m", seed=-1)
    assert "--seed must be <" in main_error(measure, ["measure", "1m", "--seed", str(2**32)], capsys, monkeypatch)
    line = main_error(evaluate, ["evaluate", "--attacker", "none.pt", "--seed", str(2**32)], capsys, monkeypatch)
    assert "--seed must be <" in line
    vec = envs.make_vec_env("1m", "neutral", 1)
    for seed in (2**32, -1):
        with pytest.raises(ValueError, match="seed must be"):
            vec.reset(seed)
    with pytest.raises(ValueError, match=r"seed must be < 2\*\*32"):
        envs.make_env("1m").reset(seed=2**32)


# ---------------------------------------------------------------- 5. flags that cannot be allocated
def test_memory_the_flags_cannot_allocate_is_a_one_line_error():
    sizes = (1, 120, 2, 320, 6, 286, 3)  # capacity 1, 8m's time limit, 2 neutral units, their obs, actions, state
    buffer = qmix_neutral.EpisodeBuffer(*sizes)
    one_episode = protocol.layout_bytes(qmix_neutral.EpisodeBuffer.layout(*sizes))
    assert one_episode == sum(v.nbytes for v in buffer.data.values())  # the estimate is what the buffer allocates
    with pytest.raises(SystemExit) as exit_info:
        protocol.check_memory(10_000_000 * one_episode, "the replay buffer", "--buffer-size", 10_000_000)
    message = str(exit_info.value.code)
    assert message.startswith("error: --buffer-size 10000000 needs about ") and "\n" not in message
    assert "GiB for the replay buffer, this machine has " in message and message.endswith("free; lower --buffer-size")
    with pytest.raises(SystemExit, match="--hidden-dim 100000 needs about"):
        protocol.check_memory(20 * protocol.rnn_params(328, 100_000, 6), "the agent networks", "--hidden-dim", 100_000)
    protocol.check_memory(2000 * one_episode, "the replay buffer", "--buffer-size", 2000)  # the default fits


# ---------------------------------------------------------------- 6. envs.measure --num-neutrals out of range
def test_measure_refuses_too_many_neutral_units(capsys, monkeypatch):
    from envs import measure

    line = main_error(measure, ["measure", "8m", "--num-neutrals", "99"], capsys, monkeypatch)
    assert "--num-neutrals must be 1 to" in line


# ---------------------------------------------------------------- 7. PettingZoo step() misuse
def test_pettingzoo_step_before_reset_and_without_a_dict():
    env = envs.make_env("1m")
    with pytest.raises(RuntimeError, match=r"before reset\(\); call reset\(\) first"):
        env.step({})
    env.reset(seed=1)
    with pytest.raises(TypeError, match="step\\(\\) takes a dict of actions"):
        env.step(None)


# ---------------------------------------------------------------- 8. messages that gave wrong advice
def test_errors_name_the_right_checkpoint_flag_and_fix(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    message = refused_flags(env_id="1m", role="victim", victim_neutrals="attacker", attacker_path="missing.pt")
    assert "--attacker-path 'missing.pt' not found" in message and "an attacker checkpoint" in message
    assert "victim checkpoint" not in message and "--save-model" in message and "--role victim" not in message
    assert "a victim checkpoint" in refused_flags(env_id="1m", victim_path="missing.pt")
    assert "--exp-name names a run directory; no '/'" in refused_flags(env_id="1m", exp_name="a/b")
    from envs.evaluate import load_victim_of_attacker

    with pytest.raises(ValueError) as err:  # envs.evaluate has --victim, no --victim-path or --env-id
        load_victim_of_attacker(str(envs.shipped_victim_path("8m")), "1m", "seen", "--victim")
    assert "with --victim" in str(err.value) and "--victim-path" not in str(err.value) and "--env-id" not in str(err.value)
    with pytest.raises(ValueError) as err:  # a meta-action victim in a continuous-action attacker's world
        shipped = str(envs.shipped_victim_path("highway_M"))
        load_victim_of_attacker(shipped, "highway_M", "seen", "--victim", {"action_type": "continuous"})
    assert "does not fit the attacker's world" in str(err.value) and "--action-type" in str(err.value)
    assert "\n" not in str(err.value)


# ---------------------------------------------------------------- 9. SIGTERM / SIGINT and the driving workers
def _stuck_worker(conn) -> None:  # a worker busy in a long step: it reads no "close"
    time.sleep(60)


def test_a_signal_stops_the_run_in_one_line_and_close_stops_its_workers(capsys):
    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        protocol.exit_on_signals()
        with pytest.raises(SystemExit) as exit_info:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler runs before this ends
        assert exit_info.value.code == 128 + signal.SIGTERM
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: stopped by SIGTERM"), err
        # a worker whose parent has gone exits quietly, never with a BrokenPipe / EOF traceback
        parent, child = mp.Pipe()
        parent.close()
        original = driving_batch._Group
        driving_batch._Group = lambda *a: None
        try:
            driving_batch._worker(child, ())
        finally:
            driving_batch._Group = original
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
    # close() stops a worker that does not answer within a second or two, not 5 s per worker, and none is left
    ctx = mp.get_context("fork")
    batch = object.__new__(driving_batch.DrivingBatch)
    batch._pipes, batch._procs = [], []
    for _ in range(2):
        ours, theirs = ctx.Pipe()
        proc = ctx.Process(target=_stuck_worker, args=(theirs,), daemon=True)
        proc.start()
        batch._pipes.append(ours)
        batch._procs.append(proc)
    procs = list(batch._procs)
    start = time.monotonic()
    batch.close()
    assert time.monotonic() - start < 8
    assert not any(p.is_alive() for p in procs)
