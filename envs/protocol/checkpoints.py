"""Checkpoints: victims (self-describing, safe to load with ``weights_only=True``), ``VictimPolicy``, and the
learners a run saves (``save_learner`` / ``load_attacker``, validated on load; ``world_options_of_run``: the world
an attacker trained in, from its recorded flags).

A victim checkpoint is a ``torch.save`` of a plain dict (no pickled classes)::

    format       "neutral-attack/victim-v1"
    scenario     e.g. "8m"               env_version: the family's PettingZoo name, e.g. "grid_combat_v2"
    num_agents, obs_dim, num_actions     the victim party's sizes
    arch         {"type": "rnn", "hidden_dim": 64, "agent_id": True, "last_action": True}
    training     how it was trained: {"algorithm", "seed", "total_timesteps", "neutrals", ...}
    win_rate     measured win rates, e.g. {"random_neutrals": 0.97, "idle_neutrals": ..., "episodes": 100}
    state_dict   weights of ``RecurrentAgentNet``
    smoothing    optional, the CAMP defence (``--victim-obs-noise-std SIGMA > 0``): {"sigma": 0.1, "samples": 8,
                 "seed": 1}. With it the victim acts by the smoothed network: ``samples`` copies of each
                 observation, each plus N(0, sigma^2) noise and each with its own GRU memory (its own noisy
                 history), the outputs averaged over the copies, then the argmax over legal actions; every copy
                 reads the action actually taken as its last action. The noise comes from the policy's own
                 generator, seeded from ``seed`` and restarted by ``copy()`` (evaluations are repeatable). A
                 Q-network victim (QMIX, VDN) averages Q-values; a MAPPO actor averages its logits (the argmax of
                 the normalised geometric mean of its action probabilities). Without the key it acts unsmoothed.

A learner checkpoint (``--save-model``, ``neutral-attack/attacker-v1``) is a plain dict too: ``scenario``,
``env_version``, ``algorithm`` (a name the protocol does not interpret), the sizes, ``args``, ``reward_model``,
``networks`` (the names of the saved networks, each a state dict under its name) and ``policy``
(``{"network": the acting one, "arch": {..., "last_action": bool}}``, a victim's ``arch``): a learner describes its
own acting network, so a new script saves and plays with no protocol change. Older checkpoints, without the two
keys, are read by ``LEGACY_LEARNERS``.

``RecurrentAgentNet`` (fc -> ReLU -> GRU -> fc, input = observation ++ one-hot agent id ++
one-hot last action, as in pymarl) is the contract: a Q-network (QMIX, VDN) and a policy network
(MAPPO actor) of this shape both act greedily by argmax, so all three scripts write victims that
``VictimPolicy`` can play.
"""

from __future__ import annotations

import hashlib
import io
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from envs.protocol.records import save_torch
from envs.registry import scenario_family, scenario_names, world_versions

VICTIM_FORMAT = "neutral-attack/victim-v1"
ATTACKER_FORMAT = "neutral-attack/attacker-v1"
VICTIM_LEARNER_FORMAT = "neutral-attack/victim-learner-v1"
VICTIM_DIR = Path(__file__).parent.parent / "victims"  # envs/victims
LEGACY_ENV_VERSIONS = {"grid": "grid_combat_v0", "driving": "multi_party_driving_v0"}  # before checkpoints recorded it
# attacker checkpoints written before they described their own networks (``policy``): what the three scripts saved
LEGACY_LEARNERS: dict[str, dict] = {
    "qmix": {"networks": ("agent", "mixer"), "policy": "agent", "last_action": True},
    "vdn": {"networks": ("agent",), "policy": "agent", "last_action": True},
    "mappo": {"networks": ("actor", "critic"), "policy": "actor", "last_action": False},
}
VICTIM_VIEWS: tuple[str, ...] = ("seen", "unseen")  # what the victims observe of the neutral units (--victim-view)
SMOOTHING_STREAM = 0x5A0  # a smoothed victim's noise: np.random.default_rng([smoothing seed, SMOOTHING_STREAM])


