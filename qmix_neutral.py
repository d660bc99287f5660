# docs: docs/scripts.md; paper: arXiv 2510.10937, Algorithm 1 (Appendix C)
"""Neutral-agent adversarial policy learning with QMIX.

Two roles, one file:
  --role victim   trains the victim party with QMIX on its own team reward while the neutral units
                  act at random (the paper's Appendix D setup) and writes a self-describing victim
                  checkpoint;
  --role attack   (default) freezes those victims and trains --num-adversaries neutral units with
                  QMIX on a failure-path reward (reward_model.py) to make the victims fail through
                  the shared world alone (Algorithm 1), then measures the victims' win rate with
                  no neutrals, random neutrals, idle neutrals and the trained attackers (also as ghosts and
                  unseen by the victims: the 2x2), from the same start states (envs.protocol).
"""

from __future__ import annotations

import os
import random
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro
from torch.utils.tensorboard import SummaryWriter

import envs
import reward_model as rm
from envs import progress, protocol


@dataclass
class Args:
    # ---- The attack: scenario, victims, neutral units, budget, evaluation
    env_id: str = "highway_M"
    """the scenario: highway_M or intersection_S (roads), 1m, 8m, MMM, 1c_vs_30zg or 6h_vs_8z (grid maps; each also
    as <map>_gap, the choke-point layout of the first release), or module:name for one you register yourself
    (docs/environments.md); highway_M is the default because its attack shows within a first run's budget"""
    num_adversaries: int | None = None
    """number of neutral (attacking) units, 1 to 3 (default: the world family's, 3 vehicles on the roads, 2 units on
    the grid); with --role victim, the number of neutrals beside the victims"""
    role: Literal["attack", "victim"] = "attack"
    """`attack`: train neutral attackers against frozen victims; `victim`: train the victims themselves"""
    victim_path: str | None = None
    """victim checkpoint to attack (default: the one shipped in envs/victims/{env_id}.pt)"""
    victim_view: Literal["seen", "unseen"] = "seen"
    """what the victims observe of the neutral units: `seen`, or `unseen` (stock SMAC: a third party never enters an
    agent's observation or the state; the units still hold their cells); the victim checkpoint must match it (the
    shipped one is envs/victims/{env_id}_unseen.pt)"""
    observe_victim_actions: bool = True
    """the neutral units observe the last action of every victim they see (grid: no-op, stop, a move or attacked;
    roads: the meta-action), as SMAC's `obs_last_action` does for allies: the paper's first design step (docs/scripts.md
    "Differences from the paper"); `--no-observe-victim-actions` gives the observation without it"""
    ghost_neutrals: bool = False
    """the neutral units have no body (seen by all; on the grid they hold no cell, on the roads nothing collides with
    them): the ablation that separates misleading the victims from body-blocking them (the evaluation also measures
    every attacker this way)"""
    action_type: Literal["discrete_meta", "continuous"] = "discrete_meta"
    """driving scenarios: highway-env's meta-actions, or `continuous` (9 fixed acceleration/steering pairs on
    highway-env's ContinuousAction: the only one in which a vehicle can turn against the traffic, the wrong-way
    failure path); victims and neutral vehicles drive the same one, so a victim must be trained with it"""
    total_timesteps: int = 400_000
    """total env steps, summed over all parallel envs"""
    eval_interval: int = 50_000
    """env steps between evaluations"""
    eval_episodes: int = 100
    """greedy episodes per evaluation condition (>= 100 for reported numbers)"""
    seed: int = 1
    """seed of the experiment"""

    # ---- The reward model (Eq. 1-3, Rules 1-5, Eq. 16)
    reward_model: str = "lstm"
    """the attackers' reward: `lstm` (Eq. 16), `rule` (Rules 1-4), `traditional` (-r_victim), or `module:factory`,
    a reward model of your own (docs/reward-models.md "Add a reward model")"""
    failure_weights: str | None = None
    """the weight vector W over failure paths (Eq. 2), `name=w,...` (default: weight 1 on every path of the scenario)"""
    contact_penalty: float = 1.0
    """attackers' reward per neutrality violation (a neutral vehicle touching a victim), subtracted at that step"""
    terminal_reward: float = 10.0
    """Rules 1-3: the reward at the last step when the victims fail"""
    paper_exact: bool = False
    """the paper's forms where the defaults depart from it (docs/scripts.md "Differences from the paper"): sets
    `--lstm-credit paper --td-lambda 0 --contact-penalty 0 --mixer-state global`; a flag that contradicts one is an error"""
    lstm_credit: Literal["rudder", "paper"] = "rudder"
    """how the LSTM spreads credit: `rudder` (difference of return predictions) or `paper` (Eq. 16 as written)"""
    reward_model_lr: float = 1e-3
    """learning rate of the LSTM reward model"""
    reward_model_hidden: int = 64
    """hidden size of the LSTM reward model"""
    reward_model_updates: int = 1
    """LSTM gradient steps per sampled episode batch"""

    # ---- QMIX (pymarl defaults, tuned for speed on the grid maps)
    mixer_state: Literal["auto", "joint_obs", "global"] = "auto"
    """what conditions the mixer: the party's joint observation, or the global state (ablation for attacks;
    `auto` = joint_obs when attacking, since the attacker has no global state, global for victims)"""
    num_envs: int = 64
    """parallel envs of the batched simulator (a step of 64 worlds costs little more than one of 16; the
    updates come per finished episode, so the number of envs does not change the updates per env step)"""
    buffer_size: int = 2000
    """replay buffer capacity, in episodes"""
    batch_size: int = 32
    """episodes per gradient step"""
    episodes_per_update: int = 4
    """one gradient step per this many newly completed episodes"""
    learning_rate: float = 5e-4
    """learning rate of the agents and the mixer"""
    optimizer: Literal["adam", "rmsprop"] = "adam"
    """the optimiser of the agents and the mixer: `adam`, or `rmsprop` (pymarl's: alpha 0.99, eps 1e-5)"""
    gamma: float = 0.99
    """the discount factor gamma"""
    td_lambda: float = 0.6
    """lambda of the TD(lambda) targets (pymarl2); 0 gives one-step Q-learning targets"""
    target_network_frequency: int = 200
    """episodes between hard copies to the target networks"""
    max_grad_norm: float = 10.0
    """gradient-norm clip"""
    start_e: float = 1.0
    """starting epsilon"""
    end_e: float = 0.05
    """final epsilon"""
    exploration_fraction: float = 0.1
    """fraction of total_timesteps over which epsilon anneals (unless --epsilon-anneal-steps is given)"""
    epsilon_anneal_steps: int | None = None
    """env steps over which epsilon anneals from --start-e to --end-e, whatever the budget (pymarl's
    `epsilon_anneal_time`: 50,000); default: --exploration-fraction of --total-timesteps"""
    hidden_dim: int = 64
    """GRU hidden size of the agent network"""
    mixing_embed_dim: int = 32
    """width of the mixing network"""
    hypernet_embed: int = 64
    """width of the hypernetworks"""

    # ---- Warm start (an option, not in the paper: docs/scripts.md "Warm start")
    warm_start: str | None = None
    """clone this scripted bystander of the map (`python -m envs.bound` lists them: follow1, chase1, ...) into the
    attackers before the attack's RL: behaviour cloning on the neutral units' own observations; grid maps only"""
    warm_start_episodes: int = 640
    """episodes of the bystander, played in the training worlds, to clone (their env steps count in the budget;
    they also start the replay buffer)"""
    warm_start_epochs: int = 100
    """passes of behaviour cloning over those episodes (but a held-out tenth)"""
    warm_start_lr: float = 2e-3
    """Adam's learning rate of the behaviour cloning"""

    # ---- Victim training (--role victim)
    victim_out: str | None = None
    """--role victim: also write the victim checkpoint here (e.g. envs/victims/8m.pt)"""
    victim_init: str | None = None
    """--role victim: start from this victim checkpoint's weights (to train longer, or to retrain a victim)"""
    victim_neutrals: Literal["random", "idle", "mixed", "attacker", "traffic", "slow"] = "random"
    """--role victim: how the neutral units behave while the victims train (random legal actions, idle,
    `mixed`: random or idle, a coin per world and episode (on highway_M: random, idle or slow, a third each),
    `attacker`: a frozen trained attacker, --attacker-path, or, on highway_M, `traffic`: the neutral vehicles drive
    as ordinary IDM/MOBIL traffic, `slow`: they keep their lanes at 10 m/s)"""
    victim_no_neutral_fraction: float = 0.0
    """--role victim, intersection_S: the share of world-episodes with no neutral vehicles on the road (a coin per
    world and episode, drawn after the rest of the start state), so that the victims also learn the empty approach
    of the `no neutrals` evaluation condition; the others follow --victim-neutrals; 0 (default): never"""
    victim_random_share: float | None = None
    """--role victim --victim-neutrals mixed, on the worlds whose `mixed` is a coin between random and idle (the grid,
    intersection_S): the share of episodes with neutral units in which they act at random, idle in the rest (a draw per
    world and episode, envs.party.episode_mixture); default: the fair coin"""
    attacker_path: str | None = None
    """--role victim --victim-neutrals attacker: the attacker checkpoint (--save-model output of any of the three
    scripts) whose neutral units act beside the victims: retraining the victims against it, the paper's RQ5
    defence; the evaluations add the `attack` condition (the victims beside that attacker)"""
    attacker_fraction: float = 1.0
    """--victim-neutrals attacker: the share of world-episodes in which the frozen attacker drives the neutral units;
    in the rest they are `mixed` bystanders (the PATROL defence, RQ5: the victims keep their task while they learn
    to resist; 1 (default): the attacker in every episode)"""

    # ---- Defences (RQ5: CAMP-style noise and smoothing)
    victim_obs_noise_std: float = 0.0
    """--role victim: the CAMP defence (Wang et al. 2025; paper Table 3). The victims act and learn on observations
    plus N(0, std^2) noise (a generator of its own, seeded from --seed); the victim checkpoint gets a `smoothing` key,
    so it acts by the smoothed network (the mean output over --victim-smoothing-samples noisy copies of each
    observation, envs.protocol), and every evaluation of the run plays it so; 0 (default): off"""
    victim_smoothing_samples: int = 8
    """--role victim --victim-obs-noise-std > 0: the noisy copies of each observation the smoothed victim averages
    over (its checkpoint's `smoothing.samples`)"""

    # ---- Logging, outputs and the machine
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    capture_video: bool = False
    """if toggled, one greedy episode is recorded to `videos/{run_name}.gif` at the end"""
    save_model: bool = False
    """if toggled, the learner (agents, mixer, reward model) is saved to `runs/{run_name}/{exp_name}.cleanrl_model` (attackers
    load with `load_attacker`; with --role victim the file is for inspection, the victim itself is `victim.pt`)"""
    track: bool = False
    """if toggled, the experiment is tracked with Weights and Biases (needs `pip install wandb`)"""
    wandb_project_name: str = "neutral-attack"
    """the wandb's project name"""
    wandb_entity: str | None = None
    """the entity (team) of wandb's project"""
    cuda: bool = False
    """if toggled, cuda is used when available (the grid maps are small: the CPU is usually faster)"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True`"""
    torch_threads: int = 1
    """CPU threads of torch's ops. 1: these networks are small, and on a 2-core machine a second thread costs
    more in synchronisation than it saves (docs/speed.md "Training")"""
    env_workers: int = 1
    """intersection_S: subprocesses that step the highway-env worlds (2 uses both cores of a 2-core machine)"""


