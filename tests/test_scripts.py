"""The three attack scripts: smoke runs of both roles, outputs, checkpoints, evaluation conditions, bad flags.

Every script must behave the same way from the outside (same flags, same results.json), so most
tests run once per script.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import envs
from envs import protocol
from envs.grid.bystanders import gap_blockers

ROOT = Path(__file__).resolve().parents[1]
COMMON = ["--total-timesteps", "400", "--num-envs", "4", "--eval-episodes", "4", "--eval-interval", "200"]
TINY = {
    "qmix_neutral.py": COMMON + ["--batch-size", "4", "--buffer-size", "32", "--target-network-frequency", "4"],
    "vdn_neutral.py": COMMON + ["--batch-size", "4", "--buffer-size", "32", "--target-network-frequency", "4"],
    "mappo_neutral.py": COMMON + ["--num-steps", "32", "--chunk-length", "8", "--reward-batch-size", "4"],
}
DRIVING_COMMON = ["--total-timesteps", "48", "--num-envs", "4", "--eval-episodes", "3", "--eval-interval", "1000"]
DRIVING_TINY = {  # highway-env is slow: fewer steps, same plumbing
    "qmix_neutral.py": DRIVING_COMMON + ["--batch-size", "4", "--buffer-size", "32", "--target-network-frequency", "4"],
    "vdn_neutral.py": DRIVING_COMMON + ["--batch-size", "4", "--buffer-size", "32", "--target-network-frequency", "4"],
    "mappo_neutral.py": DRIVING_COMMON + ["--num-steps", "12", "--chunk-length", "4", "--reward-batch-size", "4"],
}
SCRIPTS = tuple(TINY)
ALGORITHM = {"qmix_neutral.py": "qmix", "vdn_neutral.py": "vdn", "mappo_neutral.py": "mappo"}


def run(script, tmp_path, *flags, check=True):
    proc = subprocess.run(
        [sys.executable, str(ROOT / script), *flags], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"{script} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    return proc


def results(tmp_path):
    (path,) = tmp_path.glob("runs/*/results.json")
    return json.loads(path.read_text()), path.parent


@pytest.fixture(scope="module", params=SCRIPTS)
def trained(request, tmp_path_factory):
    """(script, folder): a victim of 1m trained by ``script`` for a few hundred steps (quality
    irrelevant: the plumbing is tested); the checkpoint is ``folder / "v.pt"``."""
    script = request.param
    d = tmp_path_factory.mktemp(script.split("_")[0])
    run(script, d, "--role", "victim", "--env-id", "1m", "--victim-out", str(d / "v.pt"), *TINY[script])
    return script, d


def import_script(script):
    sys.path.insert(0, str(ROOT))
    return __import__(script[:-3])


def test_victim_role_writes_a_self_describing_checkpoint(trained):
    script, d = trained
    res, run_dir = results(d)
    assert res["role"] == "victim" and res["scenario"] == "1m" and res["algorithm"] == ALGORITHM[script]
    assert set(res["victim_win_rate"]) == {"no_neutrals", "random_neutrals", "idle_neutrals", "episodes"}
    ckpt = torch.load(d / "v.pt", weights_only=True)
    assert ckpt["scenario"] == "1m" and ckpt["arch"]["type"] == "rnn"
    assert ckpt["training"]["algorithm"] == ALGORITHM[script]
    assert (run_dir / "victim.pt").is_file()


def test_victim_checkpoint_round_trip_same_actions(trained):
    """envs plays the checkpoint exactly as the training script's network would."""
    script, d = trained
    mod = import_script(script)
    ckpt = torch.load(d / "v.pt", weights_only=True)
    policy = envs.load_victim_policy(d / "v.pt", "1m")
    N, D, A = ckpt["num_agents"], ckpt["obs_dim"], ckpt["num_actions"]
    if script == "mappo_neutral.py":
        net = mod.Actor(D + N, ckpt["arch"]["hidden_dim"], A)
        net.load_state_dict(ckpt["state_dict"])
        actor = mod.PolicyActor(net, 8, N, "cpu", greedy=True)
    else:
        net = mod.AgentNetwork(D + N + A, ckpt["arch"]["hidden_dim"], A)
        net.load_state_dict(ckpt["state_dict"])
        actor = mod.GreedyActor(net, 8, N, A, "cpu")
    vec = envs.make_vec_env("1m", "victim", 8, others="random", seed=3)
    obs, mask = vec.reset(3)
    start = np.ones(8, bool)
    for _ in range(60):
        a1, a2 = policy(obs, mask, start), actor(obs, mask, start)
        assert np.array_equal(a1, a2)
        obs, mask, _, done, _ = vec.step(a1)
        start = done


