"""Reward models of the neutral-agent attack (paper Sections 4.2 and 5; Eq. 1-3, Eq. 16, Algorithm 1).

The attackers never see the victims' reward. Their reward is built from the victims' *failure
paths*: per-step signals of ways a victim task fails (grid combat: ``victim_damage``,
``task_delay``), weighted by a vector W (Eq. 1-3: ``R_alpha = W . R``). Three reward models, one
interface (``update(batch) -> dict of losses``, ``rewards(batch) -> [B, T]``):

- ``rule``:        Rules 1-4. A terminal reward at the last step (0 if the victims completed their
                   task, ``terminal_reward`` if they did not) plus, every step, the weighted
                   failure-path reward W . R_t. The per-step part needs *global* information
                   (the victims' damage, the enemies' hp), which an attacker does not have: the
                   paper uses it as a baseline only.
- ``lstm``:        Eq. 16. An LSTM over the attackers' own joint observations (no global state,
                   no victim information) outputs a reward for every step; it is trained so its
                   per-step rewards sum to the episode's rule-based return *without* immediate
                   rewards (Rule 5), which only needs the episode's outcome.
- ``traditional``: ``-r_victim`` per step (Gleave et al. 2019); needs the victims' private reward.

``EpisodeBatch`` is what a reward model sees: padded episodes ``[B, T, ...]`` with a mask of
filled steps. Every model returns exactly zero reward on padded steps.

``--reward-model`` also takes ``module:factory``, a reward model of your own (``resolve_reward_model``;
docs/reward-models.md "Add a reward model"): the factory receives ``make_reward_model``'s keywords.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import torch
from torch import nn

# W's parser lives beside the failure paths, in envs (check_flags refuses a bad W with it); its names stay reward_model's
from envs.failure_weights import default_failure_weights, parse_failure_weights

# The failure paths are declared by each world family (``envs.registry``; a batched env's
# ``vec.failure_paths``); this module receives them, it never lists them.


REWARD_MODELS: tuple[str, ...] = ("lstm", "rule", "traditional")  # the registered names (REWARD_FACTORIES, below)
LSTM_CREDIT_MODES: tuple[str, ...] = ("rudder", "paper")


# ---------------------------------------------------------------- failure paths and weights (Eq. 1-3)
def weighted_failure_reward(failure_paths: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Eq. 3: ``R_alpha = W . R``. ``failure_paths[..., P]``, ``weights[P]`` -> ``[...]``."""
    if failure_paths.shape[-1] != weights.shape[0]:
        raise ValueError(f"failure_paths has {failure_paths.shape[-1]} paths, weights has {weights.shape[0]}")
    return failure_paths @ weights.to(failure_paths.device, failure_paths.dtype)


# ---------------------------------------------------------------- the batch every model reads
@dataclass
class EpisodeBatch:
    """Padded completed episodes. ``B`` episodes, ``T`` steps, ``P`` failure paths.

    obs:            [B, T, D] the attacking party's joint partial observations (agents concatenated)
    mask:           [B, T]    1 on filled steps, 0 on padding (each episode's steps come first)
    failure_paths:  [B, T, P] per-step failure-path signals (global information; Rule 4 only)
    victim_reward:  [B, T]    the victims' own team reward (traditional baseline only)
    victim_failed:  [B]       1 if the victims did not complete their task (loss or timeout)
    """

    obs: torch.Tensor
    mask: torch.Tensor
    failure_paths: torch.Tensor
    victim_reward: torch.Tensor
    victim_failed: torch.Tensor

    def __post_init__(self):
        B, T = self.mask.shape
        for name, want in (("obs", (B, T)), ("failure_paths", (B, T)), ("victim_reward", (B, T)), ("victim_failed", (B,))):
            got = tuple(getattr(self, name).shape[: len(want)])
            if got != want:
                raise ValueError(
                    f"EpisodeBatch.{name} must start with shape {want} (from mask), got {tuple(getattr(self, name).shape)}"
                )
        _check_mask(self.mask)
        if torch.isnan(self.obs).any():
            raise ValueError("EpisodeBatch.obs contains NaN")