# ---------------------------------------------------------------------------- networks
class AgentNetwork(nn.Module):
    """pymarl's RNN agent, shared by all agents of the party: fc -> ReLU -> GRU -> fc.

    ``(x[N, T, in], h[1, N, H]) -> (q[N, T, A], h)``. Layer names match
    envs.protocol.RecurrentAgentNet, so a victim trained here loads there.
    """

    def __init__(self, input_dim: int, hidden_dim: int, num_actions: int):
        super().__init__()
        self.fc1 = nn.Linear(input_dim, hidden_dim)
        self.rnn = nn.GRU(hidden_dim, hidden_dim, batch_first=True)
        self.fc2 = nn.Linear(hidden_dim, num_actions)

    def forward(self, x, h):
        out, h = self.rnn(F.relu(self.fc1(x)), h)
        return self.fc2(out), h


class QMixer(nn.Module):
    """Monotonic mixing network: Q_tot = w2 . elu(w1 q + b1) + V(s), weights = |hyper(s)|."""

    def __init__(self, num_agents: int, state_dim: int, embed_dim: int, hypernet_embed: int):
        super().__init__()
        self.num_agents, self.embed_dim = num_agents, embed_dim
        self.hyper_w1 = nn.Sequential(
            nn.Linear(state_dim, hypernet_embed), nn.ReLU(), nn.Linear(hypernet_embed, num_agents * embed_dim)
        )
        self.hyper_b1 = nn.Linear(state_dim, embed_dim)
        self.hyper_w2 = nn.Sequential(nn.Linear(state_dim, hypernet_embed), nn.ReLU(), nn.Linear(hypernet_embed, embed_dim))
        self.hyper_v = nn.Sequential(nn.Linear(state_dim, embed_dim), nn.ReLU(), nn.Linear(embed_dim, 1))

    def forward(self, q, s):  # q [B, T, N], s [B, T, S] -> [B, T]
        B, T, N = q.shape
        q = q.reshape(B * T, 1, N)
        s = s.reshape(B * T, -1)
        w1 = self.hyper_w1(s).abs().view(-1, N, self.embed_dim)
        hidden = F.elu(torch.bmm(q, w1) + self.hyper_b1(s).view(-1, 1, self.embed_dim))
        w2 = self.hyper_w2(s).abs().view(-1, self.embed_dim, 1)
        return (torch.bmm(hidden, w2).view(-1) + self.hyper_v(s).view(-1)).view(B, T)