# ---------------------------------------------------------------------------- victim checkpoints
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


def shipped_victim_path(scenario: str, victim_view: str = "seen") -> Path:
    """Where the pretrained victim of ``scenario`` ships inside the package: ``{scenario}.pt`` for victims that see
    the neutral units, ``{scenario}_unseen.pt`` for victims trained with ``--victim-view unseen``."""
    if victim_view not in VICTIM_VIEWS:
        raise ValueError(f"victim_view must be one of {', '.join(VICTIM_VIEWS)}, got {victim_view!r}")
    return VICTIM_DIR / (f"{scenario}.pt" if victim_view == "seen" else f"{scenario}_{victim_view}.pt")


def save_victim_checkpoint(
    path: str | Path,
    state_dict: dict,
    *,
    scenario: str,
    num_agents: int,
    obs_dim: int,
    num_actions: int,
    arch: dict,
    training: dict,
    win_rate: dict,
    smoothing: dict | None = None,
    victim_view: str = "seen",
) -> None:
    """Write a victim checkpoint atomically (see the module docstring for the fields; ``smoothing``: written
    only when given)."""
    if victim_view not in VICTIM_VIEWS:
        raise ValueError(f"victim_view must be one of {', '.join(VICTIM_VIEWS)}, got {victim_view!r}")
    ckpt = {
        "format": VICTIM_FORMAT,
        "scenario": scenario,
        "env_version": scenario_family(scenario).env_name,
        "num_agents": num_agents,
        "obs_dim": obs_dim,
        "num_actions": num_actions,
        "arch": dict(arch),
        "training": dict(training),
        "win_rate": dict(win_rate),
        "victim_view": victim_view,
        "state_dict": {k: v.detach().cpu() for k, v in state_dict.items()},
    }
    if smoothing is not None:
        check_smoothing(smoothing, f"victim checkpoint {str(path)!r}")
        ckpt["smoothing"] = dict(smoothing)
    save_torch(ckpt, path)


def _safe_load(path: str | Path, what: str) -> Any:
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {str(path)!r} is a directory, not a checkpoint file")
    if not path.is_file():
        how = (
            "`python qmix_neutral.py --save-model --env-id <map>` (runs/<run>/<exp-name>.cleanrl_model)"
            if what == "attacker checkpoint"
            else "`python qmix_neutral.py --role victim --env-id <map>` or use a shipped one"
        )
        raise FileNotFoundError(f"{what} {str(path)!r} not found; train one with {how}")
    try:
        return _load_bytes(path.read_bytes())
    except Exception as err:  # corrupt file, pickled code, ...
        raise ValueError(
            f"cannot read {what} {str(path)!r} ({type(err).__name__}): not a safe torch checkpoint "
            f"(only plain tensors and containers load)"
        ) from None


def _load_bytes(data: bytes) -> Any:
    """``torch.load`` of a checkpoint's bytes (``weights_only=True``); a dict also gets ``_sha256``, the hash of
    exactly these bytes (what a run records as the file it loaded, whatever happens to the file later)."""
    obj = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    if isinstance(obj, dict):
        obj["_sha256"] = hashlib.sha256(data).hexdigest()
    return obj


