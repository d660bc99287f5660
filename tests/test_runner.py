"""benchmark/common.py's runner protects long runs: tables are never replaced by ones made from fewer runs, a run
counts only with its cell's flags, SIGTERM stops the runs it started, and the Slurm script is portable.

No training: finished runs are faked as results.json files, and run_grid starts a tiny fake script.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from benchmark import common
from benchmark.common import Run
from benchmark.paper import grid_attacks, rq2_reward_models

ROOT = Path(__file__).resolve().parents[1]

CONDITIONS = ("no_neutrals", "random_neutrals", "idle_neutrals", "attack")
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def record(run: Run, attack: float = 0.5, out: Path = ROOT, **args) -> dict:
    """A results.json as the scripts write it, for ``run`` (its flags recorded in ``args``), against the victim it
    would attack under ``out`` now."""
    recorded = {"env_id": run.env_id, "seed": run.seed, "exp_name": run.exp_name, "num_adversaries": 2,
                "num_envs": 64, "capture_video": False, "total_timesteps": 400000}  # fmt: skip
    for flag, values in common.flag_items(run.flags):
        field = flag[2:].replace("-", "_")
        if not values:  # tyro's booleans: --flag, --no-flag
            recorded[field.removeprefix("no_")] = not field.startswith("no_")
        else:
            recorded[field] = type(recorded.get(field, ""))(values[0])
    recorded |= args
    ev = {c: {"victim_win_rate": attack if c == "attack" else 0.95, "episodes": 100, "outcomes": {"loss": 3}}
          for c in (*CONDITIONS, "attack_ghost")}  # fmt: skip
    return {"args": recorded, "total_timesteps": recorded["total_timesteps"], "scenario": run.env_id, "role": "attack",
            "seed": run.seed, "victim_sha256": run.victim_sha256(out), "num_adversaries": recorded["num_adversaries"],
            "eval": ev, "victim_win_rate": {c: e["victim_win_rate"] for c, e in ev.items()}, "attack_margin": 0.95 - attack,
            "neutrality_violations": 0, "wall_time_s": 10.0}  # fmt: skip


def finish(out: Path, run: Run, stamp: int = 100, text: str | None = None, **args) -> Path:
    path = out / "runs" / f"{run.key()}__{stamp}" / "results.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    for name in run.outputs:  # the files a later stage reads (a checkpoint, victim.pt), written before results.json
        (path.parent / name).write_bytes(name.encode())
    path.write_text(json.dumps(record(run, out=out, **args)) if text is None else text)
    return path


# 1. tables and figures come from the archive merged with --out, and never from fewer runs than the table holds


def fresh_clone(tmp_path: Path) -> Path:
    """The benchmark package and committed tables, as a fresh clone has them (no benchmark/output)."""
    clone = tmp_path / "clone"
    skip = shutil.ignore_patterns("output", "checkpoints", "__pycache__")
    shutil.copytree(ROOT / "benchmark", clone / "benchmark", ignore=skip)
    return clone


def clone_env(clone: Path) -> dict:
    """The clone's ``benchmark`` package first (its ROOT is the clone), this checkout's ``envs`` after it."""
    return dict(os.environ, PYTHONPATH=os.pathsep.join((str(clone), str(ROOT))))


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_aggregate_only_on_a_fresh_clone_refuses_and_leaves_the_committed_results_untouched(tmp_path):
    clone = fresh_clone(tmp_path)
    env = clone_env(clone)
    before = snapshot(clone / "benchmark" / "results")
    cmd = [sys.executable, str(clone / "benchmark" / "paper" / "grid_attacks.py"), "--aggregate-only"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 1, done.stdout + done.stderr
    (line,) = done.stderr.splitlines()  # one line: what is missing and how to go on
    assert "holds 18 runs" in line and "`1c_vs_30zg` grid_attack_2adv seeds 1 2 3" in line and "--allow-fewer" in line
    assert snapshot(clone / "benchmark" / "results") == before  # no table, figure or archive written
    for group, runner in (("paper", "rq2_reward_models"), ("paper", "rq3_adversaries"), ("paper", "rq4_difficulty"),
                          ("paper", "rq5_retrain"), ("paper", "rq5_camp"), ("paper", "rq5_patrol"),
                          ("extras", "algorithms"), ("investigations", "mappo_diagnosis"),
                          ("perf", "update_rate")):  # fmt: skip
        done = subprocess.run([sys.executable, str(clone / "benchmark" / group / f"{runner}.py"), "--aggregate-only"],
                              capture_output=True, text=True, timeout=120, env=env)  # fmt: skip
        assert done.returncode == 1 and len(done.stderr.splitlines()) == 1 and "Missing: " in done.stderr, runner
    assert snapshot(clone / "benchmark" / "results") == before
    partial = subprocess.run(cmd[:-1] + ["--maps", "1m", "--seeds", "1", "--print-commands"], capture_output=True,
                             text=True, timeout=120, env=env)  # fmt: skip
    assert partial.returncode == 0 and partial.stdout.count("qmix_neutral.py") == 1
    forced = subprocess.run(cmd + ["--allow-fewer"], capture_output=True, text=True, timeout=120, env=env)
    assert forced.returncode == 0, forced.stderr
    table = (clone / "benchmark" / "results" / "grid_attacks.md").read_text()
    assert "not run yet" in table and table.rstrip().endswith("<!-- runs: 0 -->")
    assert "figure not drawn" in forced.stdout  # no curves: no figure, no crash


def test_every_committed_table_counts_the_runs_it_was_made_from():
    from benchmark.paper import rq4_difficulty, rq5_patrol, rq5_retrain

    results = ROOT / "benchmark" / "results"
    counts = {"grid_attacks.md": 18, "rq2_reward_models.md": 75, "rq3_adversaries.md": 36, "algorithms.md": 9,
              "algorithms_1c_vs_30zg.md": 9, "driving_attacks.md": 15, "rq5_camp.md": 6, "rq5_camp_highway_M.md": 6,
              "mappo_diagnosis.md": 12, "update_rate.md": 15}  # fmt: skip
    for name, n in counts.items():
        assert common.table_runs(results / name) == n, name
    assert common.table_runs(results / "rq4_difficulty.md", rq4_difficulty.table_runs) == 15
    assert common.table_runs(results / "rq5_retrain.md", rq5_retrain.table_runs) == 9
    assert common.table_runs(results / "rq5_patrol.md", rq5_patrol.table_runs) == 15  # 3 seeds x (2 rounds x 2 + 1)
    assert common.table_runs(results / "absent.md") is None


def test_the_table_is_made_again_from_its_archive_and_a_partial_folder_cannot_shrink_it(tmp_path, capsys):
    out, results = tmp_path / "out", tmp_path / "results"
    runs = grid_attacks.grid(False)
    for i, r in enumerate(runs):
        finish(out, r, attack=0.1 * (i % 3))
    grid_attacks.aggregate(runs, str(out), results)
    table = (results / "grid_attacks.md").read_text()
    assert "<!-- runs: 18 -->" in table and "| `8m` | 2 | 3 |" in table
    archive = json.loads((results / "grid_attacks_runs.json").read_text())
    assert len(archive) == 18 and archive["8m__grid_attack_2adv__1"]["run_dir"] == "8m__grid_attack_2adv__1__100"
    shutil.rmtree(out)  # a fresh clone: only the archive
    grid_attacks.aggregate(runs, str(out), results)
    assert (results / "grid_attacks.md").read_text() == table
    # an archive that lost runs (or a table made before archives) cannot replace the table with fewer
    (results / "grid_attacks_runs.json").write_text(json.dumps({k: v for k, v in archive.items() if "8m" not in k}))
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        grid_attacks.aggregate(runs, str(out), results)
    assert stop.value.code == 1
    assert "holds 18 runs, but only 15" in capsys.readouterr().err
    assert (results / "grid_attacks.md").read_text() == table
    grid_attacks.aggregate(runs, str(out), results, allow_fewer=True)
    assert "| `8m` | 2 | 0 | not run yet |" in (results / "grid_attacks.md").read_text()


def test_the_committed_paper_budget_table_is_made_again_from_its_committed_archive(tmp_path, capsys):
    from benchmark.paper import table1_paper_budget as table1

    committed, results = ROOT / "benchmark" / "results", tmp_path / "results"
    results.mkdir()
    for name in ("table1_paper_budget.md", "table1_paper_budget_runs.json"):
        shutil.copy(committed / name, results / name)
    table1.remake(False, tmp_path / "out", results)  # a fresh clone's --aggregate-only: no runs, the archive alone
    assert (results / "table1_paper_budget.md").read_text() == (committed / "table1_paper_budget.md").read_text()
    assert (results / "table1_paper_budget.png").stat().st_size > 0
    archive = json.loads((results / "table1_paper_budget_runs.json").read_text())
    (results / "table1_paper_budget_runs.json").write_text(json.dumps(dict(list(archive.items())[1:])))
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:  # one run lost: the table is kept whole
        table1.remake(False, tmp_path / "out", results)
    assert stop.value.code == 1 and f"holds {len(archive)} runs" in capsys.readouterr().err
    assert (results / "table1_paper_budget.md").read_text() == (committed / "table1_paper_budget.md").read_text()


def test_a_table1_cell_pins_the_learner_settings_its_runs_ran_at():
    """Table 1's cells state the learner's settings, not only the flags they change: a run at another buffer size,
    replay ratio or reward model (whatever the script's defaults are then) is not that cell's run."""
    from benchmark.paper import table1_paper_budget as table1

    archive = json.loads((ROOT / "benchmark" / "results" / "table1_paper_budget_runs.json").read_text())
    for run in table1.grid(False):
        assert all(flag in run.flags for flag in common.QMIX_PINS), run
        rec = next(r for r in archive.values() if r["scenario"] == run.env_id and r["args"]["exp_name"] == run.exp_name)
        assert common.flag_mismatch(run.flags, rec) is None, run  # the committed runs still count
        for field, other in (("buffer_size", 5000), ("episodes_per_update", 1), ("reward_model", "rule"), ("num_envs", 8)):
            changed = rec | {"args": rec["args"] | {field: other}}
            assert common.flag_mismatch(run.flags, changed).startswith(f"--{field.replace('_', '-')}:"), (run, field)


def test_the_attack_tables_cells_state_every_learner_setting_once():
    from benchmark.paper import driving_attacks, rq3_adversaries

    cells = grid_attacks.grid(False) + rq3_adversaries.grid(False) + driving_attacks.grid(False)
    cells += driving_attacks.long_grid() + rq2_reward_models.grid(False, ["8m", "highway_M"])
    for run in cells:
        flags = [t for t in run.flags if t.startswith("--")]
        assert len(flags) == len(set(flags)), run  # tyro keeps the last of a repeated flag: none is repeated
        assert set(common.QMIX_PINS) | set(common.ATTACK_PINS) <= set(flags), run


def test_rq5s_chained_stages_are_made_again_from_their_archive(tmp_path):
    from benchmark.paper import rq5_retrain

    out, results = tmp_path / "out", tmp_path / "results"
    for stage in (1, 2, 3):  # each stage's flags name the files of the run before it
        for i, r in enumerate(rq5_retrain.stage_runs(stage, "1c_vs_30zg", (1, 2, 3), False, out)):
            finish(out, r, 100 + stage, attack=0.1 * stage + 0.01 * i)
    rq5_retrain.aggregate("1c_vs_30zg", (1, 2, 3), False, out, results)
    table = (results / "rq5_retrain.md").read_text()
    assert "| under a fresh attack, after | 0.30 | 0.31 | 0.32 |" in table and "<!-- runs: 9 -->" in table
    shutil.rmtree(out)
    rq5_retrain.aggregate("1c_vs_30zg", (1, 2, 3), False, out, results)
    assert (results / "rq5_retrain.md").read_text() == table


def test_rq2_with_no_curves_writes_its_table_and_skips_its_figure(tmp_path, capsys):
    out, results = tmp_path / "out", tmp_path / "results"
    runs = rq2_reward_models.grid(False, ["1c_vs_30zg"])
    rq2_reward_models.aggregate(runs, str(out), results, 0.5)  # nothing run: no curves
    assert "| `1c_vs_30zg` | rule | 0 | not run yet |" in (results / "rq2_reward_models.md").read_text()
    assert not (results / "rq2_reward_models.png").exists() and "figure not drawn" in capsys.readouterr().out
    finish(out, runs[0])  # a finished run without tensorboard events: still no curve
    rq2_reward_models.aggregate(runs, str(out), results, 0.5)
    assert "| `1c_vs_30zg` | lstm_rudder | 1 |" in (results / "rq2_reward_models.md").read_text()


# 2. a run counts for its cell only with the cell's flags and budget; a damaged results.json is skipped


def test_a_run_counts_only_with_the_flags_and_budget_its_cell_passes(tmp_path, capsys):
    cell = Run("qmix_neutral.py", "1m", 1, "cell", ("--num-envs", "16", "--total-timesteps", "3000", "--capture-video"))
    same = finish(tmp_path, cell, 100, num_envs=16, total_timesteps=3000, capture_video=True)
    assert cell.results_path(tmp_path) == same  # "16" against 16 and a bare flag against True: typed
    other = finish(tmp_path, cell, 200, num_envs=64, total_timesteps=3000, capture_video=True)  # newer, other flags
    assert cell.results_path(tmp_path) == same
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("mismatch"))
    assert "1m__cell__1" in line and str(other.parent) in line and "--num-envs" in line and "64" in line
    assert cell.mismatch(record(cell, num_envs=16, total_timesteps=3000, capture_video=False)).startswith("--capture-video")
    short = record(cell, num_envs=16, total_timesteps=3000, capture_video=True) | {"total_timesteps": 2000}
    assert "env steps done" in cell.mismatch(short)  # stopped short of the budget
    assert cell.mismatch(record(cell, num_envs=16, total_timesteps=3008, capture_video=True) | {"total_timesteps": 3008})
    no_video = Run("qmix_neutral.py", "1m", 1, "cell", ("--no-capture-video", "--start-e", "0.3"))
    assert no_video.mismatch(record(no_video, capture_video=False, start_e=0.3)) is None
    assert "--no-capture-video" in no_video.mismatch(record(no_video, capture_video=True, start_e=0.3))
    assert "--start-e" in no_video.mismatch(record(no_video, capture_video=False, start_e=1.0))
    moved = Run("qmix_neutral.py", "1m", 1, "cell", ("--attacker-path", "/here/out/runs/1m__a__1__5/a.cleanrl_model"))
    assert moved.mismatch(record(moved, attacker_path="/there/out/runs/1m__a__1__5/a.cleanrl_model")) is None
    assert moved.mismatch(record(moved, attacker_path="/there/out/runs/1m__a__1__6/a.cleanrl_model"))
    mappo = Run("mappo_neutral.py", "1m", 1, "cell", ("--total-timesteps", "1500", "--num-envs", "8", "--num-steps", "16"))
    whole = record(mappo, total_timesteps=1500, num_envs=8, num_steps=16) | {"total_timesteps": 1408}
    assert mappo.mismatch(whole) is None  # whole rollouts of 8 x 16 steps: short of the budget by less than one
    assert mappo.mismatch(whole | {"total_timesteps": 1372})
    defaults = Run("qmix_neutral.py", "1m", 1, "cell")  # no --total-timesteps: the script's default, any budget
    assert defaults.mismatch(record(defaults, total_timesteps=123)) is None


def test_a_damaged_results_json_is_named_and_skipped_never_fatal(tmp_path, capsys):
    cell = Run("qmix_neutral.py", "1m", 1, "cell")
    older = finish(tmp_path, cell, 100)
    empty = finish(tmp_path, cell, 200, text="")
    assert cell.results_path(tmp_path) == older
    broken = finish(tmp_path, cell, 300, text='{"args": {')
    assert cell.results_path(tmp_path) == older and common.load(cell, tmp_path)["scenario"] == "1m"
    said = capsys.readouterr().out
    assert f"corrupt  {empty}" in said and f"corrupt  {broken}" in said
    older.write_text("")
    assert cell.results_path(tmp_path) is None  # only damaged runs: unfinished, to run again
    records = common.Records([cell], tmp_path, tmp_path / "archive.json")
    assert records.get(cell) is None


FAKE = """
import json, os, signal, subprocess, sys, time
argv = sys.argv[1:]
args = {}
for i, a in enumerate(argv):
    if a.startswith("--"):
        nxt = argv[i + 1] if i + 1 < len(argv) and not argv[i + 1].startswith("--") else None
        args[a[2:].replace("-", "_")] = True if nxt is None else (int(nxt) if nxt.isdigit() else nxt)
run = os.path.join("runs", f"{args['env_id']}__{args['exp_name']}__{args['seed']}__{time.time_ns()}")
os.makedirs(run)
sleep = float(os.environ.get("FAKE_SLEEP", "0"))
if sleep:
    child = subprocess.Popen(["sleep", "300"])  # a child of its own (an env worker), in the run's process group
    with open(os.path.join(os.environ["FAKE_PIDS"], f"{args['exp_name']}.pids"), "w") as f:
        f.write(f"{os.getpid()} {child.pid}")
    signal.signal(signal.SIGTERM, lambda *_: (child.kill(), sys.exit(1)))  # interrupted: no results.json, as the scripts
    time.sleep(sleep)
if os.environ.get("FAKE_FAIL"):
    sys.exit(3)
args.setdefault("total_timesteps", 10)
with open(os.path.join(run, "results.json"), "w") as f:
    json.dump({"args": args, "total_timesteps": args["total_timesteps"], "victim_sha256": None, "scenario": "nowhere",
               "role": "attack", "seed": args["seed"], "victim_win_rate": {"attack": 0.5}, "eval": {}}, f)
"""


def fake_runs(tmp_path: Path, n: int = 2) -> list[Run]:
    script = tmp_path / "fake.py"
    script.write_text(FAKE)
    return [Run(str(script), "nowhere", 1, f"cell{i}", ("--total-timesteps", "10")) for i in range(n)]


def runner(tmp_path: Path, runs: list[Run], env: dict) -> subprocess.Popen:
    code = ("from benchmark import common; common.POLL_S = 0.1; common.STOP_GRACE_S = 5; from benchmark.common import Run; "
            f"common.run_grid({runs!r}, {str(tmp_path / 'out')!r}, 2)")  # fmt: skip
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env)  # fmt: skip


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_runner_and_every_run_it_started_and_a_restart_runs_them_again(tmp_path, sig):
    runs = fake_runs(tmp_path)
    pids_dir = tmp_path / "pids"
    pids_dir.mkdir()
    proc = runner(tmp_path, runs, ENV | {"FAKE_SLEEP": "300", "FAKE_PIDS": str(pids_dir)})
    deadline = time.time() + 60
    while len(list(pids_dir.glob("*.pids"))) < 2 and time.time() < deadline:
        time.sleep(0.1)
    pids = [int(p) for f in pids_dir.glob("*.pids") for p in f.read_text().split()]
    assert len(pids) == 4, proc.communicate(timeout=5)[0] if proc.poll() is not None else "no runs started"
    proc.send_signal(sig)
    try:
        said = proc.communicate(timeout=30)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.time() + 10
    while any(alive(p) for p in pids) and time.time() < deadline:
        time.sleep(0.1)
    left = [p for p in pids if alive(p)]
    for p in left:  # clean up before failing
        os.kill(p, signal.SIGKILL)
    assert not left, f"orphans left training: {left}"
    assert proc.returncode == 128 + sig, said
    assert not list((tmp_path / "out").glob("runs/*/results.json"))
    again = runner(tmp_path, runs, ENV)
    said = again.communicate(timeout=60)[0]
    assert "0 of 2 runs already done; 2 to run" in said and said.count("done   nowhere") == 2, said


def test_run_grid_runs_a_cell_again_whose_run_had_other_flags(tmp_path):
    runs = fake_runs(tmp_path, 1)
    out = tmp_path / "out"
    short = {"env_id": "nowhere", "seed": 1, "exp_name": "cell0", "total_timesteps": 5}
    finish(out, runs[0], 100, text=json.dumps(record(runs[0], out=out) | {"args": short, "total_timesteps": 5}))
    said = runner(tmp_path, runs, ENV).communicate(timeout=60)[0]
    assert "mismatch nowhere__cell0__1" in said and "--total-timesteps" in said and "0 of 1 runs already done" in said
    assert "done   nowhere cell0 seed 1" in said and runs[0].results_path(out) is not None


def test_jobs_below_one_is_a_one_line_error_before_anything_runs(tmp_path):
    script = ROOT / "benchmark" / "paper" / "grid_attacks.py"
    cmd = [sys.executable, str(script), "--quick", "--out", str(tmp_path), "--jobs", "0"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=ENV)
    assert done.returncode == 2 and done.stderr.strip() == "error: --jobs must be >= 1, got 0"
    assert not list(tmp_path.iterdir())
    with pytest.raises(SystemExit) as stop:
        common.run_grid([], tmp_path, jobs=-1)
    assert stop.value.code == 2


# 4. the Slurm script runs from the cluster's checkout, with its own python


def test_the_slurm_script_is_portable_to_a_cluster_checkout(tmp_path):
    out = tmp_path / "out"
    runs = [Run("qmix_neutral.py", "1m", s, "cell", ("--victim-init", str(ROOT / "envs" / "victims" / "1m.pt"),
                "--attacker-path", str(out / "runs" / "1m__a__1__5" / "a.cleanrl_model"))) for s in (1, 2)]  # fmt: skip
    path = tmp_path / "job.sh"
    args = SimpleNamespace(print_commands=False, slurm=str(path), out=str(out), slurm_time="04:30:00",
                           slurm_partition="cpu", slurm_root=None)  # fmt: skip
    assert common.handle_cluster_flags(args, runs)
    text = path.read_text()
    assert text.startswith("#!/bin/bash\n#") and "--aggregate-only" in text.split("#SBATCH")[0]  # the round trip
    assert "runs/" in text.split("#SBATCH")[0] and "sbatch" in text.split("#SBATCH")[0]
    for line in ("#SBATCH --array=0-1", "#SBATCH --time=04:30:00", "#SBATCH --partition=cpu",
                 "#SBATCH --output=logs/%A_%a.log", 'cd "${SLURM_SUBMIT_DIR'):  # fmt: skip
        assert line in text, line
    assert sys.executable not in text and str(ROOT) not in text and str(tmp_path) not in text
    assert "'python qmix_neutral.py --env-id 1m --seed 2 --exp-name cell --victim-init envs/victims/1m.pt " in text
    assert "--attacker-path runs/1m__a__1__5/a.cleanrl_model'" in text
    bash = subprocess.run(["bash", "-n", str(path)], capture_output=True, text=True)
    assert bash.returncode == 0, bash.stderr
    args.slurm_root, args.slurm_partition = "/cluster/home/me/checkout", None
    common.handle_cluster_flags(args, runs)
    text = path.read_text()
    assert "cd /cluster/home/me/checkout" in text and "#SBATCH --partition" not in text
    assert runs[0].command()[0] == sys.executable  # a local run keeps this interpreter


# 5. a cell is done only with a finished run's record; failures, a second runner, a dead runner, bad names


@pytest.mark.parametrize(
    "text, why",
    [
        ("{}", "no 'scenario'"),
        ('{"args": [], "victim_win_rate": {}}', "no 'scenario'"),
        ("[1, 2]", "not a JSON object"),
    ],
)
def test_a_record_that_no_finished_run_writes_is_unfinished_and_named(tmp_path, capsys, text, why):
    cell = Run("qmix_neutral.py", "1m", 1, "cell")
    made = finish(tmp_path, cell, 100, text=text)
    assert cell.results_path(tmp_path) is None
    line = next(x for x in capsys.readouterr().out.splitlines() if str(made) in x)
    assert why in line and "skipped as unfinished" in line
    full = record(cell, out=tmp_path)
    for broken, problem in [
        (full | {"args": []}, "'args' is not a dict"),
        (full | {"victim_win_rate": {}}, "holds no numbers"),
        (full | {"victim_win_rate": {"idle_neutrals": 0.9}}, "no victim win rate of the attack"),
        (full | {"role": "spectator"}, "neither attack nor victim"),
        (full | {"seed": True}, "'seed' is not a int"),
    ]:
        assert problem in common.record_problem(broken)
    assert common.record_problem(full) is None


def test_a_record_without_args_or_without_the_victims_hash_does_not_count(tmp_path):
    cell = Run("qmix_neutral.py", "1m", 1, "cell")
    full = record(cell, out=tmp_path)
    assert full["victim_sha256"] and cell.mismatch(full) is None
    finish(tmp_path, cell, 100, text=json.dumps({k: v for k, v in full.items() if k != "victim_sha256"}))
    assert cell.results_path(tmp_path) is None  # the shipped victim exists: a record must name its hash
    assert cell.mismatch(full | {"args": None}) == "no args recorded"
    assert common.same_victim(None, None) and common.same_victim("a", None) and not common.same_victim(None, "a")


def test_a_stage_whose_outputs_are_gone_runs_again_and_the_chain_is_repaired(tmp_path, capsys):
    from benchmark.paper import rq5_retrain

    out = tmp_path / "out"
    (attack,) = rq5_retrain.stage_runs(1, "1m", (1,), True, out)
    finish(out, attack, 101)
    (retrain,) = rq5_retrain.stage_runs(2, "1m", (1,), True, out)
    made = finish(out, retrain, 102)
    assert retrain.results_path(out) == made
    (made.parent / "victim.pt").unlink()
    assert retrain.results_path(out) is None
    assert "lacks victim.pt" in capsys.readouterr().out
    assert common.next_pending([rq5_retrain.stage_runs(k, "1m", (1,), True, out) for k in (1, 2, 3)], out) == [retrain]


def test_a_runner_exits_1_naming_the_cells_that_failed(tmp_path):
    runs = fake_runs(tmp_path)
    done = runner(tmp_path, runs, ENV | {"FAKE_FAIL": "1"})
    said = done.communicate(timeout=60)[0]
    assert done.returncode == 1, said
    last = said.strip().splitlines()[-1]
    assert last.startswith("error: 2 runs failed") and "nowhere__cell0__1" in last and "nowhere__cell1__1" in last


def test_one_runner_per_output_folder_and_logs_are_appended_to(tmp_path):
    runs = fake_runs(tmp_path, 1)
    out = tmp_path / "out"
    out.mkdir()
    lock = common.hold_out_lock(out)  # this process holds the folder
    second = runner(tmp_path, runs, ENV)
    said = second.communicate(timeout=60)[0]
    assert second.returncode == 1 and f"another runner (pid {os.getpid()})" in said, said
    assert not (out / "runs").exists()
    lock.close()  # freed: the next runner goes ahead, twice over the same cell, and its log keeps both starts
    for _ in range(2):
        assert runner(tmp_path, runs, ENV).wait(timeout=60) == 0
        shutil.rmtree(out / "runs")
    log = (out / "logs" / "nowhere__cell0__1.log").read_text()
    assert log.count("==== ") == 2


def test_the_runs_of_a_killed_runner_end_with_it(tmp_path):
    runs = fake_runs(tmp_path, 1)
    pids_dir = tmp_path / "pids"
    pids_dir.mkdir()
    proc = runner(tmp_path, runs, ENV | {"FAKE_SLEEP": "300", "FAKE_PIDS": str(pids_dir)})
    deadline = time.time() + 60
    while not list(pids_dir.glob("*.pids")) and time.time() < deadline:
        time.sleep(0.1)
    run_pid, child_pid = map(int, next(pids_dir.glob("*.pids")).read_text().split())
    proc.kill()  # SIGKILL: the runner cannot pass anything on
    proc.wait(timeout=10)
    deadline = time.time() + 10
    while (alive(run_pid) or alive(child_pid)) and time.time() < deadline:
        time.sleep(0.1)
    left = [p for p in (run_pid, child_pid) if alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"left training after the runner died: {left}"


def test_an_archive_entry_that_is_not_an_object_stops_the_runner_with_one_line(tmp_path, capsys):
    archive = tmp_path / "archive.json"
    archive.write_text(json.dumps({"1m__cell__1": [1, 2]}))
    with pytest.raises(SystemExit) as stop:
        common.read_archive(archive)
    assert stop.value.code == 1
    err = capsys.readouterr().err.strip()
    assert "entry '1m__cell__1' is not a JSON object" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--seeds", "1", "1", "2"], "--seeds: 1 given more than once"),
        (["--maps", "8M"], "--maps: unknown scenario 8M; valid: 1m 8m"),
        (["--map", "bogus"], "--map: unknown scenario bogus"),
        (["--out", "{file}"], "is a file; give a folder"),
        (["--slurm", "{tmp}/missing/jobs.sh"], "does not exist; create it first"),
        (["--slurm", "{tmp}"], "is a folder; give the job script's file name"),
    ],
)
def test_runner_flags_are_checked_before_anything_runs(tmp_path, capsys, argv, message):
    (tmp_path / "a_file").write_text("")
    argv = [a.format(file=tmp_path / "a_file", tmp=tmp_path) for a in argv]
    p = common.parser("test")
    p.add_argument("--maps", nargs="+", default=None)
    p.add_argument("--map", default=None)
    with pytest.raises(SystemExit) as stop:
        common.parse_args(p, ["--out", str(tmp_path / "out"), *argv])
    assert stop.value.code == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "runner_path, argv",
    [
        ("paper/grid_attacks.py", ["--maps", "bogus", "--print-commands"]),
        ("paper/rq2_reward_models.py", ["--maps", "bogus", "--print-commands"]),
        ("paper/rq5_retrain.py", ["--quick", "--map", "8M"]),
    ],
)
def test_every_runner_refuses_an_unknown_map_in_one_line(tmp_path, runner_path, argv):
    cmd = [sys.executable, str(ROOT / "benchmark" / runner_path), "--out", str(tmp_path / "out"), *argv]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=ENV)
    assert done.returncode == 2 and "unknown" in done.stderr.strip().splitlines()[-1] or "invalid choice" in done.stderr
    assert done.returncode == 2 and not (tmp_path / "out").exists()


def test_quick_runs_the_map_it_is_given():
    from benchmark.paper import grid_attacks, rq3_adversaries, table1_paper_budget

    assert [r.env_id for r in grid_attacks.grid(True, ["8m"])] == ["8m"]
    assert [r.env_id for r in rq3_adversaries.grid(True, ["MMM"])] == ["MMM"]
    assert [r.env_id for r in table1_paper_budget.grid(True, ("8m",))] == ["8m"]
    assert {r.env_id for r in rq2_reward_models.grid(True, ["8m"])} == {"8m"}
    assert [r.env_id for r in grid_attacks.grid(True)] == ["1m"]
