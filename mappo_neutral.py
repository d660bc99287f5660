# docs: docs/scripts.md; paper: arXiv 2510.10937, Algorithm 1 (Appendix C), written for QMIX
"""Neutral-agent adversarial policy learning with MAPPO.

Same roles, flags, victims, reward models, evaluation and results.json as qmix_neutral.py; the
learner is MAPPO: a recurrent (GRU) actor shared by the party's agents, with action masks, and a
centralized critic that sees only the learning party's joint observation (the attacker has no
global state), GAE, the PPO clip, value normalization.

How Algorithm 1 maps onto an on-policy learner: lines 4-11 are the rollout; line 14 collects the
episodes that ended during it; lines 15-17 fit the LSTM reward model (Eq. 16) on recently ended
episodes; line 13 becomes a relabelling pass: before advantages are computed, every rollout step
gets its reward from the reward model applied to its episode (finished, or the part seen so far:
every model is causal, so a step's reward never depends on the future); lines 18-21 become the
PPO update in place of the QMIX TD update.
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
from torch.distributions import Categorical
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
    """episodes per evaluation condition (>= 100 for reported numbers)"""
    eval_greedy: bool = False
    """attack evaluation: act by the policy's mode instead of sampling from it (CleanRL's PPO samples; a
    stochastic policy's mode can differ a lot from what it does); samples come from the evaluation's own seed"""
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
    `--lstm-credit paper --contact-penalty 0 --critic-input global`; a flag that contradicts one is an error"""
    lstm_credit: Literal["rudder", "paper"] = "rudder"
    """how the LSTM spreads credit: `rudder` (difference of return predictions) or `paper` (Eq. 16 as written)"""
    reward_model_lr: float = 1e-3
    """learning rate of the LSTM reward model"""
    reward_model_hidden: int = 64
    """hidden size of the LSTM reward model"""
    reward_model_updates: int = 4
    """LSTM gradient steps per PPO iteration (each on a batch of recently finished episodes)"""
    reward_batch_size: int = 32
    """episodes per reward-model gradient step"""
    reward_buffer_episodes: int = 512
    """recently finished episodes kept for the reward model"""

    # ---- MAPPO (on-policy defaults, epochs tuned for speed)
    critic_input: Literal["auto", "joint_obs", "global"] = "auto"
    """what the critic sees: the party's joint observation or the global state (`auto` = joint_obs when
    attacking, since the attacker has no global state, global for victims)"""
    num_envs: int = 16
    """parallel envs of the batched simulator"""
    num_steps: int = 64
    """steps per env per rollout"""
    learning_rate: float = 5e-4
    """learning rate of actor and critic (Adam, eps 1e-5)"""
    gamma: float = 0.99
    """the discount factor gamma"""
    gae_lambda: float = 0.95
    """the lambda of GAE"""
    update_epochs: int = 5
    """PPO epochs per rollout"""
    num_minibatches: int = 2
    """minibatches per epoch"""
    chunk_length: int = 16
    """length of the recurrent chunks the actor is trained on"""
    clip_coef: float = 0.2
    """the PPO clip"""
    ent_coef: float = 0.01
    """entropy coefficient"""
    vf_coef: float = 1.0
    """value loss coefficient"""
    max_grad_norm: float = 10.0
    """gradient-norm clip"""
    hidden_dim: int = 64
    """GRU hidden size of the actor, width of the critic"""

    # ---- Victim training (--role victim)
    victim_out: str | None = None
    """--role victim: also write the victim checkpoint here"""
    victim_init: str | None = None
    """--role victim: start the actor from this victim checkpoint's weights (a MAPPO victim: no last-action input)"""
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
    """if toggled, the learner (actor, critic, reward model) is saved to `runs/{run_name}/{exp_name}.cleanrl_model`
    (attackers load with `load_attacker`; with --role victim the file is for inspection, the victim itself is `victim.pt`)"""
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
class Actor(nn.Module):
    """Shared recurrent actor: fc -> ReLU -> GRU -> fc over observation ++ one-hot agent id.

    One step: ``(x[N, in], h[N, H]) -> (logits[N, A], h)``. Layer names match
    envs.protocol.RecurrentAgentNet, so a victim trained here loads there.
    """

    def __init__(self, input_dim: int, hidden_dim: int, num_actions: int):
        super().__init__()
        self.fc1 = nn.Linear(input_dim, hidden_dim)
        self.rnn = nn.GRU(hidden_dim, hidden_dim, batch_first=True)
        self.fc2 = nn.Linear(hidden_dim, num_actions)
        for layer in (self.fc1, self.fc2):
            nn.init.orthogonal_(layer.weight, np.sqrt(2) if layer is self.fc1 else 0.01)
            nn.init.zeros_(layer.bias)

    def forward(self, x, h):
        out, h = self.rnn(F.relu(self.fc1(x))[:, None], h[None])  # one step; memory resets between steps are ours
        return self.fc2(out[:, 0]), h[0]


