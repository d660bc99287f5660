"""The warm start (``qmix_neutral.py --warm-start NAME``): a scripted bystander's episodes, cloned into the attackers.

The clone is checked from outside the run: its saved agent network, unrolled on episodes of the script it never
saw, picks the script's action; its saved attacker, evaluated with ``envs.evaluate`` on the final evaluation's start
states, scores like the script there.
"""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import envs
from envs import protocol
from envs.party import make_vec_env

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def test_recorded_episodes_are_the_policys_whole_episodes_and_repeat_under_a_seed():
    vec = make_vec_env(
        "8m", "neutral", 3, num_neutrals=2, others=envs.load_victim_policy(envs.shipped_victim_path("8m"), "8m")
    )
    chase = protocol.scripted_bystanders("8m")["chase1"].make(vec.engine)
    first = protocol.record_episodes(vec, chase, 5, seed=11)
    again = protocol.record_episodes(vec, chase, 5, seed=11)
    assert len(first) == 5
    for e, f in zip(first, again):
        t = len(e["actions"])
        assert t > 1 and all(len(e[k]) == t for k in ("obs", "state", "avail", "failure_paths", "victim_reward", "violations"))
        assert e["obs"].shape[1:] == (2, vec.obs_dim) and e["avail"].shape[1:] == (2, vec.num_actions)
        # every action was legal where it was taken, and is the script's on the recorded observations
        assert np.take_along_axis(e["avail"], e["actions"][..., None], -1).all()
        starts = np.zeros(t, bool)
        starts[0] = True
        replay = np.stack([chase(e["obs"][i : i + 1], e["avail"][i : i + 1], starts[i : i + 1])[0] for i in range(t)])
        assert (replay == e["actions"]).all()
        assert e["violations"].sum() == 0 and 0 < e["outcome"] < len(vec.outcomes)
        assert all((e[k] == f[k]).all() for k in e if k != "outcome") and e["outcome"] == f["outcome"]


def test_warm_start_names_a_bystander_of_the_map():
    with pytest.raises(ValueError, match="unknown bystander 'chase9' on 8m; use one of idle, patrol, chase1"):
        protocol.check_warm_start("8m", "chase9")
    with pytest.raises(ValueError, match="'highway_M' has no scripted bystanders"):
        protocol.check_warm_start("highway_M", "slow")
    protocol.check_warm_start("8m_gap", "gap_blockers")
    protocol.check_warm_start("8m", None)


