"""Flags: the checks every script runs on its ``Args`` before anything trains (``check_flags``; one-line errors), the
memory a run will allocate, the CAMP defence's flags and training noise, and the signal handler.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
import signal
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

from envs.failure_weights import default_failure_weights, parse_failure_weights
from envs.party import PARTY_POLICIES
from envs.pettingzoo_base import SEED_LIMIT
from envs.protocol.checkpoints import VICTIM_VIEWS
from envs.protocol.records import _fail
from envs.registry import resolve_scenario, scenario_family, scenario_spec

RULE_WEIGHTED_MODELS: tuple[str, ...] = ("rule",)  # the registered reward models that read W (Rule 4)
DEFAULT_SMOOTHING_SAMPLES = 8  # --victim-smoothing-samples (CAMP): noisy copies a smoothed victim averages over
OBS_NOISE_STREAM = 0x0B5  # the training noise's generator: np.random.default_rng([--seed, OBS_NOISE_STREAM])
SEED_HEADROOM = 2**24  # the seeds a run derives above --seed: its evaluations (+1,000,000 on), its video (+2,000,000)


def seed_flag_error(seed: int, headroom: int = SEED_HEADROOM) -> str | None:
    """What is wrong with ``--seed seed`` (None: nothing): it must be >= 0, and it and the ``headroom`` seeds derived
    above it must be < 2**32 (numpy's legacy seeding, and every env's ``reset``, take [0, 2**32))."""
    if seed < 0:
        return f"--seed must be >= 0, got {seed}"
    if seed >= SEED_LIMIT - headroom:
        room = f" less {headroom} for the seeds derived from it" if headroom else ""
        return f"--seed must be < {SEED_LIMIT - headroom} (2**32{room}), got {seed}; pick a smaller seed"
    return None


@dataclasses.dataclass(frozen=True)
class Setup:
    """What ``check_flags`` resolved from the command line."""

    scenario: str
    family: str
    env_version: str
    failure_paths: tuple[str, ...]
    failure_weights: str
    env_options: dict
    victim_view: str = "seen"
    """what the victims observe of the neutral units: ``seen``, or ``unseen`` (stock SMAC: a third party is never
    observed); the victim checkpoint must have been trained in the same view (``load_victim_policy``)"""

    @property
    def world_options(self) -> dict:
        """``env_options`` that change the world (not how it is stepped: ``num_workers``), for probes."""
        return {k: v for k, v in self.env_options.items() if k != "num_workers"}


def typed_flags(argv: list[str] | None = None) -> set[str]:
    """The fields of the flags typed on the command line (default ``sys.argv``): ``--td-lambda 0.6`` and
    ``--td_lambda=0.6`` give ``td_lambda``, ``--no-cuda`` gives ``cuda`` (and ``no_cuda``)."""
    names = set()
    for token in sys.argv[1:] if argv is None else argv:
        if token.startswith("--"):
            name = token[2:].split("=", 1)[0].replace("-", "_")
            names |= {name, name.removeprefix("no_")}
    return names


def paper_exact(args: Any, forms: dict[str, Any], typed: set[str] | None = None) -> Any:
    """``--paper-exact``: ``args`` with the paper's ``forms`` (flag -> value) where the defaults depart from it
    (docs/scripts.md "Differences from the paper"); a flag typed with another value contradicts it, even the
    script's default (``typed``: the fields typed, ``typed_flags()`` unless given): a one-line error."""
    defaults = {f.name: f.default for f in dataclasses.fields(args)}
    typed = typed_flags() if typed is None else typed
    for name, value in forms.items():
        given = getattr(args, name)
        if given != value and (given != defaults[name] or name in typed):
            flag = f"--{name.replace('_', '-')}"
            _fail(f"--paper-exact sets {flag} {value}; {flag} {given} contradicts it (leave one of them out)")
    return dataclasses.replace(args, **forms)


def reads_failure_weights(reward_model: str) -> bool:
    """Whether ``--reward-model`` reads W: ``rule``, and any ``module:factory`` of one's own (it receives W)."""
    return reward_model in RULE_WEIGHTED_MODELS or ":" in reward_model


