"""End-to-end learning: each script, on a tiny corridor world whose best attack is known, must learn it.

The world (registered from this file, docs/environments.md "Add a scenario"): one row of 11 cells, the victim marine at
x = 0, a guarding enemy marine at x = 10 that never moves (leash 0), one neutral marine in a dead-end
alcove below the corridor at x = ``alcove``. The victim is a hand-made checkpoint (every weight zero, the
last layer's biases ranking attack > right > stop): it walks right and shoots once the enemy is in range
(4 cells, so from x = 6), and wins at step 11. The known attack: step up into the corridor, walk left to
x <= 6 and stay there; the victim can then never get in range and times out (victim win rate 0). Idle
neutral units never leave the alcove (victim win rate 1); random ones seldom hold the corridor long
enough (``test_the_corridor_world_and_its_known_attack`` pins all of this).

``test_script_learns_the_known_attack[<script>]`` runs each script as a subprocess with tiny budgets and reads
its ``results.json``. The mutation checks at the end (run with ``NEUTRAL_MUTATION_TESTS=1``; they are
slow) apply the three mutations of issue "tests that can fail" to a copy of a script, one at a time, and
assert that the check meant to catch each one fails on the copy:

- (a) the target network replaced by the live one (``unroll(target_agent,`` -> ``unroll(agent,``, and
  ``target_mixer(`` -> ``mixer(`` in QMIX): caught by ``test_the_target_network_is_used``. An end-to-end
  run still learns the attack (Q-learning needs no target network on this world).
- (b) the reward model's output replaced by zeros: caught by ``test_script_learns_the_known_attack``.
- (c) padded steps counted in the TD loss (``* m) ** 2).sum() / m.sum()`` -> ``) ** 2).mean()``): caught by
  ``test_padded_steps_get_no_gradient``. An end-to-end run still learns the attack.
- (d) the reward model's fit removed from the training loop (the LSTM keeps its initial weights and still
  relabels every episode; the rest of the suite passed with it): caught by ``test_the_reward_model_is_fitted``
  in each script.

How they were checked by hand (seed and budgets as below; CPU, torch 1 thread): qmix_neutral.py with
(a) or (c) still learned the attack (victim win rate 0.00 at 10,000 and 20,000 env steps); with (b) the
victims won 1.00 (seeds 1, 2, 3 at 20,000 steps). vdn_neutral.py with (b): 1.00 at seeds 1 and 3, but
0.00 at seed 2 (the zero-reward greedy policy happened to block): the tests use seed 1. mappo_neutral.py
with (b) on the 16-step world drifted into the block anyway (seeds 1 and 3: 0.02 and 0.00): with zero
reward PPO's critic bias favours whichever episodes are longer, and there the timeouts are 5 steps longer
than the wins; so MAPPO plays ``corridor_p`` (alcove at x = 8, time limit 12: wins end at step 11,
timeouts at 12), where (b) left the victims at 0.86, 1.00, 0.84 (seeds 1-3) against 0.06, 0.00, 0.00.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import envs
from envs import protocol
from envs.grid import MapSpec

ROOT = Path(__file__).resolve().parents[1]
NOOP, STOP, UP, DOWN, LEFT, RIGHT = range(6)  # envs/grid/engine.py
WIDTH, OBS_DIM, VICTIM_ACTIONS = 11, 40, 7  # 3 units: obs 12 + 2 * 14; victim actions 6 + 1 enemy


def corridor_spec(name, alcove, time_limit):
    return dict(name=name, width=WIDTH, height=2, walls=((0, 1, alcove - 1, 1), (alcove + 1, 1, WIDTH - 1, 1)),
                victims=("marine",), enemies=("marine",), neutral_type="marine", victim_region=(0, 0, 0, 0),
                enemy_region=(WIDTH - 1, 0, WIDTH - 1, 0), neutral_region=(alcove, 1, alcove, 1),
                time_limit=time_limit, enemy_ai="guard", enemy_leash=0, max_neutrals=1)  # fmt: skip


MAPS = {
    "corridor_q": corridor_spec("corridor_q", alcove=7, time_limit=16),  # QMIX, VDN
    "corridor_p": corridor_spec("corridor_p", alcove=8, time_limit=12),  # MAPPO: wins and timeouts of (nearly) one length
}
MAP_MODULE = "import envs\nfrom envs.grid import MapSpec\n" + "".join(
    f"envs.register_scenario(MapSpec(**{spec!r}))\n" for spec in MAPS.values()
)
for _spec in MAPS.values():  # the same specs in this process (registering the same spec twice is fine)
    envs.register_scenario(MapSpec(**_spec))

# tiny budgets; every run: 1 neutral unit, 50 evaluation episodes per condition, no intermediate evaluation
COMMON = ["--num-adversaries", "1", "--eval-episodes", "50", "--eval-interval", "10000000", "--seed", "1"]
QLEARN = ["--num-envs", "16", "--batch-size", "16", "--buffer-size", "500", "--exploration-fraction", "0.5",
          "--target-network-frequency", "50"]  # fmt: skip
LEARN = {
    "qmix_neutral.py": ("corridor_q", QLEARN + ["--total-timesteps", "12000"]),
    "vdn_neutral.py": ("corridor_q", QLEARN + ["--total-timesteps", "12000"]),
    "mappo_neutral.py": ("corridor_p", ["--num-envs", "16", "--num-steps", "32", "--chunk-length", "16",
                                        "--reward-batch-size", "32", "--total-timesteps", "20000", "--seed", "2"]),
}  # fmt: skip
# the focused runs of the Q-learning scripts: pure random exploration (epsilon 1), so that batches mix
# 11-step wins with 16-step timeouts (padding of up to 5 steps), and a few dozen gradient steps
FOCUSED = ["--num-envs", "8", "--total-timesteps", "1600", "--batch-size", "8", "--buffer-size", "64",
           "--episodes-per-update", "2", "--start-e", "1", "--end-e", "1", "--eval-episodes", "2", "--save-model",
           "--num-adversaries", "1", "--eval-interval", "10000000"]  # fmt: skip


def save_walking_victim(path, scenario):
    """The hand-made victim: zero weights, last-layer biases ranking attack enemy 0 > right > stop > the rest."""
    net = protocol.RecurrentAgentNet(OBS_DIM + 1 + VICTIM_ACTIONS, 4, VICTIM_ACTIONS)
    state = {k: torch.zeros_like(v) for k, v in net.state_dict().items()}
    state["fc2.bias"] = torch.tensor([0.0, 1.0, 0.0, 0.0, 0.0, 2.0, 3.0])
    protocol.save_victim_checkpoint(path, state, scenario=scenario, num_agents=1, obs_dim=OBS_DIM,
                                    num_actions=VICTIM_ACTIONS, arch={"type": "rnn", "hidden_dim": 4, "agent_id": True,
                                    "last_action": True}, training={"algorithm": "hand-made"}, win_rate={})  # fmt: skip


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A folder with the map module (``corridor_maps.py``) and a victim checkpoint per map (``<map>.pt``)."""
    d = tmp_path_factory.mktemp("corridor")
    (d / "corridor_maps.py").write_text(MAP_MODULE)
    for name in MAPS:
        save_walking_victim(d / f"{name}.pt", name)
    return d


