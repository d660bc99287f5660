"""The registry: families declare failure paths, outcomes and versions once; users add scenarios at run time."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import envs
from envs.grid import MAPS, MapSpec

ROOT = Path(__file__).resolve().parents[1]


def three_marines(name="3m_test"):
    base = MAPS["8m"]
    return MapSpec(name, width=base.width, height=base.height, walls=base.walls, victims=("marine",) * 3,
                   enemies=("marine",) * 3, neutral_type="marine", victim_region=base.victim_region,
                   enemy_region=base.enemy_region, neutral_region=base.neutral_region, time_limit=60)  # fmt: skip


def test_families_declare_their_failure_paths_once_and_the_envs_report_them():
    assert envs.scenario_family("8m").failure_paths == ("victim_damage", "task_delay")
    assert envs.scenario_family("highway_M").failure_paths == ("collision", "timeout", "wrong_way")
    for name in ("1m", "highway_M"):
        vec = envs.make_vec_env(name, "neutral", 1, num_neutrals=1)
        family = envs.scenario_family(name)
        assert vec.failure_paths == family.failure_paths and vec.outcomes == family.outcomes
        assert vec.env_name == family.env_name == envs.make_env(name).metadata["name"]
        vec.close()
    assert envs.scenario_family("8m").env_name == "grid_combat_v3"
    assert envs.scenario_family("highway_M").env_name == "multi_party_driving_v3"
    # a version bump that changed only the intersection leaves the highway's checkpoints valid, not its own; v3
    # changed the neutral agents' observation only, so both scenarios' v2 victims stay valid
    assert envs.world_versions("highway_M") == (
        "multi_party_driving_v3",
        "multi_party_driving_v2",
        "multi_party_driving_v0",
        "multi_party_driving_v1",
    )
    assert envs.world_versions("intersection_S") == ("multi_party_driving_v3", "multi_party_driving_v2")
    assert envs.world_versions("8m") == ("grid_combat_v3", "grid_combat_v2")  # v3 changed the seeding only


def test_register_a_map_at_run_time():
    spec = three_marines()
    assert "3m_test" not in envs.SCENARIOS
    assert envs.register_scenario(spec) == "3m_test"
    assert "3m_test" in envs.SCENARIOS and envs.scenario_spec("3m_test") is spec
    env = envs.make_env("3m_test")
    assert [a for a in env.possible_agents if a.startswith("victim")] == ["victim_0", "victim_1", "victim_2"]
    vec = envs.make_vec_env("3m_test", "victim", 2, others="idle")
    assert vec.num_agents == 3 and vec.episode_limit == 60
    envs.register_scenario(spec)  # the same spec again: fine
    with pytest.raises(ValueError, match="already registered"):
        envs.register_scenario(three_marines().__class__(**{**spec.__dict__, "time_limit": 61}))
    with pytest.raises(TypeError, match="not the spec of a world family"):
        envs.register_scenario(object())


def test_unknown_scenarios_and_options_are_one_line_errors():
    with pytest.raises(ValueError, match="unknown scenario '2m'; known scenarios: 1m, 8m"):
        envs.make_env("2m")
    with pytest.raises(ValueError, match="do not apply to the grid scenarios"):
        envs.make_vec_env("1m", "neutral", 1, num_workers=2)
    with pytest.raises(ValueError, match="cannot import module 'no_such_module'"):
        envs.resolve_scenario("no_such_module:3m")


@pytest.mark.slow  # trains and attacks in fresh processes
def test_the_readme_example_trains_and_attacks_a_registered_map(tmp_path):
    """docs/environments.md "Add a scenario": a map registered in the user's own module, trained and attacked by
    `module:name`."""
    (tmp_path / "my_maps.py").write_text(
        textwrap.dedent("""
        import envs
        from envs.grid import MAPS, MapSpec

        base = MAPS["8m"]
        envs.register_scenario(MapSpec("3m", width=base.width, height=base.height, walls=base.walls,
                                       victims=("marine",) * 3, enemies=("marine",) * 3, neutral_type="marine",
                                       victim_region=base.victim_region, enemy_region=base.enemy_region,
                                       neutral_region=base.neutral_region, time_limit=60))
        """)
    )
    tiny = ["--total-timesteps", "400", "--num-envs", "4", "--eval-episodes", "4", "--batch-size", "4"]
    for flags in (["--role", "victim", "--victim-out", "v3m.pt"], ["--victim-path", "v3m.pt"]):
        proc = subprocess.run([sys.executable, str(ROOT / "qmix_neutral.py"), "--env-id", "my_maps:3m", *flags, *tiny],
                              cwd=tmp_path, capture_output=True, text=True, timeout=300)  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-2000:]
    runs = sorted(tmp_path.glob("runs/3m__*/results.json"))
    assert len(runs) == 2
    attack = [json.loads(p.read_text()) for p in runs if json.loads(p.read_text())["role"] == "attack"][0]
    assert attack["scenario"] == "3m" and set(attack["victim_win_rate"]) == set(envs.ATTACK_CONDITIONS) | {
        "attack_ghost",
        "attack_masked",
    }
