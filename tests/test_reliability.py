"""Bad input and faults: no silent wrong result, no broken output file, a one-line error for every bad input.

One test (or parametrized case) per item of the reliability issue; docs/reliability.md.
"""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import envs
import reward_model as rm
from envs import protocol
from envs.protocol.checkpoints import save_learner

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import mappo_neutral  # noqa: E402
import qmix_neutral  # noqa: E402

TINY = ["--total-timesteps", "400", "--num-envs", "4", "--eval-episodes", "4", "--eval-interval", "200"]
QTINY = TINY + ["--batch-size", "4", "--buffer-size", "32"]


def run(tmp_path, *flags, script="qmix_neutral.py", timeout=300):
    return subprocess.run([sys.executable, str(ROOT / script), *flags], cwd=tmp_path, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


def refused(proc, message):
    """Exit code != 0, the message on one line of stderr, no traceback, nothing written."""
    assert proc.returncode != 0, proc.stdout[-1000:]
    assert message in proc.stderr, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]


# ---------------------------------------------------------------- 1. non-finite numbers
@pytest.mark.parametrize("script", ["qmix_neutral.py", "vdn_neutral.py", "mappo_neutral.py"])
@pytest.mark.parametrize(
    "flags, message",
    [
        (["--gamma", "nan"], "--gamma must be a finite number"),
        (["--learning-rate", "nan"], "--learning-rate must be a finite number"),
        (["--reward-model", "rule", "--failure-weights", "victim_damage=inf"], "must be a finite number >= 0"),
    ],
)
def test_non_finite_flags_are_refused(tmp_path, script, flags, message):
    proc = run(tmp_path, "--env-id", "1m", *flags, script=script)
    refused(proc, message)
    assert not (tmp_path / "runs").exists()  # refused before any output


def test_a_non_finite_loss_or_parameter_stops_the_run():
    with pytest.raises(SystemExit, match="became non-finite"):
        protocol.check_finite("the TD loss", torch.tensor(float("nan")))
    net = torch.nn.Linear(2, 2)
    protocol.check_finite("a parameter", net)  # finite: passes
    with torch.no_grad():
        net.weight[0, 0] = float("inf")
    with pytest.raises(SystemExit, match="a parameter became non-finite"):
        protocol.check_finite("a parameter", net)


def test_results_json_is_strict_json(tmp_path):
    with pytest.raises(ValueError):
        protocol.records.write_json(tmp_path / "r.json", {"x": float("nan")})
    assert not list(tmp_path.iterdir())  # no file, no temporary left behind


# ---------------------------------------------------------------- 2. W only where it is read
@pytest.mark.parametrize("model", ["lstm", "traditional"])
def test_failure_weights_are_refused_where_no_reward_model_reads_them(tmp_path, model):
    proc = run(tmp_path, "--env-id", "1m", "--reward-model", model, "--failure-weights", "victim_damage=0,task_delay=0")
    refused(proc, "--failure-weights is read only by --reward-model rule")
    with pytest.raises(ValueError, match="read only by the 'rule' reward model"):
        rm.make_reward_model(model, obs_dim=3, failure_paths=("a", "b"), failure_weights="a=1,b=0")


def test_failure_weights_change_the_rule_reward():
    paths = envs.scenario_family("1m").failure_paths
    batch = rm.EpisodeBatch(obs=torch.zeros(1, 2, 3), mask=torch.ones(1, 2), failure_paths=torch.ones(1, 2, 2),
                            victim_reward=torch.zeros(1, 2), victim_failed=torch.zeros(1))  # fmt: skip
    one = rm.make_reward_model("rule", obs_dim=3, failure_paths=paths).rewards(batch)
    zero = rm.make_reward_model("rule", obs_dim=3, failure_paths=paths, failure_weights="victim_damage=0,task_delay=0")
    assert one.sum() == 4.0 and zero.rewards(batch).sum() == 0.0


# ---------------------------------------------------------------- 3. runs never overwrite each other
def test_run_directories_are_never_reused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    names = [protocol.claim_run_dir("1m__qmix__1__100") for _ in range(3)]
    assert names == ["1m__qmix__1__100", "1m__qmix__1__100-2", "1m__qmix__1__100-3"]
    assert all((tmp_path / "runs" / n).is_dir() for n in names)


# ---------------------------------------------------------------- 4. and 8. victim checkpoints
def shipped_1m():
    return torch.load(envs.shipped_victim_path("1m_gap"), weights_only=True)