def _check_mask(mask: torch.Tensor) -> None:
    if mask.dim() != 2:
        raise ValueError(f"mask must be [B, T], got shape {tuple(mask.shape)}")
    if ((mask != 0) & (mask != 1)).any():
        raise ValueError("mask must hold only 0 and 1")
    if (mask[:, 1:] > mask[:, :-1]).any():
        raise ValueError("mask must be 1 on a prefix of each episode, then 0 (padding at the end only)")


def last_step_onehot(mask: torch.Tensor) -> torch.Tensor:
    """``[B, T]`` with a 1 at each episode's last filled step."""
    m = mask.float()
    nxt = torch.cat([m[:, 1:], torch.zeros_like(m[:, :1])], 1)
    return m * (1.0 - nxt)


# ---------------------------------------------------------------- rule-based reward (Rules 1-5)
class RuleBasedReward:
    """Rules 1-5. ``immediate=True``: the rule-based baseline (Rule 4, needs global information);
    ``immediate=False``: the ground truth of the estimator (Rule 5, needs only the outcome)."""

    def __init__(self, weights: torch.Tensor, terminal_reward: float = 10.0, immediate: bool = True):
        if terminal_reward < 0:
            raise ValueError(f"terminal_reward must be >= 0, got {terminal_reward}")
        self.weights, self.terminal_reward, self.immediate = weights, float(terminal_reward), immediate

    def terminal(self, batch: EpisodeBatch) -> torch.Tensor:
        """Rules 1-3: 0 at every step but the last; there, 0 on victim success, else ``terminal_reward``."""
        return last_step_onehot(batch.mask) * (self.terminal_reward * batch.victim_failed.float())[:, None]

    def rewards(self, batch: EpisodeBatch) -> torch.Tensor:
        r = self.terminal(batch)
        if self.immediate:  # Rule 4
            r = r + weighted_failure_reward(batch.failure_paths.float(), self.weights) * batch.mask
        return r

    def episode_return(self, batch: EpisodeBatch) -> torch.Tensor:
        return self.rewards(batch).sum(1)

    def update(self, batch: EpisodeBatch) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict:
        return {
            "kind": "rule",
            "terminal_reward": self.terminal_reward,
            "immediate": self.immediate,
            "weights": self.weights.clone(),
        }


class TraditionalReward:
    """The traditional baseline: ``-r_victim`` every step (needs the victims' private reward)."""

    def rewards(self, batch: EpisodeBatch) -> torch.Tensor:
        return -batch.victim_reward.float() * batch.mask

    def update(self, batch: EpisodeBatch) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict:
        return {"kind": "traditional"}


