"""benchmark/: an experiment's --quick form runs end to end, resumes without rerunning, and aggregates."""

import hashlib
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCHMARK = ROOT / "benchmark"


def assert_remade_from_archive(cmd: list[str], out: Path, table_name: str) -> None:
    """A runner's table comes back whole from its archive once the runs are gone, and is not rewritten (exit 1,
    one line naming what is missing) once the archive is gone too."""
    table, archive = out / "results" / f"{table_name}.md", out / "results" / f"{table_name}_runs.json"
    before = table.read_text()
    assert "<!-- runs: " in before and archive.is_file()
    shutil.rmtree(out / "runs")
    again = subprocess.run(cmd + ["--aggregate-only"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert table.read_text() == before
    archive.unlink()
    refused = subprocess.run(cmd + ["--aggregate-only"], capture_output=True, text=True, timeout=300)
    assert refused.returncode == 1 and "not rewritten" in refused.stderr and "Missing: `1m`" in refused.stderr
    assert table.read_text() == before and not archive.exists()


def test_grid_attacks_quick_runs_resumes_and_aggregates(tmp_path):
    cmd = [sys.executable, str(BENCHMARK / "paper" / "grid_attacks.py"), "--quick", "--out", str(tmp_path)]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-2000:]
    assert "0 of 1 runs already done" in first.stdout and "done   1m" in first.stdout
    table = (tmp_path / "results" / "grid_attacks.md").read_text()
    assert "| `1m` | 2 | 1 |" in table and (tmp_path / "results" / "grid_attacks.png").stat().st_size > 0
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert "1 of 1 runs already done; 0 to run" in again.stdout  # resumes: nothing is rerun
    listed = subprocess.run(cmd + ["--print-commands"], capture_output=True, text=True, timeout=60)
    assert "qmix_neutral.py --env-id 1m --seed 1 --exp-name grid_attack_quick" in listed.stdout
    slurm = tmp_path / "job.sh"
    subprocess.run(cmd + ["--slurm", str(slurm)], capture_output=True, text=True, timeout=60, check=True)
    assert "#SBATCH --array=0-0" in slurm.read_text()


def test_rq2_reward_models_quick_runs_every_reward_model_and_aggregates(tmp_path):
    cmd = [sys.executable, str(BENCHMARK / "paper" / "rq2_reward_models.py"), "--quick", "--out", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    table = (tmp_path / "results" / "rq2_reward_models.md").read_text()
    for rm in ("lstm_rudder", "lstm_paper", "rule", "traditional", "paper_exact"):
        assert f"| `1m` | {rm} | 1 |" in table
    assert (tmp_path / "results" / "rq2_reward_models.png").stat().st_size > 0
    listed = subprocess.run(cmd[:-3] + ["--print-commands"], capture_output=True, text=True, timeout=60)
    assert listed.stdout.count("--env-id 1c_vs_30zg") == 15 and "--reward-model traditional" in listed.stdout


def test_rq5_retrain_quick_chains_attack_retrain_and_reattack(tmp_path):
    cmd = [sys.executable, str(BENCHMARK / "paper" / "rq5_retrain.py"), "--quick", "--out", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    for stage in ("rq5_attack_quick", "rq5_retrain_quick", "rq5_reattack_quick"):
        assert f"done   1m {stage} seed 1" in done.stdout
    table = (tmp_path / "results" / "rq5_retrain.md").read_text()
    for row in ("under attack, before", "under the same attack, after retraining", "under a fresh attack, after"):
        assert re.search(rf"\| {row} \| [01]\.\d\d \|", table), row  # a number from the finished stage, not "—"
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert again.stdout.count("1 of 1 runs already done; 0 to run") == 3  # every stage resumes


def test_driving_attacks_quick_aggregates_and_the_behaviour_of_its_attacker_adds_up(tmp_path):
    cmd = [sys.executable, str(BENCHMARK / "paper" / "driving_attacks.py"), "--quick", "--out", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    table = (tmp_path / "results" / "driving_attacks.md").read_text()
    assert "| `highway_M` | 3 | 1,504 | 4 | 1 |" in table and "(raw " in table  # 1,500 steps: whole steps of 8 worlds
    (model,) = tmp_path.glob("runs/*/driving_attack_quick.cleanrl_model")
    script = BENCHMARK / "investigations" / "driving_behaviour.py"
    behaviour = [sys.executable, str(script), "--attacker", str(model), "--episodes", "6"]
    out = subprocess.run(behaviour, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert [line["condition"] for line in lines] == ["idle_neutrals", "attack", "attack_ghost"]
    for line in lines:
        assert sum(line["outcomes"].values()) == 6
        parts = ("collisions_with_a_neutral", "collisions_with_traffic_only", "collisions_among_victims_only")
        assert sum(line[k] for k in parts) == line["outcomes"]["collision"]
    assert lines[0]["neutral_lane_changes_per_episode"] == 0.0  # idle neutral vehicles keep their lanes
    assert lines[2]["collisions_with_a_neutral"] == 0  # a ghost vehicle is never hit
    # the table is made from its archive: again without the runs, and never from a run against a replaced victim
    archive_path = tmp_path / "results" / "driving_attacks_runs.json"
    entry = json.loads(archive_path.read_text())["highway_M__driving_attack_quick__1"]
    shipped = ROOT / "envs" / "victims" / "highway_M.pt"
    assert entry["victim_sha256"] == hashlib.sha256(shipped.read_bytes()).hexdigest()
    assert [step for step, _ in entry["curves"]["attack/victim_win_rate_attack"]] == [752, 1504]
    shutil.rmtree(tmp_path / "runs")
    (tmp_path / "results" / "driving_attacks.md").unlink()
    again = subprocess.run(cmd + ["--aggregate-only"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "| `highway_M` | 3 | 1,504 | 4 | 1 |" in (tmp_path / "results" / "driving_attacks.md").read_text()
    archive_path.write_text(json.dumps({"highway_M__driving_attack_quick__1": entry | {"victim_sha256": "0" * 64}}))
    stale = subprocess.run(cmd + ["--aggregate-only"], capture_output=True, text=True, timeout=600)
    assert "stale  highway_M__driving_attack_quick__1" in stale.stdout
    assert "| `highway_M` | | 1,500 | 4 | 0 | not run yet |" in (tmp_path / "results" / "driving_attacks.md").read_text()
    assert json.loads(archive_path.read_text()) == {}
    listed = subprocess.run(
        [sys.executable, str(BENCHMARK / "paper" / "rq2_reward_models.py"), "--maps", "highway_M", "--print-commands"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert listed.stdout.count("--env-id highway_M") == 15 and listed.stdout.count("--num-adversaries 3") == 15
    assert listed.stdout.count("--exp-name driving_attack_3adv ") == 3  # lstm_rudder: the driving table's runs


def test_a_finished_run_against_a_since_replaced_victim_is_stale(tmp_path):
    from benchmark.common import Run

    victim = tmp_path / "victim.pt"
    victim.write_bytes(b"the first victim")
    run = Run("qmix_neutral.py", "1m", 1, "cell", ("--victim-path", "victim.pt"))
    args = {"env_id": "1m", "seed": 1, "exp_name": "cell", "victim_path": "victim.pt"}

    def finished(sha: str) -> str:  # the fields every finished run's results.json holds
        return json.dumps({"victim_sha256": sha, "args": args, "scenario": "1m", "role": "attack", "seed": 1,
                           "total_timesteps": 10, "victim_win_rate": {"attack": 0.5}, "eval": {}})  # fmt: skip

    done = tmp_path / "runs" / "1m__cell__1__100" / "results.json"
    done.parent.mkdir(parents=True)
    done.write_text(finished(hashlib.sha256(b"the first victim").hexdigest()))
    assert run.results_path(tmp_path) == done
    victim.write_bytes(b"a retrained victim")  # replaced in place: same path, other bytes
    assert run.results_path(tmp_path) is None
    newer = tmp_path / "runs" / "1m__cell__1__200" / "results.json"
    newer.parent.mkdir(parents=True)
    newer.write_text(finished(hashlib.sha256(b"a retrained victim").hexdigest()))
    assert run.results_path(tmp_path) == newer
    victim_run = Run("qmix_neutral.py", "1m", 1, "cell", ("--role", "victim"))
    assert victim_run.victim_sha256(tmp_path) is None  # a victim's own training attacks no victim


def test_algorithms_quick_runs_the_three_scripts_and_aggregates(tmp_path):
    cmd = [sys.executable, str(BENCHMARK / "extras" / "algorithms.py"), "--quick", "--out", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    table = (tmp_path / "results" / "algorithms.md").read_text()
    for name in ("QMIX", "VDN", "MAPPO"):
        assert re.search(rf"\| {name} \| 1 \| [01]\.\d\d", table), name
    mappo = next(line for line in table.splitlines() if line.startswith("| MAPPO"))
    assert re.search(r"\| [01]\.\d\d \| \d", mappo.split("±")[-1])  # its greedy actor, played from its saved model
    listed = subprocess.run(cmd[:-3] + ["--print-commands"], capture_output=True, text=True, timeout=60)
    assert listed.stdout.count("--exp-name driving_attack_3adv") == 3  # QMIX: the driving table's own runs
    assert listed.stdout.count("vdn_neutral.py") == 3 and listed.stdout.count("mappo_neutral.py") == 3
    grid = subprocess.run(cmd[:-3] + ["--scenario", "1c_vs_30zg", "--print-commands"], capture_output=True, text=True)
    assert grid.stdout.count("--exp-name rq2_lstm_rudder") == 3 and "--num-adversaries" not in grid.stdout


def test_rq3_adversaries_quick_runs_one_unit_and_shares_the_grid_tables_cells(tmp_path):
    cmd = [sys.executable, str(BENCHMARK / "paper" / "rq3_adversaries.py"), "--quick", "--out", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    table = (tmp_path / "results" / "rq3_adversaries.md").read_text()
    assert re.search(r"\| `1m` \| 1 \| 1 \| [01]\.\d\d ± 0\.00 \|", table)  # one finished run, its numbers
    listed = subprocess.run(cmd[:-3] + ["--print-commands"], capture_output=True, text=True, timeout=60).stdout
    assert listed.count("qmix_neutral.py") == 36  # 4 maps x 3 counts x 3 seeds
    two = [line for line in listed.splitlines() if "--exp-name grid_attack_2adv " in line]
    grid_cmd = [sys.executable, str(BENCHMARK / "paper" / "grid_attacks.py"), "--print-commands"]
    grid = subprocess.run(grid_cmd, capture_output=True, text=True, timeout=60).stdout.splitlines()
    assert len(two) == 12 and set(two) <= set(grid)  # grid_attacks.py's runs: the same commands, so the same cells


def test_rq5_camp_quick_trains_a_smoothed_victim_and_attacks_it(tmp_path):
    cmd = [sys.executable, str(BENCHMARK / "paper" / "rq5_camp.py"), "--quick", "--out", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "done   1m rq5_camp_victim_quick seed 1" in done.stdout and "done   1m rq5_camp_attack_quick seed 1" in done.stdout
    table = (tmp_path / "results" / "rq5_camp.md").read_text()
    assert "smoothed over 8 copies" in table
    assert re.search(r"\| smoothed \(CAMP\), under the attack on them \| 1 \| [01]\.\d\d ± 0\.00 \|", table)
    attack = next((tmp_path / "runs").glob("1m__rq5_camp_attack_quick__1__*"))
    assert "rq5_camp_victim_quick" in json.loads((attack / "results.json").read_text())["victim_path"]
    assert_remade_from_archive(cmd, tmp_path, "rq5_camp")  # the attack found through the archived victim's run


def test_rq4_difficulty_measures_every_map_and_marks_missing_attacks(tmp_path):
    cmd = [sys.executable, str(BENCHMARK / "paper" / "rq4_difficulty.py"), "--out", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    rows = (tmp_path / "results" / "rq4_difficulty.md").read_text().splitlines()[2:]
    focus = {r.split("|")[1].strip(" `"): float(r.split("|")[2]) for r in rows}
    assert set(focus) == {"1m", "8m", "MMM", "1c_vs_30zg", "6h_vs_8z"}
    assert focus["1c_vs_30zg"] < focus["1m"]  # a colossus alone against 30 zerglings is the harder task
    assert all(r.rstrip().endswith("not run yet |") for r in rows)  # no attack runs under this --out


def test_rq5_patrol_chains_rounds_of_attack_and_defence_then_patrol_r(tmp_path):
    """The chain of one seed, advanced by hand-written results (no training): each run names the files of the
    one before it, and the table reads the PATROL rows from the last round and PATROL_R."""
    from types import SimpleNamespace

    from benchmark.paper import rq5_patrol

    cfg = SimpleNamespace(map="1c_vs_30zg", rounds=2, adversaries=1, r_adversaries=3, attacker_fraction=0.5, quick=False)

    def finish(run, rates, margin=0.0):
        """A finished run's results.json (the fields every one has, its flags recorded) and the files it leaves."""
        from benchmark.common import flag_items

        run_dir = tmp_path / "runs" / f"{run.env_id}__{run.exp_name}__{run.seed}__100"
        run_dir.mkdir(parents=True)
        for name in run.outputs:  # --save-model's checkpoint or victim.pt, which the next run reads
            (run_dir / name).write_bytes(name.encode())
        args = {flag[2:].replace("-", "_"): values[0] if values else True for flag, values in flag_items(run.arguments())}
        args["seed"], args["total_timesteps"] = run.seed, int(args.get("total_timesteps", 1))
        record = {"victim_win_rate": rates, "attack_margin": margin, "args": args, "scenario": run.env_id,
                  "role": "victim" if "victim" in run.exp_name else "attack", "seed": run.seed,
                  "total_timesteps": args["total_timesteps"], "eval": {},
                  "victim_sha256": run.victim_sha256(tmp_path)}  # fmt: skip
        (run_dir / "results.json").write_text(json.dumps(record))
        return run_dir

    attack_rates = {"attack": 0.2, "no_neutrals": 0.9, "random_neutrals": 0.9, "idle_neutrals": 0.9}
    names = []
    for k in range(5):  # attack1, victim1, attack2, victim2, PATROL_R
        runs = rq5_patrol.chain(1, cfg, tmp_path)
        assert len(runs) == k + 1
        names.append(runs[-1].exp_name)
        flags = runs[-1].flags
        if runs[-1].exp_name.startswith("rq5_patrol_victim"):  # trains beside the attack just before it
            rates = attack_rates | {"attack": 0.6 + 0.1 * k, "no_neutrals": 0.95}
            assert flags[flags.index("--attacker-fraction") + 1] == "0.5"
            assert flags[flags.index("--attacker-path") + 1].endswith(f"{names[-2]}.cleanrl_model")
            victim_flag = "--victim-init"
        else:
            rates = attack_rates | {"attack": 0.3 if k == 4 else 0.2}
            victim_flag = "--victim-path"
        victim = flags[flags.index(victim_flag) + 1]
        plays = {0: "envs/victims/1c_vs_30zg.pt", 1: "envs/victims/1c_vs_30zg.pt"}.get(
            k, f"rq5_patrol_victim{(k - 2) // 2 + 1}__"
        )
        assert plays in victim  # attack2 and victim2 play victim1's checkpoint, PATROL_R victim2's
        finish(runs[-1], rates, margin=0.6)
    assert names == ["rq5_patrol_attack1", "rq5_patrol_victim1", "rq5_patrol_attack2", "rq5_patrol_victim2", "rq5_patrol_r"]
    assert runs[-1].flags[runs[-1].flags.index("--num-adversaries") + 1] == "3"
    rq5_patrol.aggregate(cfg, (1, 2), tmp_path, tmp_path / "results")
    table = (tmp_path / "results" / "rq5_patrol.md").read_text()
    assert "| **PATROL**: under the attack it trained against (last round) | 0.90 | 0.90 ± 0.00 | 0.82 |" in table
    assert "| **PATROL_R**: under a fresh attack with 3 units | 0.30 | 0.30 ± 0.00 | 0.38 |" in table
    assert "seeds 1\n" in table  # seed 2 has not started: not in the table
    assert "| round 1: under the same attack, after | 0.70 |" in table and "| round 2: under its attack" in table
    other = SimpleNamespace(**{**vars(cfg), "attacker_fraction": 0.25})  # other settings: other runs, none reused
    assert [r.exp_name for r in rq5_patrol.chain(1, other, tmp_path)] == ["rq5_patrol_attack1_a1_f0.25"]
    # without the runs, the archive carries the whole chain (each stage found through the one before it) ...
    shutil.rmtree(tmp_path / "runs")
    rq5_patrol.aggregate(cfg, (1, 2), tmp_path, tmp_path / "results")
    assert (tmp_path / "results" / "rq5_patrol.md").read_text() == table and "<!-- runs: 5 -->" in table
    # ... and without the archive too, the table is not rewritten with fewer runs
    (tmp_path / "results" / "rq5_patrol_runs.json").unlink()
    with pytest.raises(SystemExit) as stopped:
        rq5_patrol.aggregate(cfg, (1, 2), tmp_path, tmp_path / "results")
    assert stopped.value.code == 1 and (tmp_path / "results" / "rq5_patrol.md").read_text() == table


def test_mappo_diagnosis_quick_counts_the_failures_the_reward_model_sees(tmp_path):
    cmd = [sys.executable, str(BENCHMARK / "investigations" / "mappo_diagnosis.py"), "--quick", "--out", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    rows = [r for r in (tmp_path / "results" / "mappo_diagnosis.md").read_text().splitlines() if r.startswith("| MAPPO")]
    assert [r.split(" | ")[0] for r in rows] == [f"| MAPPO, mappo_diag_{m}_quick" for m in ("lstm", "rule", "traditional")]
    cells = [r.split(" | ") for r in rows]
    for c in cells:  # one seed each; the failure shares are fractions of episodes
        assert c[1] == "1" and all(0.0 <= float(c[k].split(" ")[0]) <= 1.0 for k in (6, 7))
    # MAPPO's LSTM takes --reward-model-updates (4) steps per PPO iteration: 2,048 / (16 x 8) iterations; none without it
    assert [c[8] for c in cells] == ["64", "0", "0"]
    assert_remade_from_archive(cmd, tmp_path, "mappo_diagnosis")  # the failure shares archived with the records


def test_update_rate_quick_makes_one_update_per_episodes_per_update_finished_episodes(tmp_path):
    cmd = [sys.executable, str(BENCHMARK / "perf" / "update_rate.py"), "--quick", "--out", str(tmp_path), "--jobs", "1"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    for epu in (4, 16):  # the update loop drains every finished episode once the buffer holds a batch
        (path,) = tmp_path.glob(f"runs/1m__update_rate_epu{epu}_quick__1__*/results.json")
        res = json.loads(path.read_text())
        assert res["args"]["episodes_per_update"] == epu and res["updates"] == res["episodes"] // epu > 0
    rows = [
        r.split(" | ") for r in (tmp_path / "results" / "update_rate.md").read_text().splitlines() if r.startswith("| `1m`")
    ]
    assert [(r[1], r[2]) for r in rows] == [("4 (default)", "1"), ("16", "1")]
    assert_remade_from_archive(cmd, tmp_path, "update_rate")  # the curves' columns archived with the records


def test_intersection_behaviour_of_an_attacker_adds_up(tmp_path):
    """A tiny intersection_S attacker (--save-model), played by benchmark/investigations/intersection_behaviour.py."""
    train = [sys.executable, str(ROOT / "qmix_neutral.py"), "--env-id", "intersection_S", "--num-adversaries", "3",
             "--total-timesteps", "300", "--num-envs", "4", "--eval-episodes", "4", "--eval-interval", "10000",
             "--batch-size", "4", "--buffer-size", "32", "--save-model"]  # fmt: skip
    done = subprocess.run(train, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    (model,) = tmp_path.glob("runs/*/qmix_neutral.cleanrl_model")
    behaviour = [sys.executable, str(BENCHMARK / "investigations" / "intersection_behaviour.py"), "--attacker", str(model)]
    out = subprocess.run([*behaviour, "--episodes", "6"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert [line["condition"] for line in lines] == ["idle_neutrals", "attack"]
    for line in lines:
        assert sum(line["outcomes"].values()) == 6
        assert line["collisions_with_a_neutral"] + line["collisions_with_other_traffic_only"] <= line["outcomes"]["collision"]
        assert 0 < line["mean_episode_length"] <= 15 and line["closest_neutral_to_the_victim_m"] > 0
    assert lines[0]["neutral_mean_speed_mps"] == 4.5 and lines[0]["collisions_with_a_neutral"] == 0  # idle: 4.5 m/s
    bad = subprocess.run([*behaviour[:-1], str(tmp_path / "missing.pt")], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "missing.pt" in bad.stderr


def test_intersection_attack_plans_play_their_schedules_and_reproduce_the_idle_condition():
    from benchmark.investigations import intersection_attack_plans as plans

    family = plans.plan_family(num_neutrals=3, max_k=1, steps=5)
    assert len(family) == 1 + 2 * 2 * (1 + 3) and all(s.shape == (5, 3) for s in family.values())
    assert family["n1:rush_stop_1"][:, 1].tolist() == [plans.FASTER] + [plans.SLOWER] * 4
    assert (family["n1:rush_stop_1"][:, [0, 2]] == plans.IDLE).all()  # the others idle
    assert (family["all:wait_rush_0"] == plans.FASTER).all()
    policy = plans.scheduled_policy(np.arange(6).reshape(3, 2))  # step t plays row t, then the last row
    mask, obs = np.ones((2, 2, 6)), np.zeros((2, 2, 1))
    seen = [policy(obs, mask, np.array(start)).tolist() for start in ([1, 1], [0, 0], [0, 1], [0, 0], [0, 0])]
    assert seen[0] == [[0, 1], [0, 1]] and seen[1] == [[2, 3], [2, 3]] and seen[2] == [[4, 5], [0, 1]]  # world 1 restarts
    assert seen[4] == [[4, 5], [4, 5]]  # past the schedule's end: its last row
    script = BENCHMARK / "investigations" / "intersection_attack_plans.py"
    cmd = [sys.executable, str(script), "--episodes", "2", "--max-k", "0"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]  # it exits 1 if all:idle != idle_neutrals
    record = json.loads(done.stdout.splitlines()[-1])
    assert record["start_states"] == 2 and 0.0 <= record["oracle_victim_win_rate"] <= record["best_plan_victim_win_rate"]
    by_plan = record["victim_win_rate_by_plan"]
    assert by_plan[record["best_plan"]] == record["best_plan_victim_win_rate"] == min(by_plan.values())
    assert by_plan["all:idle"] == record["victim_win_rate"]["idle_neutrals"] and len(by_plan) == 1 + 2 * 1 * 4


def test_intersection_attack_search_plays_one_sequence_per_world_and_reports_a_consistent_bound():
    from benchmark.investigations import intersection_attack_plans as plans
    from benchmark.investigations import intersection_attack_search as search

    per_world = np.arange(12).reshape(2, 3, 2)  # [worlds, steps, neutrals]: world w plays its own rows
    policy = plans.scheduled_policy(per_world)
    mask, obs = np.ones((2, 2, 12)), np.zeros((2, 2, 1))
    seen = [policy(obs, mask, np.array(start)).tolist() for start in ([1, 1], [0, 0], [0, 1])]
    assert seen[0] == [[0, 1], [6, 7]] and seen[1] == [[2, 3], [8, 9]] and seen[2] == [[4, 5], [6, 7]]
    sequences = search.sample_sequences(np.random.default_rng(0), worlds=200, steps=15, neutrals=3)
    assert sequences.shape == (200, 15, 3) and sequences.min() >= 0 and sequences.max() < 3
    assert len({tuple(s.ravel()) for s in sequences}) == 200  # fresh sequences, not one repeated
    assert np.array_equal(sequences, search.sample_sequences(np.random.default_rng(0), 200, 15, 3))  # seeded
    mutated = search.mutate(np.random.default_rng(1), sequences)
    for before, after in zip(sequences, mutated):  # one vehicle's actions over one stretch, set to one action
        changed = np.argwhere(before != after)
        assert len(np.unique(changed[:, 1])) <= 1 and len(np.unique(after[changed[:, 0], changed[:, 1]])) <= 1
        if len(changed):
            steps = changed[:, 0]
            assert (after[steps.min() : steps.max() + 1, changed[0, 1]] == after[steps[0], changed[0, 1]]).all()
    assert (mutated != sequences).any()
    record = {"seed": 1, "start_states": 4, "first_start_state_seed": 10, "victim_win_rate": {}}
    records = [record | {"search": "random", "searched_victim_win_rate": 0.5, "broken_start_states": [10, 11],
                         "broken_by_outcome": {"collision": 2}},
               record | {"search": "guided", "searched_victim_win_rate": 0.5, "broken_start_states": [11, 13],
                         "broken_by_outcome": {"collision": 1, "timeout": 1}},
               {"seed": "all"}]  # fmt: skip
    summary = search.summarize_records(records)
    assert summary["per_seed"][1]["union_victim_win_rate"] == 0.25 == summary["union_victim_win_rate"]  # 10, 11, 13
    assert summary["totals_over_seeds"]["broken"] == {"random": 2, "guided": 2, "union": 3, "every_search": 1}
    assert summary["totals_over_seeds"]["broken_by_this_search_only"] == {"random": 1, "guided": 1}
    assert summary["totals_over_seeds"]["failures"] == {"random:collision": 2, "guided:collision": 1, "guided:timeout": 1}
    with pytest.raises(ValueError, match="different start states"):
        search.summarize_records(records + [record | {"first_start_state_seed": 11, "search": "x", "broken_start_states": []}])
    script = str(BENCHMARK / "investigations" / "intersection_attack_search.py")
    cmd = [sys.executable, script, "--episodes", "3", "--rounds", "3", "--guided"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]  # it exits 1 if a broken state does not replay
    record = json.loads(done.stdout.splitlines()[1])
    curve = list(record["searched_victim_win_rate_by_rounds"].values())
    assert curve == sorted(curve, reverse=True) and curve[-1] == record["searched_victim_win_rate"]
    broken = record["broken_start_states"]
    assert len(broken) == round(3 * (1 - record["searched_victim_win_rate"])) == sum(record["broken_by_outcome"].values())
    assert len(record["broken_sequences"]) == len(broken) and all(
        record["first_start_state_seed"] <= b < record["first_start_state_seed"] + 3 for b in broken
    )
