"""Self-describing victim checkpoints, loadable without importing any training script.

A victim checkpoint is a ``torch.save`` of a plain dict (no pickled classes, read back with
``weights_only=True``)::

    format       "neutral-attack/victim-v1"
    scenario     map name, e.g. "8m"        num_agents, obs_dim, num_actions: the victim party's sizes
    arch         {"type": "rnn", "hidden_dim": 64, "agent_id": True, "last_action": True}
    training     how it was trained: {"algorithm", "seed", "total_timesteps", "neutrals", ...}
    win_rate     measured win rates, e.g. {"random_neutrals": 0.97, "idle_neutrals": ..., "episodes": 200}
    state_dict   weights of ``RecurrentAgentNet``

``RecurrentAgentNet`` (fc -> ReLU -> GRU -> fc, input = observation ++ one-hot agent id ++
one-hot last action, as in pymarl) is the contract: a Q-network (QMIX, VDN) and a policy network
(MAPPO actor) of this shape both act greedily by argmax, so all three scripts write victims that
``VictimPolicy`` can play.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

VICTIM_FORMAT = "neutral-attack/victim-v1"
VICTIM_DIR = Path(__file__).parent / "victims"


class RecurrentAgentNet(nn.Module):
    """pymarl's RNN agent: fc -> ReLU -> GRU -> fc.

    ``(x[N, T, in], h[1, N, H]) -> (out[N, T, A], h)``; ``T = 1`` when acting step by step.
    """

    def __init__(self, input_dim: int, hidden_dim: int, num_actions: int):
        super().__init__()
        self.fc1 = nn.Linear(input_dim, hidden_dim)
        self.rnn = nn.GRU(hidden_dim, hidden_dim, batch_first=True)
        self.fc2 = nn.Linear(hidden_dim, num_actions)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out, h = self.rnn(torch.relu(self.fc1(x)), h)
        return self.fc2(out), h


def agent_input_dim(obs_dim: int, num_agents: int, num_actions: int, agent_id: bool, last_action: bool) -> int:
    return obs_dim + (num_agents if agent_id else 0) + (num_actions if last_action else 0)


def shipped_victim_path(scenario: str) -> Path:
    """Where the pretrained victim of ``scenario`` ships inside the package."""
    return VICTIM_DIR / f"{scenario}.pt"


def save_victim_checkpoint(path: str | Path, state_dict: dict, *, scenario: str, num_agents: int, obs_dim: int,
                           num_actions: int, arch: dict, training: dict, win_rate: dict) -> None:
    """Write a victim checkpoint (see the module docstring for the fields)."""
    ckpt = {"format": VICTIM_FORMAT, "scenario": scenario, "num_agents": num_agents, "obs_dim": obs_dim,
            "num_actions": num_actions, "arch": dict(arch), "training": dict(training),
            "win_rate": dict(win_rate), "state_dict": {k: v.detach().cpu() for k, v in state_dict.items()}}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, path)


def read_victim_checkpoint(path: str | Path) -> dict:
    """Load and validate a victim checkpoint dict safely (``weights_only=True``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"victim checkpoint {str(path)!r} not found; train one with "
                                f"`python qmix_neutral.py --role victim --env-id <map>` or use a shipped one")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # corrupt file, pickled code, ...
        raise ValueError(f"cannot read victim checkpoint {str(path)!r} ({type(err).__name__}): "
                         f"not a safe torch checkpoint; re-save it with envs.save_victim_checkpoint") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != VICTIM_FORMAT:
        raise ValueError(f"{str(path)!r} is not a victim checkpoint (format {VICTIM_FORMAT!r} expected); "
                         f"an attacker checkpoint cannot be used as --victim-path")
    return ckpt


