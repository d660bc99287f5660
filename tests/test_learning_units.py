"""The learning pieces of the scripts and reward_model.py, on hand-made inputs, against values computed on paper.

Each expected number below is written out as the arithmetic that gives it (the comments show the steps),
not recomputed by code shaped like the code under test. Importing a script runs no training: every script
keeps its main loop under ``if __name__ == "__main__"``. The PPO clipped loss and the TD loss are written
inline in the scripts' main loops, not as functions: the TD loss's masking is pinned end to end by
tests/test_learning_e2e.py (``test_padded_steps_get_no_gradient``); the PPO loss has no unit test here.
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn
from torch.distributions import Categorical

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import mappo_neutral as mp  # noqa: E402
import qmix_neutral as q  # noqa: E402
import reward_model as rm  # noqa: E402
import vdn_neutral as vdn  # noqa: E402


def elu(x):
    return x if x > 0 else math.exp(x) - 1.0


# ---------------------------------------------------------------------------- QMIX's mixer
def hand_set_mixer():
    """QMixer(2 agents, state (s0, s1), embed 2, hypernet 2) whose weights are these functions of the state:

    w1 = |[[relu(s0), 0.5], [-2, -relu(s1)]]|,  b1 = [s0 - 3, 1],  w2 = |[1, -2]| = [1, 2],
    V(s) = relu(s0) + relu(s1) + 0.5;  Q_tot = w2 . elu(q w1 + b1) + V(s).
    """
    m = q.QMixer(num_agents=2, state_dim=2, embed_dim=2, hypernet_embed=2)
    with torch.no_grad():
        for p in m.parameters():
            p.zero_()
        m.hyper_w1[0].weight.copy_(torch.eye(2))  # -> relu(s)
        m.hyper_w1[2].weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, -1.0]]))
        m.hyper_w1[2].bias.copy_(torch.tensor([0.0, 0.5, -2.0, 0.0]))  # flat [w1[0,0], w1[0,1], w1[1,0], w1[1,1]]
        m.hyper_b1.weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 0.0]]))
        m.hyper_b1.bias.copy_(torch.tensor([-3.0, 1.0]))
        m.hyper_w2[2].bias.copy_(torch.tensor([1.0, -2.0]))
        m.hyper_v[0].weight.copy_(torch.eye(2))
        m.hyper_v[2].weight.copy_(torch.tensor([[1.0, 1.0]]))
        m.hyper_v[2].bias.copy_(torch.tensor([0.5]))
    return m


def test_qmixer_with_hand_set_hypernetworks():
    mixer = hand_set_mixer()
    s = torch.tensor([[[1.0, 2.0]], [[3.0, 0.0]]])  # [B=2, T=1, S=2]
    qs = torch.tensor([[[1.0, -1.0]], [[2.0, 0.5]]])  # [B=2, T=1, N=2]
    got = mixer(qs, s)
    assert got.shape == (2, 1)
    # row 0: s = (1, 2): w1 = [[1, .5], [2, 2]]; q w1 = [1 - 2, .5 - 2] = [-1, -1.5]; b1 = [1 - 3, 1] = [-2, 1]
    # pre-activations [-3, -0.5] (negative: ELU, not ReLU); V = 1 + 2 + .5 = 3.5
    row0 = 1 * elu(-3.0) + 2 * elu(-0.5) + 3.5
    # row 1: s = (3, 0): w1 = [[3, .5], [2, 0]]; q w1 = [6 + 1, 1 + 0] = [7, 1]; b1 = [0, 1]; pre [7, 2]; V = 3.5
    row1 = 1 * 7 + 2 * 2 + 3.5
    assert got[:, 0].tolist() == pytest.approx([row0, row1], abs=1e-6)
    assert row0 != pytest.approx(3.5)  # what ReLU in place of ELU would give (both pre-activations negative)
    # what dropping hyper_b1 (q w1 alone: [-1, -1.5]) or the |.| (w2 = [1, -2]) would give: other numbers
    assert row0 != pytest.approx(elu(-1.0) + 2 * elu(-1.5) + 3.5)
    assert row0 != pytest.approx(elu(-3.0) - 2 * elu(-0.5) + 3.5)
    # the batch is not mixed: each row alone, and the rows swapped, give the same values
    assert mixer(qs[1:], s[1:]).item() == pytest.approx(row1)
    assert mixer(qs.flip(0), s.flip(0))[:, 0].tolist() == pytest.approx([row1, row0], abs=1e-6)
    # and over time steps of one episode the same: [B=1, T=2] with the two rows as steps
    assert mixer(qs.transpose(0, 1), s.transpose(0, 1))[0].tolist() == pytest.approx([row0, row1], abs=1e-6)


def test_qmixer_is_monotonic_through_the_abs_even_with_negative_raw_weights():
    mixer = hand_set_mixer()
    qs = torch.tensor([[[1.0, -1.0]], [[2.0, 0.5]]], requires_grad=True)
    s = torch.tensor([[[1.0, 2.0]], [[3.0, 0.0]]])
    mixer(qs, s).sum().backward()
    # row 1, pre [7, 2] (ELU slope 1): dQ/dq0 = 1*3 + 2*.5 = 4, dQ/dq1 = 1*2 + 2*0 = 2
    assert qs.grad[1, 0].tolist() == pytest.approx([4.0, 2.0])
    # row 0, pre [-3, -.5] (ELU slope e^x): dQ/dq0 = 1*e^-3*1 + 2*e^-.5*.5, dQ/dq1 = 1*e^-3*2 + 2*e^-.5*2
    e3, e5 = math.exp(-3.0), math.exp(-0.5)
    assert qs.grad[0, 0].tolist() == pytest.approx([e3 + e5, 2 * e3 + 4 * e5], rel=1e-5)
    assert (qs.grad > 0).all()


# ---------------------------------------------------------------------------- TD(lambda) targets
def three_step_batch():
    """Row 0: a 3-step episode padded to 4 (garbage 99 in the padded target value); row 1: 4 steps, no padding."""
    rewards = torch.tensor([[1.0, 2.0, 3.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    q_tot = torch.tensor([[10.0, 20.0, 30.0, 99.0], [1.0, 1.0, 1.0, 1.0]])  # q_tot[:, t]: the target Q_tot at step t
    mask = torch.tensor([[1.0, 1.0, 1.0, 0.0], [1.0, 1.0, 1.0, 1.0]])
    return rewards, q_tot, mask


@pytest.mark.parametrize("script", [q, vdn])
@pytest.mark.parametrize(
    "lam, row0",
    [
        # G_2 = r_2 = 3 (the last filled step is terminal); G_1 = 2 + .5 * Q_2 = 17; G_0 = 1 + .5 * Q_1 = 11
        (0.0, [11.0, 17.0, 3.0, 0.0]),
        # Monte Carlo: G_1 = 2 + .5 * 3 = 3.5; G_0 = 1 + .5 * 3.5 = 2.75
        (1.0, [2.75, 3.5, 3.0, 0.0]),
        # G_1 = 2 + .5 * (.5 * 30 + .5 * 3) = 10.25; G_0 = 1 + .5 * (.5 * 20 + .5 * 10.25) = 8.5625
        (0.5, [8.5625, 10.25, 3.0, 0.0]),
    ],
)
def test_td_lambda_targets_on_a_hand_computed_episode(script, lam, row0):
    rewards, q_tot, mask = three_step_batch()
    got = script.td_lambda_targets(rewards, q_tot, mask, gamma=0.5, td_lambda=lam)
    assert got[0].tolist() == pytest.approx(row0)  # the 99 on the padded step leaks nowhere
    if lam == 0.0:  # row 1: G_3 = 1; G_t = 0 + .5 * Q = .5 before
        assert got[1].tolist() == pytest.approx([0.5, 0.5, 0.5, 1.0])


# ---------------------------------------------------------------------------- double Q
def test_double_q_values_hand_example():
    # [B=1, T=2, N=1, A=3]: step 0 the live argmax (0) is illegal -> best legal live action is 2;
    # step 1 the live network picks 1 although the target network's own max is action 0
    q_live = torch.tensor([[[[9.0, 1.0, 2.0]], [[0.0, 5.0, 4.0]]]])
    q_target = torch.tensor([[[[-1.0, -2.0, -3.0]], [[100.0, 7.0, 8.0]]]])
    avail = torch.tensor([[[[False, True, True]], [[True, True, True]]]])
    for script in (q, vdn):
        assert script.double_q_values(q_live, q_target, avail).tolist() == [[[-3.0], [7.0]]]


# ---------------------------------------------------------------------------- agent inputs, unroll
class InputEcho(nn.Module):
    """A stand-in agent network whose 'Q-values' are its own inputs, so unroll returns what the agents saw."""

    def __init__(self):
        super().__init__()
        self.rnn = nn.GRU(1, 3)  # unroll reads rnn.hidden_size only
        self.h_in = None

    def forward(self, x, h):
        self.h_in = h
        return x, h


def test_agent_inputs_are_obs_id_and_last_action():
    obs = torch.tensor([[[7.0], [8.0]]])  # [B=1, N=2, D=1]
    last = torch.tensor([[[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]])  # agent 0 last took action 1, agent 1 nothing yet
    got = q.agent_inputs(obs, last)
    assert got.tolist() == [[[7.0, 1.0, 0.0, 0.0, 1.0, 0.0], [8.0, 0.0, 1.0, 0.0, 0.0, 0.0]]]


def test_unroll_shifts_the_last_action_by_one_step_and_zeroes_it_at_t0():
    B, T, N, A = 2, 3, 2, 3
    obs = torch.arange(B * T * N, dtype=torch.float32).view(B, T, N, 1)
    actions = torch.tensor([[[1, 2], [0, 1], [2, 2]], [[2, 0], [1, 1], [0, 2]]])  # [B, T, N]
    echo = InputEcho()
    got = q.unroll(echo, obs, actions, A)  # [B, T, N, 1 + N + A]
    assert got.shape == (B, T, N, 1 + N + A)
    assert echo.h_in.shape == (1, B * N, 3) and (echo.h_in == 0).all()  # every stored episode starts from zero memory
    eye = torch.eye(N)
    for b in range(B):
        for t in range(T):
            for n in range(N):
                last = torch.zeros(A) if t == 0 else torch.eye(A)[actions[b, t - 1, n]]
                want = torch.cat([obs[b, t, n], eye[n], last])
                assert torch.equal(got[b, t, n], want), (b, t, n)
    # spelled out for one agent: batch 0, agent 1 took 2, 1, 2 -> it saw last actions none, 2, 1
    assert got[0, :, 1, 1 + N :].tolist() == [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]
    assert torch.equal(vdn.unroll(echo, obs, actions, A), got)


# ---------------------------------------------------------------------------- the episode buffer
def episode(length, tag, failed=0.0):
    """A 1-agent episode of ``length`` steps whose every entry is ``tag`` (obs) or derived from it."""
    return {
        "obs": np.full((length, 1, 2), tag, np.float32),
        "state": np.full((length, 1), tag, np.float32),
        "actions": np.full((length, 1), 1 + tag % 4, np.int64),
        "avail": np.ones((length, 1, 6), bool),
        "mask": np.ones(length, np.float32),
        "failure_paths": np.full((length, 2), 0.5, np.float32),
        "victim_reward": np.full(length, tag, np.float32),
        "violations": np.zeros(length, np.float32),
        "victim_failed": failed,
    }


class FixedIndices:
    """A stand-in generator: ``integers`` returns the given slots."""

    def __init__(self, idx):
        self.idx = np.asarray(idx)

    def integers(self, low, high, n):
        assert (self.idx < high).all() and len(self.idx) == n
        return self.idx


def test_episode_buffer_ring_overwrite_and_trim_to_the_longest_sampled_episode():
    buf = q.EpisodeBuffer(capacity=3, t_max=5, num_agents=1, obs_dim=2, num_actions=6, state_dim=1, num_paths=2)
    for length, tag in ((4, 1), (2, 2), (3, 3), (1, 4)):  # the 4th overwrites slot 0 (the 4-step episode)
        buf.add(episode(length, tag, failed=float(tag == 3)))
    assert (buf.size, buf.next) == (3, 1)
    assert buf.data["mask"].tolist() == [[1, 0, 0, 0, 0], [1, 1, 0, 0, 0], [1, 1, 1, 0, 0]]
    assert buf.data["obs"][0, :, 0, 0].tolist() == [4, 0, 0, 0, 0]  # the old episode's steps 1-3 are cleared
    assert buf.data["actions"][0, :, 0].tolist() == [1, 0, 0, 0, 0]  # padded actions are 0 (the no-op)
    batch = buf.sample(3, FixedIndices([1, 0, 2]), "cpu")
    assert batch["obs"].shape == (3, 3, 1, 2)  # trimmed to the longest sampled episode: 3 steps, not 5
    assert batch["avail"].shape == (3, 3, 1, 6) and batch["failure_paths"].shape == (3, 3, 2)
    assert batch["mask"].tolist() == [[1, 1, 0], [1, 0, 0], [1, 1, 1]]  # 0 on every padded step
    assert batch["victim_reward"].tolist() == [[2, 2, 0], [4, 0, 0], [3, 3, 3]]
    assert batch["victim_failed"].tolist() == [0.0, 0.0, 1.0]  # one value per episode, not trimmed
    assert batch["actions"].dtype == torch.int64 and batch["avail"].dtype == torch.bool
    assert buf.sample(2, FixedIndices([0, 0]), "cpu")["mask"].shape == (2, 1)


# ---------------------------------------------------------------------------- epsilon-greedy acting
class FixedQ(nn.Module):
    """A stand-in agent: fixed Q-values; the memory counts the steps since it was last reset."""

    def __init__(self, qs):
        super().__init__()
        self.rnn = nn.GRU(1, 2)
        self.qs, self.inputs = qs, []

    def forward(self, x, h):
        self.inputs.append(x.clone())
        return self.qs.reshape(-1, 1, self.qs.shape[-1]), h + 1


def test_greedy_actor_epsilon_zero_is_argmax_over_legal_actions():
    qs = torch.tensor([[[5.0, 1.0, 3.0, 4.0], [0.0, 2.0, 1.0, 9.0]]])  # [E=1, N=2, A=4]
    mask = np.array([[[False, True, True, False], [True, True, True, True]]])
    actor = q.GreedyActor(FixedQ(qs), 1, 2, 4, "cpu")
    act = actor(np.zeros((1, 2, 3), np.float32), mask, np.array([True]), epsilon=0.0)
    assert act.tolist() == [[2, 3]]  # agent 0: best legal of {1: 1.0, 2: 3.0}; agent 1: all legal, 3


def test_greedy_actor_epsilon_one_takes_only_legal_actions_roughly_uniformly():
    E, A = 3000, 5
    qs = torch.zeros(E, 1, A)
    qs[..., 0] = 10.0  # the greedy choice is illegal
    mask = np.zeros((E, 1, A), bool)
    mask[..., [1, 3, 4]] = True
    actor = q.GreedyActor(FixedQ(qs), E, 1, A, "cpu")
    act = actor(np.zeros((E, 1, 3), np.float32), mask, np.ones(E, bool), epsilon=1.0, rng=np.random.default_rng(0))
    counts = np.bincount(act.ravel(), minlength=A) / E
    assert counts[[0, 2]].tolist() == [0.0, 0.0]
    assert counts[[1, 3, 4]] == pytest.approx([1 / 3] * 3, abs=0.04)


def test_greedy_actor_resets_memory_and_last_action_where_an_episode_starts():
    qs = torch.tensor([[[0.0, 1.0, 0.0]], [[0.0, 0.0, 1.0]]])  # [E=2, N=1, A=3]: env 0 picks 1, env 1 picks 2
    agent = FixedQ(qs)
    actor = q.GreedyActor(agent, 2, 1, 3, "cpu")
    obs, mask = np.zeros((2, 1, 1), np.float32), np.ones((2, 1, 3), bool)
    actor(obs, mask, np.array([True, True]))
    assert agent.inputs[0][:, 0, -3:].tolist() == [[0, 0, 0], [0, 0, 0]]  # no last action at the start
    actor(obs, mask, np.array([False, True]))  # env 1 starts a new episode
    assert agent.inputs[1][:, 0, -3:].tolist() == [[0, 1, 0], [0, 0, 0]]  # env 0 saw its last action, env 1 none
    assert actor.h.view(2, -1)[:, 0].tolist() == [2.0, 1.0]  # env 0's memory ran on, env 1's restarted


# ---------------------------------------------------------------------------- VDN
def test_vdn_q_tot_is_the_plain_sum_with_unit_gradients():
    qs = torch.tensor([[[1.5, -2.0, 4.0]], [[0.0, 0.0, -1.0]]], requires_grad=True)  # [B=2, T=1, N=3]
    got = vdn.vdn_q_tot(qs)
    assert got.tolist() == [[3.5], [-1.0]]
    got.sum().backward()
    assert (qs.grad == 1).all()


# ---------------------------------------------------------------------------- MAPPO
def test_running_mean_std_hand_update():
    rms = mp.RunningMeanStd()  # mean 0, var 1, count 1e-4
    rms.update(torch.tensor([1.0, 3.0]))  # batch mean 2, var 1, n 2
    total = 1e-4 + 2
    assert rms.mean == pytest.approx(2 * 2 / total)
    assert rms.var == pytest.approx((1 * 1e-4 + 1 * 2 + 2**2 * 1e-4 * 2 / total) / total)
    assert rms.count == pytest.approx(total)
    rms.update(torch.tensor([5.0]))  # now ~ the moments of [1, 3, 5]: mean 3, population var 8/3
    assert rms.mean == pytest.approx(3.0, abs=1e-3) and rms.var == pytest.approx(8 / 3, abs=1e-3)
    x = torch.tensor([-1.0, 0.0, 7.0])
    assert torch.allclose(rms.denormalize(rms.normalize(x)), x, atol=1e-5)
    assert rms.normalize(torch.tensor(rms.mean)).item() == pytest.approx(0.0, abs=1e-6)


def test_masked_logits_give_illegal_actions_probability_zero_and_are_never_sampled():
    logits = torch.tensor([[2.0, 5.0, 2.0]])
    mask = torch.tensor([[True, False, True]])
    dist = Categorical(logits=mp.masked_logits(logits, mask))
    assert dist.probs[0].tolist() == pytest.approx([0.5, 0.0, 0.5])  # the best raw logit is illegal
    torch.manual_seed(0)
    assert not (dist.sample((2000,)) == 1).any()
    # and the acting policy: 400 envs x 2 agents, a random actor, some actions masked per agent
    torch.manual_seed(0)
    actor = mp.Actor(3 + 2, 8, 4)
    acting = mp.PolicyActor(actor, 400, 2, "cpu")
    m = np.ones((400, 2, 4), bool)
    m[:, 0, [0, 3]] = False
    m[:, 1, 2] = False
    act = acting(np.random.default_rng(0).normal(size=(400, 2, 3)).astype(np.float32), m, np.ones(400, bool))
    assert m[np.arange(400)[:, None], np.arange(2)[None], act].all()


def test_gae_hand_example():
    rewards = torch.tensor([[1.0], [0.0], [2.0]])  # [S=3, B=1]
    values = torch.tensor([[0.5], [1.0], [1.5]])
    dones = torch.tensor([[0.0], [1.0], [0.0]])  # the episode ends at step 1
    adv, ret = mp.gae_advantages(rewards, values, dones, torch.tensor([2.0]), gamma=0.5, gae_lambda=0.5)
    # s=2: delta = 2 + .5 * 2 (next_value) - 1.5 = 1.5; s=1 (terminal): delta = 0 - 1 = -1
    # s=0: delta = 1 + .5 * 1 - .5 = 1, adv = 1 + .5 * .5 * (-1) = .75
    assert adv[:, 0].tolist() == pytest.approx([0.75, -1.0, 1.5])
    assert ret[:, 0].tolist() == pytest.approx([1.25, 0.0, 3.0])


# ---------------------------------------------------------------------------- reward_model.py
PATHS = ("victim_damage", "task_delay")


def credit_batch():
    """Episode 0 (5 steps, victims failed) is decided at step k = 2, the only step with a non-zero observation;
    episode 1 (3 steps, padded to 5, victims won) sees nothing."""
    obs = torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0]])[..., None]  # [B, T, D=1]
    mask = torch.tensor([[1.0, 1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 0.0, 0.0]])
    return rm.EpisodeBatch(
        obs=obs,
        mask=mask,
        failure_paths=torch.zeros(2, 5, 2),
        victim_reward=torch.zeros(2, 5),
        victim_failed=torch.tensor([1.0, 0.0]),
    )


def hand_set_lstm(credit):
    """``make_reward_model("lstm")`` with hand-set weights: encoder relu(o); LSTM with input, forget and output gates
    saturated open (sigmoid(30) = 1 in float32) and cell input tanh(x), so c_t = sum_{s<=t} tanh(x_s) and
    h_t = tanh(c_t); head 10 h_t. So M_t = 10 tanh(sum_{s<=t} tanh(relu(o_s)))."""
    model = rm.make_reward_model("lstm", obs_dim=1, failure_paths=PATHS, hidden_dim=1, lr=1e-9, updates_per_batch=1,
                                 credit=credit, terminal_reward=10.0)  # fmt: skip
    lstm = model.lstm
    with torch.no_grad():
        for p in lstm.params:
            p.zero_()
        lstm.encoder[0].weight.fill_(1.0)
        lstm.lstm.bias_ih_l0.copy_(torch.tensor([30.0, 30.0, 0.0, 30.0]))  # gates (i, f, g, o)
        lstm.lstm.weight_ih_l0.copy_(torch.tensor([[0.0], [0.0], [1.0], [0.0]]))
        lstm.head.weight.fill_(10.0)
    return model


Y = 10 * math.tanh(math.tanh(1.0))  # M_t of episode 0 from step k = 2 on (6.42...); before k, and all of episode 1: 0


def test_lstm_paper_credit_rewards_and_eq16_loss_by_hand():
    model, batch = hand_set_lstm("paper"), credit_batch()
    r = model.rewards(batch)
    assert r.tolist() == [pytest.approx([0, 0, Y, Y, Y], abs=1e-5), pytest.approx([0, 0, 0, 0, 0], abs=1e-6)]
    # Eq. 16: mean over episodes of (R_GT - sum_t M_t)^2, R_GT = 10 * failed (Rule 5): ((10 - 3Y)^2 + 0^2) / 2
    loss = model.update(batch)["reward_model_loss"]
    assert loss == pytest.approx((10 - 3 * Y) ** 2 / 2, rel=1e-5)


def test_lstm_rudder_credit_rewards_and_loss_by_hand():
    model, batch = hand_set_lstm("rudder"), credit_batch()
    r = model.rewards(batch)  # g_t - g_{t-1}: the whole prediction lands at the step it changed
    assert r.tolist() == [pytest.approx([0, 0, Y, 0, 0], abs=1e-5), pytest.approx([0, 0, 0, 0, 0], abs=1e-6)]
    # (R - g_last)^2 averaged over episodes, + 0.5 x the mean over episodes of the per-step mean of (R - g_t)^2
    final = ((10 - Y) ** 2 + 0.0) / 2
    every = ((10**2 + 10**2 + 3 * (10 - Y) ** 2) / 5 + 0.0 / 3) / 2
    loss = model.update(batch)["reward_model_loss"]
    assert loss == pytest.approx(final + 0.5 * every, rel=1e-5)


def test_rudder_puts_the_credit_at_the_deciding_step_paper_spreads_it_after():
    rudder = hand_set_lstm("rudder").rewards(credit_batch())[0]
    paper = hand_set_lstm("paper").rewards(credit_batch())[0]
    k = 2
    assert rudder[k] == pytest.approx(rudder.sum().item()) and rudder.sum() > 0  # all of rudder's credit sits at k
    assert (rudder[:k] == 0).all() and rudder[k + 1 :].abs().max() < 1e-6
    assert (paper[k:] > 0).all() and paper[k] < 0.5 * paper.sum()  # paper's: every step from k on, k holds a third
    assert rudder.sum() == pytest.approx(paper[-1].item())  # rudder's sum is the final prediction, paper's is 3x it
    assert not torch.allclose(rudder, paper)


def test_rule_reward_rules_1_to_4_with_w_by_hand():
    W = rm.parse_failure_weights("victim_damage=2.0,task_delay=0.5", PATHS)
    assert W.tolist() == [2.0, 0.5]
    paths = torch.tensor(
        [
            [[0.1, 0.2], [0.0, 0.4], [0.3, 0.0], [9.0, 9.0]],  # 3 steps (garbage on the padded one), victims failed
            [[0.5, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 0.0]],  # 4 steps, victims won
        ]
    )
    batch = rm.EpisodeBatch(
        obs=torch.zeros(2, 4, 1),
        mask=torch.tensor([[1.0, 1.0, 1.0, 0.0], [1.0, 1.0, 1.0, 1.0]]),
        failure_paths=paths,
        victim_reward=torch.zeros(2, 4),
        victim_failed=torch.tensor([1.0, 0.0]),
    )
    rule = rm.make_reward_model("rule", obs_dim=1, failure_paths=PATHS, failure_weights="victim_damage=2.0,task_delay=0.5")
    # W . R_t: row 0 [.2 + .1, 0 + .2, .6 + 0] = [.3, .2, .6], + 10 at its last step (Rules 1-3: failed); padded 0
    # row 1: [1 + 0, 0, 0 + .5, 0], no terminal reward (victims won)
    assert rule.rewards(batch).tolist() == [pytest.approx([0.3, 0.2, 10.6, 0.0]), pytest.approx([1.0, 0.0, 0.5, 0.0])]
    truth = rm.RuleBasedReward(W, 10.0, immediate=False)  # Rule 5: the terminal reward alone
    assert truth.rewards(batch).tolist() == [[0.0, 0.0, 10.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
    assert truth.episode_return(batch).tolist() == [10.0, 0.0]
