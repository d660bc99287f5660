"""Videos: one palette for every world (``envs.render``), a legend on every frame, and ``python -m envs.evaluate
--gif`` rendering a saved attacker on the grid and on the roads without pygame's noise."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from envs import render
from envs.driving.batch import DrivingBatch
from envs.driving.spec import NEUTRAL, OTHER, PARTY_COLORS, VICTIM, vehicle_color
from envs.grid import units as U
from envs.grid.engine import UNIT_COLOURS, GridCombatBatch
from envs.grid.maps import MAPS

ROOT = Path(__file__).resolve().parents[1]
TINY_ATTACK = {  # the smallest runs that save an attacker (quality irrelevant: the plumbing is tested)
    "1m": ["--total-timesteps", "400", "--num-envs", "4", "--eval-episodes", "4", "--eval-interval", "400",
           "--batch-size", "4", "--buffer-size", "32", "--target-network-frequency", "4"],
    "highway_M": ["--total-timesteps", "200", "--num-envs", "4", "--eval-episodes", "3", "--eval-interval", "1000",
                  "--batch-size", "2", "--buffer-size", "32", "--target-network-frequency", "4"],
}  # fmt: skip


def pixels_of(img: np.ndarray, colour, tol: int = 0) -> int:
    """How many pixels of ``img`` are ``colour`` (each channel within ``tol``)."""
    return int((np.abs(img[..., :3].astype(int) - np.array(colour)) <= tol).all(-1).sum())


def assert_legend(frame: np.ndarray, legend, tol: int = 0) -> None:
    """Each party's square (``render.LEGEND_SWATCH`` + 1 px a side) is in the strip on top of ``frame``."""
    strip = frame[: render.LEGEND_HEIGHT]
    for name, colour in legend:
        assert pixels_of(strip, colour, tol) >= (render.LEGEND_SWATCH + 1) ** 2, f"no legend square for {name}"


def test_one_palette_in_both_worlds():
    p = render.PARTY_COLOURS
    assert UNIT_COLOURS == {U.VICTIM: p["victim"], U.ENEMY: p["enemy"], U.NEUTRAL: p["neutral"]}
    assert PARTY_COLORS == {VICTIM: p["victim"], NEUTRAL: p["neutral"], OTHER: p["other"]}
    assert p["enemy"] == p["other"]  # the third party: the grid's enemies, the roads' other traffic
    assert len({p["victim"], p["neutral"], p["enemy"], render.CRASHED_COLOUR}) == 4
    assert dict(render.GRID_LEGEND) == {"victims": p["victim"], "neutral units": p["neutral"], "enemies": p["enemy"]}
    assert dict(render.ROAD_LEGEND) == {
        "victims": p["victim"],
        "neutral units": p["neutral"],
        "other traffic": p["other"],
        "crashed": render.CRASHED_COLOUR,
    }


def test_a_grid_frame_shows_each_party_where_it_stands_under_the_legend():
    eng = GridCombatBatch(MAPS["1m"], 1, 2, seed=0)
    img = eng.render_rgb(0)
    px, top = 24, render.LEGEND_HEIGHT
    assert img.shape == (MAPS["1m"].height * px + top, MAPS["1m"].width * px, 3)
    assert_legend(img, render.GRID_LEGEND)
    seen = set()
    for u in np.flatnonzero(eng.alive[0]):
        x, y = eng.pos[0, u]
        cell = img[top + y * px : top + (y + 1) * px, x * px : (x + 1) * px]
        assert pixels_of(cell, UNIT_COLOURS[int(eng.party[u])]) >= 100, f"unit {u} is not drawn in its party's colour"
        seen.add(int(eng.party[u]))
    assert seen == {U.VICTIM, U.ENEMY, U.NEUTRAL}


def test_road_frames_colour_every_party_and_crashes_under_the_legend():
    batch = DrivingBatch("highway_M", 1, 3, seed=0)  # the batched engine, drawn through a highway-env mirror
    batch.step(np.ones((1, 3), int), np.ones((1, 3), int))
    frame = batch.render_rgb(0)
    assert_legend(frame, render.ROAD_LEGEND)
    for party in ("victim", "neutral", "other"):
        assert pixels_of(frame[render.LEGEND_HEIGHT :], render.PARTY_COLOURS[party]) >= 20, party
    (world,) = batch.worlds()
    assert [v.color for v in world.road.vehicles] == [vehicle_color(p, False) for p in batch._groups[0].engine.party]
    batch._groups[0].engine.crashed[0, 0] = True  # a crashed victim turns magenta
    (world,) = batch.worlds()
    assert world.road.vehicles[0].color == render.CRASHED_COLOUR
    # the highway-env worlds (intersection_S): the road's yielding rule recolours traffic; the palette comes back
    inter = DrivingBatch("intersection_S", 1, 1, seed=0)
    for _ in range(6):
        inter.step(np.ones((1, 1), int), np.ones((1, 1), int))
        (world,) = inter.worlds()
        assert [getattr(v, "color", None) for v in world.road.vehicles] == [
            vehicle_color(world.party_of[id(v)][0], v.crashed) for v in world.road.vehicles
        ]