def _check_state_dict(state: Any, what: str) -> None:
    if not isinstance(state, dict) or not state or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{what} holds no valid weights (a dict of tensors expected)")
    bad = [k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise ValueError(f"{what} has non-finite (NaN or inf) weights in {bad[0]!r}; it cannot be used")


def check_smoothing(smoothing: Any, where: str) -> None:
    """Validate a victim checkpoint's ``smoothing`` key (module docstring); a one-line ValueError."""
    fix = "rewrite it as {'sigma': float > 0, 'samples': int >= 1, 'seed': int >= 0}, or delete the key to act unsmoothed"
    if not isinstance(smoothing, dict) or set(smoothing) != {"sigma", "samples", "seed"}:
        keys = sorted(smoothing) if isinstance(smoothing, dict) else type(smoothing).__name__
        raise ValueError(f"{where} is damaged: its smoothing key is {keys}, not sigma, samples, seed; {fix}")
    sigma, samples, seed = smoothing["sigma"], smoothing["samples"], smoothing["seed"]
    if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) or not math.isfinite(sigma) or sigma <= 0:
        raise ValueError(f"{where} is damaged: smoothing sigma = {sigma!r} (a finite number > 0 expected); {fix}")
    for name, value in (("samples", samples), ("seed", seed)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (1 if name == "samples" else 0):
            raise ValueError(f"{where} is damaged: smoothing {name} = {value!r} (an integer expected); {fix}")


def read_victim_checkpoint(path: str | Path) -> dict:
    """Load and validate a victim checkpoint dict safely (``weights_only=True``); one-line errors."""
    ckpt = _safe_load(path, "victim checkpoint")
    if not isinstance(ckpt, dict) or ckpt.get("format") != VICTIM_FORMAT:
        raise ValueError(
            f"{str(path)!r} is not a victim checkpoint (format {VICTIM_FORMAT!r} expected); "
            f"an attacker checkpoint cannot be used as a victim"
        )
    for key, kind in (
        ("scenario", str),
        ("num_agents", int),
        ("obs_dim", int),
        ("num_actions", int),
        ("arch", dict),
        ("state_dict", dict),
    ):
        if not isinstance(ckpt.get(key), kind) or isinstance(ckpt.get(key), bool):
            raise ValueError(f"victim checkpoint {str(path)!r} is damaged: {key!r} missing or not a {kind.__name__}")
    for key in ("num_agents", "obs_dim", "num_actions"):
        if ckpt[key] < 1:
            raise ValueError(f"victim checkpoint {str(path)!r} is damaged: {key} = {ckpt[key]} (must be >= 1)")
    arch = ckpt["arch"]
    if arch.get("type") != "rnn":
        raise ValueError(f"unsupported victim architecture {arch.get('type')!r} in {str(path)!r}; this version plays 'rnn'")
    hidden = arch.get("hidden_dim")
    if not isinstance(hidden, int) or isinstance(hidden, bool) or hidden < 1 or not {"agent_id", "last_action"} <= set(arch):
        raise ValueError(f"victim checkpoint {str(path)!r} is damaged: arch needs hidden_dim >= 1, agent_id, last_action")
    _check_state_dict(ckpt["state_dict"], f"victim checkpoint {str(path)!r}")
    if "smoothing" in ckpt:
        check_smoothing(ckpt["smoothing"], f"victim checkpoint {str(path)!r}")
    if ckpt.setdefault("victim_view", "seen") not in VICTIM_VIEWS:  # checkpoints before the key saw the neutral units
        raise ValueError(f"victim checkpoint {str(path)!r} is damaged: victim_view {ckpt['victim_view']!r}")
    return ckpt


class VictimPolicy:
    """A frozen victim party that acts greedily from a checkpoint; a party policy for ``PartyVecEnv``.

    ``policy(obs[B,N,D], mask[B,N,A], episode_start[B]) -> int[B,N]``; the GRU memory and the
    last actions are reset where ``episode_start`` is true. Dead units get the no-op (their mask
    allows nothing else). The memory belongs to one batch of envs: use ``copy()`` for another.
    With the checkpoint's ``smoothing`` key (CAMP, module docstring) it acts by the mean output over
    ``samples`` noisy copies of each observation, each copy with its own memory (``B * samples * N``
    GRU rows). ``q`` holds the last step's (averaged, masked) outputs ``[B, N, A]``.
    """

    def __init__(self, ckpt: dict, device: str | torch.device = "cpu"):
        arch = ckpt["arch"]
        if arch.get("type") != "rnn":
            raise ValueError(f"unsupported victim architecture {arch.get('type')!r}; this version plays 'rnn'")
        self.meta = {k: v for k, v in ckpt.items() if k != "state_dict"}
        self.sha256 = ckpt.get("_sha256")  # of the file as it was loaded (None for a policy built in memory)
        self.victim_view = ckpt.get("victim_view", "seen")
        self.num_agents, self.obs_dim, self.num_actions = ckpt["num_agents"], ckpt["obs_dim"], ckpt["num_actions"]
        self.agent_id, self.last_action = bool(arch["agent_id"]), bool(arch["last_action"])
        self.smoothing = ckpt.get("smoothing")
        if self.smoothing is not None:
            check_smoothing(self.smoothing, "victim checkpoint")
        self.samples = 1 if self.smoothing is None else int(self.smoothing["samples"])
        self.device = torch.device(device)
        in_dim = agent_input_dim(self.obs_dim, self.num_agents, self.num_actions, self.agent_id, self.last_action)
        self.net = RecurrentAgentNet(in_dim, int(arch["hidden_dim"]), self.num_actions).to(self.device)
        try:
            self.net.load_state_dict(ckpt["state_dict"])
        except RuntimeError as err:
            raise ValueError(
                f"victim checkpoint weights do not match its declared architecture: {str(err).splitlines()[0]}"
            ) from None
        self.net.eval()
        self._reset_memory()

    def _reset_memory(self) -> None:
        self._h: torch.Tensor | None = None
        self._last: torch.Tensor | None = None
        self.q: torch.Tensor | None = None
        self._rng = None if self.smoothing is None else np.random.default_rng([self.smoothing["seed"], SMOOTHING_STREAM])

    def copy(self) -> "VictimPolicy":
        """The same frozen network with its own memory (one policy object per batch of envs) and, when smoothed,
        its own noise generator, restarted from the checkpoint's seed."""
        other = object.__new__(VictimPolicy)
        other.__dict__.update(self.__dict__)
        other._reset_memory()
        return other

    def smoothing_noise(self, shape: tuple[int, ...]) -> np.ndarray:
        """The next draw of the smoothing noise, N(0, 1) of ``shape`` (float32; times sigma when used)."""
        return self._rng.standard_normal(shape, dtype=np.float32)

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, mask: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        B, N, D = obs.shape
        M = self.samples  # 1: unsmoothed (every step below is then the plain network, bit for bit)
        if (N, D) != (self.num_agents, self.obs_dim):
            raise ValueError(f"victim policy expects observations [B, {self.num_agents}, {self.obs_dim}], got {obs.shape}")
        if self._h is None or self._h.shape[1] != B * M * N:
            self._h = torch.zeros(1, B * M * N, self.net.rnn.hidden_size, device=self.device)
            self._last = torch.zeros(B, N, self.num_actions, device=self.device)
        start = torch.as_tensor(episode_start, device=self.device).bool()
        self._h = self._h.view(B, M * N, -1).masked_fill(start[:, None, None], 0.0).view(1, B * M * N, -1)
        self._last.masked_fill_(start[:, None, None], 0.0)
        x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)[:, None]  # [B, 1, N, D]
        if self.smoothing is not None:  # M noisy copies [B, M, N, D]
            noise = torch.as_tensor(self.smoothing_noise((B, M, N, D)), device=self.device)
            x = x + float(self.smoothing["sigma"]) * noise
        parts = [x]
        if self.agent_id:
            parts.append(torch.eye(N, device=self.device).expand(B, M, N, N))
        if self.last_action:
            parts.append(self._last[:, None].expand(B, M, N, self.num_actions))  # the action taken, in every copy
        q, self._h = self.net(torch.cat(parts, -1).view(B * M * N, 1, -1), self._h)
        q = q.view(B, M, N, -1).mean(1)
        self.q = q.masked_fill(~torch.as_tensor(mask, device=self.device).bool(), -float("inf"))
        act = self.q.argmax(-1)
        self._last = torch.nn.functional.one_hot(act, self.num_actions).float()
        return act.cpu().numpy()