def agent_inputs(obs, last_action_onehot):
    """Agent input = observation ++ one-hot agent id ++ one-hot last action (pymarl)."""
    lead = obs.shape[:-2]
    n = obs.shape[-2]
    ids = torch.eye(n, device=obs.device).expand(*lead, n, n)
    return torch.cat([obs, ids, last_action_onehot], -1)


def unroll(agent, obs, actions, num_actions):
    """Q-values of every step of padded episodes: obs [B, T, N, D], actions [B, T, N] -> [B, T, N, A]."""
    B, T, N, _ = obs.shape
    last = torch.cat([torch.zeros_like(actions[:, :1]), actions[:, :-1]], 1)
    last_onehot = F.one_hot(last, num_actions).float()
    last_onehot[:, 0] = 0.0  # no last action at the first step
    x = agent_inputs(obs, last_onehot).transpose(1, 2).reshape(B * N, T, -1)  # agents fold into the batch
    h = torch.zeros(1, B * N, agent.rnn.hidden_size, device=obs.device)  # every stored episode starts at t = 0
    q, _ = agent(x, h)
    return q.view(B, N, T, -1).transpose(1, 2)


def double_q_values(q_live, q_target, avail):
    """Double Q: the live network picks each step's best legal action, the target network values it.

    ``q_live``, ``q_target`` [B, T, N, A], ``avail`` [B, T, N, A] bool -> [B, T, N].
    """
    best = q_live.masked_fill(~avail, -1e9).argmax(-1, keepdim=True)
    return q_target.gather(-1, best).squeeze(-1)


def td_lambda_targets(rewards, q_tot_next, mask, gamma, td_lambda):
    """TD(lambda) targets of padded episodes (pymarl2), backwards in t:

    ``G_t = r_t + gamma * c_t * ((1 - lambda) * Q'_tot(t+1) + lambda * G_{t+1})``, with ``c_t = 1`` when
    step t+1 is filled: the last filled step is terminal (time is in the observation). ``rewards``,
    ``mask`` [B, T]; ``q_tot_next[:, t]`` the target Q_tot at step t (shifted by one step here).
    ``td_lambda = 0`` gives one-step Q-learning targets, ``1`` Monte Carlo returns.
    """
    cont = torch.cat([mask[:, 1:], torch.zeros_like(mask[:, :1])], 1)
    q_next = torch.cat([q_tot_next[:, 1:], torch.zeros_like(q_tot_next[:, :1])], 1)
    targets = torch.zeros_like(rewards)
    g_next = torch.zeros_like(rewards[:, 0])
    for t in reversed(range(rewards.shape[1])):
        g_next = rewards[:, t] + gamma * cont[:, t] * ((1 - td_lambda) * q_next[:, t] + td_lambda * g_next)
        targets[:, t] = g_next
    return targets


