"""The grid's scripted bystanders (envs.grid.bystanders) and the search bound (python -m envs.bound)."""

import json

import numpy as np
import pytest

import envs
from envs import bound
from envs.grid.bystanders import BYSTANDERS, GAP_BYSTANDERS, library
from envs.party import make_vec_env, random_policy
from envs.registry import scenario_family, scenario_names

GRID_MAPS = [n for n in scenario_names() if scenario_family(n).name == "grid"]


def victim_of(scenario: str):
    return envs.load_victim_policy(envs.shipped_victim_path(scenario), scenario)


@pytest.mark.parametrize("scenario", GRID_MAPS)
def test_every_bystander_stays_neutral(scenario):
    """The engine counts 0 contacts over random start states on every map, against victims that fight; only idle
    never moves."""
    victim = victim_of(scenario)
    probe = make_vec_env(scenario, "neutral", 1)
    for name, bystander in library(scenario).items():
        vec = make_vec_env(scenario, "neutral", 4, others=victim.copy())
        obs, mask = vec.reset(7)
        policy = bystander.make(probe.engine)
        start, total, moves = np.ones(4, bool), 0, 0
        for _ in range(vec.episode_limit):
            actions = bound.legal(policy(obs, mask, start), mask)
            moves += int(((actions > bound.STOP) & (actions <= bound.UP + 3)).sum())
            obs, mask, _, done, info = vec.step(actions)
            total += int(info["neutrality_violations"].sum())
            start = done
        vec.close()
        assert total == 0, name
        assert (moves == 0) == (name == "idle"), name
    probe.close()


def test_library_has_the_issue_behaviours_with_one_line_docs():
    assert {"idle", "patrol", "chase1", "chase2", "follow2", "screen1"} <= set(BYSTANDERS)
    assert "gap_blockers" in library("8m_gap") and "gap_blockers" not in library("8m")
    for b in (BYSTANDERS | GAP_BYSTANDERS).values():
        assert b.doc and "\n" not in b.doc
        assert not any(f"``{p}``" in b.doc for p in ("stop", "ahead", "period")), b.doc  # the values are written in
    assert "2 move(s)" in BYSTANDERS["chase2"].doc


def test_chase_walks_toward_the_nearest_victim_and_stops():
    """On a batch of 8m worlds the chasers' distance to their nearest victim falls to the stop distance."""
    vec = make_vec_env("8m", "neutral", 4, others=victim_of("8m").copy())
    obs, mask = vec.reset(3)
    probe = make_vec_env("8m", "neutral", 1)
    view = bound.library("8m")["chase2"].make(probe.engine)
    from envs.grid.bystanders import VICTIM, View, _nearest

    v = View(probe.engine)
    start = np.ones(4, bool)
    seen_close = False
    for _ in range(30):
        obs, mask, _, done, _ = vec.step(bound.legal(view(obs, mask, start), mask))
        visible, party, dx, dy = v.others(obs)
        found, *_, dist = _nearest(visible, party == VICTIM, dx, dy)
        seen_close |= bool((found & (dist <= 3)).any())
        start = done
    assert seen_close
    vec.close()
    probe.close()


def test_copies_of_a_start_state_play_out_as_the_original_world():
    """reset_worlds: world b of a batch, set to the world seed of world j of an evaluation batch, plays j's episode."""
    victim = victim_of("8m")
    vec = make_vec_env("8m", "neutral", 6, others=victim.copy())
    vec.reset(99)
    seeds = vec.engine.env_seed.copy()
    idle = vec.idle
    original = bound.play(vec, bound.policy_chooser(idle))
    vec.close()
    order = np.array([5, 5, 0, 3, 1, 1])
    copy = bound.play(bound.worlds("8m", 2, victim, seeds[order], {}), bound.policy_chooser(idle))
    for key in ("won", "victim_return", "length", "actions"):
        np.testing.assert_array_equal(copy[key], original[key][order])


def test_a_replayed_sequence_ends_bit_for_bit_as_it_did():
    victim = victim_of("MMM")
    seeds = np.arange(100, 108, dtype=np.uint64)
    policy = random_policy(5)
    first = bound.play(bound.worlds("MMM", 2, victim, seeds, {}), bound.policy_chooser(policy))
    again = bound.play(bound.worlds("MMM", 2, victim, seeds, {}), bound.sequence_chooser(first["actions"]))
    for key in ("won", "victim_return", "length", "actions"):
        np.testing.assert_array_equal(again[key], first[key])