def check_flags(args: Any, positive: tuple[str, ...] = ()) -> Setup:
    """The checks every script runs on its ``Args`` before anything trains; exits with a one-line error.

    Every float flag must be finite, ``positive`` int flags > 0, ``--seed`` in [0, 2**32 - 2**24); the scenario must
    exist (``module:name`` imports ``module`` first); paths must be usable; the role-specific flags
    (``--victim-path``, ``--victim-init``, ``--victim-out``) and W (``--failure-weights``) are refused
    where nothing would read them, and so is ``--attacker-path`` without ``--role victim --victim-neutrals
    attacker``. Other flags of the other role are accepted and unused (docs/scripts.md "Usage: the two roles").
    """
    for field in dataclasses.fields(args):
        value = getattr(args, field.name)
        if isinstance(value, float) and not math.isfinite(value):
            _fail(f"--{field.name.replace('_', '-')} must be a finite number, got {value}")
    if "/" in args.exp_name or os.sep in args.exp_name or not args.exp_name.strip():
        _fail(f"--exp-name names a run directory; no '/' (runs/<env>__<exp-name>__<seed>__<time>), got {args.exp_name!r}")
    for name in positive:
        if getattr(args, name) <= 0:
            _fail(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    if (seed_error := seed_flag_error(args.seed)) is not None:
        _fail(seed_error)
    try:
        scenario = resolve_scenario(args.env_id)
    except ValueError as err:
        _fail(f"--env-id: {err}")
    family, spec = scenario_family(scenario), scenario_spec(scenario)
    env_options = {}
    if args.env_workers != 1:
        if "num_workers" not in family.options:
            _fail(f"--env-workers applies to the driving scenarios only (the {family.name} engine is batched already)")
        if args.env_workers > min(args.num_envs, args.eval_episodes):
            _fail(f"--env-workers ({args.env_workers}) must be <= --num-envs and --eval-episodes (one world at least each)")
        env_options["num_workers"] = args.env_workers
    action_type = args.action_type
    if action_type != "discrete_meta":
        if "action_type" not in family.options:
            _fail(f"--action-type applies to the driving scenarios only (the {family.name} scenarios have one action set)")
        env_options["action_type"] = action_type
    if args.ghost_neutrals:
        if "ghost_neutrals" not in family.options:
            _fail(f"--ghost-neutrals applies where the world has bodiless neutral units ({family.name}: not)")
        env_options["ghost_neutrals"] = True
    if "observe_victim_actions" in family.options:  # the paper's first design step; --no-observe-victim-actions: off
        env_options["observe_victim_actions"] = bool(args.observe_victim_actions)
    elif not args.observe_victim_actions:
        _fail(f"--no-observe-victim-actions: the {family.name} scenarios have no such feature to turn off")
    if args.victim_view not in VICTIM_VIEWS:
        _fail(f"--victim-view must be one of {', '.join(VICTIM_VIEWS)}, got {args.victim_view!r}")
    if "victim_view" in family.options:
        env_options["victim_view"] = args.victim_view
    elif args.victim_view != "seen":
        _fail(f"--victim-view {args.victim_view} applies where the world can hide the neutral units ({family.name}: not)")
    try:
        family.check_options(spec, env_options)
    except ValueError as err:
        _fail(f"{scenario}: {err}")
    if args.num_adversaries is None:  # resolved here, once, so the recorded flags name the number that ran
        args.num_adversaries = min(family.default_neutrals, spec.max_neutrals)
    if not 1 <= args.num_adversaries <= spec.max_neutrals:
        _fail(f"--num-adversaries must be 1 to {spec.max_neutrals} on {scenario}, got {args.num_adversaries}")
    if args.contact_penalty < 0.0:
        _fail(f"--contact-penalty must be >= 0, got {args.contact_penalty}")
    if args.terminal_reward < 0.0:
        _fail(f"--terminal-reward must be >= 0, got {args.terminal_reward}")
    attacking = args.role == "attack"
    paths = family.failure_paths
    if args.failure_weights is not None:
        if not args.failure_weights.strip():
            _fail("--failure-weights is empty; leave it out for weight 1 on every failure path, or write name=w,...")
        if not reads_failure_weights(args.reward_model) or not attacking:
            _fail(
                f"--failure-weights is read only by --reward-model {'/'.join(RULE_WEIGHTED_MODELS)} (Rule 4) "
                f"in --role attack; `lstm` is trained on Rule 5 (the outcome only, no immediate reward) "
                f"and `traditional` is -r_victim"
            )
    failure_weights = args.failure_weights or default_failure_weights(paths)
    try:
        parse_failure_weights(failure_weights, paths)
    except ValueError as err:
        _fail(f"--failure-weights: {err}")
    if attacking:
        if args.victim_init is not None:
            _fail("--victim-init applies to --role victim only (to attack a victim, pass it as --victim-path)")
        if args.victim_out is not None:
            _fail("--victim-out applies to --role victim only")
        if args.victim_path is not None:
            _check_readable(args.victim_path, "--victim-path")
    else:
        if args.victim_path is not None:
            _fail("--victim-path applies to --role attack only (to continue training a victim, use --victim-init)")
        if args.victim_init is not None:
            _check_readable(args.victim_init, "--victim-init")
        if args.victim_out is not None:
            _check_writable(args.victim_out, "--victim-out")
    # the party policies the victims can train beside: the library's own (not "absent") and the family's
    usable = tuple(p for p in PARTY_POLICIES if p != "absent") + tuple(family.neutral_behaviours(spec))
    usable += family.bystander_names(spec, env_options)
    if not attacking and args.victim_neutrals not in usable + ("attacker",):
        _fail(f"--victim-neutrals {args.victim_neutrals} does not apply to {scenario}; use {', '.join(usable)} or attacker")
    attacker_path = args.attacker_path
    if args.victim_neutrals == "attacker" and not attacking:
        if attacker_path is None:
            _fail("--victim-neutrals attacker needs --attacker-path (an attacker checkpoint written by --save-model)")
        _check_readable(attacker_path, "--attacker-path")
    elif attacker_path is not None:
        _fail("--attacker-path is read only with --role victim --victim-neutrals attacker (victims retrained against it)")
    attacker_fraction = args.attacker_fraction
    if not 0.0 < attacker_fraction <= 1.0:
        _fail(f"--attacker-fraction must be in (0, 1] (the share of episodes beside the attacker), got {attacker_fraction}")
    if attacker_fraction != 1.0 and (attacking or args.victim_neutrals != "attacker"):
        _fail("--attacker-fraction applies to --role victim --victim-neutrals attacker only (leave it out otherwise)")
    random_share = args.victim_random_share
    if random_share is not None:
        if attacking or args.victim_neutrals != "mixed":
            _fail("--victim-random-share applies to --role victim --victim-neutrals mixed only (leave it out otherwise)")
        if not 0.0 < random_share < 1.0:
            _fail(
                f"--victim-random-share must be in (0, 1) (0 and 1 are --victim-neutrals idle and random), got {random_share}"
            )
        if family.bystander_names(spec, env_options):
            _fail(
                f"--victim-random-share applies where mixed is a coin between random and idle; on {scenario} mixed also "
                f"draws {', '.join(family.bystander_names(spec, env_options))} (leave it out)"
            )
    no_neutral_fraction = args.victim_no_neutral_fraction
    if no_neutral_fraction != 0.0:
        if attacking:
            _fail("--victim-no-neutral-fraction applies to --role victim only (an attack needs its neutral units)")
        if not 0.0 < no_neutral_fraction <= 1.0:
            _fail(f"--victim-no-neutral-fraction must be in [0, 1] (a share of episodes), got {no_neutral_fraction}")
        if "neutral_absent_share" not in family.options:
            _fail(f"--victim-no-neutral-fraction applies to intersection_S only (the {family.name} worlds draw no such coin)")
        try:
            family.check_options(spec, env_options | {"neutral_absent_share": no_neutral_fraction})
        except ValueError as err:
            _fail(f"--victim-no-neutral-fraction: {err}")
    if args.capture_video and Path("videos").exists() and not Path("videos").is_dir():
        _fail("--capture-video writes videos/<run>.gif, but ./videos is a file; move it or run from another directory")
    _check_camp_flags(args, attacking)
    if args.track and importlib.util.find_spec("wandb") is None:
        _fail("--track needs Weights and Biases: pip install wandb (or leave out --track)")
    return Setup(scenario, family.name, family.env_name, paths, failure_weights, env_options, args.victim_view)


def exit_on_signals() -> None:
    """SIGTERM and SIGINT (Ctrl-C) end a script's run with one line on stderr and exit code 128 + the signal's
    number: the handler raises ``SystemExit``, so ``finally`` blocks and the exit handlers run (multiprocessing's
    terminates the driving worker processes, which are daemons) and no output is left half-written (every file is
    written atomically, ``results.json`` last). A second signal during the shutdown kills at once."""

    def stop(signum, frame):
        for s in (signal.SIGTERM, signal.SIGINT):
            signal.signal(s, signal.SIG_DFL)
        name = signal.Signals(signum).name
        print(f"error: stopped by {name} before the run ended; run it again for its results", file=sys.stderr, flush=True)
        raise SystemExit(128 + signum)

    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, stop)