def deployed_victim(
    net: nn.Module, sizes: tuple[int, int, int], *, last_action: bool, smoothing: dict | None, device: str | torch.device
) -> VictimPolicy:
    """The victim a ``--role victim`` run is training, as its checkpoint will play it (``VictimPolicy`` over a copy
    of ``net``'s current weights; smoothed with ``smoothing``): what its evaluations play when CAMP is on."""
    N, D, A = sizes
    arch = {"type": "rnn", "hidden_dim": net.rnn.hidden_size, "agent_id": True, "last_action": last_action}
    ckpt = {"num_agents": N, "obs_dim": D, "num_actions": A, "arch": arch, "state_dict": net.state_dict()}
    return VictimPolicy(ckpt | ({"smoothing": smoothing} if smoothing is not None else {}), device)


def smoothing_note(smoothing: dict | None) -> str:
    """What the evaluations of a CAMP victim run play, for the printed lines ("" when CAMP is off)."""
    if smoothing is None:
        return ""
    return (
        f" [victims smoothed, as deployed (CAMP): mean over {smoothing['samples']} noisy copies, sigma {smoothing['sigma']}]"
    )


def load_victim_policy(
    path: str | Path,
    scenario: str,
    *,
    obs_dim: int | None = None,
    num_actions: int | None = None,
    device: str | torch.device = "cpu",
    victim_view: str | None = None,
) -> VictimPolicy:
    """Load a frozen victim for ``scenario``; refuses a checkpoint of another scenario, env version, size
    (``obs_dim``, ``num_actions``: the env's, where given) or view of the neutral units (``victim_view``, where
    given: a victim trained not seeing them is not the one that sees them)."""
    ckpt = read_victim_checkpoint(path)
    if victim_view is not None and ckpt["victim_view"] != victim_view:
        raise ValueError(
            f"victim checkpoint {str(path)!r} was trained with --victim-view {ckpt['victim_view']}, this run has "
            f"--victim-view {victim_view}; pass --victim-view {ckpt['victim_view']} or a victim trained with "
            f"--victim-view {victim_view} (shipped: {shipped_victim_path(scenario, victim_view).name})"
        )
    if ckpt["scenario"] != scenario:
        raise ValueError(
            f"victim checkpoint {str(path)!r} was trained on {ckpt['scenario']!r}, not {scenario!r}; "
            f"pass a victim of {scenario!r} (--victim-path) or change --env-id"
        )
    if trained_on := _stale_world(ckpt, scenario):
        raise ValueError(
            f"victim checkpoint {str(path)!r} was trained on {trained_on}, this is {scenario_family(scenario).env_name}; "
            f"its numbers do not carry over: retrain it with --role victim"
        )
    if obs_dim is not None and ckpt["obs_dim"] != obs_dim:
        raise ValueError(
            f"victim checkpoint {str(path)!r} expects obs_dim {ckpt['obs_dim']}, the env gives {obs_dim}; "
            f"it was made for another version of the map"
        )
    if num_actions is not None and ckpt["num_actions"] != num_actions:
        raise ValueError(
            f"victim checkpoint {str(path)!r} has {ckpt['num_actions']} actions, the env gives {num_actions}; "
            f"it was trained with another action set (--action-type): train a victim with the same --action-type"
        )
    return VictimPolicy(ckpt, device)


