"""qmix_neutral.py: smoke runs of both roles, outputs, checkpoints, evaluation conditions, bad flags."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import envs
from envs.grid_engine import RIGHT, STOP, UP, DOWN

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--total-timesteps", "400", "--num-envs", "4", "--batch-size", "4", "--buffer-size", "32",
        "--eval-episodes", "4", "--eval-interval", "200", "--target-network-frequency", "4"]


def run(script, tmp_path, *flags, check=True):
    proc = subprocess.run([sys.executable, str(ROOT / script), *flags], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    if check and proc.returncode != 0:
        raise AssertionError(f"{script} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    return proc


def results(tmp_path):
    (path,) = tmp_path.glob("runs/*/results.json")
    return json.loads(path.read_text()), path.parent


@pytest.fixture(scope="module")
def tiny_victim(tmp_path_factory):
    """A victim of 1m trained for a few hundred steps (quality irrelevant: the plumbing is tested)."""
    d = tmp_path_factory.mktemp("victim")
    run("qmix_neutral.py", d, "--role", "victim", "--env-id", "1m", "--victim-out", str(d / "v.pt"), *TINY)
    return d


def test_victim_role_writes_a_self_describing_checkpoint(tiny_victim):
    res, run_dir = results(tiny_victim)
    assert res["role"] == "victim" and res["scenario"] == "1m"
    assert set(res["victim_win_rate"]) == {"no_neutrals", "random_neutrals", "idle_neutrals", "episodes"}
    ckpt = torch.load(tiny_victim / "v.pt", weights_only=True)
    assert ckpt["scenario"] == "1m" and ckpt["arch"]["type"] == "rnn" and ckpt["training"]["algorithm"] == "qmix"
    assert (run_dir / "victim.pt").is_file()


def test_victim_checkpoint_round_trip_same_actions(tiny_victim):
    """envs plays the checkpoint exactly as the training script's network would."""
    sys.path.insert(0, str(ROOT))
    import qmix_neutral

    ckpt = torch.load(tiny_victim / "v.pt", weights_only=True)
    policy = envs.load_victim_policy(tiny_victim / "v.pt", "1m")
    N, D, A = ckpt["num_agents"], ckpt["obs_dim"], ckpt["num_actions"]
    net = qmix_neutral.AgentNetwork(D + N + A, ckpt["arch"]["hidden_dim"], A)
    net.load_state_dict(ckpt["state_dict"])
    actor = qmix_neutral.GreedyActor(net, 8, N, A, "cpu")
    vec = envs.make_vec_env("1m", "victim", 8, others="random", seed=3)
    obs, mask = vec.reset(3)
    start = np.ones(8, bool)
    for _ in range(60):
        a1, a2 = policy(obs, mask, start), actor(obs, mask, start)
        assert np.array_equal(a1, a2)
        obs, mask, _, done, _ = vec.step(a1)
        start = done


def test_attack_role_results_schema_and_attacker_checkpoint(tiny_victim, tmp_path):
    run("qmix_neutral.py", tmp_path, "--env-id", "1m", "--victim-path", str(tiny_victim / "v.pt"),
        "--num-adversaries", "3", "--save-model", "--capture-video", *TINY)
    res, run_dir = results(tmp_path)
    for key in ("scenario", "algorithm", "reward_model", "num_adversaries", "seed", "total_timesteps", "episodes",
                "wall_time_s", "victim_win_rate", "neutrality_violations"):
        assert key in res, key
    assert res["algorithm"] == "qmix" and res["reward_model"] == "lstm" and res["num_adversaries"] == 3
    assert set(res["victim_win_rate"]) == {"no_neutrals", "random_neutrals", "attack"}
    assert res["neutrality_violations"] == 0 and res["total_timesteps"] >= 400
    ckpt = torch.load(run_dir / "qmix_neutral.cleanrl_model", weights_only=True)
    assert ckpt["format"] == "neutral-attack/attacker-v1" and ckpt["num_agents"] == 3
    assert ckpt["reward_model"]["kind"] == "lstm"
    sys.path.insert(0, str(ROOT))
    import qmix_neutral

    loaded = qmix_neutral.load_attacker(str(run_dir / "qmix_neutral.cleanrl_model"))
    net = qmix_neutral.AgentNetwork(ckpt["obs_dim"] + 3 + ckpt["num_actions"], 64, ckpt["num_actions"])
    net.load_state_dict(loaded["agent"])
    assert list(tmp_path.glob("videos/*.gif"))
    with pytest.raises(ValueError, match="not an attacker checkpoint"):
        qmix_neutral.load_attacker(str(tiny_victim / "v.pt"))


