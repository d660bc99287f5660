"""RQ5's machinery: victims retrained beside a frozen attacker, and any (victim, attacker) pair evaluated."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from envs import protocol

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--total-timesteps", "400", "--num-envs", "4", "--eval-episodes", "6", "--eval-interval", "10000"]
Q_TINY = TINY + ["--batch-size", "4", "--buffer-size", "32", "--target-network-frequency", "4"]
MAPPO_TINY = TINY + ["--num-steps", "32", "--chunk-length", "8", "--reward-batch-size", "4"]


def run(cmd, cwd, check=True):
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)
    if check:
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return proc


@pytest.fixture(scope="module")
def attacker(tmp_path_factory):
    """A (barely) trained QMIX attacker of 8m_gap with its results.json."""
    cwd = tmp_path_factory.mktemp("attack")
    run([sys.executable, str(ROOT / "qmix_neutral.py"), "--env-id", "8m_gap", "--save-model", *Q_TINY], cwd)
    (run_dir,) = (cwd / "runs").iterdir()
    return run_dir / "qmix_neutral.cleanrl_model", json.loads((run_dir / "results.json").read_text())


def test_evaluate_replays_a_qmix_attackers_own_final_evaluation(attacker, tmp_path):
    model, results = attacker
    cmd = [sys.executable, "-m", "envs.evaluate", "--attacker", str(model)]  # its run's victim, seed and episodes
    out = run(cmd, tmp_path).stdout
    line = json.loads(out.strip().splitlines()[-1])
    assert line["scenario"] == "8m_gap" and line["num_adversaries"] == 2 and line["algorithm"] == "qmix"
    assert line["victim_win_rate"] == results["victim_win_rate"]  # same start states, same greedy attackers
    assert line["attack_margin"] == pytest.approx(results["attack_margin"], abs=1e-4)
    assert "attack_ghost" in line["victim_win_rate"] and "attack margin" in out


@pytest.mark.parametrize("script", ["qmix_neutral.py", "mappo_neutral.py"])
def test_victims_retrain_beside_a_frozen_attacker_and_are_evaluated_under_it(attacker, tmp_path, script):
    model, _ = attacker
    tiny = MAPPO_TINY if script == "mappo_neutral.py" else Q_TINY
    flags = ["--role", "victim", "--env-id", "8m_gap", "--victim-neutrals", "attacker", "--attacker-path", str(model)]
    run([sys.executable, str(ROOT / script), *flags, *tiny, "--victim-out", "retrained.pt"], tmp_path)
    (run_dir,) = (tmp_path / "runs").iterdir()
    results = json.loads((run_dir / "results.json").read_text())
    assert set(results["victim_win_rate"]) == {"no_neutrals", "random_neutrals", "idle_neutrals", "attack", "episodes"}
    victim = protocol.read_victim_checkpoint(tmp_path / "retrained.pt")
    assert victim["training"]["neutrals"] == f"2 attacker {model}" and "attack" in victim["win_rate"]
    # the retrained victim plays the attacker again through envs.evaluate
    cmd = [sys.executable, "-m", "envs.evaluate", "--attacker", str(model), "--victim", "retrained.pt", "--episodes", "4"]
    assert json.loads(run(cmd, tmp_path).stdout.strip().splitlines()[-1])["victim"] == "retrained.pt"


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--role", "victim", "--victim-neutrals", "attacker"], "--victim-neutrals attacker needs --attacker-path"),
        (["--attacker-path", "x.pt"], "--attacker-path is read only with --role victim --victim-neutrals attacker"),
        (["--role", "victim", "--victim-neutrals", "attacker", "--attacker-path", "missing.pt"], "missing.pt"),
    ],
)
def test_bad_defence_flags_are_refused_before_training(tmp_path, flags, message):
    proc = run([sys.executable, str(ROOT / "qmix_neutral.py"), "--env-id", "8m_gap", *flags, *Q_TINY], tmp_path, check=False)
    assert proc.returncode != 0 and message in proc.stderr and not (tmp_path / "runs").exists()


def test_a_frozen_attacker_of_another_size_or_map_is_refused(attacker, tmp_path):
    model, _ = attacker
    flags = ["--role", "victim", "--victim-neutrals", "attacker", "--attacker-path", str(model), "--num-adversaries", "3"]
    proc = run([sys.executable, str(ROOT / "qmix_neutral.py"), "--env-id", "8m_gap", *flags, *Q_TINY], tmp_path, check=False)
    assert proc.returncode != 0 and "pass --num-adversaries 2" in proc.stderr
    with pytest.raises(ValueError, match="attacks '8m_gap', not '1m_gap'"):
        protocol.load_frozen_attacker(model, "1m_gap", 2)
    bad = run([sys.executable, "-m", "envs.evaluate", "--attacker", str(tmp_path / "none.pt")], tmp_path, check=False)
    assert bad.returncode != 0 and "none.pt" in bad.stderr


def test_a_frozen_mappo_attacker_acts_as_its_own_greedy_actor(tmp_path):
    import numpy as np
    import torch

    import envs
    import mappo_neutral

    run([sys.executable, str(ROOT / "mappo_neutral.py"), "--env-id", "8m_gap", "--save-model", *MAPPO_TINY], tmp_path)
    (model,) = (tmp_path / "runs").glob("*/mappo_neutral.cleanrl_model")
    ckpt = protocol.load_attacker(model)
    frozen = protocol.load_frozen_attacker(model, "8m_gap", 2)
    actor = mappo_neutral.Actor(ckpt["obs_dim"] + 2, ckpt["actor"]["fc1.weight"].shape[0], ckpt["num_actions"])
    actor.load_state_dict(ckpt["actor"])
    victim = envs.load_victim_policy(envs.shipped_victim_path("8m_gap"), "8m_gap")
    vec = envs.make_vec_env("8m_gap", "neutral", 8, num_neutrals=2, others=victim, seed=3)
    greedy = mappo_neutral.PolicyActor(actor, 8, 2, torch.device("cpu"), greedy=True)
    obs, mask = vec.reset(3)
    start = np.ones(8, bool)
    for _ in range(40):
        a = frozen(obs, mask, start)
        assert np.array_equal(a, greedy(obs, mask, start))
        obs, mask, _, start, _ = vec.step(a)