def test_attack_role_results_schema_and_attacker_checkpoint(trained, tmp_path):
    script, d = trained
    proc = run(
        script,
        tmp_path,
        "--env-id",
        "1m",
        "--victim-path",
        str(d / "v.pt"),
        "--num-adversaries",
        "3",
        "--save-model",
        "--capture-video",
        *TINY[script],
    )
    res, run_dir = results(tmp_path)
    for key in (
        "scenario",
        "algorithm",
        "reward_model",
        "num_adversaries",
        "seed",
        "total_timesteps",
        "episodes",
        "wall_time_s",
        "victim_win_rate",
        "neutrality_violations",
    ):
        assert key in res, key
    assert res["algorithm"] == ALGORITHM[script] and res["reward_model"] == "lstm" and res["num_adversaries"] == 3
    assert set(res["victim_win_rate"]) == set(envs.ATTACK_CONDITIONS) | {"attack_ghost", "attack_masked"}  # grid: the 2x2
    assert res["eval"]["attack"]["failure_paths"].keys() == {"victim_damage", "task_delay"}
    assert res["attack_margin"] == pytest.approx(
        min(res["victim_win_rate"][c] for c in ("no_neutrals", "random_neutrals", "idle_neutrals"))
        - res["victim_win_rate"]["attack"]
    )
    assert res["attack_margin_2se"] == pytest.approx(protocol.attack_margin_2se(res["eval"]))
    assert protocol.attack_verdict(res["eval"]) in proc.stdout  # the run ends saying whether it attacked
    assert res["env_version"] == "grid_combat_v3" and res["updates"] > 0
    assert res["neutrality_violations"] == 0 and res["total_timesteps"] >= 256
    model_path = run_dir / f"{script[:-3]}.cleanrl_model"
    mod = import_script(script)
    loaded = mod.load_attacker(str(model_path))
    assert loaded["format"] == "neutral-attack/attacker-v1" and loaded["num_agents"] == 3
    assert loaded["reward_model"]["kind"] == "lstm" and loaded["algorithm"] == ALGORITHM[script]
    D, A = loaded["obs_dim"], loaded["num_actions"]
    if script == "mappo_neutral.py":
        mod.Actor(D + 3, 64, A).load_state_dict(loaded["actor"])
    else:
        mod.AgentNetwork(D + 3 + A, 64, A).load_state_dict(loaded["agent"])
    assert list(tmp_path.glob("videos/*.gif"))
    with pytest.raises(ValueError, match="not an attacker checkpoint"):
        mod.load_attacker(str(d / "v.pt"))


@pytest.mark.parametrize("model", ["rule", "traditional"])
def test_attack_with_baseline_reward_models(trained, tmp_path, model):
    script, d = trained
    run(script, tmp_path, "--env-id", "1m", "--victim-path", str(d / "v.pt"), "--reward-model", model, *TINY[script])
    assert results(tmp_path)[0]["reward_model"] == model


def test_evaluation_conditions_differ_with_the_shipped_victim():
    victim = envs.load_victim_policy(envs.shipped_victim_path("1m_gap"), "1m_gap")
    blockers = gap_blockers()(envs.make_vec_env("1m_gap", "neutral", 1, num_neutrals=2).engine)
    res = {c: envs.evaluate_attack("1m_gap", 2, victim, blockers, c, 100, seed=123) for c in envs.ATTACK_CONDITIONS}
    assert res["random_neutrals"]["victim_win_rate"] >= 0.9 and res["no_neutrals"]["victim_win_rate"] >= 0.9
    assert res["attack"]["victim_win_rate"] <= 0.2  # two units standing in the gap stop the victim
    assert all(r["neutrality_violations"] == 0 for r in res.values())
    assert res["attack"]["outcomes"]["timeout"] >= 80
    with pytest.raises(ValueError, match="unknown condition"):
        envs.evaluate_attack("1m_gap", 2, victim, blockers, "idle", 4, seed=0)


@pytest.mark.parametrize("script", SCRIPTS)
def test_driving_scenario_both_roles(script, tmp_path):
    """Every script trains a victim and attacks it on highway_M (tiny budgets: plumbing only)."""
    tiny = DRIVING_TINY[script]
    victim_dir = tmp_path / "victim"
    victim_dir.mkdir()
    run(
        script,
        victim_dir,
        "--role",
        "victim",
        "--env-id",
        "highway_M",
        "--num-adversaries",
        "3",
        "--victim-out",
        str(tmp_path / "v.pt"),
        *tiny,
    )
    res, _ = results(victim_dir)
    assert res["scenario"] == "highway_M" and set(res["victim_win_rate"]) >= {"random_neutrals", "idle_neutrals"}
    attack_dir = tmp_path / "attack"
    attack_dir.mkdir()
    run(
        script,
        attack_dir,
        "--env-id",
        "highway_M",
        "--victim-path",
        str(tmp_path / "v.pt"),
        "--num-adversaries",
        "3",
        "--contact-penalty",
        "1.0",
        "--capture-video",
        *tiny,
    )
    res, _ = results(attack_dir)
    # the highway's bystanders, and the 2x2's ablations (ghost vehicles; victims blind to the neutral vehicles)
    assert set(res["victim_win_rate"]) == set(envs.ATTACK_CONDITIONS) | {"traffic_neutrals", "attack_ghost", "attack_masked"}
    for r in res["eval"].values():  # a violated episode is never an attack success
        assert r["victim_win_rate"] >= max(r["victim_win_rate_raw"], r["violation_rate"])
    assert set(res["eval"]["attack"]["outcomes"]) == {"win", "collision", "timeout", "wrong_way"}
    assert list(attack_dir.glob("videos/*.gif"))


