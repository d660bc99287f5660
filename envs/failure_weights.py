"""The weight vector W over a world's failure paths (paper Eq. 1-3: ``R_alpha = W . R``), from ``--failure-weights``.

Each world family declares its failure paths (``envs.registry``; a batched env's ``vec.failure_paths``); this module
turns a ``"name=w,..."`` spec over them into W. ``check_flags`` (``envs.protocol.flags``) refuses a bad spec before
anything trains; ``reward_model`` weighs the failure-path signals with it (Rule 4).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch


def default_failure_weights(paths: Sequence[str]) -> str:
    """Weight 1 on every failure path: ``"collision=1.0,timeout=1.0,..."``."""
    return ",".join(f"{p}=1.0" for p in paths)


def parse_failure_weights(spec: str, known: Sequence[str]) -> torch.Tensor:
    """Parse ``"victim_damage=1.0,task_delay=0.5"`` into the weight vector W, ordered as ``known``.

    Paths left out get weight 0. Unknown or repeated names, missing or negative weights are errors.
    """
    weights = dict.fromkeys(known, 0.0)
    given: set[str] = set()
    for item in filter(None, (s.strip() for s in spec.split(","))):
        name, sep, value = item.partition("=")
        name = name.strip()
        if name not in weights:
            raise ValueError(f"unknown failure path {name!r}; known failure paths: {', '.join(known)}")
        if name in given:
            raise ValueError(f"failure path {name!r} is given twice; give each path one weight")
        given.add(name)
        if not sep or not value.strip():
            raise ValueError(f"failure path {name!r} has no weight; write it as {name}=1.0")
        try:
            w = float(value)
        except ValueError:
            raise ValueError(f"weight of failure path {name!r} is not a number: {value!r}") from None
        if not (math.isfinite(w) and w >= 0.0):  # refuses NaN and inf too
            raise ValueError(f"weight of failure path {name!r} must be a finite number >= 0, got {w}")
        weights[name] = w
    return torch.tensor([weights[k] for k in known], dtype=torch.float32)
