"""The bottom of the protocol: run directories, atomic files, hashes and finiteness; nothing else of it imported here.

Every file a run writes is written atomically (a temporary file beside it, then a rename: a crash never leaves a
partial file); ``results.json`` is strict JSON. ``_fail`` is the one-line error every check of the protocol ends
with (``flags``, ``claim_run_dir``).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

import torch
from torch import nn


def _fail(message: str) -> None:
    """A one-line error for the user, before anything trains."""
    raise SystemExit(f"error: {message}")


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


def file_sha256(path: str | Path) -> str:
    """The hex sha256 of a file's bytes: which victim checkpoint a run attacked (``results.json``'s
    ``victim_sha256``), so that a run against a since-replaced victim is never read as one against the new one."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