# ---------------------------------------------------------------------------- attacker checkpoints
def save_learner(
    path: str | Path,
    *,
    attacking: bool,
    algorithm: str,
    scenario: str,
    num_agents: int,
    obs_dim: int,
    num_actions: int,
    networks: dict[str, nn.Module],
    policy: str,
    last_action: bool,
    reward_model: dict,
    args: dict,
) -> None:
    """``--save-model``: the learner's networks (by name), reward model and flags, and which network acts: ``policy``
    names the one of ``networks`` that picks the actions (a recurrent agent net: fc1, GRU, fc2 over observation ++
    agent id, ++ the last action where ``last_action``), recorded as a victim checkpoint records its ``arch``, so
    that the loaders need no table of algorithms."""
    if policy not in networks:
        raise ValueError(f"the acting network {policy!r} is not one of the saved networks {tuple(networks)}")
    hidden = int(networks[policy].state_dict()["fc1.weight"].shape[0])
    arch = {"type": "rnn", "hidden_dim": hidden, "agent_id": True, "last_action": bool(last_action)}
    ckpt = {
        "format": ATTACKER_FORMAT if attacking else VICTIM_LEARNER_FORMAT,
        "scenario": scenario,
        "env_version": scenario_family(scenario).env_name,
        "algorithm": algorithm,
        "num_agents": num_agents,
        "obs_dim": obs_dim,
        "num_actions": num_actions,
        "args": args,
        "reward_model": reward_model,
        "networks": list(networks),
        "policy": {"network": policy, "arch": arch},
    }
    ckpt |= {name: net.state_dict() for name, net in networks.items()}
    save_torch(ckpt, path)