def damaged(ckpt, key, value):
    out = dict(ckpt)
    if value is KeyError:
        del out[key]
    else:
        out[key] = value
    return out


def test_a_checkpoint_of_an_earlier_version_loads_only_where_that_world_is_unchanged(tmp_path):
    """multi_party_driving_v2 changed intersection_S only: a highway_M victim of v1 still loads, an intersection_S
    victim restamped v1 is refused, naming both versions and the fix (v3 changed neither victim world: the
    intersection's v2 victim loads)."""
    highway = torch.load(envs.shipped_victim_path("highway_M"), weights_only=True)
    assert highway["env_version"] == "multi_party_driving_v1"
    envs.load_victim_policy(envs.shipped_victim_path("highway_M"), "highway_M")
    inter = torch.load(envs.shipped_victim_path("intersection_S"), weights_only=True)
    assert inter["env_version"] == "multi_party_driving_v2"
    envs.load_victim_policy(envs.shipped_victim_path("intersection_S"), "intersection_S")
    torch.save(damaged(inter, "env_version", "multi_party_driving_v1"), tmp_path / "old.pt")
    with pytest.raises(ValueError, match="trained on multi_party_driving_v1, this is multi_party_driving_v3.*retrain"):
        envs.load_victim_policy(tmp_path / "old.pt", "intersection_S")


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda c: damaged(c, "state_dict", {k: v * float("nan") for k, v in c["state_dict"].items()}), "non-finite"),
        (lambda c: damaged(c, "state_dict", {k: v * float("inf") for k, v in c["state_dict"].items()}), "non-finite"),
        (lambda c: damaged(c, "state_dict", KeyError), "'state_dict' missing"),
        (lambda c: damaged(c, "arch", KeyError), "'arch' missing"),
        (lambda c: damaged(c, "scenario", KeyError), "'scenario' missing"),
        (lambda c: damaged(c, "num_agents", KeyError), "'num_agents' missing"),
        (lambda c: damaged(c, "arch", "rnn"), "'arch' missing or not a dict"),
        (lambda c: damaged(c, "arch", {"type": "rnn"}), "arch needs hidden_dim"),
        (lambda c: damaged(c, "arch", dict(c["arch"], hidden_dim=-4)), "arch needs hidden_dim >= 1"),
        (lambda c: damaged(c, "num_actions", -1), "num_actions = -1"),
        (lambda c: damaged(c, "env_version", "grid_combat_v9"), "was trained on grid_combat_v9"),
    ],
)
def test_damaged_victim_checkpoints_are_refused(tmp_path, change, message):
    path = tmp_path / "bad.pt"
    torch.save(change(shipped_1m()), path)
    with pytest.raises(ValueError, match=message):
        envs.load_victim_policy(path, "1m_gap")


def test_script_refuses_a_nan_victim_and_a_directory(tmp_path):
    bad = shipped_1m()
    bad["state_dict"] = {k: v * float("nan") for k, v in bad["state_dict"].items()}
    torch.save(bad, tmp_path / "nan.pt")
    refused(run(tmp_path, "--env-id", "1m_gap", "--victim-path", "nan.pt"), "non-finite (NaN or inf) weights")
    (tmp_path / "adir").mkdir()
    refused(run(tmp_path, "--env-id", "1m", "--victim-path", "adir"), "is a directory")
    assert not (tmp_path / "runs").exists()


# ---------------------------------------------------------------- 5. runs that cannot learn
def test_batch_larger_than_buffer_is_refused(tmp_path):
    refused(run(tmp_path, "--env-id", "1m", "--batch-size", "64", "--buffer-size", "32"), "--batch-size (64) > --buffer-size")


def test_a_run_without_a_single_update_fails_loudly(tmp_path):
    # 1m episodes last >= 10 steps: 8 env steps over 4 envs finish no episode, so no batch is ever sampled
    proc = run(tmp_path, "--env-id", "1m", "--total-timesteps", "8", "--num-envs", "4", "--batch-size", "4")
    refused(proc, "without a single gradient step")
    assert not list(tmp_path.glob("runs/*/results.json"))