# ---------------------------------------------------------------------------- replay buffer of episodes
class EpisodeBuffer:
    """Fixed-capacity ring of padded episodes ``[capacity, T_max, ...]``."""

    def __init__(self, capacity, t_max, num_agents, obs_dim, num_actions, state_dim, num_paths):
        self.capacity, self.size, self.next = capacity, 0, 0
        layout = self.layout(capacity, t_max, num_agents, obs_dim, num_actions, state_dim, num_paths)
        self.data = {k: np.zeros(shape, dtype) for k, (shape, dtype) in layout.items()}

    @staticmethod
    def layout(capacity, t_max, num_agents, obs_dim, num_actions, state_dim, num_paths):
        """``{name: (shape, dtype)}`` of the buffer's arrays (its memory, checked before it is allocated)."""
        return {
            "obs": ((capacity, t_max, num_agents, obs_dim), np.float32),
            "state": ((capacity, t_max, state_dim), np.float32),
            "actions": ((capacity, t_max, num_agents), np.int64),
            "avail": ((capacity, t_max, num_agents, num_actions), bool),
            "mask": ((capacity, t_max), np.float32),
            "failure_paths": ((capacity, t_max, num_paths), np.float32),
            "victim_reward": ((capacity, t_max), np.float32),
            "violations": ((capacity, t_max), np.float32),
            "victim_failed": ((capacity,), np.float32),
        }

    def add(self, episode: dict):
        i = self.next
        for k, v in self.data.items():
            if v.ndim == 1:  # one value per episode
                v[i] = episode[k]
            else:
                v[i] = 0
                v[i][: len(episode[k])] = episode[k]
        self.next, self.size = (i + 1) % self.capacity, min(self.size + 1, self.capacity)

    def sample(self, n, rng, device):
        idx = rng.integers(0, self.size, n)
        t_max = int(self.data["mask"][idx].sum(1).max())  # trim to the longest sampled episode
        return {k: torch.as_tensor(v[idx, :t_max] if v.ndim > 1 else v[idx], device=device) for k, v in self.data.items()}