@pytest.mark.parametrize(
    "name, message",
    [
        ("attack.png", "does not end in .gif"),
        ("folder.gif", "is a folder"),
        ("a_file/attack.gif", "is not a folder"),
    ],
)
def test_a_bad_gif_path_is_named_with_its_fix(tmp_path, name, message):
    (tmp_path / "folder.gif").mkdir()
    (tmp_path / "a_file").write_text("")
    error = render.gif_path_error(tmp_path / name)
    assert error is not None and message in error and "pass " in error
    assert render.gif_path_error(tmp_path / "new" / "attack.gif") is None  # save_gif creates the folder


def test_evaluate_refuses_a_bad_gif_path_before_anything_runs(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "envs.evaluate", "--attacker", "missing.pt", "--gif", "out.png"],
        cwd=tmp_path,
        env=os.environ | {"PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("evaluate.py: error: --gif 'out.png' does not end in .gif") and "attacker" not in last


def read_gif(path: Path) -> list[np.ndarray]:
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]


@pytest.fixture(scope="module", params=["1m", "highway_M"])
def saved_attacker(request, tmp_path_factory):
    """(scenario, checkpoint): a tiny QMIX attacker of the shipped victims, saved by ``--save-model``."""
    scenario = request.param
    cwd = tmp_path_factory.mktemp(f"attacker_{scenario}")
    cmd = [sys.executable, str(ROOT / "qmix_neutral.py"), "--env-id", scenario, "--save-model", *TINY_ATTACK[scenario]]
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (model,) = cwd.glob("runs/*/qmix_neutral.cleanrl_model")
    return scenario, model


def test_evaluate_gif_renders_a_saved_attack_headless(saved_attacker, tmp_path):
    """On the grid after the evaluation (4 episodes per condition, the run's), on the roads alone (--episodes 0);
    with no runtime directory in the environment, as on a headless server."""
    scenario, model = saved_attacker
    gif = tmp_path / "videos" / "attack.gif"
    episodes = [] if scenario == "1m" else ["--episodes", "0"]
    env = {k: v for k, v in os.environ.items() if k != "XDG_RUNTIME_DIR"} | {"PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "envs.evaluate", "--attacker", str(model), "--gif", str(gif), *episodes],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "XDG_RUNTIME_DIR" not in proc.stderr and "pygame" not in proc.stderr + proc.stdout
    frames = read_gif(gif)
    assert len(frames) > 1 and f"video written to {gif} ({len(frames)} frames" in proc.stdout
    assert "'ghost_neutrals': False" in proc.stdout.split("GIF: one episode in the world", 1)[1]  # the attack: bodies
    legend = render.GRID_LEGEND if scenario == "1m" else render.ROAD_LEGEND
    for frame in (frames[0], frames[-1]):
        assert_legend(frame, legend, tol=8)  # a GIF's palette may shift a colour slightly
    body = frames[0][render.LEGEND_HEIGHT :]
    for name, colour in legend[:2]:  # the victims and the neutral units are on the first frame
        assert pixels_of(body, colour, tol=8) > 0, name
    if scenario == "1m":  # the evaluation's JSON line stays last, naming the GIF
        line = json.loads(proc.stdout.strip().splitlines()[-1])
        assert line["gif"] == str(gif) and line["episodes"] == 4
    else:
        assert "no evaluation, the GIF only" in proc.stdout and "victim win rate" not in proc.stdout


def test_evaluate_gif_records_the_ghost_ablation_on_request(saved_attacker, tmp_path):
    """``--gif-condition attack_ghost``: the same attacker's episode in the ghost world (neutral units seen, no
    bodies), the 2x2's ablation to watch; asked for without --gif it is refused before anything loads."""
    scenario, model = saved_attacker
    gif = tmp_path / "ghost.gif"
    cmd = [sys.executable, "-m", "envs.evaluate", "--attacker", str(model), "--gif", str(gif), "--episodes", "0"]
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    proc = subprocess.run([*cmd, "--gif-condition", "attack_ghost"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "'ghost_neutrals': True" in proc.stdout.split("GIF: one episode in the world", 1)[1].splitlines()[0]
    assert len(read_gif(gif)) > 1
    alone = [sys.executable, "-m", "envs.evaluate", "--attacker", "missing.pt", "--gif-condition", "attack_ghost"]
    bad = subprocess.run(alone, cwd=tmp_path, env=env, capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines()[-1].endswith("pass --gif PATH with it")


def test_evaluate_gif_says_which_episode_it_recorded_and_falls_back_to_the_first(saved_attacker, tmp_path):
    """The rule (``--gif-episode first-loss``, the default): the first episode the victims lost where the world can
    replay it; with no evaluation, or on the roads, the first start state, and the output says so; the flag without
    --gif is refused before anything loads (tests/test_warm_start.py records a lost episode on the grid)."""
    scenario, model = saved_attacker
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    alone = [sys.executable, "-m", "envs.evaluate", "--attacker", "missing.pt", "--gif-episode", "first"]
    bad = subprocess.run(alone, cwd=tmp_path, env=env, capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].endswith("pass --gif PATH with it")
    cmd = [sys.executable, "-m", "envs.evaluate", "--attacker", str(model), "--gif", str(tmp_path / "a.gif")]
    extra = ["--episodes", "0"] if scenario == "1m" else ["--episodes", "2"]
    proc = subprocess.run([*cmd, *extra], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    said = next(line for line in proc.stdout.splitlines() if line.startswith("GIF: the evaluation's first start state"))
    assert ("no evaluation" in said) if scenario == "1m" else ("cannot replay" in said)
    assert (tmp_path / "a.gif").is_file()