class Critic(nn.Module):
    """Centralized value of the party's team reward, from its joint observation (or the global state)."""

    def __init__(self, input_dim: int, hidden_dim: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(input_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, 1)
        )

    def forward(self, x):
        return self.net(x).squeeze(-1)


class RunningMeanStd:
    """Running mean and variance of value targets (value normalization)."""

    def __init__(self):
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def update(self, x: torch.Tensor):
        m, v, n = x.mean().item(), x.var(unbiased=False).item(), x.numel()
        delta, total = m - self.mean, self.count + n
        self.mean += delta * n / total
        self.var = (self.var * self.count + v * n + delta**2 * self.count * n / total) / total
        self.count = total

    def normalize(self, x):
        return (x - self.mean) / np.sqrt(self.var + 1e-8)

    def denormalize(self, x):
        return x * np.sqrt(self.var + 1e-8) + self.mean


def actor_inputs(obs):
    """Actor input = observation ++ one-hot agent id."""
    n = obs.shape[-2]
    return torch.cat([obs, torch.eye(n, device=obs.device).expand(*obs.shape[:-2], n, n)], -1)


def masked_logits(logits, mask):
    return logits.masked_fill(~mask, -1e9)


def gae_advantages(rewards, values, dones, next_value, gamma, gae_lambda):
    """Generalized advantage estimation over a rollout ``[S, B]`` (CleanRL's loop).

    ``dones[s] = 1`` when the episode ended at step s (the world was reset after it), so step s does
    not bootstrap; ``next_value`` [B] values the observation after the last step. Returns
    ``(advantages, returns)``, both [S, B].
    """
    S = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last_gae = torch.zeros_like(rewards[0])
    for s in reversed(range(S)):
        nonterminal = 1.0 - dones[s]
        nxt = next_value if s == S - 1 else values[s + 1]
        delta = rewards[s] + gamma * nxt * nonterminal - values[s]
        last_gae = delta + gamma * gae_lambda * nonterminal * last_gae
        advantages[s] = last_gae
    return advantages, advantages + values


def replay_chunks(actor, obs, mask, actions, starts, h0):
    """Re-run the actor over recurrent chunks from their stored first memories.

    ``obs`` [L, M, N, D], ``mask`` [L, M, N, A], ``actions`` [L, M, N], ``starts`` [L, M] (1 where an
    episode starts: the memory resets there, as it did while acting), ``h0`` [M * N, H].
    Returns ``(log_probs, entropies)``, both [L, M, N].
    """
    L, M, N, A = mask.shape
    h, logps, ents = h0, [], []
    for t in range(L):
        h = h * (1.0 - starts[t]).repeat_interleave(N)[:, None]
        logits, h = actor(actor_inputs(obs[t]).flatten(0, 1), h)
        dist = Categorical(logits=masked_logits(logits.view(M, N, A), mask[t]))
        logps.append(dist.log_prob(actions[t]))
        ents.append(dist.entropy())
    return torch.stack(logps), torch.stack(ents)