# the memory a run will allocate, checked before it allocates it (an allocator's traceback is no message)
def available_memory() -> int | None:
    """Bytes of memory this machine has free for a run (``MemAvailable`` of /proc/meminfo, else the free pages;
    None where neither is known)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    except (AttributeError, OSError, ValueError):
        return None


def check_memory(nbytes: float, what: str, flag: str, value: Any) -> None:
    """A one-line error where ``nbytes`` (a script's estimate of what ``flag value`` makes it allocate for ``what``)
    exceed the memory free now: ``error: --buffer-size 10000000 needs about 2,861.0 GiB for the replay buffer, this
    machine has 17.7 GiB free; lower --buffer-size``."""
    free = available_memory()
    if free is not None and nbytes > free:
        _fail(
            f"{flag} {value} needs about {nbytes / 2**30:,.1f} GiB for {what}, this machine has "
            f"{free / 2**30:,.1f} GiB free; lower {flag}"
        )


def layout_bytes(layout: dict[str, tuple[tuple[int, ...], Any]]) -> int:
    """The bytes of arrays ``{name: (shape, dtype)}`` (a replay buffer's layout)."""
    return sum(math.prod(shape) * np.dtype(dtype).itemsize for shape, dtype in layout.values())


def world_bytes(probe: Any) -> int:
    """A rough size of one world of ``probe`` (a one-world ``PartyVecEnv``): its engine's arrays, at least 256 KiB
    (the highway-env worlds are Python objects)."""
    arrays = sum(v.nbytes for v in vars(probe.engine).values() if isinstance(v, np.ndarray))
    return max(arrays, 2**18)


def learner_sizes(probe: Any, attacking: bool) -> tuple[int, int, int]:
    """``(agents, obs_dim, actions)`` of the learning party (the neutral units attacking, else the victims) from a
    probe ``PartyVecEnv`` of the neutral party, before the training worlds are built."""
    if attacking:
        return probe.num_agents, probe.neutral_obs_dim, probe.num_neutral_actions
    return probe.engine.num_victims, probe.victim_obs_dim, probe.num_victim_actions


def rnn_params(input_dim: int, hidden_dim: int, num_actions: int) -> int:
    """Parameters of a ``RecurrentAgentNet`` (fc1, GRU, fc2)."""
    h = hidden_dim
    return input_dim * h + h + 6 * h * h + 6 * h + h * num_actions + num_actions


def mlp_params(*sizes: int) -> int:
    """Parameters of a stack of ``nn.Linear`` layers through ``sizes`` (weights and biases)."""
    return sum(a * b + b for a, b in zip(sizes, sizes[1:]))


def qmix_mixer_params(num_agents: int, state_dim: int, embed_dim: int, hypernet_embed: int) -> int:
    """Parameters of ``qmix_neutral.QMixer`` (the hypernetworks of w1, b1, w2 and V)."""
    return (
        mlp_params(state_dim, hypernet_embed, num_agents * embed_dim)
        + mlp_params(state_dim, embed_dim)
        + mlp_params(state_dim, hypernet_embed, embed_dim)
        + mlp_params(state_dim, embed_dim, 1)
    )


def lstm_reward_model_params(obs_dim: int, hidden_dim: int) -> int:
    """Parameters of ``reward_model.LSTMRewardModel`` (encoder, LSTM, head)."""
    h = hidden_dim
    return mlp_params(obs_dim, h) + 4 * (h * h + h * h + 2 * h) + mlp_params(h, 1)


def _check_camp_flags(args: Any, attacking: bool) -> None:
    """``--victim-obs-noise-std`` (finite already) and ``--victim-smoothing-samples``: the CAMP defence's flags."""
    sigma = getattr(args, "victim_obs_noise_std", 0.0)
    samples = getattr(args, "victim_smoothing_samples", DEFAULT_SMOOTHING_SAMPLES)
    if sigma < 0.0:
        _fail(f"--victim-obs-noise-std must be >= 0 (0 = off), got {sigma}")
    if attacking and sigma != 0.0:
        _fail(
            "--victim-obs-noise-std applies to --role victim only (a victim trained with it acts smoothed wherever "
            "it plays: attack it with --victim-path)"
        )
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        _fail(f"--victim-smoothing-samples must be an integer >= 1, got {samples}")
    if samples != DEFAULT_SMOOTHING_SAMPLES and (attacking or sigma == 0.0):
        _fail("--victim-smoothing-samples is read only with --role victim --victim-obs-noise-std > 0 (leave it out)")


def victim_smoothing(args: Any) -> dict | None:
    """The ``smoothing`` key of the victim checkpoint that a run of ``args`` writes (None: CAMP is off)."""
    sigma = getattr(args, "victim_obs_noise_std", 0.0)
    if args.role != "victim" or sigma == 0.0:
        return None
    return {"sigma": float(sigma), "samples": int(args.victim_smoothing_samples), "seed": int(args.seed)}


def observation_noise(sigma: float, seed: int) -> Callable[[np.ndarray], np.ndarray]:
    """``--victim-obs-noise-std``: ``obs -> obs + N(0, sigma^2)`` (same dtype) from a generator of its own, seeded
    from ``seed`` (a stream apart from the script's ``rng``). ``sigma = 0``: ``obs`` itself, nothing drawn."""
    if sigma == 0.0:
        return lambda obs: obs
    rng = np.random.default_rng([seed, OBS_NOISE_STREAM])
    return lambda obs: (obs + sigma * rng.standard_normal(obs.shape)).astype(obs.dtype)


_CHECKPOINT_OF_FLAG = {  # the checkpoint a flag reads, and where one comes from
    "--attacker-path": (
        "an attacker checkpoint",
        "write one with `python qmix_neutral.py --save-model --env-id <map>` (runs/<run>/<exp-name>.cleanrl_model)",
    ),
}
_VICTIM_CHECKPOINT = ("a victim checkpoint", "train one with `python qmix_neutral.py --role victim --env-id <map>`")


def _check_readable(path: str, flag: str) -> None:
    p = Path(path)
    what, how = _CHECKPOINT_OF_FLAG.get(flag, _VICTIM_CHECKPOINT)
    if p.is_dir():
        _fail(f"{flag} {path!r} is a directory; give {what} file inside it")
    if not p.is_file():
        _fail(f"{flag} {path!r} not found (it takes {what}); {how}")


def _check_writable(path: str, flag: str) -> None:
    p = Path(path)
    if p.is_dir():
        _fail(f"{flag} {path!r} is a directory; give a file name, e.g. {os.path.join(path, 'victim.pt')}")
    parent = p.parent if str(p.parent) else Path(".")
    existing = next((q for q in (parent, *parent.parents) if q.exists()), Path("."))
    if not existing.is_dir() or not os.access(existing, os.W_OK):
        _fail(f"{flag} {path!r} cannot be written ({existing} is not a writable directory)")