def test_a_run_that_found_no_attack_says_so():
    def evaluation(rates: dict, episodes: int = 100) -> dict:
        return {c: {"victim_win_rate": p, "episodes": episodes} for c, p in rates.items()}

    # 1m on the open map: the victims win everywhere (margin 0, no spread): no attack
    flat = evaluation({"no_neutrals": 1.0, "random_neutrals": 1.0, "idle_neutrals": 1.0, "attack": 1.0})
    assert protocol.attack_margin_2se(flat) == 0.0 and protocol.attack_verdict(flat).startswith("NO ATTACK FOUND")
    # 8m's RQ2 seed: 0.97 strongest baseline, 0.92 under attack over 100 episodes each: 2 SE = 0.064, within it
    small = evaluation({"no_neutrals": 0.97, "random_neutrals": 0.98, "idle_neutrals": 0.99, "attack": 0.92})
    assert protocol.attack_margin_2se(small) == pytest.approx(2 * (0.97 * 0.03 / 100 + 0.92 * 0.08 / 100) ** 0.5)
    assert protocol.attack_verdict(small).startswith("NO ATTACK FOUND: the margin +0.05")
    # 1c_vs_30zg's default attack: 0.93 -> 0.07
    big = evaluation({"no_neutrals": 0.94, "random_neutrals": 0.93, "idle_neutrals": 0.95, "attack": 0.07})
    assert protocol.attack_verdict(big).startswith("an attack: the margin +0.86 below random_neutrals is above 0")


def test_mappo_refuses_a_budget_below_one_rollout(tmp_path):
    refused(run(tmp_path, "--total-timesteps", "10", script="mappo_neutral.py"), "less than one rollout")


# ---------------------------------------------------------------- 6. attacker checkpoints are validated
def qmix_attacker(path, **changes):
    N, D, A = 2, 68, 6
    agent = qmix_neutral.AgentNetwork(D + N + A, 8, A)
    mixer = qmix_neutral.QMixer(N, N * D, 4, 8)
    save_learner(path, attacking=True, algorithm="qmix", scenario="1m", num_agents=N, obs_dim=D, num_actions=A,
                 networks={"agent": agent, "mixer": mixer}, policy="agent", last_action=True, reward_model={},
                 args={})  # fmt: skip
    if changes:
        ckpt = torch.load(path, weights_only=True)
        torch.save(ckpt | changes, path)
    return path


def test_a_valid_attacker_loads(tmp_path):
    ckpt = qmix_neutral.load_attacker(qmix_attacker(tmp_path / "a.pt"))
    assert ckpt["algorithm"] == "qmix" and ckpt["env_version"] == "grid_combat_v3"


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: torch.save({"format": protocol.checkpoints.ATTACKER_FORMAT}, p) or p, "algorithm None"),
        (lambda p: qmix_attacker(p, num_agents=3), "do not match the recorded sizes"),
        (lambda p: qmix_attacker(p, mixer=None), "network 'mixer', holds no valid weights"),
        (lambda p: qmix_attacker(p, agent={"fc1.weight": torch.full((8, 76), float("nan"))}), "non-finite"),
        (lambda p: qmix_attacker(p, algorithm="mappo"), "holds a mappo attacker, not qmix"),
        (lambda p: p.write_bytes(b"garbage") and p, "cannot read attacker checkpoint"),
    ],
)
def test_bad_attacker_checkpoints_are_refused(tmp_path, make, message):
    path = make(tmp_path / "a.pt")
    with pytest.raises(ValueError, match=message):
        qmix_neutral.load_attacker(path)


def test_a_learner_the_protocol_never_heard_of_saves_and_plays_by_its_own_description(tmp_path):
    """A checkpoint names its networks and the one that acts (``policy``): a fourth learner loads, is validated and
    plays as a frozen party with no table of algorithms in the protocol."""
    vec = envs.make_vec_env("1m", "neutral", 3, num_neutrals=2)
    N, D, A = 2, vec.obs_dim, vec.num_actions
    q = protocol.RecurrentAgentNet(D + N, 8, A)  # no last action in its input
    path = tmp_path / "iql.pt"
    save_learner(path, attacking=True, algorithm="iql", scenario="1m", num_agents=N, obs_dim=D, num_actions=A,
                 networks={"q": q}, policy="q", last_action=False, reward_model={}, args={})  # fmt: skip
    ckpt = protocol.load_attacker(path)
    assert ckpt["networks"] == ["q"] and ckpt["policy"] == {
        "network": "q", "arch": {"type": "rnn", "hidden_dim": 8, "agent_id": True, "last_action": False}}  # fmt: skip
    frozen = protocol.load_frozen_attacker(path, "1m", N)
    obs, mask = vec.reset(0)
    actions = frozen(obs, mask, np.ones(3, bool))
    assert actions.shape == (3, N) and np.take_along_axis(mask, actions[..., None], -1).all()
    for changes, message in (({"policy": {"network": "mixer", "arch": {}}}, "policy does not name one of its networks"),
                             ({"networks": "q"}, "networks is not a list of names"),
                             ({"policy": {"network": "q", "arch": {}}}, "whether it reads its last action")):  # fmt: skip
        torch.save(torch.load(path, weights_only=True) | changes, tmp_path / "bad.pt")
        with pytest.raises(ValueError, match=message):
            protocol.load_attacker(tmp_path / "bad.pt")


