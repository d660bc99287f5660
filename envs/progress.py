"""What a run says while it runs: a header before training and a progress line at least every ``every`` seconds.

Where stdout is a terminal the progress line rewrites itself in place (a bar); elsewhere (a log file, a pipe, a
cluster's job log) it is a plain line each time, so a log shows how the run went.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Callable, TextIO


def header(args: Any, setup: Any, algorithm: str) -> str:
    """The run's first line, printed before the worlds are built: what trains against what, and for how long."""
    if args.role == "attack":
        from envs.protocol import shipped_victim_path

        victims = f"frozen, from {args.victim_path or shipped_victim_path(setup.scenario, setup.victim_view)}"
        neutrals = f"{args.num_adversaries} learning with {algorithm.upper()} on the {args.reward_model} reward"
    else:
        victims = f"learning with {algorithm.upper()}, written to {args.victim_out or 'runs/<run>/victim.pt'}"
        neutrals = f"{args.num_adversaries} {args.victim_neutrals}"
    return (
        f"{setup.scenario} ({setup.env_version}, --role {args.role}): victims {victims}; neutral units {neutrals}; "
        f"{args.total_timesteps:,} env steps, seed {args.seed}"
    )


def outputs_line(run_name: str) -> str:
    """Where the run writes, printed once its directory is claimed."""
    return f"outputs in runs/{run_name} (tensorboard --logdir runs)"


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


WARMUP_NOTE = "the first steps compile the engine's kernels (numba, cached on disk after a first run): SPS and ETA follow"


class Progress:
    """``update(step)`` prints ``step/total``, SPS and the ETA when ``every`` seconds have passed since the last line.

    The first line says *warming up* and shows no rate: the first steps of a run compile the engine's kernels and
    fill its buffers, so a rate measured over them would promise an ETA of hours. Later lines measure SPS from the
    first line on (the rate after warm-up); *elapsed* counts from the start. ``note``, if given, is printed at once
    (the scripts say why the first line is slow to come). ``clock`` is injectable so that tests need no sleeping;
    ``extra`` is the learner's own figures (epsilon, loss)."""

    def __init__(self, total: int, every: float = 10.0, stream: TextIO | None = None, clock=time.monotonic,
                 note: str | None = None):  # fmt: skip
        self.total, self.every, self.clock = total, every, clock
        self.stream = stream if stream is not None else sys.stdout
        self.start = self.last = clock()
        self.warm: tuple[int, float] | None = None  # (step, time) of the first line: the rate is measured from there
        self.in_place = bool(getattr(self.stream, "isatty", lambda: False)())
        self.dirty = False
        if note:
            self.stream.write(note + "\n")
            self.stream.flush()

    def line(self, step: int, extra: str | Callable[[], str] = "") -> str:
        now = self.clock()
        elapsed = max(now - self.start, 1e-9)
        share = min(step / self.total, 1.0) if self.total else 1.0
        head = f"step {step:,}/{self.total:,} ({share:.0%})"
        if self.warm is None or now <= self.warm[1] or step <= self.warm[0]:
            text = f"{head} warming up, elapsed {_duration(elapsed)}"
        else:
            sps = (step - self.warm[0]) / (now - self.warm[1])
            eta = (self.total - step) / sps
            text = f"{head} SPS {sps:,.0f} elapsed {_duration(elapsed)} ETA {_duration(eta)}"
        extra = extra() if callable(extra) else extra
        return f"{text} {extra}".rstrip()

    def update(self, step: int, extra: str | Callable[[], str] = "", force: bool = False) -> bool:
        """Print the line if it is due (or ``force``); returns whether it printed. ``extra`` may be a callable, so that
        the learner's figures are formatted only when a line is printed."""
        now = self.clock()
        if not force and now - self.last < self.every:
            return False
        self.last = now
        text = self.line(step, extra)
        if self.warm is None:
            self.warm = (step, now)
        if self.in_place:
            width = 30
            filled = int(width * min(step / max(self.total, 1), 1.0))
            self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {text}\x1b[K")
            self.dirty = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        return True

    def message(self, text: str) -> None:
        """A line of its own (an evaluation's result) that the in-place bar does not overwrite."""
        self.done()
        self.stream.write(text + "\n")
        self.stream.flush()

    def done(self) -> None:
        """Ends an in-place bar with a newline."""
        if self.dirty:
            self.stream.write("\n")
            self.stream.flush()
            self.dirty = False
