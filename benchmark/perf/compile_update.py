"""Does ``torch.compile`` pay for QMIX's learner on CPU? ``python benchmark/perf/compile_update.py [--scenario 8m]``.

Times one learner update of ``qmix_neutral.py`` (the QMIX loss over a batch of sampled episodes: live and target
agent unrolls, both mixers, TD(lambda) targets, then backward, gradient clipping and the Adam step) and one fit
and relabelling of the LSTM reward model (``reward_model.LSTMRewardModel``), eagerly and under
``torch.compile`` (inductor), on random inputs of the scenario's shapes, one thread. Prints the milliseconds per
call (CPU time of this process, so other runs on the machine do not inflate it), the compile time (wall time of
the first call; inductor caches its kernels on disk, so a second run compiles faster) and the number of updates
after which compiling breaks even. The networks and functions are read from
``qmix_neutral.py`` itself (a program, not a module: its "networks" section), so this times the script's code.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

import envs
import reward_model as rm
from benchmark.common import ROOT


def script_section(path: Path, start: str, end: str) -> dict:
    """Execute the lines of ``path`` between two section markers; return the names they define."""
    src = path.read_text()
    names = {"torch": torch, "nn": nn, "F": F}
    exec(src[src.index(start) : src.index(end)], names)
    return names


def per_call_ms(fn, repeats: int) -> float:
    """CPU milliseconds of this process per call: unlike wall time, not inflated by other processes on the cores."""
    fn()  # warm-up (and, compiled, the compile itself is timed separately)
    t = time.process_time()
    for _ in range(repeats):
        fn()
    return (time.process_time() - t) / repeats * 1000


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="8m")
    p.add_argument("--batch-episodes", type=int, default=32, help="sampled episodes per update (the script's default)")
    p.add_argument("--episode-steps", type=int, default=70, help="padded length of the sampled batch")
    p.add_argument("--repeats", type=int, default=30)
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    q = script_section(ROOT / "qmix_neutral.py", "# " + "-" * 76 + " networks", "# " + "-" * 76 + " replay buffer")
    probe = envs.make_vec_env(args.scenario, "neutral", 1, num_neutrals=2)
    N, A, D, S = probe.num_agents, probe.num_actions, probe.obs_dim, probe.state_dim
    probe.close()
    B, T = args.batch_episodes, args.episode_steps
    obs, state = torch.rand(B, T, N, D), torch.rand(B, T, S)
    actions, avail = torch.randint(0, A, (B, T, N)), torch.ones(B, T, N, A, dtype=torch.bool)
    mask, rewards, returns = torch.ones(B, T), torch.rand(B, T), torch.rand(B)
    agent, target_agent = q["AgentNetwork"](D + N + A, 64, A), q["AgentNetwork"](D + N + A, 64, A)
    mixer, target_mixer = q["QMixer"](N, S, 32, 64), q["QMixer"](N, S, 32, 64)
    params = [*agent.parameters(), *mixer.parameters()]
    optimizer = torch.optim.Adam(params, lr=5e-4)
    lstm = rm.LSTMRewardModel(N * D)

    def qmix_loss(obs, state, actions, avail, mask, rewards):  # as in qmix_neutral.py's update (Algorithm 1, 19-21)
        q_all = q["unroll"](agent, obs, actions, A)
        q_tot = mixer(q_all.gather(-1, actions[..., None]).squeeze(-1), state)
        with torch.no_grad():
            q_next = q["double_q_values"](q_all.detach(), q["unroll"](target_agent, obs, actions, A), avail)
            targets = q["td_lambda_targets"](rewards, target_mixer(q_next, state), mask, 0.99, 0.6)
        return (((q_tot - targets) * mask) ** 2).sum() / mask.sum()

    def update(loss_fn) -> None:
        loss = loss_fn(obs, state, actions, avail, mask, rewards)
        optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(params, 10.0)
        optimizer.step()

    def reward_model_step() -> None:
        lstm.update(obs.flatten(2), mask, returns)
        lstm.rewards(obs.flatten(2), mask)

    rows = []
    eager = per_call_ms(lambda: update(qmix_loss), args.repeats)
    t0 = time.perf_counter()
    compiled_loss = torch.compile(qmix_loss)
    update(compiled_loss)
    compile_s = time.perf_counter() - t0
    rows.append(("QMIX update", eager, per_call_ms(lambda: update(compiled_loss), args.repeats), compile_s))
    eager = per_call_ms(reward_model_step, args.repeats)
    t0 = time.perf_counter()
    lstm._loss = torch.compile(lstm._loss)
    reward_model_step()
    compile_s = time.perf_counter() - t0
    rows.append(("reward model fit + relabel", eager, per_call_ms(reward_model_step, args.repeats), compile_s))
    print(f"{args.scenario}: {B} episodes x {T} steps, {N} agents, obs {D}, state {S}; one thread")
    for name, e, c, s in rows:
        gain = e - c
        even = f"{s * 1000 / gain:,.0f} updates" if gain > 0 else "never"
        print(f"{name:28s} eager {e:7.1f} ms  compiled {c:7.1f} ms  compile {s:5.1f} s  breaks even after {even}")


if __name__ == "__main__":
    main()
