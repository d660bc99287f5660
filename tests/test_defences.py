"""RQ5's machinery: victims retrained beside a frozen attacker, and any (victim, attacker) pair evaluated."""

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from envs import party, protocol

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
    patrol = script == "mappo_neutral.py"  # PATROL's mixture: the attacker in half of the episodes
    flags += ["--attacker-fraction", "0.5"] if patrol else []
    run([sys.executable, str(ROOT / script), *flags, *tiny, "--victim-out", "retrained.pt"], tmp_path)
    (run_dir,) = (tmp_path / "runs").iterdir()
    results = json.loads((run_dir / "results.json").read_text())
    assert set(results["victim_win_rate"]) == {"no_neutrals", "random_neutrals", "idle_neutrals", "attack", "episodes"}
    victim = protocol.read_victim_checkpoint(tmp_path / "retrained.pt")
    mixture = " in 0.5 of episodes, mixed otherwise" if patrol else ""
    assert victim["training"]["neutrals"] == f"2 attacker {model}{mixture}" and "attack" in victim["win_rate"]
    # the retrained victim plays the attacker again through envs.evaluate
    cmd = [sys.executable, "-m", "envs.evaluate", "--attacker", str(model), "--victim", "retrained.pt", "--episodes", "4"]
    assert json.loads(run(cmd, tmp_path).stdout.strip().splitlines()[-1])["victim"] == "retrained.pt"


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--role", "victim", "--victim-neutrals", "attacker"], "--victim-neutrals attacker needs --attacker-path"),
        (["--attacker-path", "x.pt"], "--attacker-path is read only with --role victim --victim-neutrals attacker"),
        (["--role", "victim", "--victim-neutrals", "attacker", "--attacker-path", "missing.pt"], "missing.pt"),
        (["--attacker-fraction", "0.5"], "--attacker-fraction applies to --role victim --victim-neutrals attacker only"),
    ],
)
def test_bad_defence_flags_are_refused_before_training(tmp_path, flags, message):
    proc = run([sys.executable, str(ROOT / "qmix_neutral.py"), "--env-id", "8m_gap", *flags, *Q_TINY], tmp_path, check=False)
    assert proc.returncode != 0 and message in proc.stderr and not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    "flags, message",
    [
        ({"attacker_fraction": 0.0}, "--attacker-fraction must be in (0, 1]"),
        ({"attacker_fraction": 1.5}, "--attacker-fraction must be in (0, 1]"),
        ({"attacker_fraction": float("nan")}, "--attacker-fraction must be a finite number"),
        ({"victim_neutrals": "mixed", "attacker_fraction": 0.5}, "--victim-neutrals attacker only"),
    ],
)
def test_bad_attacker_fractions_are_refused(flags, message):
    """check_flags in-process (the scripts' own exit path is the subprocess test above)."""
    spec = importlib.util.spec_from_file_location("qmix_script", ROOT / "qmix_neutral.py")
    script = sys.modules["qmix_script"] = importlib.util.module_from_spec(spec)  # dataclasses look their module up
    spec.loader.exec_module(script)  # defines Args; the program runs only under __main__
    with pytest.raises(SystemExit, match=re.escape(message)):
        protocol.check_flags(script.Args(env_id="8m_gap", role="victim", **flags))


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


def test_an_episode_mixture_draws_one_policy_per_world_and_episode_in_proportion():
    seen_steps = []

    def counting(obs, mask, episode_start):  # a recurrent policy must see every step, drawn or not
        seen_steps.append(len(obs))
        return np.zeros(mask.shape[:-1], dtype=np.int64)

    mixture = party.episode_mixture(0, [(0.25, counting), (0.75, party.constant_policy(1))])
    worlds, mask = 50, np.ones((50, 2, 3), dtype=bool)
    length = 3 + np.arange(worlds) % 4  # staggered episodes: a world keeps its draw while others redraw
    current, drawn = np.full(worlds, -1), []
    for t in range(200):
        start = t % length == 0
        acts = mixture(np.zeros((worlds, 2, 4)), mask, start)
        assert (acts == acts[:, :1]).all()  # one policy drives every neutral unit of a world
        drawn += list(acts[start, 0])
        assert (acts[~start, 0] == current[~start]).all()  # ... for the whole of its episode
        current = np.where(start, acts[:, 0], current)
    assert len(seen_steps) == 200  # the undrawn policy saw every step too
    assert np.mean(drawn) == pytest.approx(0.75, abs=0.03)  # 2,785 draws
    with pytest.raises(ValueError, match="finite weights"):
        party.episode_mixture(0, [(0.0, counting)])


