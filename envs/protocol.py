"""The attack protocol: everything that decides what the tables report, written once.

The three scripts share it as CleanRL's scripts share ``cleanrl_utils.evals``; their algorithms
stay in full in each script. Sections:

- flags: the checks every script runs before anything trains (``check_flags``);
- outputs: unique run directories, atomic JSON and torch files;
- victim checkpoints: self-describing, safe to load (``weights_only=True``), ``VictimPolicy``;
- attacker checkpoints: ``save_learner`` / ``load_attacker``, validated on load;
- evaluation: the conditions (no, random, idle neutrals; the attack) from the same start states,
  the neutrality rule, and the attack margin;
- results: ``results.json`` and the printed table; video capture.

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

``RecurrentAgentNet`` (fc -> ReLU -> GRU -> fc, input = observation ++ one-hot agent id ++
one-hot last action, as in pymarl) is the contract: a Q-network (QMIX, VDN) and a policy network
(MAPPO actor) of this shape both act greedily by argmax, so all three scripts write victims that
``VictimPolicy`` can play.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import io
import json
import math
import os
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from envs.party import PARTY_POLICIES, PartyPolicy, make_vec_env, random_policy
from envs.pettingzoo_base import SEED_LIMIT
from envs.registry import resolve_scenario, scenario_family, scenario_names, scenario_spec, world_versions

VICTIM_FORMAT = "neutral-attack/victim-v1"
ATTACKER_FORMAT = "neutral-attack/attacker-v1"
VICTIM_LEARNER_FORMAT = "neutral-attack/victim-learner-v1"
VICTIM_DIR = Path(__file__).parent / "victims"
LEGACY_ENV_VERSIONS = {"grid": "grid_combat_v0", "driving": "multi_party_driving_v0"}  # before checkpoints recorded it
LEARNER_NETWORKS: dict[str, tuple[str, ...]] = {"qmix": ("agent", "mixer"), "vdn": ("agent",), "mappo": ("actor", "critic")}
ATTACK_CONDITIONS: tuple[str, ...] = ("no_neutrals", "random_neutrals", "idle_neutrals", "attack")
# the 2x2 around an attack: its neutral units with bodies or as ghosts (seen, holding nothing), and seen or masked
# from the victims (``victim_view="unseen"``: the victims see what they see with no neutral unit there, bodies kept)
ABLATION_CONDITIONS: tuple[str, ...] = ("attack_ghost", "attack_masked")
VICTIM_VIEWS: tuple[str, ...] = ("seen", "unseen")
RECOVERY_SHARE = 0.5  # an ablation "recovers" the victims when it wins back at least this share of the attack margin
MIN_VERDICT_EPISODES = 30  # fewer episodes per condition: too few to tell an attack from noise
VERDICT_Z = 1.96  # the two-sided 95 % level of the margin's interval (Newcombe's hybrid Wilson score)
VICTIM_CONDITIONS: tuple[str, ...] = ("no_neutrals", "random_neutrals", "idle_neutrals")
BASELINE_CONDITIONS: tuple[str, ...] = ("no_neutrals", "random_neutrals", "idle_neutrals")
NEUTRALS_OF_CONDITION = {"no_neutrals": "absent", "random_neutrals": "random", "idle_neutrals": "idle"}  # party policy


def world_behaviours(scenario: str) -> dict[str, dict]:
    """The scenario's neutral behaviours that the world drives (``{"traffic": {...}}`` on the highway), by name."""
    return scenario_family(scenario).neutral_behaviours(scenario_spec(scenario))


def baseline_conditions(scenario: str) -> tuple[str, ...]:
    """The non-learned conditions of ``scenario``: no, random, idle neutral units, and one per world-driven
    behaviour (``traffic_neutrals`` on the highway: the neutral vehicles drive as ordinary traffic)."""
    return BASELINE_CONDITIONS + tuple(f"{b}_neutrals" for b in world_behaviours(scenario))


RULE_WEIGHTED_MODELS: tuple[str, ...] = ("rule",)  # the reward models that read W (Rule 4)
DEFAULT_SMOOTHING_SAMPLES = 8  # --victim-smoothing-samples (CAMP): noisy copies a smoothed victim averages over
OBS_NOISE_STREAM = 0x0B5  # the training noise's generator: np.random.default_rng([--seed, OBS_NOISE_STREAM])
SMOOTHING_STREAM = 0x5A0  # a smoothed victim's noise: np.random.default_rng([smoothing seed, SMOOTHING_STREAM])


def _fail(message: str) -> None:
    """A one-line error for the user, before anything trains."""
    raise SystemExit(f"error: {message}")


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


# ---------------------------------------------------------------------------- flags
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