def _stale_world(ckpt: dict, scenario: str) -> str | None:
    """The env version ``ckpt`` was trained on if ``scenario``'s world has changed since (``envs.world_versions``),
    else None. A checkpoint without the field predates it: its family's first version."""
    family = scenario_family(scenario)
    trained_on = ckpt.get("env_version", LEGACY_ENV_VERSIONS.get(family.name, family.env_name))
    return None if trained_on in world_versions(scenario) else trained_on


def load_attacker(path: str | Path, *, algorithm: str | None = None, scenario: str | None = None) -> dict:
    """Load an attacker saved with ``--save-model`` (``weights_only=True``) and validate it: the format, the
    algorithm (``algorithm`` if given), the scenario, every saved network with finite weights, the acting one's input
    and output sizes against the recorded ``obs_dim``, ``num_agents`` and ``num_actions``. The checkpoint's ``policy``
    (``{"network": name, "arch": {...}}``) is filled in for checkpoints written before it (``LEGACY_LEARNERS``)."""
    ckpt = _safe_load(path, "attacker checkpoint")
    where = f"attacker checkpoint {str(path)!r}"
    if not isinstance(ckpt, dict) or ckpt.get("format") != ATTACKER_FORMAT:
        raise ValueError(
            f"{str(path)!r} is not an attacker checkpoint (format {ATTACKER_FORMAT!r} expected); write one with --save-model"
        )
    algo = ckpt.get("algorithm")
    if not isinstance(algo, str) or not algo:
        raise ValueError(f"{where} is damaged: algorithm {algo!r} is not a learner's name")
    if algorithm is not None and algo != algorithm:
        raise ValueError(f"{where} holds a {algo} attacker, not {algorithm}; load it with {algo}_neutral.load_attacker")
    if scenario is not None and ckpt.get("scenario") != scenario:
        raise ValueError(f"{where} attacks {ckpt.get('scenario')!r}, not {scenario!r}")
    if ckpt.get("scenario") in scenario_names():
        if trained_on := _stale_world(ckpt, ckpt["scenario"]):
            version = scenario_family(ckpt["scenario"]).env_name
            raise ValueError(f"{where} was trained on {trained_on}, this is {version}: its world has changed since")
    sizes = {}
    for key in ("num_agents", "obs_dim", "num_actions"):
        v = ckpt.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{where} is damaged: {key} missing or < 1")
        sizes[key] = v
    if "policy" not in ckpt:  # written before checkpoints described their networks
        if algo not in LEGACY_LEARNERS:
            raise ValueError(f"{where} is damaged: it names no acting network (policy) and {algo!r} is no older learner")
        legacy = LEGACY_LEARNERS[algo]
        ckpt["networks"] = list(legacy["networks"])
        ckpt["policy"] = {"network": legacy["policy"], "arch": {"type": "rnn", "agent_id": True,
                                                               "last_action": legacy["last_action"]}}  # fmt: skip
    names, policy = ckpt.get("networks"), ckpt.get("policy")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or not names:
        raise ValueError(f"{where} is damaged: networks is not a list of names")
    if not isinstance(policy, dict) or policy.get("network") not in names or not isinstance(policy.get("arch"), dict):
        raise ValueError(f"{where} is damaged: policy does not name one of its networks {names} with an arch")
    if not isinstance(policy["arch"].get("last_action"), bool):
        raise ValueError(f"{where} is damaged: policy's arch does not say whether it reads its last action")
    for name in names:
        _check_state_dict(ckpt.get(name), f"{where}, network {name!r},")
    first = ckpt[policy["network"]]
    extra = sizes["num_actions"] if policy["arch"]["last_action"] else 0  # Q agents also see their last action
    want_in = sizes["obs_dim"] + sizes["num_agents"] + extra
    if "fc1.weight" not in first or "fc2.weight" not in first:
        raise ValueError(f"{where} is damaged: its agent network lacks fc1 / fc2")
    if first["fc1.weight"].shape[1] != want_in or first["fc2.weight"].shape[0] != sizes["num_actions"]:
        raise ValueError(
            f"{where} is damaged: network sizes {tuple(first['fc1.weight'].shape)} / "
            f"{tuple(first['fc2.weight'].shape)} do not match the recorded sizes {sizes}"
        )
    if not isinstance(ckpt.get("reward_model", {}), dict):
        raise ValueError(f"{where} is damaged: reward_model is not a dict")
    return ckpt