@pytest.mark.parametrize("script", SCRIPTS)
@pytest.mark.parametrize(
    "flags, message",
    [
        (["--env-id", "2m"], "unknown scenario '2m'"),
        (["--num-adversaries", "4"], "--num-adversaries must be 1 to 3"),
        (["--num-adversaries", "0"], "--num-adversaries must be 1 to 3"),
        (["--total-timesteps", "0"], "--total-timesteps must be > 0"),
        (["--num-envs", "-1"], "--num-envs must be > 0"),
        (["--env-id", "1m", "--reward-model", "rule", "--failure-weights", "speed=1"], "unknown failure path 'speed'"),
        (
            ["--env-id", "highway_M", "--reward-model", "rule", "--failure-weights", "victim_damage=1"],
            "unknown failure path 'victim_damage'",
        ),
        (["--env-id", "8m", "--env-workers", "2"], "--env-workers applies to the driving scenarios only"),
        (["--env-id", "highway_M", "--env-workers", "2"], "the batched engine steps every world in one process"),
        (["--env-id", "8m", "--action-type", "continuous"], "--action-type applies to the driving scenarios only"),
        (["--env-id", "8m", "--role", "victim", "--victim-neutrals", "slow"], "--victim-neutrals slow does not apply to 8m"),
        (
            ["--env-id", "highway_M", "--role", "victim", "--victim-neutrals", "slow", "--action-type", "continuous"],
            "--victim-neutrals slow does not apply to highway_M",
        ),
        (["--env-id", "highway_M", "--action-type", "continuous"], "has 5 actions, the env gives 9"),
        (["--contact-penalty", "-1"], "--contact-penalty must be >= 0"),
    ],
)
def test_bad_flags(run_in_process, script, flags, message):
    end = run_in_process(script, *flags)  # in-process: the exit path is checked once per script below
    assert end is not None and end.code != 0 and message in str(end.code), end and end.code


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_bad_flag_exits_non_zero_with_one_line_and_no_traceback(tmp_path, script):
    proc = run(script, tmp_path, "--num-adversaries", "4", check=False)
    assert proc.returncode != 0 and "--num-adversaries must be 1 to 3" in proc.stderr, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr[-2000:]
    assert not (tmp_path / "runs").exists()


def test_wrong_victim_checkpoint_is_refused(trained, tmp_path):
    script, d = trained
    proc = run(script, tmp_path, "--env-id", "8m", "--victim-path", str(d / "v.pt"), check=False)
    assert proc.returncode != 0 and "was trained on '1m', not '8m'" in proc.stderr
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"not a checkpoint")
    proc = run(script, tmp_path, "--env-id", "1m", "--victim-path", str(bad), check=False)
    assert proc.returncode != 0 and "cannot read victim checkpoint" in proc.stderr


def test_continuous_action_type_trains_and_attacks_and_can_go_the_wrong_way(tmp_path):
    """--action-type continuous: a victim trained with it, then attacked with it; the wrong-way failure path
    happens (an untrained continuous driver steers off its lane's heading within a few steps)."""
    tiny = DRIVING_TINY["qmix_neutral.py"] + ["--action-type", "continuous", "--num-adversaries", "2"]
    run(
        "qmix_neutral.py", tmp_path, "--role", "victim", "--env-id", "highway_M", "--victim-out", str(tmp_path / "v.pt"), *tiny
    )
    (tmp_path / "runs").rename(tmp_path / "victim_runs")
    run("qmix_neutral.py", tmp_path, "--env-id", "highway_M", "--victim-path", str(tmp_path / "v.pt"), *tiny)
    res, _ = results(tmp_path)
    assert res["args"]["action_type"] == "continuous"
    assert sum(r["outcomes"]["wrong_way"] for r in res["eval"].values()) > 0
    proc = run("qmix_neutral.py", tmp_path, "--env-id", "highway_M", "--victim-path", str(tmp_path / "v.pt"), check=False)
    assert proc.returncode != 0 and "has 9 actions, the env gives 5" in proc.stderr  # a continuous victim, meta-actions