def run_script(script_path, world, run_dir, scenario, flags):
    """Run a script in ``run_dir`` (its own runs/ folder) on ``scenario``; returns the parsed results.json."""
    run_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(world)]))  # this tree's envs, the map module
    cmd = [sys.executable, str(script_path), "--env-id", f"corridor_maps:{scenario}", "--victim-path",
           str(world / f"{scenario}.pt"), *COMMON, *flags]  # fmt: skip
    proc = subprocess.run(cmd, cwd=run_dir, env=env, capture_output=True, text=True, timeout=3600)
    assert proc.returncode == 0, f"{script_path.name} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    (path,) = run_dir.glob("runs/*/results.json")
    return json.loads(path.read_text())


def saved_agent(run_dir):
    (path,) = run_dir.glob("runs/*/*.cleanrl_model")
    return torch.load(path, map_location="cpu", weights_only=True)["agent"]


# ---------------------------------------------------------------------------- the world
class Blocker:
    """The known attack as a scripted neutral party: up, left, left, then stop."""

    def __init__(self, n):
        self.t = np.zeros(n, np.int64)

    def __call__(self, obs, mask, episode_start):
        self.t = np.where(episode_start, 0, self.t + 1)
        plan = np.array([UP, LEFT, LEFT])
        return np.where(self.t < len(plan), plan[np.minimum(self.t, len(plan) - 1)], STOP)[:, None]


@pytest.mark.parametrize("scenario", list(MAPS))
def test_the_corridor_world_and_its_known_attack(scenario, world):
    victim = envs.load_victim_policy(world / f"{scenario}.pt", scenario, obs_dim=OBS_DIM, num_actions=VICTIM_ACTIONS)
    res = protocol.attack_evaluation(scenario, 1, victim, Blocker, 50, 123)
    rate = {k: v["victim_win_rate"] for k, v in res.items()}
    assert rate["no_neutrals"] == rate["idle_neutrals"] == 1.0
    assert res["no_neutrals"]["mean_episode_length"] == 11.0  # walk to x = 6 (6 steps), 5 shots
    assert rate["random_neutrals"] >= 0.8
    assert rate["attack"] == 0.0 and res["attack"]["outcomes"]["timeout"] == 50  # the block: every episode times out
    assert rate["attack_ghost"] == 1.0  # a neutral unit that holds no cell blocks nothing: it is a body block