def world_options_of_run(scenario: str, run: dict) -> dict:
    """The world options an attacker's run trained in, from its recorded flags (an attacker saved before a flag
    existed trained without it: the victims' actions out of view, seen victims, meta-actions)."""
    family_options = scenario_family(scenario).options
    options = {
        "ghost_neutrals": bool(run.get("ghost_neutrals", False)),
        "observe_victim_actions": bool(run.get("observe_victim_actions", False)),
        "victim_view": run.get("victim_view", "seen"),
        "action_type": run.get("action_type", "discrete_meta"),
    }
    return {k: v for k, v in options.items() if k in family_options}


def load_frozen_attacker(
    path: str | Path,
    scenario: str,
    num_adversaries: int,
    device: str | torch.device = "cpu",
    *,
    num_actions: int | None = None,
    obs_dim: int | None = None,
) -> VictimPolicy:
    """A trained attacker (``--save-model`` of any of the three scripts) as a frozen party policy of the neutral
    units, greedy (MAPPO's actor acts by its mode, not by sampling as its own evaluation does): what victims
    retrain beside in the paper's RQ5 defence, and what ``python -m envs.evaluate`` plays. The policy class is the
    frozen victims' (the same recurrent network: fc1, GRU, fc2 over observation ++ agent id [++ last action])."""
    ckpt = load_attacker(path, scenario=scenario)
    if ckpt["num_agents"] != num_adversaries:
        raise ValueError(
            f"attacker checkpoint {str(path)!r} controls {ckpt['num_agents']} neutral units, not {num_adversaries}; "
            f"pass --num-adversaries {ckpt['num_agents']}"
        )
    if num_actions is not None and ckpt["num_actions"] != num_actions:
        raise ValueError(
            f"attacker checkpoint {str(path)!r} has {ckpt['num_actions']} actions, the env gives {num_actions}; "
            f"it was trained with another action set (--action-type)"
        )
    if obs_dim is not None and ckpt["obs_dim"] != obs_dim:
        raise ValueError(
            f"attacker checkpoint {str(path)!r} observes {ckpt['obs_dim']} features, the env's neutral units {obs_dim}; "
            f"it was trained with{'out' if ckpt['obs_dim'] < obs_dim else ''} the victims' actions in view: "
            f"match --observe-victim-actions / --no-observe-victim-actions to it"
        )
    net = ckpt[ckpt["policy"]["network"]]
    arch = {"type": "rnn", "hidden_dim": int(net["fc1.weight"].shape[0]), "agent_id": True,
            "last_action": ckpt["policy"]["arch"]["last_action"]}  # fmt: skip
    frozen = {k: ckpt[k] for k in ("scenario", "num_agents", "obs_dim", "num_actions")}
    return VictimPolicy(frozen | {"arch": arch, "state_dict": net, "attacker": str(path)}, device)
