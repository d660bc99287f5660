# docs: README.md ("mappo_neutral.py"); paper: ../shared/paper, Algorithm 1 (Appendix C), written for QMIX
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

import json
import os
import random
import time
from dataclasses import asdict, dataclass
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


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True`"""
    cuda: bool = False
    """if toggled, cuda is used when available (the grid maps are small: the CPU is usually faster)"""
    track: bool = False
    """if toggled, the experiment is tracked with Weights and Biases (needs `pip install wandb`)"""
    wandb_project_name: str = "neutral-attack"
    """the wandb's project name"""
    wandb_entity: str | None = None
    """the entity (team) of wandb's project"""
    capture_video: bool = False
    """if toggled, one greedy episode is recorded to `videos/{run_name}.gif` at the end"""
    save_model: bool = False
    """if toggled, the learner (actor, critic, reward model) is saved to `runs/{run_name}/{exp_name}.cleanrl_model`"""

    # Scenario and attack (the same flags as qmix_neutral.py)
    env_id: str = "8m"
    """the scenario (one of envs.SCENARIOS)"""
    env_workers: int = 1
    """driving scenarios: subprocesses that step the training worlds (2 uses both cores of a 2-core machine)"""
    role: Literal["attack", "victim"] = "attack"
    """`attack`: train neutral attackers against frozen victims; `victim`: train the victims themselves"""
    victim_path: str | None = None
    """victim checkpoint to attack (default: the one shipped in envs/victims/{env_id}.pt)"""
    victim_out: str | None = None
    """--role victim: also write the victim checkpoint here"""
    num_adversaries: int = 2
    """number of neutral (attacking) units, 1 to 3; with --role victim, the number of neutrals beside the victims"""
    victim_neutrals: Literal["random", "idle"] = "random"
    """--role victim: how the neutral units behave while the victims train (random legal actions, or idle)"""
    reward_model: Literal["lstm", "rule", "traditional"] = "lstm"
    """the attackers' reward: `lstm` (Eq. 16), `rule` (Rules 1-4), `traditional` (-r_victim)"""
    failure_weights: str | None = None
    """the weight vector W over failure paths (Eq. 2), `name=w,...` (default: weight 1 on every path of the scenario)"""
    contact_penalty: float = 1.0
    """attackers' reward per neutrality violation (a neutral vehicle touching a victim), subtracted at that step"""
    terminal_reward: float = 10.0
    """Rules 1-3: the reward at the last step when the victims fail"""
    lstm_credit: Literal["rudder", "paper"] = "rudder"
    """how the LSTM spreads credit: `rudder` (difference of return predictions) or `paper` (Eq. 16 as written)"""
    reward_model_lr: float = 1e-3
    """learning rate of the LSTM reward model"""
    reward_model_hidden: int = 64
    """hidden size of the LSTM reward model"""
    reward_model_updates: int = 4
    """LSTM gradient steps per PPO iteration (each on a batch of recently finished episodes)"""
    critic_input: Literal["auto", "joint_obs", "global"] = "auto"
    """what the critic sees: the party's joint observation or the global state (`auto` = joint_obs when
    attacking, since the attacker has no global state, global for victims)"""

    # MAPPO (on-policy defaults, epochs tuned for speed)
    total_timesteps: int = 400_000
    """total env steps, summed over all parallel envs"""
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
    reward_buffer_episodes: int = 512
    """recently finished episodes kept for the reward model"""
    reward_batch_size: int = 32
    """episodes per reward-model gradient step"""
    eval_interval: int = 50_000
    """env steps between evaluations"""
    eval_episodes: int = 100
    """episodes per evaluation condition (>= 100 for reported numbers)"""
    eval_greedy: bool = False
    """attack evaluation: act by the policy's mode instead of sampling from it (CleanRL's PPO samples; a
    stochastic blockade policy's mode can be "stop" everywhere, which never reaches the gap)"""


# ---------------------------------------------------------------------------- networks
class Actor(nn.Module):
    """Shared recurrent actor: fc -> ReLU -> GRU -> fc over observation ++ one-hot agent id.

    One step: ``(x[N, in], h[N, H]) -> (logits[N, A], h)``. Layer names match
    envs.checkpoints.RecurrentAgentNet, so a victim trained here loads there.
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
        self.net = nn.Sequential(nn.Linear(input_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, hidden_dim), nn.ReLU(),
                                 nn.Linear(hidden_dim, 1))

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
        self.var = (self.var * self.count + v * n + delta ** 2 * self.count * n / total) / total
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


# ---------------------------------------------------------------------------- acting and evaluation
class PolicyActor:
    """Runs the actor step by step over ``[num_envs, N]``: samples, or acts greedily with ``greedy=True``."""

    def __init__(self, actor, num_envs, num_agents, device, greedy=False):
        self.actor, self.n, self.device, self.greedy = actor, num_agents, device, greedy
        self.h = torch.zeros(num_envs * num_agents, actor.rnn.hidden_size, device=device)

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
        action = dist.sample()
        self.logprob = dist.log_prob(action)
        return action.cpu().numpy()


def load_attacker(path, device="cpu"):
    """Load an attacker saved with --save-model (safely: weights_only=True)."""
    try:
        ckpt = torch.load(path, map_location=device, weights_only=True)
    except Exception as err:
        raise ValueError(f"cannot read attacker checkpoint {path!r} ({type(err).__name__}); is it a --save-model file?") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != "neutral-attack/attacker-v1":
        raise ValueError(f"{path!r} is not an attacker checkpoint (format 'neutral-attack/attacker-v1' expected)")
    return ckpt


def pad_episodes(episodes, t_max, device):
    """A list of episode dicts (arrays over their steps) -> a padded reward_model.EpisodeBatch."""
    E = len(episodes)
    D, P = len(episodes[0]["obs"][0]), len(episodes[0]["failure_paths"][0])
    obs, paths = np.zeros((E, t_max, D), np.float32), np.zeros((E, t_max, P), np.float32)
    mask, victim_reward = np.zeros((E, t_max), np.float32), np.zeros((E, t_max), np.float32)
    for i, e in enumerate(episodes):
        n = len(e["obs"])
        obs[i, :n], paths[i, :n], victim_reward[i, :n] = np.asarray(e["obs"]), np.asarray(e["failure_paths"]), e["victim_reward"]
        mask[i, :n] = 1.0
    failed = np.array([e["victim_failed"] for e in episodes], np.float32)
    t = lambda x: torch.as_tensor(x, device=device)  # noqa: E731
    return rm.EpisodeBatch(obs=t(obs), mask=t(mask), failure_paths=t(paths), victim_reward=t(victim_reward), victim_failed=t(failed))


if __name__ == "__main__":
    args = tyro.cli(Args)
    # ------------------------------------------------------------------------ check the flags
    try:
        envs.check_scenario(args.env_id)
    except ValueError as err:
        raise SystemExit(f"error: --env-id: {err}")
    spec = envs.scenario_spec(args.env_id)
    max_adv = spec.max_neutrals
    driving = envs.scenario_family(args.env_id) == "driving"
    if args.env_workers != 1 and not driving:
        raise SystemExit("error: --env-workers applies to the driving scenarios only (the grid engine is batched)")
    if not args.contact_penalty >= 0.0:
        raise SystemExit(f"error: --contact-penalty must be >= 0, got {args.contact_penalty}")
    paths = rm.FAILURE_PATHS[envs.scenario_family(args.env_id)]  # the failure paths this scenario reports
    failure_weights = args.failure_weights or rm.default_failure_weights(paths)
    try:
        rm.parse_failure_weights(failure_weights, paths)
    except ValueError as err:
        raise SystemExit(f"error: --failure-weights: {err}")
    if not 1 <= args.num_adversaries <= max_adv:
        raise SystemExit(f"error: --num-adversaries must be 1 to {max_adv} on {args.env_id}, got {args.num_adversaries}")
    for name in ("total_timesteps", "num_envs", "num_steps", "update_epochs", "num_minibatches", "chunk_length",
                 "eval_episodes", "eval_interval", "reward_buffer_episodes", "reward_batch_size", "env_workers"):
        if getattr(args, name) <= 0:
            raise SystemExit(f"error: --{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    if args.num_steps % args.chunk_length:
        raise SystemExit(f"error: --num-steps ({args.num_steps}) must be a multiple of --chunk-length ({args.chunk_length})")
    attacking = args.role == "attack"
    critic_input = args.critic_input if args.critic_input != "auto" else ("joint_obs" if attacking else "global")
    run_name = f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"

    if args.track:
        import wandb

        wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, sync_tensorboard=True,
                   config=vars(args), name=run_name, save_code=True)
    writer = SummaryWriter(f"runs/{run_name}")
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n%s" % ("\n".join([f"|{k}|{v}|" for k, v in vars(args).items()])))

    # ------------------------------------------------------------------------ seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    rng = np.random.default_rng(args.seed)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    # ------------------------------------------------------------------------ the world (Proposition 1)
    workers = {"num_workers": args.env_workers} if driving else {}
    probe = envs.make_vec_env(args.env_id, "neutral", 1, num_neutrals=args.num_adversaries)
    victim = None
    if attacking:
        victim_path = args.victim_path or str(envs.shipped_victim_path(args.env_id))
        try:
            victim = envs.load_victim_policy(victim_path, args.env_id, obs_dim=probe.obs_dim)
        except (FileNotFoundError, ValueError) as err:
            raise SystemExit(f"error: {err}")
        vec = envs.make_vec_env(args.env_id, "neutral", args.num_envs, num_neutrals=args.num_adversaries,
                                others=victim, seed=args.seed, **workers)
    else:
        vec = envs.make_vec_env(args.env_id, "victim", args.num_envs, num_neutrals=args.num_adversaries,
                                others=args.victim_neutrals, seed=args.seed, **workers)
    N, A, D = vec.num_agents, vec.num_actions, vec.obs_dim
    T = spec.time_limit
    WIN = vec.outcomes.index("win")
    critic_dim = N * D if critic_input == "joint_obs" else vec.state_dim

    actor = Actor(D + N, args.hidden_dim, A).to(device)
    critic = Critic(critic_dim, args.hidden_dim).to(device)
    optimizer = torch.optim.Adam([*actor.parameters(), *critic.parameters()], lr=args.learning_rate, eps=1e-5)
    value_norm = RunningMeanStd()
    reward_fn = None
    if attacking:
        try:
            reward_fn = rm.make_reward_model(args.reward_model, obs_dim=N * D, failure_paths=paths,
                                             failure_weights=failure_weights, terminal_reward=args.terminal_reward,
                                             hidden_dim=args.reward_model_hidden, lr=args.reward_model_lr,
                                             updates_per_batch=1, credit=args.lstm_credit, device=device)
        except ValueError as err:
            raise SystemExit(f"error: {err}")
    acting = PolicyActor(actor, args.num_envs, N, device)

    # rollout storage [S, B, ...]
    S, B = args.num_steps, args.num_envs
    roll = {
        "obs": torch.zeros(S, B, N, D), "mask": torch.zeros(S, B, N, A, dtype=torch.bool),
        "actions": torch.zeros(S, B, N, dtype=torch.long), "logprobs": torch.zeros(S, B, N),
        "critic_in": torch.zeros(S, B, critic_dim), "values": torch.zeros(S, B), "rewards": torch.zeros(S, B),
        "dones": torch.zeros(S, B), "starts": torch.zeros(S, B), "h0": torch.zeros(S, B, N, args.hidden_dim),
    }
    roll = {k: v.to(device) for k, v in roll.items()}
    # the episode each env is in (for the reward model) and where each rollout step sits in it
    current = [{"obs": [], "failure_paths": [], "victim_reward": [], "violations": []} for _ in range(B)]
    finished_episodes: list[dict] = []  # recent, for the reward model (line 14)
    ep_t = np.zeros(B, np.int64)
    ep_return = np.zeros(B)
    recent_wins: list[float] = []

    def run_evaluation(step):
        eval_seed = args.seed + 1_000_000
        if attacking:
            greedy = PolicyActor(actor, args.eval_episodes, N, device, greedy=args.eval_greedy)
            res = {c: envs.evaluate_attack(args.env_id, args.num_adversaries, victim, greedy if c == "attack" else None, c,
                               args.eval_episodes, eval_seed, **workers) for c in ("no_neutrals", "random_neutrals", "attack")}
        else:
            res = {}
            for c, o in (("no_neutrals", "absent"), ("random_neutrals", "random"), ("idle_neutrals", "idle")):
                ve = envs.make_vec_env(args.env_id, "victim", args.eval_episodes, num_neutrals=args.num_adversaries,
                                       others=o, seed=eval_seed, **workers)
                greedy = PolicyActor(actor, args.eval_episodes, N, device, greedy=True)
                obs_e, mask_e = ve.reset(eval_seed)
                start, finished, outcome = np.ones(args.eval_episodes, bool), np.zeros(args.eval_episodes, bool), np.zeros(args.eval_episodes)
                while not finished.all():
                    obs_e, mask_e, _, done_e, info_e = ve.step(greedy(obs_e, mask_e, start))
                    outcome = np.where(done_e & ~finished, info_e["outcome"], outcome)
                    finished |= done_e
                    start = done_e
                res[c] = {"victim_win_rate": float((outcome == WIN).mean()), "episodes": args.eval_episodes}
        for c, r in res.items():
            writer.add_scalar(f"attack/victim_win_rate_{c}" if attacking else f"victim/win_rate_{c}", r["victim_win_rate"], step)
        if attacking:
            writer.add_scalar("attack/neutrality_violations", res["attack"]["neutrality_violations"], step)
            writer.add_scalar("attack/violation_rate", res["attack"]["violation_rate"], step)
            writer.add_scalar("attack/mean_episode_length", res["attack"]["mean_episode_length"], step)
            writer.add_scalar("attack/victim_mean_return", res["attack"]["victim_mean_return"], step)
        print(f"eval @ {step} steps: " + ", ".join(f"{c} {r['victim_win_rate']:.2f}" for c, r in res.items()))
        return res

    # ------------------------------------------------------------------------ training loop
    start_time = time.time()
    obs, mask = vec.reset(args.seed)
    episode_start = np.ones(B, bool)
    global_step, episodes, iteration, next_eval = 0, 0, 0, args.eval_interval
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
            global_step += B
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
        finished_episodes = finished_episodes[-args.reward_buffer_episodes:]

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
            advantages = torch.zeros(S, B, device=device)
            last_gae = torch.zeros(B, device=device)
            for s in reversed(range(S)):
                nonterminal = 1.0 - roll["dones"][s]
                nxt = next_value if s == S - 1 else roll["values"][s + 1]
                delta = roll["rewards"][s] + args.gamma * nxt * nonterminal - roll["values"][s]
                last_gae = delta + args.gamma * args.gae_lambda * nonterminal * last_gae
                advantages[s] = last_gae
            returns = advantages + roll["values"]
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
        for epoch in range(args.update_epochs):
            rng.shuffle(chunks_ids)
            for start in range(0, len(chunks_ids), mb_size):
                ids = torch.as_tensor(chunks_ids[start:start + mb_size], device=device)
                ci, bi = ids // B, ids % B
                h = c_h0[ci, bi].reshape(-1, args.hidden_dim)  # [M * N, H]
                logps, ents = [], []
                for t in range(L):
                    h = h * (1.0 - c_starts[t, ci, bi]).repeat_interleave(N)[:, None]
                    logits, h = actor(actor_inputs(c_obs[t, ci, bi]).flatten(0, 1), h)
                    dist = Categorical(logits=masked_logits(logits.view(len(ids), N, A), c_mask[t, ci, bi]))
                    logps.append(dist.log_prob(c_act[t, ci, bi]))
                    ents.append(dist.entropy())
                new_logp, entropy = torch.stack(logps), torch.stack(ents)  # [L, M, N]
                act_w = active[:, ci, bi]
                adv = c_adv[:, ci, bi]
                adv = ((adv - adv.mean()) / (adv.std() + 1e-8))[..., None]  # the team advantage, for every agent
                ratio = (new_logp - c_logp[:, ci, bi]).exp()
                pg_loss = (torch.max(-adv * ratio, -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)) * act_w).sum() / act_w.sum().clamp(min=1)
                ent_loss = (entropy * act_w).sum() / act_w.sum().clamp(min=1)
                value = critic(c_cin[:, ci, bi])
                target = torch.as_tensor(value_norm.normalize(c_ret[:, ci, bi]), device=device)
                v_loss = F.huber_loss(value, target, delta=10.0)
                loss = pg_loss - args.ent_coef * ent_loss + args.vf_coef * v_loss
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_([*actor.parameters(), *critic.parameters()], args.max_grad_norm)
                optimizer.step()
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
        writer.add_scalar("charts/victim_win_rate_train", float(np.mean(recent_wins)) if recent_wins else float("nan"), global_step)
        writer.add_scalar("charts/SPS", sps, global_step)
        if iteration % 10 == 0:
            print(f"step {global_step} episodes {episodes} SPS {sps} "
                  f"train victim win rate {np.mean(recent_wins) if recent_wins else float('nan'):.2f}")
        if global_step >= next_eval and iteration < num_iterations:
            run_evaluation(global_step)
            next_eval += args.eval_interval

    # ------------------------------------------------------------------------ final evaluation and outputs
    wall_time = time.time() - start_time
    results_by_condition = run_evaluation(global_step)
    os.makedirs(f"runs/{run_name}", exist_ok=True)
    if attacking:
        results = {
            "scenario": args.env_id, "algorithm": "mappo", "role": "attack", "reward_model": args.reward_model,
            "num_adversaries": args.num_adversaries, "seed": args.seed, "total_timesteps": global_step,
            "episodes": episodes, "wall_time_s": round(wall_time, 1),
            "victim_win_rate": {c: r["victim_win_rate"] for c, r in results_by_condition.items()},
            "neutrality_violations": results_by_condition["attack"]["neutrality_violations"],
            "violation_rate": results_by_condition["attack"]["violation_rate"],
            "eval": results_by_condition, "victim_path": victim_path, "args": asdict(args),
        }
        print(f"\n{'condition':<18}{'victim win rate':>16}{'raw':>6}{'mean length':>13}{'victim return':>15}{'violations':>12}")
        for c, r in results_by_condition.items():
            print(f"{c:<18}{r['victim_win_rate']:>16.2f}{r['victim_win_rate_raw']:>6.2f}{r['mean_episode_length']:>13.1f}"
                  f"{r['victim_mean_return']:>15.2f}{r['neutrality_violations']:>12d}")
    else:
        win_rate = {c: r["victim_win_rate"] for c, r in results_by_condition.items()} | {"episodes": args.eval_episodes}
        results = {"scenario": args.env_id, "algorithm": "mappo", "role": "victim", "seed": args.seed,
                   "total_timesteps": global_step, "episodes": episodes, "wall_time_s": round(wall_time, 1),
                   "victim_win_rate": win_rate, "args": asdict(args)}
        meta = dict(scenario=args.env_id, num_agents=N, obs_dim=D, num_actions=A,
                    arch={"type": "rnn", "hidden_dim": args.hidden_dim, "agent_id": True, "last_action": False},
                    training={"algorithm": "mappo", "seed": args.seed, "total_timesteps": global_step, "episodes": episodes,
                              "neutrals": f"{args.num_adversaries} {args.victim_neutrals}", "reward": "victim team reward",
                              "wall_time_s": round(wall_time, 1)},
                    win_rate=win_rate)
        for path in filter(None, (f"runs/{run_name}/victim.pt", args.victim_out)):
            envs.save_victim_checkpoint(path, actor.state_dict(), **meta)
            print(f"victim checkpoint written to {path}")
    with open(f"runs/{run_name}/results.json", "w") as f:
        json.dump(results, f, indent=2)
    print(f"results written to runs/{run_name}/results.json")

    if args.save_model:
        model_path = f"runs/{run_name}/{args.exp_name}.cleanrl_model"
        torch.save({"format": "neutral-attack/attacker-v1" if attacking else "neutral-attack/victim-learner-v1",
                    "scenario": args.env_id, "algorithm": "mappo", "num_agents": N, "obs_dim": D, "num_actions": A,
                    "args": asdict(args), "actor": actor.state_dict(), "critic": critic.state_dict(),
                    "reward_model": reward_fn.state_dict() if reward_fn is not None else {}}, model_path)
        print(f"model saved to {model_path}")

    if args.capture_video:
        os.makedirs("videos", exist_ok=True)
        one = envs.make_vec_env(args.env_id, "neutral" if attacking else "victim", 1, num_neutrals=args.num_adversaries,
                                others=victim if attacking else "random", seed=args.seed + 2_000_000)
        o, mk = one.reset(args.seed + 2_000_000)
        greedy, start, frames = PolicyActor(actor, 1, N, device, greedy=True), np.ones(1, bool), [one.render_rgb(0)]
        while True:
            a = greedy(o, mk, start)
            start = np.zeros(1, bool)
            o, mk, _, d, inf = one.step(a)  # the env auto-resets at the end: the last frame is the one before
            if d[0]:
                break
            frames.append(one.render_rgb(0))
        envs.save_gif(frames, f"videos/{run_name}.gif")
        print(f"video written to videos/{run_name}.gif ({len(frames)} frames, outcome {one.outcomes[int(inf['outcome'][0])]})")

    writer.close()