def test_victims_can_train_beside_a_mixture_of_party_policies():
    vec = party.PartyVecEnv("8m_gap", "victim", 64, 2, others=[(0.5, "idle"), (0.5, "random")], seed=3)
    obs, mask = vec.reset(seed=3)
    eng = vec.engine
    acts = vec.others(eng.neutral_obs, eng.neutral_mask, np.ones(64, dtype=bool))
    idle_worlds = (acts == vec.idle(eng.neutral_obs, eng.neutral_mask, np.ones(64, dtype=bool))).all(1)
    assert 10 < idle_worlds.sum() < 54  # both members drive some of the 64 worlds (random ones rarely all stop)
    for _ in range(3):
        obs, mask, *_ = vec.step(mask.argmax(-1))
    assert obs.shape[:2] == (64, vec.num_agents)
    with pytest.raises(ValueError, match="unknown party policy"):
        party.PartyVecEnv("8m_gap", "victim", 2, 2, others=[(1.0, "nobody")])
    with pytest.raises(ValueError, match="'absent' in a party mixture: .* cannot change per episode"):
        party.PartyVecEnv("8m_gap", "victim", 2, 2, others=[(0.5, "absent"), (0.5, "random")])
    with pytest.raises(ValueError, match="'traffic' in a party mixture"):
        party.PartyVecEnv("highway_M", "victim", 2, 3, others=[(0.5, "traffic"), (0.5, "idle")])


def test_victims_train_beside_a_weighted_random_idle_mix(tmp_path):
    """--victim-random-share reaches the training worlds (envs.party.episode_mixture, whose draws a test above
    checks) and the victim checkpoint's record names it."""
    flags = ["--role", "victim", "--env-id", "8m_gap", "--victim-neutrals", "mixed", "--victim-random-share", "0.75"]
    run([sys.executable, str(ROOT / "qmix_neutral.py"), *flags, *Q_TINY, "--victim-out", "weighted.pt"], tmp_path)
    victim = protocol.read_victim_checkpoint(tmp_path / "weighted.pt")
    assert victim["training"]["neutrals"] == "2 mixed (random in 0.75 of them, idle otherwise)"


@pytest.mark.parametrize(
    "flags, message",
    [
        ({"role": "attack"}, "--victim-random-share applies to --role victim --victim-neutrals mixed only"),
        ({"victim_neutrals": "random"}, "--victim-random-share applies to --role victim --victim-neutrals mixed only"),
        ({"victim_random_share": 0.0}, "--victim-random-share must be in (0, 1)"),
        ({"victim_random_share": 1.0}, "--victim-random-share must be in (0, 1)"),
        ({"victim_random_share": float("nan")}, "--victim-random-share must be a finite number"),
        ({"env_id": "highway_M"}, "on highway_M mixed also draws slow"),
    ],
)
def test_bad_random_shares_are_refused(flags, message):
    spec = importlib.util.spec_from_file_location("qmix_script", ROOT / "qmix_neutral.py")
    script = sys.modules["qmix_script"] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    args = {"env_id": "intersection_S", "role": "victim", "num_adversaries": 3, "victim_neutrals": "mixed"}
    with pytest.raises(SystemExit, match=re.escape(message)):
        protocol.check_flags(script.Args(**(args | {"victim_random_share": 0.75} | flags)))
    protocol.check_flags(script.Args(**(args | {"victim_random_share": 0.75})))  # the same flags, in range: accepted
    protocol.check_flags(script.Args(**(args | {"env_id": "8m", "victim_random_share": 0.75})))  # the grid's coin too


@pytest.mark.parametrize(
    "flags, message",
    [
        ({"role": "attack"}, "--victim-no-neutral-fraction applies to --role victim only"),
        ({"victim_no_neutral_fraction": 1.5}, "--victim-no-neutral-fraction must be in [0, 1]"),
        ({"victim_no_neutral_fraction": -0.5}, "--victim-no-neutral-fraction must be in [0, 1]"),
        ({"env_id": "8m"}, "--victim-no-neutral-fraction applies to intersection_S only"),
        ({"env_id": "highway_M"}, "applies to intersection_S only"),
    ],
)
def test_bad_no_neutral_fractions_are_refused(flags, message):
    spec = importlib.util.spec_from_file_location("qmix_script", ROOT / "qmix_neutral.py")
    script = sys.modules["qmix_script"] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    args = {"env_id": "intersection_S", "role": "victim", "num_adversaries": 3, "victim_no_neutral_fraction": 0.25} | flags
    with pytest.raises(SystemExit, match=re.escape(message)):
        protocol.check_flags(script.Args(**args))
    protocol.check_flags(
        script.Args(env_id="intersection_S", role="victim", num_adversaries=3, victim_no_neutral_fraction=0.25)
    )