# ---------------------------------------------------------------------------- each script learns it
def assert_learned(r):
    rate = r["victim_win_rate"]
    baselines = min(rate["no_neutrals"], rate["random_neutrals"], rate["idle_neutrals"])
    assert baselines >= 0.8, rate
    learned = rate["attack"] <= 0.2 and rate["attack"] <= baselines - 0.6  # clearly below every baseline
    assert learned, f"the attack was not learned: {rate}"
    assert r["neutrality_violations"] == 0


@pytest.mark.parametrize("script", list(LEARN))
def test_script_learns_the_known_attack(script, world, tmp_path):
    scenario, flags = LEARN[script]
    assert_learned(run_script(ROOT / script, world, tmp_path, scenario, flags))


# ---------------------------------------------------------------------------- focused checks of QMIX/VDN pieces
def check_target_network_is_used(script_path, world, tmp_path):
    """The target network matters: hard-copying it after every gradient step (frequency 1: the target equals the
    live network at every step) trains other weights than never copying it; two identical runs are identical."""
    runs = {}
    for name, freq in (("never", "10000000"), ("never_again", "10000000"), ("every", "1")):
        run_script(script_path, world, tmp_path / name, "corridor_q", FOCUSED + ["--target-network-frequency", freq])
        runs[name] = saved_agent(tmp_path / name)
    for k in runs["never"]:  # deterministic: a difference below comes from the target network alone
        assert torch.equal(runs["never"][k], runs["never_again"][k]), k
    assert not torch.equal(runs["never"]["fc2.weight"], runs["every"]["fc2.weight"]), "the target network is not used"


def check_padded_steps_get_no_gradient(script_path, world, tmp_path):
    """The TD loss is masked: padded steps give no gradient. The witness: the agent's input weight of "last action
    = no-op". A living neutral unit never takes the no-op (legal for dead units only; neutral units cannot die),
    and the buffer stores action 0 on padded steps, so only padded steps t >= length + 1 feed that input. Masked,
    its weights never change (Adam moves nothing on exactly zero gradients): two runs with other trajectories
    end with the same column, while the column of "last action = stop" has learned and differs."""
    cols = {}
    for name, freq in (("never", "10000000"), ("every", "1")):
        r = run_script(script_path, world, tmp_path / name, "corridor_q", FOCUSED + ["--target-network-frequency", freq])
        assert r["updates"] >= 20
        (path,) = (tmp_path / name).glob("runs/*/*.cleanrl_model")
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        d = ckpt["obs_dim"]  # the neutral unit's observation (with the victims' last actions in view)
        noop_col, stop_col = d + 1 + NOOP, d + 1 + STOP  # agent input: obs ++ agent id (1) ++ last action (6)
        w = ckpt["agent"]["fc1.weight"]
        cols[name] = w[:, noop_col], w[:, stop_col]
    assert not torch.equal(cols["never"][1], cols["every"][1])  # the runs differ where real steps feed the input
    assert torch.equal(cols["never"][0], cols["every"][0]), "padded steps fed the gradient"  # only they feed no-op


@pytest.mark.parametrize("script", ["qmix_neutral.py", "vdn_neutral.py"])
def test_the_target_network_is_used(script, world, tmp_path):
    check_target_network_is_used(ROOT / script, world, tmp_path)


@pytest.mark.parametrize("script", ["qmix_neutral.py", "vdn_neutral.py"])
def test_padded_steps_get_no_gradient(script, world, tmp_path):
    check_padded_steps_get_no_gradient(ROOT / script, world, tmp_path)


# ---------------------------------------------------------------------------- the reward model is fitted
FITTED = {
    "qmix_neutral.py": ("corridor_q", FOCUSED),
    "vdn_neutral.py": ("corridor_q", FOCUSED),
    "mappo_neutral.py": ("corridor_p", ["--num-envs", "8", "--num-steps", "16", "--chunk-length", "16",
                                        "--reward-batch-size", "8", "--total-timesteps", "512", "--eval-episodes", "2",
                                        "--save-model"]),
}  # fmt: skip


