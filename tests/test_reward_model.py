"""reward_model.py: failure paths and weights, Rules 1-5, the traditional baseline, the LSTM (Eq. 16)."""

import os
from pathlib import Path

import pytest
import torch

import envs
import reward_model as rm

PATHS = envs.scenario_family("8m").failure_paths


def make_batch(lengths, failed, paths=None, victim_reward=None, obs_dim=3):
    B, T = len(lengths), max(lengths)
    mask = torch.zeros(B, T)
    for i, n in enumerate(lengths):
        mask[i, :n] = 1
    fp = torch.zeros(B, T, len(PATHS)) if paths is None else paths
    vr = torch.zeros(B, T) if victim_reward is None else victim_reward
    return rm.EpisodeBatch(
        obs=torch.zeros(B, T, obs_dim),
        mask=mask,
        failure_paths=fp * mask[..., None],
        victim_reward=vr * mask,
        victim_failed=torch.tensor(failed, dtype=torch.float32),
    )


# ------------------------------------------------------------ weights (Eq. 1-3)
def test_parse_weights_orders_by_known_paths_and_defaults_missing_to_zero():
    w = rm.parse_failure_weights("task_delay=0.5", PATHS)
    assert w.tolist() == [0.0, 0.5]
    assert rm.parse_failure_weights("victim_damage=1.0,task_delay=2", PATHS).tolist() == [1.0, 2.0]


@pytest.mark.parametrize(
    "spec, message",
    [
        ("speed=1.0", "unknown failure path 'speed'; known failure paths: victim_damage, task_delay"),
        ("task_delay", "has no weight"),
        ("task_delay=-1", "must be a finite number >= 0"),
        ("task_delay=nan", "must be a finite number >= 0"),
        ("task_delay=inf", "must be a finite number >= 0"),
        ("task_delay=abc", "is not a number"),
    ],
)
def test_parse_weights_errors(spec, message):
    with pytest.raises(ValueError, match=message):
        rm.parse_failure_weights(spec, PATHS)


def test_weighted_failure_reward_is_the_dot_product():
    r = torch.tensor([[0.2, 0.1], [0.0, 0.3]])
    assert torch.allclose(rm.weighted_failure_reward(r, torch.tensor([1.0, 2.0])), torch.tensor([0.4, 0.6]))
    with pytest.raises(ValueError, match="paths"):
        rm.weighted_failure_reward(r, torch.tensor([1.0]))


# ------------------------------------------------------------ rules 1-5
def test_rules_terminal_reward_only_at_last_step_and_only_on_failure():
    batch = make_batch([3, 5, 2], failed=[0, 1, 1])  # win, loss, timeout (both are failures)
    gt = rm.RuleBasedReward(torch.tensor([1.0, 1.0]), terminal_reward=10.0, immediate=False)
    r = gt.rewards(batch)
    assert r[0].sum() == 0  # Rule 2: task completed -> 0
    assert r[1].tolist() == [0, 0, 0, 0, 10.0]  # Rules 1, 3: a large reward at the last step
    assert r[2].tolist() == [0, 10.0, 0, 0, 0]  # padded steps stay 0


def test_rule_baseline_adds_weighted_immediate_rewards_ground_truth_does_not():
    paths = torch.zeros(2, 4, 2)
    paths[:, :, 0] = 0.1  # victim damage every step
    paths[:, :, 1] = 0.5
    batch = make_batch([4, 2], failed=[1, 0], paths=paths)
    w = rm.parse_failure_weights("victim_damage=2.0,task_delay=0.0", PATHS)
    baseline = rm.RuleBasedReward(w, 10.0, immediate=True).rewards(batch)  # Rule 4
    truth = rm.RuleBasedReward(w, 10.0, immediate=False).rewards(batch)  # Rule 5
    assert torch.allclose(baseline[0], torch.tensor([0.2, 0.2, 0.2, 10.2]))
    assert torch.allclose(baseline[1], torch.tensor([0.2, 0.2, 0.0, 0.0]))
    assert torch.allclose(truth[0], torch.tensor([0.0, 0.0, 0.0, 10.0]))
    assert truth[1].sum() == 0


def test_traditional_is_minus_victim_reward():
    vr = torch.tensor([[1.0, 2.0, 3.0], [1.0, 1.0, 1.0]])
    batch = make_batch([2, 3], failed=[0, 1], victim_reward=vr)
    assert rm.make_reward_model("traditional", obs_dim=3, failure_paths=PATHS).rewards(batch).tolist() == [
        [-1.0, -2.0, 0.0],
        [-1.0, -1.0, -1.0],
    ]


def test_make_reward_model_kinds_and_errors():
    assert isinstance(rm.make_reward_model("rule", obs_dim=3, failure_paths=PATHS), rm.RuleBasedReward)
    assert isinstance(rm.make_reward_model("lstm", obs_dim=3, failure_paths=PATHS), rm.EstimatedReward)
    with pytest.raises(ValueError, match="unknown reward model 'foo'; use one of lstm, rule, traditional, or"):
        rm.make_reward_model("foo", obs_dim=3, failure_paths=PATHS)
    with pytest.raises(ValueError, match="unknown credit mode"):
        rm.make_reward_model("lstm", obs_dim=3, failure_paths=PATHS, credit="both")


