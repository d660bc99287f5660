"""The learning maths of the three scripts on small hand-made batches, against independent straightforward code.

TD(lambda) targets (lambda 0 = one-step, lambda 1 = Monte Carlo, masks and padding), double-Q action
selection under masks, QMIX's monotonicity, VDN's sum, GAE, and the recurrent chunks MAPPO trains on.
"""

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import mappo_neutral  # noqa: E402
import qmix_neutral  # noqa: E402
import vdn_neutral  # noqa: E402


def reference_lambda_return(r, q_next, gamma, lam):
    """Per episode (lists, no padding): the lambda-return as the (1 - lambda)-weighted mix of n-step returns.

    ``q_next[t]`` is the target value of step t (bootstrapped from by step t - 1); the last step is terminal.
    """
    T = len(r)
    out = []
    for t in range(T):
        horizon = T - t  # steps left, this one included

        def n_step(n):  # G_t^(n): n rewards, then bootstrap from step t + n (none past the end)
            g = sum(gamma**k * r[t + k] for k in range(n))
            return g + (gamma**n * q_next[t + n] if t + n < T else 0.0)

        g = sum((1 - lam) * lam ** (n - 1) * n_step(n) for n in range(1, horizon)) + lam ** (horizon - 1) * n_step(horizon)
        out.append(g)
    return out


def padded(episodes, t_max, fill=0.0):
    x = torch.full((len(episodes), t_max), fill)
    m = torch.zeros(len(episodes), t_max)
    for i, e in enumerate(episodes):
        x[i, : len(e)] = torch.tensor(e)
        m[i, : len(e)] = 1.0
    return x, m


@pytest.mark.parametrize("script", [qmix_neutral, vdn_neutral])
@pytest.mark.parametrize("lam", [0.0, 0.6, 1.0])
def test_td_lambda_targets_match_the_n_step_definition(script, lam):
    gamma = 0.9
    rewards = [[1.0, 0.0, 2.0, -1.0], [0.5, 3.0], [0.0, 0.0, 0.0, 0.0, 10.0]]
    values = [[0.3, -0.2, 1.5, 0.7], [2.0, -1.0], [0.1, 0.2, 0.3, 0.4, 0.5]]
    r, m = padded(rewards, 6)
    q, _ = padded(values, 6, fill=123.0)  # garbage on padded steps must not leak into any target
    got = script.td_lambda_targets(r, q, m, gamma, lam)
    for i, (re, ve) in enumerate(zip(rewards, values)):
        want = reference_lambda_return(re, ve, gamma, lam)
        assert got[i, : len(re)].tolist() == pytest.approx(want, abs=1e-5)
        assert (got[i, len(re) :] == 0).all()  # padding
    if lam == 0.0:  # one-step targets r_t + gamma * Q'(t+1), terminal at the last step
        assert got[0].tolist()[:4] == pytest.approx([1 + 0.9 * -0.2, 0 + 0.9 * 1.5, 2 + 0.9 * 0.7, -1.0])
    if lam == 1.0:  # Monte Carlo returns: no bootstrapping at all
        assert got[2, 0].item() == pytest.approx(10 * 0.9**4)


def test_double_q_picks_with_the_live_network_among_legal_actions_only():
    q_live = torch.tensor([[[[5.0, 1.0, 3.0], [0.0, 2.0, 1.0]]]])  # [B=1, T=1, N=2, A=3]
    q_target = torch.tensor([[[[100.0, 10.0, 30.0], [7.0, 8.0, 9.0]]]])
    avail = torch.tensor([[[[False, True, True], [True, True, True]]]])  # agent 0's best live action is illegal
    got = qmix_neutral.double_q_values(q_live, q_target, avail)
    # agent 0: live argmax over legal {1, 2} is 2 -> target 30; agent 1: live argmax 1 -> target 8 (not the target's max)
    assert got.tolist() == [[[30.0, 8.0]]]
    assert torch.equal(vdn_neutral.double_q_values(q_live, q_target, avail), got)