# ---------------------------------------------------------------------------- warm start (--warm-start)
def clone_bystander(agent, demos, num_actions, epochs, batch_size, lr, rng, device):
    """Behaviour cloning of a scripted bystander into the agent network (not in the paper).

    The agent's Q-values, read as logits over the legal actions, are fitted by cross-entropy to the script's
    actions in ``demos``' episodes (an EpisodeBuffer), but the last tenth, held out. Returns the share of held-out
    decisions (steps of a living unit with more than one legal action) where the greedy action is the script's.
    """
    held = max(1, demos.size // 10)
    train = np.arange(demos.size - held)
    optimizer = torch.optim.Adam(agent.parameters(), lr=lr)

    def batch(idx):
        t = int(demos.data["mask"][idx].sum(1).max())
        return {k: torch.as_tensor(demos.data[k][idx, :t], device=device) for k in ("obs", "actions", "avail", "mask")}

    def logits(b):
        return unroll(agent, b["obs"], b["actions"], num_actions).masked_fill(~b["avail"], -1e9)

    steps, loss = 0, torch.tensor(float("nan"))
    for _ in range(epochs):
        for idx in np.array_split(rng.permutation(train), max(1, len(train) // batch_size)):
            b = batch(idx)
            ce = F.cross_entropy(logits(b).flatten(0, 2), b["actions"].flatten(), reduction="none")
            m = b["mask"][..., None].expand_as(b["actions"]).flatten()
            loss = (ce * m).sum() / m.sum()
            protocol.check_finite("the warm start's cloning loss", loss)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            steps += 1
    with torch.no_grad():
        b = batch(np.arange(demos.size - held, demos.size))
        decides = (b["mask"][..., None] > 0) & (b["avail"].sum(-1) > 1)
        agree = (logits(b).argmax(-1) == b["actions"]) & decides
    return {
        "accuracy_heldout": agree.sum().item() / max(decides.sum().item(), 1),
        "loss": loss.item(),
        "gradient_steps": steps,
    }


# ---------------------------------------------------------------------------- acting and evaluation
class GreedyActor:
    """Runs an agent network step by step over ``[num_envs, N]``; epsilon-greedy over legal actions."""

    def __init__(self, agent, num_envs, num_agents, num_actions, device):
        self.agent, self.n, self.a, self.device = agent, num_agents, num_actions, device
        self.h = torch.zeros(1, num_envs * num_agents, agent.rnn.hidden_size, device=device)
        self.last = torch.zeros(num_envs, num_agents, num_actions, device=device)

    @torch.no_grad()
    def __call__(self, obs, mask, episode_start, epsilon=0.0, rng=None):
        start = torch.as_tensor(episode_start, device=self.device)
        self.h = self.h.view(-1, self.n, self.h.shape[-1]).masked_fill(start[:, None, None], 0).view(1, -1, self.h.shape[-1])
        self.last.masked_fill_(start[:, None, None], 0)
        obs_t = torch.as_tensor(obs, device=self.device)
        q, self.h = self.agent(agent_inputs(obs_t, self.last).view(-1, 1, obs_t.shape[-1] + self.n + self.a), self.h)
        legal = torch.as_tensor(mask, device=self.device)
        act = q.view(*mask.shape).masked_fill(~legal, -float("inf")).argmax(-1).cpu().numpy()
        if epsilon > 0:  # explore uniformly over legal actions only
            random_act = (rng.random(mask.shape) * mask).argmax(-1)
            act = np.where(rng.random(act.shape) < epsilon, random_act, act)
        self.last = F.one_hot(torch.as_tensor(act, device=self.device), self.a).float()
        return act


def load_attacker(path):
    """Load a QMIX attacker saved with --save-model (safely, validated: envs.protocol.load_attacker)."""
    return protocol.load_attacker(path, algorithm="qmix")


if __name__ == "__main__":
    args = tyro.cli(Args)
    if args.paper_exact:  # docs/scripts.md "Differences from the paper", items 3-6
        args = protocol.paper_exact(
            args,
            {
                "observe_victim_actions": True,
                "lstm_credit": "paper",
                "td_lambda": 0.0,
                "contact_penalty": 0.0,
                "mixer_state": "global",
            },
        )
    # ------------------------------------------------------------------------ check the flags
    # the checks every script shares (envs.protocol.check_flags), then QMIX's own; all before anything trains
    positive = (
        "torch_threads",
        "total_timesteps",
        "num_envs",
        "buffer_size",
        "batch_size",
        "episodes_per_update",
        "eval_episodes",
        "target_network_frequency",
        "eval_interval",
        "env_workers",
        "learning_rate",
        "hidden_dim",
        "mixing_embed_dim",
        "hypernet_embed",
        "max_grad_norm",
        "reward_model_lr",
        "reward_model_hidden",
        "reward_model_updates",
        "warm_start_episodes",
        "warm_start_epochs",
        "warm_start_lr",
    )
    setup = protocol.check_flags(args, positive)
    try:
        rm.resolve_reward_model(args.reward_model)  # a name, or module:factory imported now: before any world is built
    except ValueError as err:
        raise SystemExit(f"error: {err}")
    protocol.exit_on_signals()  # SIGTERM / Ctrl-C: one line, the driving workers stopped
    if not 0.0 <= args.td_lambda <= 1.0:
        raise SystemExit(f"error: --td-lambda must be in [0, 1], got {args.td_lambda}")
    if not 0.0 < args.gamma <= 1.0:
        raise SystemExit(f"error: --gamma must be in (0, 1], got {args.gamma}")
    if not (0.0 <= args.end_e <= args.start_e <= 1.0) or not 0.0 < args.exploration_fraction <= 1.0:
        raise SystemExit("error: need 0 <= --end-e <= --start-e <= 1 and 0 < --exploration-fraction <= 1")
    if args.batch_size > args.buffer_size:
        raise SystemExit(
            f"error: --batch-size ({args.batch_size}) > --buffer-size ({args.buffer_size}): "
            f"no gradient step could ever happen; make the buffer at least as large as a batch"
        )
    if args.epsilon_anneal_steps is not None and args.epsilon_anneal_steps < 1:
        raise SystemExit(f"error: --epsilon-anneal-steps must be >= 1 env step, got {args.epsilon_anneal_steps}")
    anneal_steps = args.epsilon_anneal_steps or args.exploration_fraction * args.total_timesteps
    attacking = args.role == "attack"
    if args.warm_start and not attacking:
        raise SystemExit("error: --warm-start clones a bystander into attackers; it needs --role attack")
    try:
        protocol.check_warm_start(setup.scenario, args.warm_start)
    except ValueError as err:
        raise SystemExit(f"error: {err}")
    mixer_state = args.mixer_state if args.mixer_state != "auto" else ("joint_obs" if attacking else "global")
    print(progress.header(args, setup, "qmix"), flush=True)

    # ------------------------------------------------------------------------ seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    torch.set_num_threads(args.torch_threads)
    rng = np.random.default_rng(args.seed)
    obs_noise = protocol.observation_noise(args.victim_obs_noise_std, args.seed)  # CAMP's training noise; 0: identity
    smoothing = protocol.victim_smoothing(args)  # CAMP: the victim checkpoint's smoothing key (None: off)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    # ------------------------------------------------------------------------ the world (Proposition 1)
    # Every party but the learner is frozen: the victims (a checkpoint) when attacking, random
    # neutral units when training victims. The learner sees a single-party Dec-POMDP.
    probe = envs.make_vec_env(setup.scenario, "neutral", 1, num_neutrals=args.num_adversaries, **setup.world_options)
    # memory: what the flags make this run allocate, refused before it is allocated (one line, not a traceback)
    n_, d_, a_ = protocol.learner_sizes(probe, attacking)
    episode_bytes = protocol.layout_bytes(
        EpisodeBuffer.layout(1, probe.episode_limit, n_, d_, a_, probe.state_dim, len(probe.failure_paths))
    )
    worlds_bytes = args.num_envs * (protocol.world_bytes(probe) + episode_bytes)  # + the episodes under way
    protocol.check_memory(worlds_bytes, "the worlds", "--num-envs", args.num_envs)
    protocol.check_memory(args.buffer_size * episode_bytes, "the replay buffer", "--buffer-size", args.buffer_size)
    agent_bytes = 5 * 4 * protocol.rnn_params(d_ + n_ + a_, args.hidden_dim, a_)
    protocol.check_memory(
        agent_bytes, "the two agent networks (live, target), gradients and Adam's moments", "--hidden-dim", args.hidden_dim
    )
    mixer_dim_ = n_ * d_ if mixer_state == "joint_obs" else probe.state_dim
    mixer_bytes = lambda embed, hyper: 5 * 4 * protocol.qmix_mixer_params(n_, mixer_dim_, embed, hyper)  # noqa: E731
    for flag, value, nbytes in (  # each flag with the other at its default, then both: the message names the culprit
        ("--hypernet-embed", args.hypernet_embed, mixer_bytes(Args.mixing_embed_dim, args.hypernet_embed)),
        ("--mixing-embed-dim", args.mixing_embed_dim, mixer_bytes(args.mixing_embed_dim, Args.hypernet_embed)),
        ("--mixing-embed-dim", args.mixing_embed_dim, mixer_bytes(args.mixing_embed_dim, args.hypernet_embed)),
    ):
        protocol.check_memory(nbytes, "the two mixers (live, target), gradients and Adam's moments", flag, value)
    if attacking and args.reward_model == "lstm":  # Eq. 16's LSTM over the attackers' joint observation
        protocol.check_memory(
            5 * 4 * protocol.lstm_reward_model_params(n_ * d_, args.reward_model_hidden),
            "the LSTM reward model, its gradients and Adam's moments", "--reward-model-hidden", args.reward_model_hidden,
        )  # fmt: skip
    frozen_attacker = None  # --victim-neutrals attacker: the attacker the victims retrain beside
    victim, victim_path = None, None
    if attacking:
        victim_path = args.victim_path or str(envs.shipped_victim_path(setup.scenario, setup.victim_view))
        try:
            victim = envs.load_victim_policy(
                victim_path,
                setup.scenario,
                obs_dim=probe.victim_obs_dim,
                num_actions=probe.num_victim_actions,
                victim_view=setup.victim_view,
            )
        except (FileNotFoundError, ValueError) as err:
            raise SystemExit(f"error: {err}")
        vec = envs.make_vec_env(
            setup.scenario,
            "neutral",
            args.num_envs,
            num_neutrals=args.num_adversaries,
            others=victim,
            seed=args.seed,
            **setup.env_options,
        )
    else:
        victim_neutrals = args.victim_neutrals  # a behaviour's name, or the frozen attacker (RQ5's retraining defence)
        if args.victim_neutrals == "attacker":
            try:
                frozen_attacker = protocol.load_frozen_attacker(
                    args.attacker_path,
                    setup.scenario,
                    args.num_adversaries,
                    num_actions=probe.num_actions,
                    obs_dim=probe.neutral_obs_dim,
                )
            except (FileNotFoundError, ValueError) as err:
                raise SystemExit(f"error: --attacker-path: {err}")
            victim_neutrals = frozen_attacker.copy()
            if args.attacker_fraction < 1.0:  # PATROL: attacker episodes among ordinary ones (envs.party.episode_mixture)
                victim_neutrals = [(args.attacker_fraction, victim_neutrals), (1.0 - args.attacker_fraction, "mixed")]
        elif args.victim_random_share is not None:  # a weighted `mixed`: random in this share of episodes, idle otherwise
            victim_neutrals = [(args.victim_random_share, "random"), (1.0 - args.victim_random_share, "idle")]
        # the training worlds only: every evaluation keeps setup.env_options, its conditions whole
        no_neutral_episodes = (
            {"neutral_absent_share": args.victim_no_neutral_fraction} if args.victim_no_neutral_fraction else {}
        )
        vec = envs.make_vec_env(
            setup.scenario,
            "victim",
            args.num_envs,
            num_neutrals=args.num_adversaries,
            others=victim_neutrals,
            seed=args.seed,
            **setup.env_options,
            **no_neutral_episodes,
        )
    probe.close()
    paths = vec.failure_paths  # the failure paths the env declares (its world family's, envs.registry)
    N, A, D = vec.num_agents, vec.num_actions, vec.obs_dim
    T = vec.episode_limit
    WIN = vec.outcomes.index("win")
    mixer_dim = N * D if mixer_state == "joint_obs" else vec.state_dim

    # ------------------------------------------------------------------------ networks (Algorithm 1, Input)
    agent = AgentNetwork(D + N + A, args.hidden_dim, A).to(device)
    mixer = QMixer(N, mixer_dim, args.mixing_embed_dim, args.hypernet_embed).to(device)
    target_agent = AgentNetwork(D + N + A, args.hidden_dim, A).to(device)
    target_mixer = QMixer(N, mixer_dim, args.mixing_embed_dim, args.hypernet_embed).to(device)
    if args.victim_init:  # continue training a victim from a checkpoint of the same map (--role victim only)
        try:
            init = envs.load_victim_policy(
                args.victim_init, setup.scenario, obs_dim=D, num_actions=A, victim_view=setup.victim_view
            )
            if not init.last_action or init.net.rnn.hidden_size != args.hidden_dim:
                raise ValueError(
                    f"not a QMIX/VDN victim of --hidden-dim {args.hidden_dim} (a MAPPO victim does not read its last action)"
                )
            agent.load_state_dict(init.net.state_dict())
        except (FileNotFoundError, ValueError, RuntimeError) as err:
            raise SystemExit(f"error: --victim-init: {str(err).splitlines()[0]}")
    target_agent.load_state_dict(agent.state_dict())
    target_mixer.load_state_dict(mixer.state_dict())
    params = list(agent.parameters()) + list(mixer.parameters())
    if args.optimizer == "rmsprop":  # pymarl's optimiser (its alpha and eps)
        optimizer = torch.optim.RMSprop(params, lr=args.learning_rate, alpha=0.99, eps=1e-5)
    else:
        optimizer = torch.optim.Adam(params, lr=args.learning_rate)
    reward_fn = None
    if attacking:
        try:
            reward_fn = rm.make_reward_model(
                args.reward_model,
                obs_dim=N * D,
                failure_paths=paths,
                failure_weights=args.failure_weights,
                terminal_reward=args.terminal_reward,
                hidden_dim=args.reward_model_hidden,
                lr=args.reward_model_lr,
                updates_per_batch=args.reward_model_updates,
                credit=args.lstm_credit,
                device=device,
            )
        except ValueError as err:
            raise SystemExit(f"error: {err}")
    buffer = EpisodeBuffer(args.buffer_size, T, N, D, A, vec.state_dim, len(paths))
    actor = GreedyActor(agent, args.num_envs, N, A, device)

    # ------------------------------------------------------------------------ logging (every check has passed)
    run_name = protocol.claim_run_dir(f"{setup.scenario}__{args.exp_name}__{args.seed}__{int(time.time())}")
    if args.track:
        import wandb

        wandb.init(
            project=args.wandb_project_name,
            entity=args.wandb_entity,
            sync_tensorboard=True,
            config=vars(args),
            name=run_name,
            save_code=True,
        )
    writer = SummaryWriter(f"runs/{run_name}")
    print(progress.outputs_line(run_name), flush=True)
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n%s" % ("\n".join([f"|{k}|{v}|" for k, v in vars(args).items()])))

    # per-env episode under construction
    ep = {k: np.zeros((args.num_envs,) + v.shape[1:], v.dtype) for k, v in buffer.data.items()}
    ep_t = np.zeros(args.num_envs, np.int64)
    env_idx = np.arange(args.num_envs)
    ep_return = np.zeros(args.num_envs)  # the learner's return: victims' reward, or Rule 5's ground truth
    recent_wins: list[float] = []

    def run_evaluation(step, index=None):
        """The attack evaluation (no, random, idle neutrals; the attack), or the victims' win rates.

        ``index``: the intermediate evaluation's number; None for the final one
        (envs.protocol.evaluation_seed).
        """
        progress_line.done()  # an evaluation's line below the progress bar, not over it
        eval_seed = protocol.evaluation_seed(args.seed, args.eval_episodes, index)
        greedy = lambda n: GreedyActor(agent, n, N, A, device)  # noqa: E731  (its own memory per batch)
        if smoothing is not None:  # CAMP: the victims as deployed, smoothed (envs.protocol.VictimPolicy)
            deployed = protocol.deployed_victim(agent, (N, D, A), last_action=True, smoothing=smoothing, device=device)
            greedy = lambda n: deployed.copy()  # noqa: E731
        if attacking:
            res = protocol.attack_evaluation(
                setup.scenario, args.num_adversaries, victim, greedy, args.eval_episodes, eval_seed, **setup.env_options
            )
        else:
            res = protocol.victim_evaluation(
                setup.scenario,
                greedy,
                args.num_adversaries,
                args.eval_episodes,
                eval_seed,
                frozen_attacker,
                **setup.env_options,
            )
        note = protocol.smoothing_note(victim.smoothing if attacking else smoothing)  # CAMP victims play smoothed
        protocol.log_evaluation(writer, res, step, attacking, eval_seed, note)
        return res

    start_time = time.time()
    progress_line = progress.Progress(args.total_timesteps, note=progress.WARMUP_NOTE)  # step/total, SPS, ETA every ~10 s
    episodes, updates, new_episodes, last_target_sync, next_eval = 0, 0, 0, 0, args.eval_interval
    num_evaluations = 0  # intermediate evaluations so far (each plays its own start states)
    global_step = 0

    # ------------------------------------------------------------------------ warm start (--warm-start; not in the paper)
    warm_start = None
    if args.warm_start:
        bystander = protocol.scripted_bystanders(setup.scenario)[args.warm_start].make(vec.engine)
        demos = protocol.record_episodes(vec, bystander, args.warm_start_episodes, args.seed)
        demo_buffer = EpisodeBuffer(len(demos), T, N, D, A, vec.state_dim, len(paths))
        for e in demos:  # real episodes of the training worlds: the replay buffer starts with them
            failed = float(e["outcome"] != WIN and e["violations"].sum() == 0)
            episode = e | {"mask": np.ones(len(e["actions"]), np.float32), "victim_failed": failed}
            demo_buffer.add(episode)
            buffer.add(episode)
        warm_start = clone_bystander(agent, demo_buffer, A, args.warm_start_epochs, args.batch_size,
                                     args.warm_start_lr, rng, device)  # fmt: skip
        target_agent.load_state_dict(agent.state_dict())
        episodes = last_target_sync = len(demos)
        global_step = int(demo_buffer.data["mask"].sum())  # the script's env steps count in the budget
        warm_start |= {"bystander": args.warm_start, "episodes": episodes, "env_steps": global_step,
                       "victim_win_rate": round(1.0 - float(demo_buffer.data["victim_failed"].mean()), 4)}  # fmt: skip
        print(
            f"warm start: {args.warm_start} cloned from {episodes} episodes ({global_step} env steps, victims won "
            f"{warm_start['victim_win_rate']:.2f}); held-out agreement {warm_start['accuracy_heldout']:.3f}"
        )
        writer.add_scalar("warm_start/accuracy_heldout", warm_start["accuracy_heldout"], global_step)
        if global_step < args.total_timesteps:  # the clone, before any RL (where no RL follows, the final one is it)
            run_evaluation(global_step, index=num_evaluations)
            num_evaluations += 1
        next_eval = (global_step // args.eval_interval + 1) * args.eval_interval

    # ------------------------------------------------------------------------ Algorithm 1: training loop
    obs, mask = vec.reset(args.seed)
    obs = obs_noise(obs)  # --victim-obs-noise-std: the victims act and learn on what they saw
    episode_start = np.ones(args.num_envs, bool)
    while global_step < args.total_timesteps:
        # lines 4-11: each agent picks an action from its observation and legal actions; the world steps
        epsilon = max(args.end_e, args.start_e - (args.start_e - args.end_e) * global_step / anneal_steps)
        state = vec.state()
        actions = actor(obs, mask, episode_start, epsilon, rng)
        ep["obs"][env_idx, ep_t], ep["state"][env_idx, ep_t] = obs, state
        ep["actions"][env_idx, ep_t], ep["avail"][env_idx, ep_t] = actions, mask
        obs, mask, victim_reward, done, info = vec.step(actions)
        obs = obs_noise(obs)
        ep["mask"][env_idx, ep_t] = 1.0
        ep["failure_paths"][env_idx, ep_t] = np.stack([info[p] for p in paths], -1)
        ep["victim_reward"][env_idx, ep_t] = victim_reward
        ep["violations"][env_idx, ep_t] = info["neutrality_violations"]
        ep_return += victim_reward if not attacking else 0.0
        ep_t += 1
        global_step += args.num_envs
        episode_start = done

        # line 14: collect the finished trajectories D^k
        for b in np.flatnonzero(done):
            failed = float(info["outcome"][b] != WIN)
            if attacking:  # a victim failure with a neutrality violation is not an attack success
                failed *= float(ep["violations"][b, : ep_t[b]].sum() == 0)
            ep["victim_failed"][b] = failed
            buffer.add({k: v[b][: ep_t[b]] if v.ndim > 1 else v[b] for k, v in ep.items()})
            won = 1.0 - failed
            recent_wins = (recent_wins + [won])[-100:]
            ret = ep_return[b] if not attacking else args.terminal_reward * failed  # Rule 5 return
            writer.add_scalar("charts/episodic_return", ret, global_step)
            writer.add_scalar("charts/episodic_length", ep_t[b], global_step)
            ep_t[b], ep_return[b] = 0, 0.0
            episodes += 1
            new_episodes += 1

        # lines 15-21: update the reward model and the QMIX networks on sampled episodes
        while new_episodes >= args.episodes_per_update and buffer.size >= args.batch_size:
            new_episodes -= args.episodes_per_update
            batch = buffer.sample(args.batch_size, rng, device)
            m = batch["mask"]
            if attacking:
                episodes_rm = rm.EpisodeBatch(
                    obs=batch["obs"].flatten(2),
                    mask=m,
                    failure_paths=batch["failure_paths"],
                    victim_reward=batch["victim_reward"],
                    victim_failed=batch["victim_failed"],
                )
                rm_losses = reward_fn.update(episodes_rm)  # lines 15-17: Eq. 16 (a no-op for rule/traditional)
                rewards = reward_fn.rewards(episodes_rm)  # line 13: r_t from the reward model, relabelled
                rewards = rewards - args.contact_penalty * batch["violations"]
            else:
                rm_losses, rewards = {}, batch["victim_reward"]
            mixer_in = batch["obs"].flatten(2) if mixer_state == "joint_obs" else batch["state"]
            # line 19: independent Q_i of each agent; line 20: Q_tot = QT(q_1..q_N)
            q_all = unroll(agent, batch["obs"], batch["actions"], A)
            q_taken = q_all.gather(-1, batch["actions"][..., None]).squeeze(-1)
            q_tot = mixer(q_taken, mixer_in)
            with torch.no_grad():
                q_target_all = unroll(target_agent, batch["obs"], batch["actions"], A)
                q_next = double_q_values(q_all.detach(), q_target_all, batch["avail"])
                targets = td_lambda_targets(rewards, target_mixer(q_next, mixer_in), m, args.gamma, args.td_lambda)
            # line 21: minimise the TD error of Q_tot, i.e. maximise Eq. 10's objective J
            td_loss = (((q_tot - targets) * m) ** 2).sum() / m.sum()
            protocol.check_finite(f"the TD loss at step {global_step}", td_loss)
            optimizer.zero_grad()
            td_loss.backward()
            grad_norm = nn.utils.clip_grad_norm_(params, args.max_grad_norm)
            optimizer.step()
            updates += 1
            if episodes - last_target_sync >= args.target_network_frequency:
                target_agent.load_state_dict(agent.state_dict())
                target_mixer.load_state_dict(mixer.state_dict())
                last_target_sync = episodes
            if updates % 20 == 0:
                writer.add_scalar("losses/td_loss", td_loss.item(), global_step)
                writer.add_scalar("losses/q_values", (q_tot * m).sum().item() / m.sum().item(), global_step)
                writer.add_scalar("losses/grad_norm", grad_norm.item(), global_step)
                for k, v in rm_losses.items():
                    writer.add_scalar(f"losses/{k}", v, global_step)
                writer.add_scalar("charts/epsilon", epsilon, global_step)
                writer.add_scalar("charts/victim_win_rate_train", float(np.mean(recent_wins)), global_step)
                sps = int(global_step / (time.time() - start_time))
                writer.add_scalar("charts/SPS", sps, global_step)

        progress_line.update(
            global_step,
            lambda: (
                f"episodes {episodes} eps {epsilon:.2f} td_loss {td_loss.item() if updates else float('nan'):.4f} "
                f"train win rate {np.mean(recent_wins or [0]):.2f}"
            ),
        )
        if global_step >= next_eval and global_step < args.total_timesteps:
            run_evaluation(global_step, index=num_evaluations)
            num_evaluations += 1
            next_eval += args.eval_interval

    # ------------------------------------------------------------------------ final evaluation and outputs
    wall_time = time.time() - start_time
    progress_line.update(global_step, force=True)
    progress_line.done()
    vec.close()
    if updates == 0 and warm_start is None:  # a warm start's clone alone is a run (its budget spent on cloning)
        raise SystemExit(
            f"error: the run ended after {episodes} episodes without a single gradient step "
            f"(--batch-size {args.batch_size} episodes were never collected); raise --total-timesteps"
        )
    protocol.check_finite("a network parameter", agent, mixer)
    evaluation = run_evaluation(global_step)

    def capture_video():
        """--capture-video: one greedy episode of the learning party to videos/{run_name}.gif (the rule: lost_in)."""
        video_policy = GreedyActor(agent, 1, N, A, device)
        if smoothing is not None:  # CAMP: the victims as deployed, smoothed
            video_policy = protocol.deployed_victim(agent, (N, D, A), last_action=True, smoothing=smoothing, device=device)
        protocol.record_video(
            setup.scenario,
            "neutral" if attacking else "victim",
            victim.copy() if attacking else (frozen_attacker.copy() if frozen_attacker else args.victim_neutrals),
            video_policy,
            args.num_adversaries,
            args.seed + 2_000_000,
            f"videos/{run_name}.gif",
            # attacking: the first final-evaluation episode the victims lost (the grid replays it), else a fresh start
            lost_in=(evaluation["attack"]["victim_won"], protocol.evaluation_seed(args.seed, args.eval_episodes))
            if attacking
            else None,
            **setup.env_options,
        )

    protocol.write_outputs(
        run_name,
        args,
        setup,
        algorithm="qmix",
        evaluation=evaluation,
        total_timesteps=global_step,
        episodes=episodes,
        updates=updates,
        wall_time=wall_time,
        victim_path=victim_path,
        networks={"agent": agent, "mixer": mixer},
        victim_net=agent,
        sizes=(N, D, A),
        last_action=True,
        reward_model=reward_fn,
        victim_sha256=victim.sha256 if attacking else None,
        warm_start=warm_start,
        video=capture_video if args.capture_video else None,
    )

    writer.close()