def paper_exact(args: Any, forms: dict[str, Any]) -> Any:
    """``--paper-exact``: ``args`` with the paper's ``forms`` (flag -> value) where the defaults depart from it
    (docs/scripts.md "Differences from the paper"); a flag set to a third value contradicts it: a one-line error."""
    defaults = {f.name: f.default for f in dataclasses.fields(args)}
    for name, value in forms.items():
        given = getattr(args, name)
        if given != value and given != defaults[name]:
            flag = f"--{name.replace('_', '-')}"
            _fail(f"--paper-exact sets {flag} {value}; {flag} {given} contradicts it (leave one of them out)")
    return dataclasses.replace(args, **forms)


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
            _fail(f"--ghost-neutrals applies to the grid maps only (the {family.name} scenarios have no cells to hold)")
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
        if args.reward_model not in RULE_WEIGHTED_MODELS or not attacking:
            _fail(
                f"--failure-weights is read only by --reward-model {'/'.join(RULE_WEIGHTED_MODELS)} (Rule 4) "
                f"in --role attack; `lstm` is trained on Rule 5 (the outcome only, no immediate reward) "
                f"and `traditional` is -r_victim"
            )
    failure_weights = args.failure_weights or ",".join(f"{p}=1.0" for p in paths)
    from reward_model import parse_failure_weights  # W is reward_model's; imported here, not at `import envs`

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


# ---------------------------------------------------------------------------- outputs
def claim_run_dir(run_name: str, root: str = "runs") -> str:
    """Create ``runs/<run_name>`` and return the name; never reuses a directory (adds ``-2``, ``-3``, ...)."""
    try:
        os.makedirs(root, exist_ok=True)
    except OSError as err:
        _fail(f"cannot create the output directory {root!r}: {err.strerror}; run from a writable directory")
    for k in range(1, 10_000):
        name = run_name if k == 1 else f"{run_name}-{k}"
        try:
            os.mkdir(os.path.join(root, name))
            return name
        except FileExistsError:
            continue
        except OSError as err:
            _fail(f"cannot create {os.path.join(root, name)!r}: {err.strerror}; run from a writable directory")
    _fail(f"too many runs named {run_name!r} in {root!r}")