def test_qmix_mixer_is_monotonic_in_every_agent_q():
    torch.manual_seed(0)
    mixer = qmix_neutral.QMixer(num_agents=3, state_dim=5, embed_dim=8, hypernet_embed=16)
    q = torch.randn(4, 6, 3, requires_grad=True)
    s = torch.randn(4, 6, 5)
    mixer(q, s).sum().backward()
    assert (q.grad >= 0).all() and (q.grad > 0).any()
    # and not merely a sum: the weights depend on the state
    assert not torch.allclose(q.grad[0, 0], q.grad[1, 1])


def test_vdn_q_tot_is_the_sum_of_the_agents_q():
    q = torch.tensor([[[1.0, 2.0, -0.5], [0.0, 0.0, 4.0]]])
    assert vdn_neutral.vdn_q_tot(q).tolist() == [[2.5, 4.0]]


def test_gae_matches_a_reference_loop():
    gamma, lam = 0.9, 0.8
    g = torch.Generator().manual_seed(1)
    S, B = 7, 3
    rewards, values, next_value = torch.randn(S, B, generator=g), torch.randn(S, B, generator=g), torch.randn(B, generator=g)
    dones = torch.zeros(S, B)
    dones[2, 0] = dones[6, 1] = dones[0, 2] = dones[4, 2] = 1.0
    adv, ret = mappo_neutral.gae_advantages(rewards, values, dones, next_value, gamma, lam)
    for b in range(B):
        for s in range(S):
            want, discount = 0.0, 1.0
            for k in range(s, S):  # sum of (gamma lambda)^j delta_{s+j} until the episode ends
                nxt = 0.0 if dones[k, b] else (next_value[b] if k == S - 1 else values[k + 1, b]).item()
                delta = rewards[k, b].item() + gamma * nxt - values[k, b].item()
                want += discount * delta
                if dones[k, b]:
                    break
                discount *= gamma * lam
            assert adv[s, b].item() == pytest.approx(want, abs=1e-5)
    assert torch.allclose(ret, adv + values)


def test_recurrent_chunks_replay_the_rollout_memory_exactly():
    """Acting step by step, then replaying chunks from their stored first memories, gives the same log-probs."""
    torch.manual_seed(0)
    N, D, A, H, S, B, L = 2, 5, 4, 8, 12, 3, 4
    actor = mappo_neutral.Actor(D + N, H, A)
    acting = mappo_neutral.PolicyActor(actor, B, N, "cpu")
    obs = torch.randn(S, B, N, D)
    mask = torch.ones(S, B, N, A, dtype=torch.bool)
    mask[..., 0] = torch.rand(S, B, N) < 0.5  # some actions masked
    starts = torch.zeros(S, B)
    starts[0] = 1.0
    starts[5, 1] = starts[9, 0] = 1.0  # episodes start mid-rollout, also inside a chunk
    actions, logprobs, h_before = [], [], []
    for s in range(S):
        a = acting(obs[s].numpy(), mask[s].numpy(), starts[s].bool().numpy())
        actions.append(torch.as_tensor(a))
        logprobs.append(acting.logprob)
        h_before.append(acting.h_before.view(B, N, H))
    actions, logprobs, h_before = torch.stack(actions), torch.stack(logprobs), torch.stack(h_before)
    C = S // L
    chunk = lambda x: x.view(C, L, *x.shape[1:]).transpose(0, 1)  # noqa: E731  (as the script does)
    c_obs, c_mask, c_act, c_starts = chunk(obs), chunk(mask), chunk(actions), chunk(starts)
    h0 = h_before[::L]  # [C, B, N, H]
    for c in range(C):
        logp, _ = mappo_neutral.replay_chunks(
            actor, c_obs[:, c], c_mask[:, c], c_act[:, c], c_starts[:, c], h0[c].reshape(-1, H)
        )
        assert torch.allclose(logp, chunk(logprobs)[:, c], atol=1e-5)
    # a broken memory (zeros instead of the stored one) gives other log-probs: the test can fail
    logp, _ = mappo_neutral.replay_chunks(actor, c_obs[:, 1], c_mask[:, 1], c_act[:, 1], c_starts[:, 1], torch.zeros(B * N, H))
    assert not torch.allclose(logp, chunk(logprobs)[:, 1], atol=1e-5)