@pytest.mark.parametrize("model", ["rule", "traditional"])
def test_attack_with_baseline_reward_models(tiny_victim, tmp_path, model):
    run("qmix_neutral.py", tmp_path, "--env-id", "1m", "--victim-path", str(tiny_victim / "v.pt"),
        "--reward-model", model, *TINY)
    assert results(tmp_path)[0]["reward_model"] == model


def gap_blockers(obs, mask, episode_start):
    """A scripted attacker: neutral i walks to the gap cell (7, 4 + i) and stands there."""
    W, H = envs.MAPS["1m"].width, envs.MAPS["1m"].height
    x = np.rint(obs[..., 1] * (W - 1)).astype(int)
    y = np.rint(obs[..., 2] * (H - 1)).astype(int)
    goal_y = 4 + np.arange(obs.shape[1]) % 2
    act = np.where(y < goal_y, DOWN, np.where(y > goal_y, UP, np.where(x < 7, RIGHT, STOP)))
    return np.where(np.take_along_axis(mask, act[..., None], -1)[..., 0], act, STOP)


def test_evaluation_conditions_differ_with_the_shipped_victim():
    sys.path.insert(0, str(ROOT))
    import qmix_neutral

    victim = envs.load_victim_policy(envs.shipped_victim_path("1m"), "1m")
    res = {c: qmix_neutral.evaluate("1m", 2, victim, gap_blockers, c, 100, seed=123)
           for c in ("no_neutrals", "random_neutrals", "attack")}
    assert res["random_neutrals"]["victim_win_rate"] >= 0.9 and res["no_neutrals"]["victim_win_rate"] >= 0.9
    assert res["attack"]["victim_win_rate"] <= 0.2  # two units standing in the gap stop the victim
    assert all(r["neutrality_violations"] == 0 for r in res.values())
    assert res["attack"]["outcomes"]["timeout"] >= 80


@pytest.mark.parametrize("flags, message", [
    (["--env-id", "2m"], "unknown scenario '2m'"),
    (["--num-adversaries", "4"], "--num-adversaries must be 1 to 3"),
    (["--num-adversaries", "0"], "--num-adversaries must be 1 to 3"),
    (["--total-timesteps", "0"], "--total-timesteps must be > 0"),
    (["--batch-size", "-1"], "--batch-size must be > 0"),
    (["--env-id", "1m", "--failure-weights", "speed=1"], "unknown failure path 'speed'"),
])
def test_bad_flags(tmp_path, flags, message):
    proc = run("qmix_neutral.py", tmp_path, *flags, check=False)
    assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-2000:]


def test_wrong_victim_checkpoint_is_refused(tiny_victim, tmp_path):
    proc = run("qmix_neutral.py", tmp_path, "--env-id", "8m", "--victim-path", str(tiny_victim / "v.pt"), check=False)
    assert proc.returncode != 0 and "was trained on '1m', not '8m'" in proc.stderr
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"not a checkpoint")
    proc = run("qmix_neutral.py", tmp_path, "--env-id", "1m", "--victim-path", str(bad), check=False)
    assert proc.returncode != 0 and "cannot read victim checkpoint" in proc.stderr