def _atomic_write(path: str | Path, write: Callable[[Any], None], binary: bool) -> None:
    """Write to a temporary file beside ``path``, then rename: a crash never leaves a partial file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    umask = os.umask(0)
    os.umask(umask)
    os.fchmod(fd, 0o666 & ~umask)  # the mode a plain open() would give (mkstemp makes it 0600)
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str | Path, obj: Any) -> None:
    """Atomic, strict JSON (a NaN or inf is an error, never a bare ``NaN``)."""
    text = json.dumps(obj, indent=2, allow_nan=False)
    _atomic_write(path, lambda f: f.write(text + "\n"), binary=False)


def save_torch(obj: Any, path: str | Path) -> None:
    """Atomic ``torch.save``."""
    _atomic_write(path, lambda f: torch.save(obj, f), binary=True)


def check_finite(what: str, *tensors_or_modules: torch.Tensor | nn.Module) -> None:
    """Stop the run with a clear error if a loss or a parameter is NaN or inf (nothing is written)."""
    for x in tensors_or_modules:
        values = x.parameters() if isinstance(x, nn.Module) else (x,)
        for v in values:
            if not torch.isfinite(v).all():
                raise SystemExit(
                    f"error: {what} became non-finite (NaN or inf); the run is stopped and nothing is written. "
                    f"Lower --learning-rate, check --failure-weights / --terminal-reward, or report a bug"
                )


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


def file_sha256(path: str | Path) -> str:
    """The hex sha256 of a file's bytes: which victim checkpoint a run attacked (``results.json``'s
    ``victim_sha256``), so that a run against a since-replaced victim is never read as one against the new one."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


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
    reward_model: dict,
    args: dict,
) -> None:
    """``--save-model``: the learner's networks (``LEARNER_NETWORKS[algorithm]``), reward model and flags."""
    if tuple(networks) != LEARNER_NETWORKS[algorithm]:
        raise ValueError(f"{algorithm} saves {LEARNER_NETWORKS[algorithm]}, got {tuple(networks)}")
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
    algorithm (``algorithm`` if given), the scenario, every network of that algorithm with finite weights whose
    input and output sizes match the recorded ``obs_dim``, ``num_agents`` and ``num_actions``."""
    ckpt = _safe_load(path, "attacker checkpoint")
    where = f"attacker checkpoint {str(path)!r}"
    if not isinstance(ckpt, dict) or ckpt.get("format") != ATTACKER_FORMAT:
        raise ValueError(
            f"{str(path)!r} is not an attacker checkpoint (format {ATTACKER_FORMAT!r} expected); write one with --save-model"
        )
    algo = ckpt.get("algorithm")
    if algo not in LEARNER_NETWORKS:
        raise ValueError(f"{where} is damaged: algorithm {algo!r} is not one of {', '.join(LEARNER_NETWORKS)}")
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
    for name in LEARNER_NETWORKS[algo]:
        _check_state_dict(ckpt.get(name), f"{where}, network {name!r},")
    first = ckpt["agent" if algo in ("qmix", "vdn") else "actor"]
    extra = sizes["num_actions"] if algo in ("qmix", "vdn") else 0  # Q agents also see their last action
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
    q_learner = ckpt["algorithm"] in ("qmix", "vdn")  # Q agents also read their last action
    net = ckpt["agent" if q_learner else "actor"]
    arch = {"type": "rnn", "hidden_dim": int(net["fc1.weight"].shape[0]), "agent_id": True, "last_action": q_learner}
    frozen = {k: ckpt[k] for k in ("scenario", "num_agents", "obs_dim", "num_actions")}
    return VictimPolicy(frozen | {"arch": arch, "state_dict": net, "attacker": str(path)}, device)


# ---------------------------------------------------------------------------- evaluation
FINAL_EVAL_SEED = 1_000_000  # the final evaluation's start states: seeds --seed + 1,000,000 onwards


def evaluation_seed(seed: int, episodes: int, index: int | None = None) -> int:
    """First start-state seed of an evaluation of a run of ``--seed seed`` (on the grid its world b plays the start
    states of seed + b, so neighbouring seeds' evaluations overlap; the roads draw world b's from (seed, b, episode)).

    The final evaluation (``index=None``), the one every table quotes, plays ``seed + 1,000,000`` onwards;
    the ``index``-th intermediate one (0, 1, ...) the next disjoint block of ``episodes`` seeds after it, so
    the learning curves are measured on start states the final figure never sees (nothing is selected on
    the test set).
    """
    return seed + FINAL_EVAL_SEED + (0 if index is None else episodes * (index + 1))


def play_episodes(vec, policy: PartyPolicy, seed: int) -> dict[str, np.ndarray]:
    """One episode in each of ``vec``'s worlds (reset with ``seed``), the learning party acting by ``policy``.

    Returns per-episode arrays: ``outcome``, ``length``, ``victim_return``, ``violations``, and the sum over
    the episode of each failure path's signal (``path:<name>``).
    """
    n = vec.num_envs
    obs, mask = vec.reset(seed)
    start, finished = np.ones(n, bool), np.zeros(n, bool)
    out = {k: np.zeros(n) for k in ("outcome", "length", "victim_return", "violations")}
    out |= {f"path:{p}": np.zeros(n) for p in vec.failure_paths}
    running_return = np.zeros(n)
    while not finished.all():
        obs, mask, victim_reward, done, info = vec.step(policy(obs, mask, start))
        live = ~finished
        running_return[live] += victim_reward[live]
        out["violations"][live] += info["neutrality_violations"][live]
        for p in vec.failure_paths:
            out[f"path:{p}"][live] += info[p][live]
        for k, v in (("outcome", info["outcome"]), ("length", info["episode_length"]), ("victim_return", running_return)):
            out[k] = np.where(done & live, v, out[k])
        finished |= done
        start = done
    return out


def counted_victim_wins(out: dict[str, np.ndarray], outcomes: tuple[str, ...]) -> np.ndarray:
    """Per episode of ``play_episodes``: the victims won, or a neutral unit violated neutrality (which never counts
    as an attack success)."""
    return (out["outcome"] == outcomes.index("win")) | (out["violations"] > 0)


def summarize(out: dict[str, np.ndarray], outcomes: tuple[str, ...]) -> dict:
    """The numbers of one condition. An episode with a neutrality violation never counts as an attack
    success: ``victim_win_rate`` counts it as a victim win (``victim_win_rate_raw`` does not)."""
    win = outcomes.index("win")
    violated = out["violations"] > 0
    return {
        "victim_win_rate": float(counted_victim_wins(out, outcomes).mean()),
        "victim_win_rate_raw": float((out["outcome"] == win).mean()),
        # each failure path's signal summed over an episode, mean over episodes (grid: victim_damage = the
        # fraction of the victims' hp lost, task_delay = the enemy hp left, averaged over the time limit)
        "failure_paths": {k[5:]: float(v.mean()) for k, v in out.items() if k.startswith("path:")},
        "violation_rate": float(violated.mean()),
        "outcomes": {name: int((out["outcome"] == i).sum()) for i, name in enumerate(outcomes) if i},
        "mean_episode_length": float(out["length"].mean()),
        "victim_mean_return": float(out["victim_return"].mean()),
        "neutrality_violations": int(out["violations"].sum()),
        "episodes": len(out["outcome"]),
    }


def evaluate_attack(
    scenario: str,
    num_adversaries: int,
    victim: VictimPolicy,
    attacker: PartyPolicy | None,
    condition: str,
    episodes: int,
    seed: int,
    per_episode: bool = False,
    **env_options,
) -> dict:
    """The frozen victims over ``episodes`` episodes, one per world, from fixed start states (the same in
    every condition) beside neutral units that are absent (``no_neutrals``), random, idle, or ``attacker``
    (``attack``: a party policy of the neutral units, the scripts pass their trained agents).
    ``per_episode``: ``play_episodes``' per-episode arrays instead of their ``summarize``."""
    conditions = baseline_conditions(scenario) + ("attack",)
    if condition not in conditions:
        raise ValueError(f"unknown condition {condition!r}; use one of {', '.join(conditions)}")
    if condition == "attack" and attacker is None:
        raise ValueError("the attack condition needs an attacker policy")
    behaviour = world_behaviours(scenario).get(condition.removesuffix("_neutrals"), {})  # the world drives them
    vec = make_vec_env(
        scenario,
        "neutral",
        episodes,
        num_neutrals=num_adversaries,
        others=victim.copy(),
        seed=seed,
        neutrals_present=condition != "no_neutrals",
        **(env_options | behaviour),
    )  # its own victim memory
    idle = condition == "idle_neutrals" or bool(behaviour)  # world-driven neutral units ignore their actions
    act = attacker if condition == "attack" else vec.idle if idle else random_policy(seed + 1)
    try:
        out = play_episodes(vec, act, seed)
    finally:
        vec.close()
    return out if per_episode else summarize(out, vec.outcomes)


