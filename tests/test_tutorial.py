"""docs/tutorial.md cannot drift from the code: every ```bash block of the page runs, in order, in one temporary
directory. The slow test of the docs: eight tiny training runs, a few minutes on a 2-core machine of its own
(568 s when it shared the cores with long experiments).

How a block is run (the rule; the page's own budgets are a class's, these are a smoke test's):

- the ```python block that starts with ``# my_maps.py`` is written to ``my_maps.py`` in the temporary directory,
  which is the working directory of every command; the repository root and that directory are on PYTHONPATH;
- a command ``python <script>.py ...`` of one of the three scripts runs the repository's script with
  ``--total-timesteps 400 --eval-interval 400 --num-envs 4 --eval-episodes 4 --batch-size 4``: each of these flags
  is substituted where the command gives it and appended where it does not (``tests/test_registry.py``'s budget);
- a command ``python -m envs.measure ...`` runs with ``--episodes 4`` (substituted or appended);
- every other line runs as written; a block runs under ``bash -e`` and must exit 0.

Set ``TUTORIAL_LOG=<file>`` to keep every command's output there (how the page's excerpts were made).
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "tutorial.md"
SCRIPTS = ("qmix_neutral.py", "vdn_neutral.py", "mappo_neutral.py")
TINY = {"--total-timesteps": "400", "--eval-interval": "400", "--num-envs": "4", "--eval-episodes": "4", "--batch-size": "4"}


def blocks(lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", PAGE.read_text(), flags=re.S | re.M)


def with_flags(command: str, flags: dict[str, str]) -> str:
    for flag, value in flags.items():
        if re.search(rf"{flag}[ =]\S+", command):
            command = re.sub(rf"{flag}[ =]\S+", f"{flag} {value}", command)
        else:
            command += f" {flag} {value}"
    return command


def tiny(line: str) -> str:
    """One command line of the page, at the smoke test's budget (the rule in the module docstring)."""
    words = line.split()
    if len(words) >= 2 and words[0] == "python" and words[1] in SCRIPTS:
        return with_flags(f"{sys.executable} {ROOT / words[1]} " + " ".join(words[2:]), TINY)
    if words[:3] == ["python", "-m", "envs.measure"]:
        return with_flags(f"{sys.executable} " + " ".join(words[1:]), {"--episodes": "4"})
    return line


def commands(block: str) -> list[str]:
    joined = re.sub(r"\\\n\s*", " ", block)  # continuation lines
    return [
        tiny(line.split("  #")[0].strip())
        for line in joined.splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]


def test_the_rule():
    assert tiny("python qmix_neutral.py --env-id 1m --total-timesteps 100000").endswith(
        "qmix_neutral.py --env-id 1m --total-timesteps 400 --eval-interval 400 --num-envs 4 --eval-episodes 4 --batch-size 4"
    )
    assert tiny("python -m envs.measure 1m --episodes 200").endswith("-m envs.measure 1m --episodes 4")
    assert tiny("ls videos") == "ls videos"


def test_every_command_of_the_tutorial_runs(tmp_path):
    (my_maps,) = [b for b in blocks("python") if b.startswith("# my_maps.py")]
    (tmp_path / "my_maps.py").write_text(my_maps)
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(ROOT), str(tmp_path)]), "OMP_NUM_THREADS": "1"}
    log = os.environ.get("TUTORIAL_LOG")
    bash_blocks = blocks("bash")
    assert len(bash_blocks) >= 6, "the tutorial has lost its steps"
    for block in bash_blocks:
        script = "set -e\n" + "\n".join(commands(block)) + "\n"
        res = subprocess.run(["bash", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
        if log:
            with open(log, "a") as f:
                f.write(f"$ {script}\n{res.stdout}{res.stderr}\n")
        if res.returncode != 0:
            pytest.fail(f"tutorial block failed ({res.returncode}):\n{script}\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}")