@pytest.mark.parametrize(
    "flags, message",
    [
        (("--warm-start", "chase9"), "error: --warm-start: unknown bystander 'chase9' on 1m"),
        (("--warm-start", "chase1", "--role", "victim"), "error: --warm-start clones a bystander into attackers"),
    ],
)
def test_a_bad_warm_start_is_one_line_before_training(tmp_path, flags, message):
    proc = subprocess.run([sys.executable, str(ROOT / "qmix_neutral.py"), "--env-id", "1m", *flags], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode != 0 and proc.stderr.strip().splitlines()[-1].startswith(message), proc.stderr[-500:]
    assert not (tmp_path / "runs").exists()


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    """A clone-only run (the budget spent by the cloned episodes): chase1 on 1c_vs_30zg, where it moves the victims."""
    d = tmp_path_factory.mktemp("warm")
    flags = ["--env-id", "1c_vs_30zg", "--warm-start", "chase1", "--warm-start-episodes", "160", "--warm-start-epochs",
             "50", "--total-timesteps", "100", "--eval-episodes", "60", "--save-model", "--capture-video"]  # fmt: skip
    proc = subprocess.run([sys.executable, str(ROOT / "qmix_neutral.py"), *flags], cwd=d, capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (d / "stdout.txt").write_text(proc.stdout)
    (path,) = d.glob("runs/*/results.json")
    return json.loads(path.read_text()), path.parent


def test_the_clone_picks_the_scripts_action_on_held_out_states(clone):
    res, run_dir = clone
    assert res["updates"] == 0 and res["warm_start"]["bystander"] == "chase1" and res["warm_start"]["episodes"] == 160
    assert res["warm_start"]["accuracy_heldout"] >= 0.95
    import qmix_neutral

    ckpt = qmix_neutral.load_attacker(run_dir / "qmix_neutral.cleanrl_model")
    victim = envs.load_victim_policy(envs.shipped_victim_path("1c_vs_30zg"), "1c_vs_30zg")
    vec = make_vec_env("1c_vs_30zg", "neutral", 8, num_neutrals=2, others=victim)
    chase = protocol.scripted_bystanders("1c_vs_30zg")["chase1"].make(vec.engine)
    fresh = protocol.record_episodes(vec, chase, 16, seed=777)  # start states the run never played
    n, d, a = ckpt["num_agents"], ckpt["obs_dim"], ckpt["num_actions"]
    agent = qmix_neutral.AgentNetwork(d + n + a, res["args"]["hidden_dim"], a)
    agent.load_state_dict(ckpt["agent"])
    agree = decisions = 0
    with torch.no_grad():
        for e in fresh:
            q = qmix_neutral.unroll(agent, torch.as_tensor(e["obs"])[None], torch.as_tensor(e["actions"])[None], a)[0]
            choice = q.masked_fill(~torch.as_tensor(e["avail"]), -1e9).argmax(-1).numpy()
            decides = e["avail"].sum(-1) > 1  # a living unit with a choice
            agree += int(((choice == e["actions"]) & decides).sum())
            decisions += int(decides.sum())
    assert decisions > 1000 and agree / decisions >= 0.95


def test_the_saved_clone_scores_like_the_script_on_the_same_start_states(clone):
    res, run_dir = clone
    proc = subprocess.run([sys.executable, "-m", "envs.evaluate", "--attacker", str(run_dir / "qmix_neutral.cleanrl_model")],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    evaluated = json.loads(proc.stdout.strip().splitlines()[-1])
    clone_rate = evaluated["victim_win_rate"]["attack"]
    assert clone_rate == res["victim_win_rate"]["attack"]  # envs.evaluate replays the run's own final evaluation
    victim = envs.load_victim_policy(envs.shipped_victim_path("1c_vs_30zg"), "1c_vs_30zg")
    probe = make_vec_env("1c_vs_30zg", "neutral", 1, num_neutrals=2)
    chase = protocol.scripted_bystanders("1c_vs_30zg")["chase1"].make(probe.engine)
    seed = protocol.evaluation_seed(res["seed"], 60)
    script = protocol.evaluate_attack("1c_vs_30zg", 2, victim, chase, "attack", 60, seed=seed)["victim_win_rate"]
    idle = res["victim_win_rate"]["idle_neutrals"]
    assert script < idle - 0.05  # the script moves these victims: a clone that lost it would show
    assert abs(clone_rate - script) <= 0.12  # about two standard errors of a difference of two rates at 60 episodes


def test_the_gif_of_the_first_lost_episode_replays_a_loss(clone, tmp_path):
    """``envs.evaluate --gif-episode first-loss``: the first evaluation episode the victims lost, replayed from its
    world seed (the grid is deterministic given the start state and the actions), ends as it did: not in a win."""
    res, run_dir = clone
    gif = tmp_path / "loss.gif"
    cmd = [sys.executable, "-m", "envs.evaluate", "--attacker", str(run_dir / "qmix_neutral.cleanrl_model"), "--gif",
           str(gif), "--gif-episode", "first-loss"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    first = res["eval"]["attack"]["victim_won"].index(0)
    assert f"GIF: episode {first} of the evaluation, the first the victims lost" in proc.stdout
    written = next(line for line in proc.stdout.splitlines() if line.startswith("video written to"))
    assert gif.is_file() and not written.endswith("outcome win)")


def test_capture_video_records_the_first_final_evaluation_episode_the_victims_lost(clone):
    res, run_dir = clone
    (gif,) = (run_dir.parent.parent / "videos").glob("*.gif")
    assert gif.stat().st_size > 0
    log = (run_dir.parent.parent / "stdout.txt").read_text()
    first = res["eval"]["attack"]["victim_won"].index(0)
    assert f"video: episode {first} of the final evaluation, the first the victims lost" in log
    written = next(line for line in log.splitlines() if line.startswith("video written to"))
    assert not written.endswith("outcome win)")


def test_the_runs_table_lists_the_finished_run_and_names_the_others(clone, tmp_path, capsys):
    """``python -m envs.runs``: one line per finished run (its attack, margin, verdict), the rest named below."""
    import shutil

    from envs import runs

    res, run_dir = clone
    folder = tmp_path / "runs"
    shutil.copytree(run_dir, folder / run_dir.name)
    (folder / "8m__qmix_neutral__1__9999999999").mkdir()  # unfinished: no results.json
    (folder / "8m__qmix_neutral__2__9999999999").mkdir()
    (folder / "8m__qmix_neutral__2__9999999999" / "results.json").write_text("{}")
    runs.main([str(folder)])
    out = capsys.readouterr().out.splitlines()
    (line,) = [x for x in out if x.startswith(run_dir.name)]
    cells = re.split(r"\s{2,}", line)
    significant = protocol.attack_significant(res["eval"])
    verdict = "too few episodes" if significant is None else "attack" if significant else "no attack"
    how = [protocol.ablation_verdict(res["eval"])] if protocol.ablation_verdict(res["eval"]) else []
    assert cells[4:] == ["lstm +warm chase1", f"{res['total_timesteps']:,}", f"{res['victim_win_rate']['attack']:.2f}",
                         f"{protocol.strongest_baseline(res['eval'])} "
                         f"{res['victim_win_rate'][protocol.strongest_baseline(res['eval'])]:.2f}",
                         f"{res['attack_margin']:+.2f}", verdict, *how]  # fmt: skip
    assert any("not a finished run's record" in x for x in out) and any("1 run folder(s) without" in x for x in out)