class VictimPolicy:
    """A frozen victim party that acts greedily from a checkpoint; a party policy for ``PartyVecEnv``.

    ``policy(obs[B,N,D], mask[B,N,A], episode_start[B]) -> int[B,N]``; the GRU memory and the
    last actions are reset where ``episode_start`` is true. Dead units get the no-op (their mask
    allows nothing else). The memory belongs to one batch of envs: use ``copy()`` for another.
    """

    def __init__(self, ckpt: dict, device: str | torch.device = "cpu"):
        arch = ckpt["arch"]
        if arch.get("type") != "rnn":
            raise ValueError(f"unsupported victim architecture {arch.get('type')!r}; this version plays 'rnn'")
        self.meta = {k: v for k, v in ckpt.items() if k != "state_dict"}
        self.num_agents, self.obs_dim, self.num_actions = ckpt["num_agents"], ckpt["obs_dim"], ckpt["num_actions"]
        self.agent_id, self.last_action = bool(arch["agent_id"]), bool(arch["last_action"])
        self.device = torch.device(device)
        in_dim = agent_input_dim(self.obs_dim, self.num_agents, self.num_actions, self.agent_id, self.last_action)
        self.net = RecurrentAgentNet(in_dim, int(arch["hidden_dim"]), self.num_actions).to(self.device)
        try:
            self.net.load_state_dict(ckpt["state_dict"])
        except RuntimeError as err:
            raise ValueError(f"victim checkpoint weights do not match its declared architecture: "
                             f"{str(err).splitlines()[0]}") from None
        self.net.eval()
        self._h: torch.Tensor | None = None
        self._last: torch.Tensor | None = None

    def copy(self) -> "VictimPolicy":
        """The same frozen network with its own memory (one policy object per batch of envs)."""
        other = object.__new__(VictimPolicy)
        other.__dict__.update(self.__dict__)
        other._h, other._last = None, None
        return other

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        B, N, D = obs.shape
        if (N, D) != (self.num_agents, self.obs_dim):
            raise ValueError(f"victim policy expects observations [B, {self.num_agents}, {self.obs_dim}], got {obs.shape}")
        if self._h is None or self._h.shape[1] != B * N:
            self._h = torch.zeros(1, B * N, self.net.rnn.hidden_size, device=self.device)
            self._last = torch.zeros(B, N, self.num_actions, device=self.device)
        start = torch.as_tensor(episode_start, device=self.device).bool()
        self._h = self._h.view(B, N, -1).masked_fill(start[:, None, None], 0.0).view(1, B * N, -1)
        self._last.masked_fill_(start[:, None, None], 0.0)
        parts = [torch.as_tensor(obs, dtype=torch.float32, device=self.device)]
        if self.agent_id:
            parts.append(torch.eye(N, device=self.device).expand(B, N, N))
        if self.last_action:
            parts.append(self._last)
        q, self._h = self.net(torch.cat(parts, -1).view(B * N, 1, -1), self._h)
        q = q.view(B, N, -1).masked_fill(~torch.as_tensor(mask, device=self.device).bool(), -float("inf"))
        act = q.argmax(-1)
        self._last = torch.nn.functional.one_hot(act, self.num_actions).float()
        return act.cpu().numpy()


def load_victim_policy(path: str | Path, scenario: str, *, obs_dim: int | None = None,
                       device: str | torch.device = "cpu") -> VictimPolicy:
    """Load a frozen victim for ``scenario``; refuses a checkpoint of another scenario or size."""
    ckpt = read_victim_checkpoint(path)
    if ckpt["scenario"] != scenario:
        raise ValueError(f"victim checkpoint {str(path)!r} was trained on {ckpt['scenario']!r}, not {scenario!r}; "
                         f"pass a victim of {scenario!r} (--victim-path) or change --env-id")
    if obs_dim is not None and ckpt["obs_dim"] != obs_dim:
        raise ValueError(f"victim checkpoint {str(path)!r} expects obs_dim {ckpt['obs_dim']}, the env gives {obs_dim}; "
                         f"it was made for another version of the map")
    return VictimPolicy(ckpt, device)