def test_batch_validation():
    with pytest.raises(ValueError, match="must start with shape"):
        rm.EpisodeBatch(
            obs=torch.zeros(2, 4, 3),
            mask=torch.ones(2, 5),
            failure_paths=torch.zeros(2, 5, 2),
            victim_reward=torch.zeros(2, 5),
            victim_failed=torch.zeros(2),
        )
    obs = torch.zeros(1, 2, 3)
    obs[0, 1, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        rm.EpisodeBatch(
            obs=obs,
            mask=torch.ones(1, 2),
            failure_paths=torch.zeros(1, 2, 2),
            victim_reward=torch.zeros(1, 2),
            victim_failed=torch.zeros(1),
        )
    with pytest.raises(ValueError, match="prefix"):
        rm.LSTMRewardModel(3).rewards(torch.zeros(1, 3, 3), torch.tensor([[1.0, 0.0, 1.0]]))


# ------------------------------------------------------------ the LSTM estimator
@pytest.mark.parametrize("credit", rm.LSTM_CREDIT_MODES)
def test_lstm_padding_gets_zero_reward_and_no_gradient(credit):
    torch.manual_seed(0)
    model = rm.LSTMRewardModel(obs_dim=3, hidden_dim=8, credit=credit)
    obs = torch.randn(2, 5, 3)
    mask = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1]], dtype=torch.float32)
    r = model.rewards(obs, mask)
    assert r.shape == (2, 5) and (r[0, 3:] == 0).all()
    # changing padded observations changes neither rewards nor the loss's gradient
    obs2 = obs.clone()
    obs2[0, 3:] = 100.0
    assert torch.equal(model.rewards(obs2, mask), r)
    obs2.requires_grad_(True)
    model._loss(obs2, mask, torch.tensor([1.0, 0.0])).backward()
    assert (obs2.grad[0, 3:] == 0).all() and obs2.grad[0, :3].abs().sum() > 0
    with pytest.raises(ValueError, match=r"expected obs \[B, T, 3\]"):
        model.rewards(torch.zeros(2, 5, 4), mask)
    with pytest.raises(ValueError, match="returns must be"):
        model.update(obs, mask, torch.zeros(3))


@pytest.mark.parametrize("credit", rm.LSTM_CREDIT_MODES)
def test_lstm_learns_delayed_credit(credit):
    torch.manual_seed(0)
    k = 3
    model = rm.LSTMRewardModel(obs_dim=4, hidden_dim=32, lr=3e-3, updates_per_batch=1, credit=credit)
    for it in range(300):
        obs, mask, returns, _ = rm.delayed_credit_task(64, k=k, seed=it)
        model.update(obs, mask, returns)
    obs, mask, returns, lost = rm.delayed_credit_task(512, k=k, seed=10_000)
    won = ~lost
    r = model.rewards(obs, mask)
    # per-step rewards sum to each episode's return (tolerance: 0.5 of a return of 10)
    assert (r.sum(1) - returns).abs().mean() < 0.5
    # no outcome credit before step k: won and lost episodes get the same rewards there
    before = r[:, :k].sum(1)
    assert (before[won].mean() - before[~won].mean()).abs() < 0.3


OWN_MODEL = '''
import torch

SEEN = {}


class DamageReward:
    """A reward model of one's own: W . R_t alone, every step (no terminal reward)."""

    def __init__(self, weights):
        self.weights = weights

    def update(self, batch):
        return {}

    def rewards(self, batch):
        return (batch.failure_paths.float() * self.weights).sum(-1) * batch.mask

    def state_dict(self):
        return {"kind": "damage"}


def damage(**kw):
    SEEN.update(kw)
    return DamageReward(kw["weights"])


class NoRewards:
    def update(self, batch):
        return {}


def broken(**kw):
    return NoRewards()


not_callable = 3
'''


@pytest.fixture
def own_models(tmp_path, monkeypatch):
    (tmp_path / "own_models.py").write_text(OWN_MODEL)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_a_reward_model_of_ones_own_by_module_and_factory(own_models):
    model = rm.make_reward_model("own_models:damage", obs_dim=3, failure_paths=PATHS, failure_weights="task_delay=2")
    import own_models

    assert own_models.SEEN["obs_dim"] == 3 and own_models.SEEN["failure_paths"] == tuple(PATHS)
    assert own_models.SEEN["weights"].tolist() == [0.0, 2.0]  # W parsed over the failure paths
    batch = make_batch([2, 3], [1, 0], paths=torch.ones(2, 3, len(PATHS)))
    assert model.rewards(batch).tolist() == [[2.0, 2.0, 0.0], [2.0, 2.0, 2.0]]
    for name, message in (
        ("own_models:broken", "built a NoRewards without rewards, state_dict"),
        ("own_models:not_callable", "'not_callable' in 'own_models' is not callable"),
        ("own_models:missing", "cannot import it"),
        ("no_such_module:f", "cannot import it"),
        ("foo", "or module:factory for one of your own"),
    ):
        with pytest.raises(ValueError, match=message):
            rm.make_reward_model(name, obs_dim=3, failure_paths=PATHS)


def test_a_script_attacks_with_a_reward_model_of_ones_own_and_refuses_a_bad_one(own_models, tmp_path):
    import json
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    env = os.environ | {"PYTHONPATH": f"{own_models}{os.pathsep}{root}"}
    cmd = [sys.executable, str(root / "qmix_neutral.py"), "--env-id", "1m", "--total-timesteps", "600", "--num-envs",
           "4", "--eval-episodes", "2", "--eval-interval", "1000", "--batch-size", "4", "--buffer-size", "32"]  # fmt: skip
    proc = subprocess.run([*cmd, "--reward-model", "own_models:damage", "--failure-weights", "victim_damage=1"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    (path,) = tmp_path.glob("runs/*/results.json")
    res = json.loads(path.read_text())
    assert res["reward_model"] == "own_models:damage" and res["failure_weights"] == "victim_damage=1"
    bad = subprocess.run([*cmd, "--reward-model", "own_models:nothing"], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert bad.returncode != 0 and bad.stderr.strip().splitlines()[-1].startswith("error: --reward-model")
    assert len(list(tmp_path.glob("runs/*"))) == 1  # refused before its run directory