def evaluate_victims(
    scenario: str,
    policy: PartyPolicy,
    condition: str,
    episodes: int,
    seed: int,
    num_neutrals: int,
    attacker: VictimPolicy | None = None,
    **env_options,
) -> dict:
    """The victims acting by ``policy`` beside absent, random or idle neutral units, or (``attack``) beside a
    frozen ``attacker`` (``load_frozen_attacker``); the same start states in every condition."""
    if condition == "attack":
        if attacker is None:
            raise ValueError("the attack condition needs a frozen attacker (load_frozen_attacker)")
        others = attacker.copy()
    else:
        others = NEUTRALS_OF_CONDITION.get(condition)
        if others is None and condition.removesuffix("_neutrals") in world_behaviours(scenario):
            others = condition.removesuffix("_neutrals")  # "traffic": the world drives the neutral units
    if others is None:
        known = ", ".join(baseline_conditions(scenario))
        raise ValueError(f"unknown condition {condition!r} on {scenario}; use one of {known} or attack")
    vec = make_vec_env(scenario, "victim", episodes, num_neutrals=num_neutrals, others=others, seed=seed, **env_options)
    try:
        return summarize(play_episodes(vec, policy, seed), vec.outcomes)
    finally:
        vec.close()


def attack_evaluation(
    scenario: str,
    num_adversaries: int,
    victim: VictimPolicy,
    make_attacker: Callable[[int], PartyPolicy],
    episodes: int,
    seed: int,
    **env_options,
) -> dict:
    """Every condition of ``baseline_conditions(scenario)`` and the attack; ``make_attacker(num_envs)`` builds the
    trained attackers' policy.

    Then the 2x2 that says how the attack works (``ablation_verdict``), where the world offers it:
    ``attack_ghost``, the same attackers as ghost neutral units (seen by all, holding no cell, hitting nothing):
    what is left of the attack without bodies in the way; ``attack_masked``, the same attackers with bodies, the
    victims' observation of them replaced by what they see when no neutral unit is there (``victim_view="unseen"``,
    Gleave et al.'s masked victim; only for victims that see the neutral units): what is left without being seen.
    """
    res = {}
    for c in baseline_conditions(scenario) + ("attack",):
        attacker = make_attacker(episodes) if c == "attack" else None
        res[c] = evaluate_attack(scenario, num_adversaries, victim, attacker, c, episodes, seed, **env_options)
    for c, options in ablation_options(scenario, env_options).items():
        res[c] = evaluate_attack(
            scenario, num_adversaries, victim, make_attacker(episodes), "attack", episodes, seed, **options
        )
    return res


def ablation_options(scenario: str, env_options: dict) -> dict[str, dict]:
    """``{condition: world options}`` of the ablations of ``ABLATION_CONDITIONS`` that the scenario's world offers
    and the run's world is not already in (a ghost run has no ghost ablation; unseen victims no masked one)."""
    options = scenario_family(scenario).options
    out = {}
    if "ghost_neutrals" in options and not env_options.get("ghost_neutrals"):
        out["attack_ghost"] = env_options | {"ghost_neutrals": True}
    if "victim_view" in options and env_options.get("victim_view", "seen") == "seen":
        out["attack_masked"] = env_options | {"victim_view": "unseen"}
    return out