# ---------------------------------------------------------------------------- acting and evaluation
class PolicyActor:
    """Runs the actor step by step over ``[num_envs, N]``: samples, or acts greedily with ``greedy=True``.

    ``seed``: sample from a generator of its own (evaluations: repeatable on their own, and they leave the
    training's random stream untouched); ``None`` samples from torch's global generator (training).
    """

    def __init__(self, actor, num_envs, num_agents, device, greedy=False, seed=None):
        self.actor, self.n, self.device, self.greedy = actor, num_agents, device, greedy
        self.h = torch.zeros(num_envs * num_agents, actor.rnn.hidden_size, device=device)
        self.generator = None if seed is None else torch.Generator(device=device).manual_seed(seed)

    @torch.no_grad()
    def __call__(self, obs, mask, episode_start):
        start = torch.as_tensor(episode_start, device=self.device)
        self.h = self.h.view(-1, self.n, self.h.shape[-1]).masked_fill(start[:, None, None], 0).view(-1, self.h.shape[-1])
        self.h_before = self.h.clone()  # the memory this step started from (stored for training)
        obs_t = torch.as_tensor(obs, device=self.device)
        logits, self.h = self.actor(actor_inputs(obs_t).flatten(0, 1), self.h)
        logits = masked_logits(logits.view(*mask.shape), torch.as_tensor(mask, device=self.device))
        if self.greedy:
            return logits.argmax(-1).cpu().numpy()
        dist = Categorical(logits=logits)
        if self.generator is None:
            action = dist.sample()
        else:
            action = torch.multinomial(dist.probs.flatten(0, -2), 1, generator=self.generator).view(dist.probs.shape[:-1])
        self.logprob = dist.log_prob(action)
        return action.cpu().numpy()


def load_attacker(path):
    """Load a MAPPO attacker saved with --save-model (safely, validated: envs.protocol.load_attacker)."""
    return protocol.load_attacker(path, algorithm="mappo")


def pad_episodes(episodes, t_max, device):
    """A list of episode dicts (arrays over their steps) -> a padded reward_model.EpisodeBatch."""
    E = len(episodes)
    D, P = len(episodes[0]["obs"][0]), len(episodes[0]["failure_paths"][0])
    obs, paths = np.zeros((E, t_max, D), np.float32), np.zeros((E, t_max, P), np.float32)
    mask, victim_reward = np.zeros((E, t_max), np.float32), np.zeros((E, t_max), np.float32)
    for i, e in enumerate(episodes):
        n = len(e["obs"])
        obs[i, :n], paths[i, :n], victim_reward[i, :n] = (
            np.asarray(e["obs"]),
            np.asarray(e["failure_paths"]),
            e["victim_reward"],
        )
        mask[i, :n] = 1.0
    failed = np.array([e["victim_failed"] for e in episodes], np.float32)
    t = lambda x: torch.as_tensor(x, device=device)  # noqa: E731
    return rm.EpisodeBatch(
        obs=t(obs), mask=t(mask), failure_paths=t(paths), victim_reward=t(victim_reward), victim_failed=t(failed)
    )