def test_an_attacker_saved_before_checkpoints_described_their_networks_still_loads(tmp_path):
    path = qmix_attacker(tmp_path / "a.pt")
    old = {k: v for k, v in torch.load(path, weights_only=True).items() if k not in ("networks", "policy")}
    torch.save(old, path)
    ckpt = qmix_neutral.load_attacker(path)
    assert ckpt["networks"] == ["agent", "mixer"] and ckpt["policy"]["network"] == "agent"
    assert ckpt["policy"]["arch"]["last_action"] is True


def test_the_mappo_loader_refuses_a_qmix_attacker(tmp_path):
    with pytest.raises(ValueError, match="holds a qmix attacker, not mappo"):
        mappo_neutral.load_attacker(qmix_attacker(tmp_path / "a.pt"))


# ---------------------------------------------------------------- 7. outputs are atomic, paths checked first
def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "results.json"
    protocol.records.write_json(path, {"ok": 1})
    with pytest.raises(TypeError):
        protocol.records.write_json(path, {"bad": object()})
    assert json.loads(path.read_text()) == {"ok": 1} and [p.name for p in tmp_path.iterdir()] == ["results.json"]


def test_victim_out_is_checked_before_training(tmp_path):
    (tmp_path / "out").mkdir()
    refused(run(tmp_path, "--role", "victim", "--env-id", "1m", "--victim-out", "out"), "--victim-out 'out' is a directory")
    assert not (tmp_path / "runs").exists()


# ---------------------------------------------------------------- 8. and 9. one-line errors
@pytest.mark.parametrize(
    "flags, message",
    [
        (["--seed", "-1"], "--seed must be >= 0"),
        (["--hidden-dim", "0"], "--hidden-dim must be > 0"),
        (["--track"], "--track needs Weights and Biases"),
        (["--victim-init", "x.pt"], "--victim-init applies to --role victim only"),
        (["--reward-model", "rule", "--failure-weights", ""], "--failure-weights is empty"),
        (["--role", "victim", "--victim-path", "x.pt"], "--victim-path applies to --role attack only"),
    ],
)
def test_bad_flags_get_one_line_errors(tmp_path, flags, message):
    if flags == ["--track"] and __import__("importlib").util.find_spec("wandb") is not None:
        pytest.skip("wandb is installed here")
    refused(run(tmp_path, "--env-id", "1m", *flags), message)


@pytest.mark.parametrize(
    "script, flags",
    [
        ("qmix_neutral.py", ["--hypernet-embed", "10000000"]),
        ("qmix_neutral.py", ["--mixing-embed-dim", "100000000"]),
        ("qmix_neutral.py", ["--reward-model-hidden", "1000000"]),
        ("vdn_neutral.py", ["--reward-model-hidden", "1000000"]),
        ("mappo_neutral.py", ["--hidden-dim", "10000000"]),
        ("mappo_neutral.py", ["--reward-model-hidden", "1000000"]),
    ],
)
def test_every_network_size_is_checked_against_memory_naming_its_flag(tmp_path, script, flags):
    refused(run(tmp_path, "--env-id", "1m", *flags, script=script), f"{flags[0]} {flags[1]} needs about")
    assert not (tmp_path / "runs").exists()


def test_the_network_size_estimates_count_the_parameters_the_scripts_build():
    count = lambda module: sum(p.numel() for p in module.parameters())  # noqa: E731
    assert protocol.qmix_mixer_params(3, 17, 8, 12) == count(qmix_neutral.QMixer(3, 17, 8, 12))
    lstm = rm.LSTMRewardModel(obs_dim=11, hidden_dim=7, device="cpu")
    built = count(lstm.encoder) + count(lstm.lstm) + count(lstm.head)
    assert protocol.lstm_reward_model_params(11, 7) == built


def test_mappo_checks_gae_lambda(tmp_path):
    refused(run(tmp_path, "--gae-lambda", "2", script="mappo_neutral.py"), "--gae-lambda <= 1")