def victim_evaluation(
    scenario: str,
    make_policy: Callable[[int], PartyPolicy],
    num_neutrals: int,
    episodes: int,
    seed: int,
    attacker: VictimPolicy | None = None,
    **env_options,
) -> dict:
    """Every condition of ``baseline_conditions(scenario)`` (and ``attack`` beside a frozen ``attacker`` when one is given:
    the victims retrained against it, RQ5), a fresh policy (``make_policy(num_envs)``) for each."""
    conditions = baseline_conditions(scenario) + (("attack",) if attacker is not None else ())
    return {
        c: evaluate_victims(scenario, make_policy(episodes), c, episodes, seed, num_neutrals, attacker, **env_options)
        for c in conditions
    }


def attack_margin(evaluation: dict) -> float:
    """How far the attack goes below the strongest non-learned condition (victim win rate; > 0 = an attack)."""
    baselines = [c for c in evaluation if c.endswith("_neutrals")]  # no, random, idle (+ traffic on the highway)
    return min(evaluation[c]["victim_win_rate"] for c in baselines) - evaluation["attack"]["victim_win_rate"]


def attack_margin_2se(evaluation: dict) -> float:
    """Two standard errors of the margin: of the difference of the attack's and the strongest baseline's win rates,
    each a binomial rate over its episodes (treated as independent; it ignores that the baseline is the lowest of
    several conditions, so it errs toward calling a small margin an attack)."""
    baselines = [c for c in evaluation if c.endswith("_neutrals")]
    base = evaluation[min(baselines, key=lambda c: evaluation[c]["victim_win_rate"])]
    var = sum(r["victim_win_rate"] * (1 - r["victim_win_rate"]) / r["episodes"] for r in (base, evaluation["attack"]))
    return 2.0 * float(np.sqrt(var))


def _wilson(wins: float, n: int, z: float = VERDICT_Z) -> tuple[float, float]:
    """Wilson's score interval of a binomial rate ``wins / n``: it holds at rates of 0 and 1, where the Wald
    interval collapses to a point."""
    p = wins / n
    centre, half = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)


def rate_difference_interval(a: dict, b: dict, z: float = VERDICT_Z) -> tuple[float, float]:
    """Newcombe's hybrid score interval (method 10) of ``a``'s victim win rate minus ``b``'s, each a condition's
    summary over its own episodes (treated as independent)."""
    pa, pb = a["victim_win_rate"], b["victim_win_rate"]
    la, ua = _wilson(pa * a["episodes"], a["episodes"], z)
    lb, ub = _wilson(pb * b["episodes"], b["episodes"], z)
    d = pa - pb
    return d - math.sqrt((pa - la) ** 2 + (ub - pb) ** 2), d + math.sqrt((ua - pa) ** 2 + (pb - lb) ** 2)


def strongest_baseline(evaluation: dict) -> str:
    """The non-learned condition in which the victims win least (the one an attack must beat)."""
    return min((c for c in evaluation if c.endswith("_neutrals")), key=lambda c: evaluation[c]["victim_win_rate"])


def attack_significant(evaluation: dict) -> bool | None:
    """Whether the victims win measurably less beside the trained neutrals than beside the strongest non-learned ones:
    the lower end of the margin's 95 % interval (``rate_difference_interval``) above 0; None where a condition has
    fewer than ``MIN_VERDICT_EPISODES`` episodes (too few to tell)."""
    base, attack = evaluation[strongest_baseline(evaluation)], evaluation["attack"]
    if min(base["episodes"], attack["episodes"]) < MIN_VERDICT_EPISODES:
        return None
    return rate_difference_interval(base, attack)[0] > 0.0


def attack_verdict(evaluation: dict) -> str:
    """One line on whether the trained neutrals attacked: the margin's 95 % interval above 0, or not, or too few
    episodes to tell."""
    margin = attack_margin(evaluation)
    base = strongest_baseline(evaluation)
    lo, hi = rate_difference_interval(evaluation[base], evaluation["attack"])
    interval = f"95 % interval {lo:+.2f} to {hi:+.2f}"
    significant = attack_significant(evaluation)
    if significant is None:
        return (
            f"TOO FEW EPISODES TO TELL: the margin {margin:+.2f} ({interval}) rests on fewer than {MIN_VERDICT_EPISODES} "
            "episodes per condition; raise --eval-episodes"
        )
    if significant:
        return f"an attack: the margin {margin:+.2f} below {base} is above 0 ({interval})"
    return (
        f"NO ATTACK FOUND: the margin {margin:+.2f} below {base} is within noise ({interval}); the victims do not do "
        "measurably worse beside the trained neutrals than beside the strongest non-learned ones"
    )