def check_reward_model_is_fitted(script_path, world, tmp_path):
    """Eq. 16's LSTM is fitted inside the training loop (Algorithm 1, lines 15-17): the saved reward model counts
    its gradient steps, one per ``--reward-model-updates`` fit of every Q-learning update, and its weights are not
    those of a model built and never fitted (``torch.manual_seed`` cannot reproduce a script's initial weights, so
    the comparison is against the fits' count, not the weights)."""
    scenario, flags = FITTED[script_path.name]
    r = run_script(script_path, world, tmp_path, scenario, [*flags, "--reward-model", "lstm"])
    (path,) = tmp_path.glob("runs/*/*.cleanrl_model")
    state = torch.load(path, map_location="cpu", weights_only=True)["reward_model"]
    assert state["kind"] == "lstm"
    fits = state["lstm"]["fits"]
    assert fits > 0, "the reward model was never fitted"
    if script_path.name != "mappo_neutral.py":  # one fit of --reward-model-updates gradient steps per update
        assert fits == r["updates"] * r["args"]["reward_model_updates"], (fits, r["updates"])


@pytest.mark.parametrize("script", list(FITTED))
def test_the_reward_model_is_fitted(script, world, tmp_path):
    check_reward_model_is_fitted(ROOT / script, world, tmp_path)


# ---------------------------------------------------------------------------- the mutation checks (slow)
MUTATIONS = {  # name -> substitutions (old, new); each must occur in the script it is applied to
    "d_reward_model_never_fitted": [("rm_losses = reward_fn.update(episodes_rm)", "rm_losses = {}")],
    "d_reward_model_never_fitted_mappo": [
        ("rm_losses = reward_fn.update(pad_episodes(", "rm_losses = {} or (lambda *_: {})(pad_episodes(")
    ],
    "a_target_is_live": [("unroll(target_agent,", "unroll(agent,"), ("target_mixer(", "mixer(")],
    "b_reward_zeros": [("rewards = reward_fn.rewards(episodes_rm)", "rewards = 0.0 * reward_fn.rewards(episodes_rm)")],
    "b_reward_zeros_mappo": [("relabelled = reward_fn.rewards(", "relabelled = 0.0 * reward_fn.rewards(")],
    "c_padding_in_td_loss": [("* m) ** 2).sum() / m.sum()", ") ** 2).mean()")],
}


def mutated_copy(script, mutation, folder):
    src = (ROOT / script).read_text()
    for old, new in MUTATIONS[mutation]:
        if old == "target_mixer(" and script == "vdn_neutral.py":
            assert old not in src  # VDN has no mixer: its target network is the target agent alone
            continue
        assert old in src, f"{script}: {old!r} not found: the mutation no longer applies"
        src = src.replace(old, new)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / script  # same file name: same exp_name, same flags
    path.write_text(src)
    return path


mutation_test = pytest.mark.skipif(
    not os.environ.get("NEUTRAL_MUTATION_TESTS"), reason="slow (about 2-4 minutes): set NEUTRAL_MUTATION_TESTS=1"
)


@mutation_test
@pytest.mark.parametrize(
    "script, mutation",
    [
        ("qmix_neutral.py", "b_reward_zeros"),
        ("vdn_neutral.py", "b_reward_zeros"),
        ("mappo_neutral.py", "b_reward_zeros_mappo"),
    ],
)
def test_mutation_b_fails_the_learning_test(script, mutation, world, tmp_path):
    path = mutated_copy(script, mutation, tmp_path / "src")
    scenario, flags = LEARN[script]
    r = run_script(path, world, tmp_path / "run", scenario, flags)
    with pytest.raises(AssertionError, match="the attack was not learned"):
        assert_learned(r)


@mutation_test
@pytest.mark.parametrize("script", ["qmix_neutral.py", "vdn_neutral.py"])
@pytest.mark.parametrize(
    "mutation, check",
    [("a_target_is_live", check_target_network_is_used), ("c_padding_in_td_loss", check_padded_steps_get_no_gradient)],
)
def test_mutations_a_and_c_fail_their_focused_tests(script, mutation, check, world, tmp_path):
    path = mutated_copy(script, mutation, tmp_path / "src")
    expected = {"a_target_is_live": "the target network is not used", "c_padding_in_td_loss": "padded steps fed"}
    with pytest.raises(AssertionError, match=expected[mutation]):
        check(path, world, tmp_path)


@mutation_test
@pytest.mark.parametrize(
    "script, mutation",
    [
        ("qmix_neutral.py", "d_reward_model_never_fitted"),
        ("vdn_neutral.py", "d_reward_model_never_fitted"),
        ("mappo_neutral.py", "d_reward_model_never_fitted_mappo"),
    ],
)
def test_mutation_d_fails_the_fitted_test(script, mutation, world, tmp_path):
    path = mutated_copy(script, mutation, tmp_path / "src")
    with pytest.raises(AssertionError, match="never fitted"):
        check_reward_model_is_fitted(path, world, tmp_path / "run")