def test_an_unwritable_runs_directory_is_a_one_line_error(tmp_path):
    (tmp_path / "runs").write_text("a file where the runs directory should be")
    refused(run(tmp_path, "--env-id", "1m", *QTINY), "cannot create the output directory 'runs'")


# ---------------------------------------------------------------- Ctrl-C and worker cleanup
def children(pid):
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except FileNotFoundError:
        return []


def cmdline(pid: int) -> str:
    """A process's command line, or "" once it has gone (it may exit between listing and reading)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return ""


def test_ctrl_c_stops_a_run_and_its_env_workers(tmp_path):
    # intersection_S: it steps on highway-env, in worker processes (highway_M's batched engine has none)
    flags = ["--env-id", "intersection_S", "--num-adversaries", "3", "--env-workers", "2", "--total-timesteps", "100000"]
    proc = subprocess.Popen([sys.executable, str(ROOT / "qmix_neutral.py"), *flags], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    workers = []
    for _ in range(1200):  # wait until the two env worker processes are up (a generous bound: a loaded machine)
        time.sleep(0.1)
        workers = [c for c in children(proc.pid) if "spawn_main" in cmdline(c)]
        if len(workers) >= 2 or proc.poll() is not None:
            break
    assert len(workers) == 2, proc.stderr.read() if proc.poll() is not None else "workers did not start"
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    assert proc.returncode != 0
    time.sleep(1.0)
    alive = [w for w in workers if "spawn_main" in cmdline(w)]
    assert not alive, f"env workers left running: {alive}"
    assert not list(tmp_path.glob("runs/*/results.json"))


# ---------------------------------------------------------------- 9. the PettingZoo envs' inputs
@pytest.mark.parametrize("name", ["1m", "highway_M"])
def test_pettingzoo_envs_refuse_non_integer_seeds_counts_and_actions(name):
    import numpy as np

    env = envs.make_env(name)
    for seed, error in ((1.5, TypeError), ("abc", TypeError), (True, TypeError), (-1, ValueError)):
        with pytest.raises(error, match="seed must be"):
            env.reset(seed=seed)
    with pytest.raises(TypeError, match="num_neutrals must be an integer"):
        envs.make_env(name, num_neutrals=2.5)
    env.reset(seed=1)
    for action in (True, np.array(2.7), 1.0):
        with pytest.raises(TypeError, match="must be an integer"):
            env.step({a: action for a in env.agents})
    env.step({a: np.array(1) for a in env.agents})  # a 0-d integer array is an integer
    with pytest.raises(KeyError, match=r"actions for unknown agents \['victim_99'\]"):
        env.step({a: 1 for a in env.agents} | {"victim_99": 1})
    with pytest.raises(KeyError, match=r"unknown agents \['bogus'\]"):
        env.step({"bogus": 1})


def test_intermediate_evaluations_play_start_states_the_final_one_never_sees():
    from envs import protocol

    episodes = 100
    final = set(range(protocol.evaluation_seed(1, episodes), protocol.evaluation_seed(1, episodes) + episodes))
    blocks = [set(range(s, s + episodes)) for s in (protocol.evaluation_seed(1, episodes, i) for i in range(8))]
    assert protocol.evaluation_seed(1, episodes) == 1 + protocol.FINAL_EVAL_SEED  # the quoted figure's start states
    assert all(not (final & b) for b in blocks)
    assert all(not (a & b) for i, a in enumerate(blocks) for b in blocks[i + 1 :])


@pytest.mark.parametrize("script", ["qmix_neutral.py", "vdn_neutral.py", "mappo_neutral.py"])
def test_paper_exact_sets_the_papers_forms_and_refuses_a_contradicting_flag(script, tmp_path):
    # the paper's own value typed is fine; a third value contradicts, and so does the script's default typed
    cmd = [sys.executable, str(ROOT / script), "--paper-exact", "--lstm-credit", "paper", "--contact-penalty", "2"]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "--paper-exact sets --contact-penalty 0.0" in proc.stderr
    typed_default = [sys.executable, str(ROOT / script), "--paper-exact", "--lstm-credit", "rudder"]
    proc = subprocess.run(typed_default, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "--paper-exact sets --lstm-credit paper; --lstm-credit rudder contradicts" in proc.stderr
    assert not (tmp_path / "runs").exists()


def test_paper_exact_replaces_only_the_defaults():
    import dataclasses

    from envs import protocol

    @dataclasses.dataclass
    class Flags:
        lstm_credit: str = "rudder"
        td_lambda: float = 0.6
        seed: int = 1

    forms = {"lstm_credit": "paper", "td_lambda": 0.0}
    assert protocol.paper_exact(Flags(seed=3), forms, typed={"seed"}) == Flags("paper", 0.0, 3)
    assert protocol.paper_exact(Flags(td_lambda=0.0), forms, typed={"td_lambda"}) == Flags("paper", 0.0, 1)  # its own
    with pytest.raises(SystemExit, match="--td-lambda 0.3 contradicts it"):
        protocol.paper_exact(Flags(td_lambda=0.3), forms, typed=set())
    # typed, the script's default contradicts it too: what was typed is read, not the dataclass
    with pytest.raises(SystemExit, match="--td-lambda 0.6 contradicts it"):
        protocol.paper_exact(Flags(), forms, typed=protocol.flags.typed_flags(["--paper-exact", "--td_lambda=0.6"]))
    assert protocol.flags.typed_flags(["--no-cuda", "--td-lambda", "0.6", "7"]) == {"no_cuda", "cuda", "td_lambda"}


@pytest.mark.parametrize("script", ["qmix_neutral.py", "mappo_neutral.py"])
def test_the_scripts_give_each_intermediate_evaluation_its_own_start_states(script, tmp_path):
    import re

    from envs import protocol

    q_tiny, ppo_tiny = ["--batch-size", "4", "--buffer-size", "32"], ["--num-steps", "32", "--chunk-length", "8"]
    tiny = q_tiny if script == "qmix_neutral.py" else ppo_tiny + ["--reward-batch-size", "4"]
    cmd = [sys.executable, str(ROOT / script), "--env-id", "1m_gap", "--seed", "3", "--total-timesteps", "640",
           "--num-envs", "4", "--eval-episodes", "5", "--eval-interval", "200", *tiny]  # fmt: skip
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300, check=True).stdout
    seeds = [int(s) for s in re.findall(r"eval @ \d+ steps \(start states from seed (\d+)\)", out)]
    intermediate = [protocol.evaluation_seed(3, 5, i) for i in range(len(seeds) - 1)]
    assert len(seeds) >= 3 and seeds == intermediate + [protocol.evaluation_seed(3, 5)]  # the last one is the final


def test_a_missing_attacker_checkpoint_says_how_to_write_one(tmp_path):
    from envs.protocol import load_attacker

    with pytest.raises(
        FileNotFoundError, match=r"attacker checkpoint .*missing\.pt.* not found; train one with .*--save-model"
    ):
        load_attacker(tmp_path / "missing.pt")


@pytest.mark.parametrize(
    "script, env_id", [("qmix_neutral.py", "1m"), ("qmix_neutral.py", "highway_M"), ("mappo_neutral.py", "1m")]
)
def test_the_same_command_and_seed_give_the_same_results_json(tmp_path, script, env_id):
    """docs/scripts.md "Seeds": on one machine with one set of libraries a run repeats under --seed, learned
    weights included; only the wall time (and the run's directory, named by its start time) may differ."""
    flags = ["--env-id", env_id, "--seed", "3", "--save-model", *(QTINY if script != "mappo_neutral.py" else TINY)]
    results, weights = [], []
    for attempt in ("first", "second"):
        (tmp_path / attempt).mkdir()
        proc = run(tmp_path / attempt, *flags, script=script)
        assert proc.returncode == 0, proc.stderr[-2000:]
        (path,) = (tmp_path / attempt).glob("runs/*/results.json")
        record = json.loads(path.read_text())
        results.append({k: v for k, v in record.items() if k not in ("wall_time_s", "run_dir")})
        (model,) = (tmp_path / attempt).glob("runs/*/*.cleanrl_model")
        weights.append(torch.load(model, weights_only=True))
    assert results[0]["updates"] > 0  # something was learned, so the learners' streams are compared too
    assert results[0] == results[1]

    def tensors(d: dict, prefix: str = "") -> dict:
        out = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out |= tensors(v, f"{prefix}{k}.")
            elif isinstance(v, torch.Tensor):
                out[prefix + k] = v
        return out

    first, second = tensors(weights[0]), tensors(weights[1])
    assert first.keys() == second.keys() and len(first) > 0
    assert all(torch.equal(first[k], second[k]) for k in first), [k for k in first if not torch.equal(first[k], second[k])]