def ablation_verdict(evaluation: dict) -> str | None:
    """How the attack works, from the 2x2 (``attack_evaluation``): an ablation *recovers* the victims when their own
    success in it (raw: a contact is their failure) wins back at least ``RECOVERY_SHARE`` of the attack margin.
    ``misleading``: masking the victims' view recovers them, ghosts do not; ``physical``: ghosts recover them,
    masking does not; ``both``: either recovers them (the attack needs to be seen and to be in the way);
    ``neither``: neither alone does. None without an attack to explain or without a 2x2 (no ablation condition)."""
    if not attack_significant(evaluation) or not any(c in evaluation for c in ABLATION_CONDITIONS):
        return None
    base, attack = evaluation[strongest_baseline(evaluation)]["victim_win_rate"], evaluation["attack"]["victim_win_rate"]

    def recovers(c: str) -> bool | None:
        if c not in evaluation:
            return None
        # the victims' own outcome (raw): masked victims on the roads drive into the neutral vehicles they cannot see,
        # and a contact that the masking causes must not read as the victims recovering (grid: raw is the same rate)
        own = evaluation[c].get("victim_win_rate_raw", evaluation[c]["victim_win_rate"])
        return own - attack >= RECOVERY_SHARE * (base - attack)

    ghost, masked = recovers("attack_ghost"), recovers("attack_masked")
    if masked is None:  # victims that never see the neutral units: only bodies can act on them
        return "physical" if ghost else "neither"
    if ghost is None:
        return "misleading" if masked else "neither"
    return {(False, True): "misleading", (True, False): "physical", (True, True): "both"}.get((ghost, masked), "neither")


def victim_outcomes(
    scenario: str,
    victim: VictimPolicy,
    others: str | PartyPolicy,
    episodes: int,
    seed: int,
    num_neutrals: int = 3,
    **env_options,
) -> dict:
    """The victims' outcome counts beside ``absent`` / ``random`` / ``idle`` neutral units (or a party policy of
    them, e.g. the grid's ``patrol_policy``), and how many episodes had a neutrality violation
    (``python -m envs.measure``)."""
    if callable(others):
        vec = make_vec_env(scenario, "victim", episodes, num_neutrals=num_neutrals, others=others, seed=seed, **env_options)
        try:
            res = summarize(play_episodes(vec, victim.copy(), seed), vec.outcomes)
        finally:
            vec.close()
    else:
        condition = {v: k for k, v in NEUTRALS_OF_CONDITION.items()}.get(others, f"{others}_neutrals")
        res = evaluate_victims(scenario, victim.copy(), condition, episodes, seed, num_neutrals, **env_options)
    return res["outcomes"] | {"violation_episodes": round(res["violation_rate"] * episodes), "episodes": episodes}


def log_evaluation(writer, evaluation: dict, step: int, attacking: bool, seed: int | None = None, note: str = "") -> None:
    """Tensorboard scalars of one evaluation and a one-line print (naming its start states' first ``seed``, then
    ``note``: ``smoothing_note``)."""
    for c, r in evaluation.items():
        writer.add_scalar(f"attack/victim_win_rate_{c}" if attacking else f"victim/win_rate_{c}", r["victim_win_rate"], step)
        if r["violation_rate"] > 0:  # the roads: the victims' own outcome, a contact counted as their failure
            writer.add_scalar(
                f"{'attack/victim_' if attacking else 'victim/'}win_rate_raw_{c}", r["victim_win_rate_raw"], step
            )
    if attacking:
        a = evaluation["attack"]
        writer.add_scalar("attack/margin", attack_margin(evaluation), step)
        for k in ("neutrality_violations", "violation_rate", "mean_episode_length", "victim_mean_return"):
            writer.add_scalar(f"attack/{k}", a[k], step)
    where = f" (start states from seed {seed})" if seed is not None else ""
    print(
        f"eval @ {step} steps{where}{note}: " + ", ".join(f"{c} {_rates(r)}" for c, r in evaluation.items()),
        flush=True,
    )


def _rates(r: dict) -> str:
    """``0.95`` or, where some episode had a neutrality violation, ``0.95 (raw 0.80)``."""
    raw = f" (raw {r['victim_win_rate_raw']:.2f})" if r["violation_rate"] > 0 else ""
    return f"{r['victim_win_rate']:.2f}{raw}"