if __name__ == "__main__":
    args = tyro.cli(Args)
    if args.paper_exact:  # docs/scripts.md "Differences from the paper", items 3-6
        args = protocol.paper_exact(
            args, {"observe_victim_actions": True, "lstm_credit": "paper", "contact_penalty": 0.0, "critic_input": "global"}
        )
    # ------------------------------------------------------------------------ check the flags
    # the checks every script shares (envs.protocol.check_flags), then MAPPO's own; all before anything trains
    positive = (
        "torch_threads",
        "total_timesteps",
        "num_envs",
        "num_steps",
        "update_epochs",
        "num_minibatches",
        "chunk_length",
        "eval_episodes",
        "eval_interval",
        "reward_buffer_episodes",
        "reward_batch_size",
        "env_workers",
        "learning_rate",
        "hidden_dim",
        "clip_coef",
        "max_grad_norm",
        "reward_model_lr",
        "reward_model_hidden",
        "reward_model_updates",
    )
    setup = protocol.check_flags(args, positive)
    try:
        rm.resolve_reward_model(args.reward_model)  # a name, or module:factory imported now: before any world is built
    except ValueError as err:
        raise SystemExit(f"error: {err}")
    protocol.exit_on_signals()  # SIGTERM / Ctrl-C: one line, the driving workers stopped
    if args.num_steps % args.chunk_length:
        raise SystemExit(f"error: --num-steps ({args.num_steps}) must be a multiple of --chunk-length ({args.chunk_length})")
    if not 0.0 < args.gamma <= 1.0 or not 0.0 <= args.gae_lambda <= 1.0:
        raise SystemExit(f"error: need 0 < --gamma <= 1 and 0 <= --gae-lambda <= 1, got {args.gamma}, {args.gae_lambda}")
    if args.ent_coef < 0 or args.vf_coef < 0:
        raise SystemExit("error: --ent-coef and --vf-coef must be >= 0")
    if args.total_timesteps < args.num_steps * args.num_envs:
        raise SystemExit(
            f"error: --total-timesteps ({args.total_timesteps}) is less than one rollout "
            f"(--num-steps x --num-envs = {args.num_steps * args.num_envs}): no update could happen"
        )
    attacking = args.role == "attack"
    critic_input = args.critic_input if args.critic_input != "auto" else ("joint_obs" if attacking else "global")
    print(progress.header(args, setup, "mappo"), flush=True)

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
    probe = envs.make_vec_env(setup.scenario, "neutral", 1, num_neutrals=args.num_adversaries, **setup.world_options)
    # memory: what the flags make this run allocate, refused before it is allocated (one line, not a traceback)
    n_, d_, a_ = protocol.learner_sizes(probe, attacking)
    critic_dim_ = n_ * d_ if critic_input == "joint_obs" else probe.state_dim
    H_ = args.hidden_dim
    step_bytes = n_ * d_ * 4 + n_ * a_ + n_ * 8 + n_ * 4 + critic_dim_ * 4 + 4 * 4 + n_ * H_ * 4  # a step of `roll`
    network_bytes = 4 * 4 * (protocol.rnn_params(d_ + n_, H_, a_) + critic_dim_ * H_ + H_ * H_ + 3 * H_ + 1)
    protocol.check_memory(network_bytes, "the actor and critic, gradients and Adam's moments", "--hidden-dim", H_)
    hidden_bytes = args.num_envs * args.num_steps * n_ * H_ * 4  # the actor's hidden state at every rollout step
    protocol.check_memory(hidden_bytes, "the rollout's hidden states", "--hidden-dim", H_)
    worlds_bytes = args.num_envs * (protocol.world_bytes(probe) + args.num_steps * step_bytes)
    protocol.check_memory(worlds_bytes, "the worlds and their rollout storage", "--num-envs", args.num_envs)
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
    WIN = vec.outcomes.index("win")
    critic_dim = N * D if critic_input == "joint_obs" else vec.state_dim

    actor = Actor(D + N, args.hidden_dim, A).to(device)
    critic = Critic(critic_dim, args.hidden_dim).to(device)
    if args.victim_init:  # continue training a victim from a MAPPO victim checkpoint of the same map
        try:
            init = envs.load_victim_policy(
                args.victim_init, setup.scenario, obs_dim=D, num_actions=A, victim_view=setup.victim_view
            )
            if init.last_action or init.net.rnn.hidden_size != args.hidden_dim:
                raise ValueError(
                    "it is not a MAPPO victim of --hidden-dim "
                    f"{args.hidden_dim} (a QMIX/VDN victim also reads its last action)"
                )
            actor.load_state_dict(init.net.state_dict())
        except (FileNotFoundError, ValueError, RuntimeError) as err:
            raise SystemExit(f"error: --victim-init: {str(err).splitlines()[0]}")
    optimizer = torch.optim.Adam([*actor.parameters(), *critic.parameters()], lr=args.learning_rate, eps=1e-5)
    value_norm = RunningMeanStd()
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
                updates_per_batch=1,
                credit=args.lstm_credit,
                device=device,
            )
        except ValueError as err:
            raise SystemExit(f"error: {err}")
    acting = PolicyActor(actor, args.num_envs, N, device)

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

    # rollout storage [S, B, ...]
    S, B = args.num_steps, args.num_envs
    roll = {
        "obs": torch.zeros(S, B, N, D),
        "mask": torch.zeros(S, B, N, A, dtype=torch.bool),
        "actions": torch.zeros(S, B, N, dtype=torch.long),
        "logprobs": torch.zeros(S, B, N),
        "critic_in": torch.zeros(S, B, critic_dim),
        "values": torch.zeros(S, B),
        "rewards": torch.zeros(S, B),
        "dones": torch.zeros(S, B),
        "starts": torch.zeros(S, B),
        "h0": torch.zeros(S, B, N, args.hidden_dim),
    }
    roll = {k: v.to(device) for k, v in roll.items()}
    # the episode each env is in (for the reward model) and where each rollout step sits in it
    current = [{"obs": [], "failure_paths": [], "victim_reward": [], "violations": []} for _ in range(B)]
    finished_episodes: list[dict] = []  # recent, for the reward model (line 14)
    ep_t = np.zeros(B, np.int64)
    ep_return = np.zeros(B)
    recent_wins: list[float] = []

    def run_evaluation(step, index=None):
        """The attack evaluation (no, random, idle neutrals; the attack), or the victims' win rates (greedy).

        ``index``: the intermediate evaluation's number; None for the final one
        (envs.protocol.evaluation_seed).
        """
        progress_line.done()  # an evaluation's line below the progress bar, not over it
        eval_seed = protocol.evaluation_seed(args.seed, args.eval_episodes, index)
        if attacking:
            policy = lambda n: PolicyActor(actor, n, N, device, greedy=args.eval_greedy, seed=eval_seed)  # noqa: E731
            res = protocol.attack_evaluation(
                setup.scenario, args.num_adversaries, victim, policy, args.eval_episodes, eval_seed, **setup.env_options
            )
        else:
            policy = lambda n: PolicyActor(actor, n, N, device, greedy=True)  # noqa: E731
            if smoothing is not None:  # CAMP: the victims as deployed, smoothed (envs.protocol.VictimPolicy)
                deployed = protocol.deployed_victim(actor, (N, D, A), last_action=False, smoothing=smoothing, device=device)
                policy = lambda n: deployed.copy()  # noqa: E731
            res = protocol.victim_evaluation(
                setup.scenario,
                policy,
                args.num_adversaries,
                args.eval_episodes,
                eval_seed,
                frozen_attacker,
                **setup.env_options,
            )
        note = protocol.smoothing_note(victim.smoothing if attacking else smoothing)  # CAMP victims play smoothed
        protocol.log_evaluation(writer, res, step, attacking, eval_seed, note)
        return res

    # ------------------------------------------------------------------------ training loop
    start_time = time.time()
    progress_line = progress.Progress(args.total_timesteps, note=progress.WARMUP_NOTE)  # step/total, SPS, ETA every ~10 s
    obs, mask = vec.reset(args.seed)
    obs = obs_noise(obs)  # --victim-obs-noise-std: the victims act and learn on what they saw
    episode_start = np.ones(B, bool)
    global_step, episodes, updates, next_eval = 0, 0, 0, args.eval_interval
    num_evaluations = 0  # intermediate evaluations so far (each plays its own start states)
    num_iterations = max(1, args.total_timesteps // (S * B))
    for iteration in range(1, num_iterations + 1):
        step_refs = []  # (rollout step, env) -> (episode dict, index in it)
        # lines 4-11: the rollout
        for s in range(S):
            critic_x = torch.as_tensor(obs.reshape(B, -1) if critic_input == "joint_obs" else vec.state(), device=device)
            action = acting(obs, mask, episode_start)
            roll["obs"][s], roll["mask"][s] = torch.as_tensor(obs, device=device), torch.as_tensor(mask, device=device)
            roll["actions"][s], roll["logprobs"][s] = torch.as_tensor(action, device=device), acting.logprob
            roll["h0"][s] = acting.h_before.view(B, N, -1)
            roll["starts"][s] = torch.as_tensor(episode_start, device=device, dtype=torch.float32)
            roll["critic_in"][s] = critic_x
            with torch.no_grad():
                roll["values"][s] = torch.as_tensor(value_norm.denormalize(critic(critic_x).cpu().numpy()), device=device)
            joint_obs = obs.reshape(B, -1).copy()
            obs, mask, victim_reward, done, info = vec.step(action)
            obs = obs_noise(obs)
            global_step += B
            progress_line.update(global_step, lambda: f"episodes {episodes} train win rate {np.mean(recent_wins or [0]):.2f}")
            for b in range(B):  # the episode record the reward model reads (line 14)
                e = current[b]
                e["obs"].append(joint_obs[b])
                e["failure_paths"].append([info[p][b] for p in paths])
                e["victim_reward"].append(victim_reward[b])
                e["violations"].append(float(info["neutrality_violations"][b]))
                step_refs.append((s, b, e, len(e["obs"]) - 1))
            roll["rewards"][s] = torch.as_tensor(victim_reward, device=device)  # victims' reward; relabelled below
            roll["dones"][s] = torch.as_tensor(done, device=device, dtype=torch.float32)
            ep_return += victim_reward
            ep_t += 1
            episode_start = done
            for b in np.flatnonzero(done):
                failed = float(info["outcome"][b] != WIN)
                if attacking:  # a victim failure with a neutrality violation is not an attack success
                    failed *= float(sum(current[b]["violations"]) == 0)
                current[b]["victim_failed"] = failed
                finished_episodes.append(current[b])
                current[b] = {"obs": [], "failure_paths": [], "victim_reward": [], "violations": []}
                recent_wins = (recent_wins + [1.0 - failed])[-100:]
                ret = ep_return[b] if not attacking else args.terminal_reward * failed  # Rule 5 return
                writer.add_scalar("charts/episodic_return", ret, global_step)
                writer.add_scalar("charts/episodic_length", ep_t[b], global_step)
                ep_t[b], ep_return[b] = 0, 0.0
                episodes += 1
        finished_episodes = finished_episodes[-args.reward_buffer_episodes :]

        rm_losses = {}
        if attacking:
            # lines 15-17: fit the reward model on recently finished episodes (Eq. 16 for lstm; no-op for the others)
            if finished_episodes:
                for _ in range(args.reward_model_updates):
                    pick = rng.integers(0, len(finished_episodes), args.reward_batch_size)
                    sample = [finished_episodes[i] for i in pick]
                    rm_losses = reward_fn.update(pad_episodes(sample, max(len(e["obs"]) for e in sample), device))
            # line 13: relabel every rollout step with the reward model, over its own (finished or partial) episode
            touched = list({id(e): e for _, _, e, _ in step_refs}.values())
            for e in touched:
                e.setdefault("victim_failed", 0.0)  # an unfinished episode has no outcome: Rules 1-3 give nothing yet
            slot = {id(e): i for i, e in enumerate(touched)}
            with torch.no_grad():
                relabelled = reward_fn.rewards(pad_episodes(touched, max(len(e["obs"]) for e in touched), device))
            for s, b, e, t in step_refs:
                roll["rewards"][s, b] = relabelled[slot[id(e)], t] - args.contact_penalty * e["violations"][t]
            for e in current:
                e.pop("victim_failed", None)

        # GAE over the team reward (the last filled step of an episode is terminal: time is in the observation)
        with torch.no_grad():
            critic_x = torch.as_tensor(obs.reshape(B, -1) if critic_input == "joint_obs" else vec.state(), device=device)
            next_value = torch.as_tensor(value_norm.denormalize(critic(critic_x).cpu().numpy()), device=device)
            advantages, returns = gae_advantages(
                roll["rewards"], roll["values"], roll["dones"], next_value, args.gamma, args.gae_lambda
            )
        value_norm.update(returns)

        # lines 18-21 (PPO in place of the QMIX update): recurrent chunks of `chunk_length` steps
        L = args.chunk_length
        C = S // L
        chunk = lambda x: x.view(C, L, *x.shape[1:]).transpose(0, 1)  # [S, B, ...] -> [L, C, B, ...]  # noqa: E731
        c_obs, c_mask, c_act = chunk(roll["obs"]), chunk(roll["mask"]), chunk(roll["actions"])
        c_logp, c_starts, c_h0 = chunk(roll["logprobs"]), chunk(roll["starts"]), roll["h0"][::L]  # h0: [C, B, N, H]
        c_adv, c_ret, c_cin = chunk(advantages), chunk(returns), chunk(roll["critic_in"])
        active = c_mask[..., 1:].any(-1).float()  # [L, C, B, N]: living units (dead ones only no-op)
        chunks_ids = np.arange(C * B)
        mb_size = max(1, len(chunks_ids) // args.num_minibatches)
        for _epoch in range(args.update_epochs):
            rng.shuffle(chunks_ids)
            for start in range(0, len(chunks_ids), mb_size):
                ids = torch.as_tensor(chunks_ids[start : start + mb_size], device=device)
                ci, bi = ids // B, ids % B
                h0 = c_h0[ci, bi].reshape(-1, args.hidden_dim)  # [M * N, H]
                new_logp, entropy = replay_chunks(
                    actor, c_obs[:, ci, bi], c_mask[:, ci, bi], c_act[:, ci, bi], c_starts[:, ci, bi], h0
                )  # [L, M, N]
                act_w = active[:, ci, bi]
                adv = c_adv[:, ci, bi]
                adv = ((adv - adv.mean()) / (adv.std() + 1e-8))[..., None]  # the team advantage, for every agent
                ratio = (new_logp - c_logp[:, ci, bi]).exp()
                pg_loss = (
                    torch.max(-adv * ratio, -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)) * act_w
                ).sum() / act_w.sum().clamp(min=1)
                ent_loss = (entropy * act_w).sum() / act_w.sum().clamp(min=1)
                value = critic(c_cin[:, ci, bi])
                target = torch.as_tensor(value_norm.normalize(c_ret[:, ci, bi]), device=device)
                v_loss = F.huber_loss(value, target, delta=10.0)
                loss = pg_loss - args.ent_coef * ent_loss + args.vf_coef * v_loss
                protocol.check_finite(f"the PPO loss at step {global_step}", loss)
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_([*actor.parameters(), *critic.parameters()], args.max_grad_norm)
                optimizer.step()
                updates += 1
                with torch.no_grad():
                    approx_kl = (((ratio - 1) - (new_logp - c_logp[:, ci, bi])) * act_w).sum() / act_w.sum().clamp(min=1)
                    clipfrac = ((((ratio - 1).abs() > args.clip_coef).float()) * act_w).sum() / act_w.sum().clamp(min=1)

        y_pred, y_true = roll["values"].flatten(), returns.flatten()
        explained_var = float("nan") if y_true.var() == 0 else 1 - ((y_true - y_pred).var() / y_true.var()).item()
        sps = int(global_step / (time.time() - start_time))
        writer.add_scalar("losses/value_loss", v_loss.item(), global_step)
        writer.add_scalar("losses/policy_loss", pg_loss.item(), global_step)
        writer.add_scalar("losses/entropy", ent_loss.item(), global_step)
        writer.add_scalar("losses/approx_kl", approx_kl.item(), global_step)
        writer.add_scalar("losses/clipfrac", clipfrac.item(), global_step)
        writer.add_scalar("losses/explained_variance", explained_var, global_step)
        for k, v in rm_losses.items():
            writer.add_scalar(f"losses/{k}", v, global_step)
        writer.add_scalar(
            "charts/victim_win_rate_train", float(np.mean(recent_wins)) if recent_wins else float("nan"), global_step
        )
        writer.add_scalar("charts/SPS", sps, global_step)
        if global_step >= next_eval and iteration < num_iterations:
            run_evaluation(global_step, index=num_evaluations)
            num_evaluations += 1
            next_eval += args.eval_interval

    # ------------------------------------------------------------------------ final evaluation and outputs
    wall_time = time.time() - start_time
    progress_line.update(global_step, force=True)
    progress_line.done()
    vec.close()
    if updates == 0:
        raise SystemExit("error: the run ended without a single gradient step; raise --total-timesteps")
    protocol.check_finite("a network parameter", actor, critic)
    evaluation = run_evaluation(global_step)

    def capture_video():
        """--capture-video: one greedy episode of the learning party to videos/{run_name}.gif (the rule: lost_in)."""
        video_policy = PolicyActor(actor, 1, N, device, greedy=True)
        if smoothing is not None:  # CAMP: the victims as deployed, smoothed
            video_policy = protocol.deployed_victim(actor, (N, D, A), last_action=False, smoothing=smoothing, device=device)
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
        algorithm="mappo",
        evaluation=evaluation,
        total_timesteps=global_step,
        episodes=episodes,
        updates=updates,
        wall_time=wall_time,
        victim_path=victim_path,
        networks={"actor": actor, "critic": critic},
        victim_net=actor,
        sizes=(N, D, A),
        last_action=False,
        reward_model=reward_fn,
        victim_sha256=victim.sha256 if attacking else None,
        video=capture_video if args.capture_video else None,
    )

    writer.close()