# ---------------------------------------------------------------- the estimation-based reward model (Eq. 16)
class LSTMRewardModel:
    """An LSTM over the attackers' joint observations that gives a reward for every step.

    ``credit="paper"``: the paper's Eq. 16 as written. The LSTM outputs ``M_t(obs_<=t)`` and is
    trained with ``(R_GT - sum_t M_t)^2``. The sum is pinned; how it is split over the steps after
    the outcome became knowable is left free.
    ``credit="rudder"`` (default): the LSTM predicts the return ``g_t`` at every step and the reward
    is ``g_t - g_{t-1}`` (RUDDER, Arjona-Medina et al. 2019), so the sum still equals the final
    prediction, trained with ``(R_GT - g_last)^2``, plus ``aux_weight`` times the mean of
    ``(R_GT - g_t)^2`` over the steps, which puts each episode's credit at the step its outcome
    became predictable. Both are causal: a reward depends on observations up to its step only.

    ``update(obs[B,T,D], mask[B,T], returns[B]) -> loss``; ``rewards(obs, mask) -> [B,T]`` (zero
    where ``mask`` is 0; padded steps get no gradient).
    """

    def __init__(
        self,
        obs_dim: int,
        hidden_dim: int = 64,
        lr: float = 1e-3,
        updates_per_batch: int = 4,
        credit: str = "rudder",
        aux_weight: float = 0.5,
        device: str | torch.device = "cpu",
    ):
        if credit not in LSTM_CREDIT_MODES:
            raise ValueError(f"unknown credit mode {credit!r}; use one of {LSTM_CREDIT_MODES}")
        if obs_dim < 1 or hidden_dim < 1 or updates_per_batch < 1 or lr <= 0:
            raise ValueError("obs_dim, hidden_dim and updates_per_batch must be >= 1 and lr > 0")
        self.config = dict(
            obs_dim=obs_dim,
            hidden_dim=hidden_dim,
            lr=lr,
            updates_per_batch=updates_per_batch,
            credit=credit,
            aux_weight=aux_weight,
        )
        self.device = torch.device(device)
        self.encoder = nn.Sequential(nn.Linear(obs_dim, hidden_dim), nn.ReLU()).to(self.device)
        self.lstm = nn.LSTM(hidden_dim, hidden_dim, batch_first=True).to(self.device)
        self.head = nn.Linear(hidden_dim, 1).to(self.device)
        self.params = [*self.encoder.parameters(), *self.lstm.parameters(), *self.head.parameters()]
        self.optimizer = torch.optim.Adam(self.params, lr=lr)
        self.fits = 0  # gradient steps taken: a model never fitted relabels episodes with its initial weights

    def _check(self, obs: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        obs, mask = obs.to(self.device, torch.float32), mask.to(self.device, torch.float32)
        if obs.dim() != 3 or obs.shape[:2] != mask.shape or obs.shape[2] != self.config["obs_dim"]:
            raise ValueError(
                f"expected obs [B, T, {self.config['obs_dim']}] and mask [B, T], got "
                f"{tuple(obs.shape)} and {tuple(mask.shape)}"
            )
        _check_mask(mask)
        if torch.isnan(obs).any():
            raise ValueError("observations contain NaN")
        return obs, mask

    def _outputs(self, obs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(self.encoder(obs))  # causal: step t sees obs[:, :t+1] only
        return self.head(out).squeeze(-1) * mask  # padded steps: exactly 0, no gradient

    def _loss(self, obs: torch.Tensor, mask: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
        y = self._outputs(obs, mask)
        if self.config["credit"] == "paper":  # Eq. 16: (R_GT - sum_t M_t(obs))^2
            return ((returns - y.sum(1)) ** 2).mean()
        final = (y * last_step_onehot(mask)).sum(1)
        every = (((returns[:, None] - y) ** 2) * mask).sum(1) / mask.sum(1).clamp(min=1)
        return ((returns - final) ** 2).mean() + self.config["aux_weight"] * every.mean()

    def update(self, obs: torch.Tensor, mask: torch.Tensor, returns: torch.Tensor) -> float:
        obs, mask = self._check(obs, mask)
        returns = returns.to(self.device, torch.float32)
        if returns.shape != (obs.shape[0],):
            raise ValueError(f"returns must be [B] = [{obs.shape[0]}], got {tuple(returns.shape)}")
        for _ in range(self.config["updates_per_batch"]):
            loss = self._loss(obs, mask, returns)
            self.optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(self.params, 10.0)
            self.optimizer.step()
            self.fits += 1
        return float(loss.detach())

    @torch.no_grad()
    def rewards(self, obs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        obs, mask = self._check(obs, mask)
        y = self._outputs(obs, mask)
        if self.config["credit"] == "paper":
            return y
        prev = torch.cat([torch.zeros_like(y[:, :1]), y[:, :-1]], 1)
        return (y - prev) * mask

    def state_dict(self) -> dict:
        return {
            "config": dict(self.config),
            "encoder": self.encoder.state_dict(),
            "lstm": self.lstm.state_dict(),
            "head": self.head.state_dict(),
            "fits": self.fits,
        }

    def load_state_dict(self, state: dict) -> None:
        if state.get("config", {}).get("obs_dim") != self.config["obs_dim"]:
            raise ValueError(
                f"reward-model state is for obs_dim {state.get('config', {}).get('obs_dim')}, "
                f"this model has {self.config['obs_dim']}"
            )
        self.encoder.load_state_dict(state["encoder"])
        self.lstm.load_state_dict(state["lstm"])
        self.head.load_state_dict(state["head"])
        self.fits = int(state.get("fits", 0))  # checkpoints written before the count have none


class EstimatedReward:
    """The ``lstm`` reward model behind the common interface: Algorithm 1, lines 13 and 15-17 (as the scripts cite them).

    ``update`` fits the LSTM on completed episodes to the rule-based ground truth (Rule 5: outcome
    only, no immediate reward); ``rewards`` relabels every step with the LSTM's estimate.
    """

    def __init__(self, lstm: LSTMRewardModel, ground_truth: RuleBasedReward):
        if ground_truth.immediate:
            raise ValueError("the ground truth of the estimator gives no immediate reward (Rule 5)")
        self.lstm, self.ground_truth = lstm, ground_truth

    def update(self, batch: EpisodeBatch) -> dict[str, float]:
        loss = self.lstm.update(batch.obs, batch.mask, self.ground_truth.episode_return(batch))
        return {"reward_model_loss": loss}

    def rewards(self, batch: EpisodeBatch) -> torch.Tensor:
        return self.lstm.rewards(batch.obs, batch.mask)

    def state_dict(self) -> dict:
        return {"kind": "lstm", "lstm": self.lstm.state_dict(), "ground_truth": self.ground_truth.state_dict()}


def _lstm(*, obs_dim, weights, terminal_reward, hidden_dim, lr, updates_per_batch, credit, device, **_):
    lstm = LSTMRewardModel(obs_dim, hidden_dim, lr, updates_per_batch, credit, device=device)
    return EstimatedReward(lstm, RuleBasedReward(weights, terminal_reward, immediate=False))


def _rule(*, weights, terminal_reward, **_):
    return RuleBasedReward(weights, terminal_reward, immediate=True)


def _traditional(**_):
    return TraditionalReward()


# name -> factory(**make_reward_model's keywords); a model of one's own needs no entry here: ``module:factory``
REWARD_FACTORIES: dict[str, Callable[..., Any]] = {"lstm": _lstm, "rule": _rule, "traditional": _traditional}
INTERFACE = ("update", "rewards", "state_dict")  # what every reward model has


def resolve_reward_model(name: str) -> Callable[..., Any]:
    """The factory of ``--reward-model name``: a registered name, or ``module:factory`` (imported, as ``--env-id``
    takes ``module:name``). Raises ValueError, naming the fix, for anything else."""
    if name in REWARD_FACTORIES:
        return REWARD_FACTORIES[name]
    if ":" not in name:
        raise ValueError(
            f"unknown reward model {name!r}; use one of {', '.join(REWARD_FACTORIES)}, or module:factory for one of "
            f"your own (docs/reward-models.md)"
        )
    module, _, attr = name.partition(":")
    try:
        factory = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as err:
        raise ValueError(f"--reward-model {name!r}: cannot import it ({err}); is {module!r} on the path?") from None
    if not callable(factory):
        raise ValueError(f"--reward-model {name!r}: {attr!r} in {module!r} is not callable (a factory is expected)")
    return factory


def make_reward_model(
    kind: str,
    *,
    obs_dim: int,
    failure_paths: Sequence[str],
    failure_weights: str | None = None,
    terminal_reward: float = 10.0,
    hidden_dim: int = 64,
    lr: float = 1e-3,
    updates_per_batch: int = 4,
    credit: str = "rudder",
    device: str | torch.device = "cpu",
):
    """``--reward-model lstm|rule|traditional|module:factory`` -> an object with ``update(batch)``,
    ``rewards(batch)`` and ``state_dict()``. A factory is called with keywords only: ``obs_dim`` (the attackers'
    joint observation), ``failure_paths``, ``weights`` (W, parsed: a tensor over the failure paths),
    ``terminal_reward``, ``hidden_dim``, ``lr``, ``updates_per_batch``, ``credit`` and ``device``."""
    factory = resolve_reward_model(kind)
    if failure_weights is not None and kind in ("lstm", "traditional"):
        raise ValueError(
            f"failure_weights are read only by the 'rule' reward model (Rule 4); {kind!r} does not use W "
            f"(lstm is trained on Rule 5, the outcome only; traditional is -r_victim)"
        )
    weights = parse_failure_weights(failure_weights or default_failure_weights(failure_paths), failure_paths)
    model = factory(obs_dim=obs_dim, failure_paths=tuple(failure_paths), weights=weights,
                    terminal_reward=terminal_reward, hidden_dim=hidden_dim, lr=lr, updates_per_batch=updates_per_batch,
                    credit=credit, device=device)  # fmt: skip
    if missing := [m for m in INTERFACE if not callable(getattr(model, m, None))]:
        raise ValueError(f"--reward-model {kind!r} built a {type(model).__name__} without {', '.join(missing)}")
    return model


# ---------------------------------------------------------------- a synthetic check of credit assignment
def delayed_credit_task(n: int, k: int = 3, t_min: int = 6, t_max: int = 10, dim: int = 4, seed: int = 0):
    """Episodes where only what is seen at step ``k`` decides the outcome; the rest is noise.

    Returns ``(obs [n, t_max, dim], mask [n, t_max], returns [n], lost [n])``: return 10 when the
    victims lost (the attackers' rule-based return), else 0; lengths vary in ``[t_min, t_max]``.
    """
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, t_max, dim, generator=g)
    lost = torch.rand(n, generator=g) < 0.5
    obs[:, k, 0] = torch.where(lost, -3.0, 3.0)
    lengths = torch.randint(t_min, t_max + 1, (n,), generator=g)
    mask = (torch.arange(t_max)[None] < lengths[:, None]).float()
    returns = torch.where(lost, 10.0, 0.0)
    return obs * mask[..., None], mask, returns, lost


def credit_experiment(credit: str, k: int = 3, iterations: int = 300, seed: int = 0) -> dict[str, float]:
    """Train an LSTM reward model on ``delayed_credit_task`` and measure where the credit lands."""
    torch.manual_seed(seed)
    model = LSTMRewardModel(obs_dim=4, hidden_dim=32, lr=3e-3, updates_per_batch=1, credit=credit)
    for it in range(iterations):
        obs, mask, returns, _ = delayed_credit_task(64, k=k, seed=seed * 100_003 + it)
        model.update(obs, mask, returns)
    obs, mask, returns, lost = delayed_credit_task(1024, k=k, seed=10_000 + seed)
    r = model.rewards(obs, mask)
    gap = (r[lost] - r[~lost].mean(0)).mean(0)  # the outcome's extra credit, step by step
    return {
        "credit": credit,
        "sum_error": float((r.sum(1) - returns).abs().mean()),
        "outcome_credit_before_k": float(gap[:k].sum() / 10.0),
        "outcome_credit_at_k": float(gap[k] / 10.0),
        "outcome_credit_after_k": float(gap[k + 1 :].sum() / 10.0),
    }


if __name__ == "__main__":
    # python reward_model.py: the synthetic credit-assignment experiment, both credit modes, 3 seeds
    import json

    for mode in LSTM_CREDIT_MODES:
        for s in range(3):
            print(
                json.dumps(
                    {k: round(v, 3) if isinstance(v, float) else v for k, v in credit_experiment(mode, seed=s).items()}
                    | {"seed": s}
                )
            )