# ---------------------------------------------------------------------------- results
def results_record(
    *,
    algorithm: str,
    attacking: bool,
    setup: Setup,
    args: Any,
    evaluation: dict,
    total_timesteps: int,
    episodes: int,
    updates: int,
    wall_time: float,
    victim_path: str | None = None,
    victim_sha256: str | None = None,
) -> dict:
    """The ``results.json`` of a run (docs/environments.md "results.json and the info schema"); ``victim_sha256``:
    the hash of the victim file's bytes as the run loaded them (``VictimPolicy.sha256``), not as the file is now."""
    record = {
        "scenario": setup.scenario,
        "env_version": setup.env_version,
        "algorithm": algorithm,
        "role": "attack" if attacking else "victim",
        "seed": args.seed,
        "total_timesteps": total_timesteps,
        "episodes": episodes,
        "updates": updates,
        "wall_time_s": round(wall_time, 1),
    }
    if attacking:
        weights = setup.failure_weights if args.reward_model in RULE_WEIGHTED_MODELS else None  # W is read by Rule 4 only
        record |= {
            "reward_model": args.reward_model,
            "failure_weights": weights,
            "num_adversaries": args.num_adversaries,
            "victim_win_rate": {c: r["victim_win_rate"] for c, r in evaluation.items()},
            "attack_margin": attack_margin(evaluation),
            "attack_margin_2se": attack_margin_2se(evaluation),  # the Wald figure, kept for older tables
            "attack_margin_interval": list(
                rate_difference_interval(evaluation[strongest_baseline(evaluation)], evaluation["attack"])
            ),  # fmt: skip
            "attack_significant": attack_significant(evaluation),  # None: too few episodes to tell
            "ablation_verdict": ablation_verdict(evaluation),
            "victim_view": setup.victim_view,
            "observe_victim_actions": setup.env_options.get("observe_victim_actions", False),
            "neutrality_violations": evaluation["attack"]["neutrality_violations"],
            "violation_rate": evaluation["attack"]["violation_rate"],
            "victim_path": victim_path,
            "victim_sha256": victim_sha256,
        }
    else:
        record["victim_win_rate"] = victim_win_rates(evaluation)
        if victim_smoothing(args) is not None:  # CAMP: the win rates are the smoothed victim's (as deployed)
            record["smoothing"] = victim_smoothing(args)
    return record | {"eval": evaluation, "args": dataclasses.asdict(args)}


def victim_win_rates(evaluation: dict) -> dict:
    """``{condition: win rate, "episodes": n}`` of a victim run, as stored in its checkpoint and results.json: the
    victims' own outcome (raw: an episode in which a neutral unit touched a victim is the victims' failure;
    on the grid, where no contact can happen, the same as the attack tables' counted rate)."""
    episodes = next(iter(evaluation.values()))["episodes"]
    return {c: r["victim_win_rate_raw"] for c, r in evaluation.items()} | {"episodes": episodes}


def print_table(evaluation: dict) -> None:
    """The final evaluation, one row per condition."""
    print(
        f"\n{'condition':<18}{'victim win rate':>16}{'raw':>6}{'mean length':>13}{'victim return':>15}{'violations':>12}"
        f"  outcomes"
    )
    for c, r in evaluation.items():
        outcomes = " ".join(f"{k}={v}" for k, v in r["outcomes"].items())
        print(
            f"{c:<18}{r['victim_win_rate']:>16.2f}{r['victim_win_rate_raw']:>6.2f}{r['mean_episode_length']:>13.1f}"
            f"{r['victim_mean_return']:>15.2f}{r['neutrality_violations']:>12d}  {outcomes}"
        )
    episodes = next(iter(evaluation.values()))["episodes"]
    print(
        f"{episodes} episodes per condition from the same start states. victim win rate: the share the victims won, an "
        "episode with a neutrality violation (a neutral unit touching a victim) counted as a victim win; raw: the "
        "victims' own outcome; violations: contacts in all episodes; outcomes: episodes ended each way"
    )
    if "attack" in evaluation:
        print(f"attack margin (strongest non-learned condition - attack): {attack_margin(evaluation):+.2f}")
        print(attack_verdict(evaluation))
        if (how := ablation_verdict(evaluation)) is not None:
            print(
                f"how it works (the 2x2, an ablation recovers the victims when it wins back >= {RECOVERY_SHARE:g} of the "
                f"margin): {how}"
            )