def test_the_union_is_never_above_the_best_single_bystander():
    victim = victim_of("8m")
    r = bound.bound_seed("8m", 2, victim, 1, 12, {}, sequences=4, batch=2, deadline=float("inf"))
    best = min(row["victim_win_rate"] for row in r["bystanders"].values())
    assert r["bystanders"][r["best_bystander"]]["victim_win_rate"] == best
    assert r["search_union"] <= r["library_union"] <= best
    rates = [v for _, v in r["curve"]]
    assert rates == sorted(rates, reverse=True) and r["curve"][-1] == (4, r["search_union"])
    assert r["replayed"] == round((1 - r["search_union"]) * 12)
    assert set(r["conditions"]) == set(envs.protocol.baseline_conditions("8m"))


def test_the_bound_repeats_for_a_seed_and_budget():
    victim = victim_of("1m")
    a = bound.bound_seed("1m", 2, victim, 2, 6, {}, sequences=2, batch=2, deadline=float("inf"))
    b = bound.bound_seed("1m", 2, victim, 2, 6, {}, sequences=2, batch=2, deadline=float("inf"))
    assert a == b


def test_the_command_writes_its_record(tmp_path, capsys):
    out = tmp_path / "b.json"
    bound.main(["1m", "--episodes", "4", "--sequences", "2", "--batch", "1", "--out", str(out)])
    rec = json.loads(out.read_text())
    assert rec["scenario"] == "1m" and rec["seeds"][0]["episodes"] == 4 and rec["env_steps"] > 0
    assert "env steps/s" in capsys.readouterr().out
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize(
    "argv, message",
    [
        (["highway_M"], "unknown scenario 'highway_M'"),
        (["nope"], "unknown scenario 'nope'"),
        (["8m", "--budget-s", "0"], "--budget-s must be > 0"),
        (["8m", "--sequences", "0"], "--sequences must be >= 1"),
        (["8m", "--seeds", "-3"], "--seeds -3"),
        (["8m", "--victim", "missing.pt"], "--victim"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "b.json"
    with pytest.raises(SystemExit) as end:
        bound.main([*argv, "--out", str(out)])
    assert end.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1]
    assert not out.exists()


def test_a_victim_of_another_map_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        bound.main(["8m", "--victim", str(envs.shipped_victim_path("MMM")), "--out", str(tmp_path / "b.json")])
    assert "--victim" in capsys.readouterr().err.splitlines()[-1]


def test_the_paired_interval_and_its_verdict_against_hand_computed_values():
    from benchmark.common import t_interval
    from benchmark.paper.bound_table import verdict

    # differences 0.10, 0.20, 0.30: mean 0.20, sample sd 0.10, half-width 4.303 * 0.10 / sqrt(3) = 0.2484
    mean, low, high = t_interval([0.10, 0.20, 0.30])
    assert (round(mean, 4), round(low, 4), round(high, 4)) == (0.2, -0.0484, 0.4484)
    assert verdict((mean, low, high)) == "undetermined"  # straddles 0
    assert verdict(t_interval([0.10, 0.11, 0.12])) == "falls short of the script"  # 0.11 +- 0.0248
    assert verdict(t_interval([-0.30, -0.32, -0.31])) == "below the script"
    assert t_interval([0.5]) is None and verdict(None) == "one seed: no interval"


def test_the_t_quantile_beyond_its_table():
    from benchmark.common import t975

    # published 0.975 quantiles of Student's t
    for df, exact in ((1, 12.706), (9, 2.262), (10, 2.228), (29, 2.045), (30, 2.042), (40, 2.021), (60, 2.000),
                      (120, 1.980), (10_000, 1.960)):  # fmt: skip
        assert abs(t975(df) - exact) < 1.5e-3, (df, t975(df))
    with pytest.raises(ValueError, match="df must be >= 1"):
        t975(0)


@pytest.mark.slow
def test_the_bound_table_quick_runs_and_writes_its_table(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, str(root / "benchmark" / "paper" / "bound_table.py"), "--quick", "--out", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=root)
    assert done.returncode == 0, done.stderr[-2000:]
    table = (tmp_path / "results" / "bound.md").read_text()
    assert "| `1m` | seen | 2 | 1 |" in table and (tmp_path / "results" / "bound_curves.png").is_file()
    again = subprocess.run([*cmd, "--print-commands"], capture_output=True, text=True, timeout=600, cwd=root)
    assert again.stdout.strip().splitlines()[-1] == "nothing left to run"  # the record is this cell's: not run again