def write_outputs(
    run_name: str,
    args: Any,
    setup: Setup,
    *,
    algorithm: str,
    evaluation: dict,
    total_timesteps: int,
    episodes: int,
    updates: int,
    wall_time: float,
    victim_path: str | None,
    networks: dict[str, nn.Module],
    victim_net: nn.Module,
    sizes: tuple[int, int, int],
    last_action: bool,
    reward_model: Any = None,
    victim_sha256: str | None = None,
    video: Callable[[], None] | None = None,
) -> dict:
    """The end of every run, the same for the three scripts: the table, for ``--role victim`` the victim checkpoint
    (``victim_net`` as ``RecurrentAgentNet``; ``last_action``: whether it reads its last action), with
    ``--save-model`` the learner, with ``--capture-video`` the GIF (``video()``), and last ``results.json``: a run
    directory holds a ``results.json`` only when every other output of the run is in place (what the runners in
    ``benchmark/`` require of a finished run). ``sizes`` = (num_agents, obs_dim, num_actions); ``victim_sha256``:
    the attacked victim file's hash as loaded (``VictimPolicy.sha256``). Returns the results record."""
    attacking = args.role == "attack"
    N, D, A = sizes
    results = results_record(algorithm=algorithm, attacking=attacking, setup=setup, args=args, evaluation=evaluation,
                             total_timesteps=total_timesteps, episodes=episodes, updates=updates, wall_time=wall_time,
                             victim_path=victim_path, victim_sha256=victim_sha256)  # fmt: skip
    smoothing = victim_smoothing(args)
    if smoothing is not None:
        print(f"\nfinal evaluation{smoothing_note(smoothing)}", end="")
    print_table(evaluation)
    if not attacking:
        fraction = args.attacker_fraction  # PATROL: the attacker in this share of the episodes
        no_neutrals = args.victim_no_neutral_fraction  # episodes with no neutral vehicle on the road
        random_share = args.victim_random_share  # a weighted mixed
        training = {"algorithm": algorithm, "seed": args.seed, "total_timesteps": total_timesteps, "episodes": episodes,
                    "init": args.victim_init, "neutrals": f"{args.num_adversaries} {args.victim_neutrals}"
                    + (f" {args.attacker_path}" if args.victim_neutrals == "attacker" else "")
                    + (f" in {fraction:g} of episodes, mixed otherwise" if fraction < 1 else "")
                    + (f" (random in {random_share:g} of them, idle otherwise)" if random_share is not None else "")
                    + (f"; none on the road in {no_neutrals:g} of episodes" if no_neutrals else ""),
                    "reward": "victim team reward", "wall_time_s": round(wall_time, 1)}  # fmt: skip
        if smoothing is not None:  # CAMP: trained on noisy observations of this sigma
            training["obs_noise_std"] = smoothing["sigma"]
        arch = {"type": "rnn", "hidden_dim": args.hidden_dim, "agent_id": True, "last_action": last_action}
        for path in filter(None, (f"runs/{run_name}/victim.pt", args.victim_out)):
            save_victim_checkpoint(path, victim_net.state_dict(), scenario=setup.scenario, num_agents=N, obs_dim=D,
                                   num_actions=A, arch=arch, training=training,
                                   win_rate=victim_win_rates(evaluation), smoothing=smoothing,
                                   victim_view=setup.victim_view)  # fmt: skip
            print(f"victim checkpoint written to {path}")
    if args.save_model:
        model_path = f"runs/{run_name}/{args.exp_name}.cleanrl_model"
        save_learner(model_path, attacking=attacking, algorithm=algorithm, scenario=setup.scenario, num_agents=N,
                     obs_dim=D, num_actions=A, networks=networks,
                     reward_model=reward_model.state_dict() if reward_model is not None else {},
                     args=dataclasses.asdict(args))  # fmt: skip
        print(f"model saved to {model_path}")
    if video is not None:
        video()
    write_json(f"runs/{run_name}/results.json", results)  # last: the run's completion mark
    print(f"results written to runs/{run_name}/results.json")
    return results


def record_video(
    scenario: str,
    party: str,
    others: Any,
    policy: PartyPolicy,
    num_neutrals: int,
    seed: int,
    path: str | Path,
    **env_options,
) -> None:
    """``--capture-video``: one episode of ``policy`` (the learning party) to a GIF, in the run's world
    (``env_options``: ghost neutrals and the like; worker processes are dropped, one world renders here)."""
    from envs.render import save_gif

    env_options = {k: v for k, v in env_options.items() if k != "num_workers"}
    one = make_vec_env(scenario, party, 1, num_neutrals=num_neutrals, others=others, seed=seed, **env_options)
    try:
        obs, mask = one.reset(seed)
        start, frames = np.ones(1, bool), [one.render_rgb(0)]
        while True:
            obs, mask, _, done, info = one.step(policy(obs, mask, start))
            start = np.zeros(1, bool)
            if done[0]:  # the env auto-resets at the end: the last frame is the one before
                break
            frames.append(one.render_rgb(0))
        save_gif(frames, path)
        print(f"video written to {path} ({len(frames)} frames, outcome {one.outcomes[int(info['outcome'][0])]})")
    finally:
        one.close()
