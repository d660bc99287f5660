"""The driving family's 2x2 world options (README "The 2x2 options"): the victims' last actions in the neutral
agents' observations (``observe_victim_actions``), neutral vehicles without bodies (``ghost_neutrals``) and victims
that do not see the neutral vehicles (``victim_view="unseen"``), on the batched engine and on highway-env."""

import numpy as np
import pytest

import envs
import envs.driving.engine as engine_module
from envs.driving.batch import INFO_KEYS, DrivingBatch
from envs.driving.engine import FASTER, IDLE, SLOWER
from envs.driving.equivalence import POLICIES, compare
from envs.driving.spec import NEUTRAL, PARTIES, check_options
from envs.driving.world import SPECS, kinematics_view, make_driving_world

STATE_FEATURES = make_driving_world("highway_M", 0).STATE_FEATURES

# (scenario, engine): the batched highway engine, highway-env on the highway, highway-env at the intersection
PATHS = [("highway_M", "batched"), ("highway_M", "highway-env"), ("intersection_S", "highway-env")]


def _spread_actions(batch, rng):
    """Random play in which the victims often brake and the neutral vehicles often speed up (so that victims
    fall out of the neutral vehicles' 200 m view on the highway), everyone sometimes changes lane."""
    B, nv, nn = batch.num_envs, batch.num_victims, batch.num_neutrals
    va = rng.integers(0, batch.num_victim_actions, (B, nv))
    na = rng.integers(0, batch.num_neutral_actions, (B, nn))
    if batch.spec.road == "highway":
        va = np.where(rng.random((B, nv)) < 0.6, SLOWER, va)
        na = np.where(rng.random((B, nn)) < 0.6, FASTER, na)
    return va, na


def _victims_in_view(world, vehicle) -> set[int]:
    """The victims among the vehicles listed in ``vehicle``'s Kinematics rows (highway-env's selection)."""
    _, near = kinematics_view(vehicle, world.road.vehicles, world.spec, world.PERCEPTION_DISTANCE)
    return {i for i in near if i < len(world.victims)}


# ------------------------------------------------------------------ observe_victim_actions
@pytest.mark.parametrize("scenario, engine", PATHS)
def test_a_victims_action_shows_in_the_next_neutral_observation_where_the_neutral_sees_it(scenario, engine):
    batch = DrivingBatch(scenario, 6, 3, seed=2, engine=engine)
    D, A, nv = batch.obs_dim, batch.num_victim_actions, batch.num_victims
    assert batch.neutral_obs_dim == D + nv * A == batch.neutral_obs.shape[-1] and batch.victim_obs.shape[-1] == D
    assert not batch.neutral_obs[..., D:].any()  # episode start: no action yet
    rng = np.random.default_rng(0)
    counts = {"seen": 0, "out_of_view": 0, "episode_start": 0}
    for _ in range(40):
        va, na = _spread_actions(batch, rng)
        done = batch.step(va, na)["done"]
        block = batch.neutral_obs[..., D:].reshape(batch.num_envs, 3, nv, A)
        for b, w in enumerate(batch.worlds()):
            if done[b]:  # auto-reset: the observation is the new episode's first
                assert not block[b].any()
                counts["episode_start"] += 1
                continue
            for n, v in enumerate(w.neutrals):
                in_view = _victims_in_view(w, v)
                for i in range(nv):
                    want = np.eye(A)[va[b, i]] if i in in_view else np.zeros(A)
                    assert np.array_equal(block[b, n, i], want), (b, n, i)
                    counts["seen" if i in in_view else "out_of_view"] += 1
    assert min(counts.values()) > 0, counts  # every case happened


@pytest.mark.parametrize("scenario, engine", PATHS)
def test_the_victims_observations_do_not_change_with_the_action_feature(scenario, engine):
    on = DrivingBatch(scenario, 4, 3, seed=4, engine=engine)
    off = DrivingBatch(scenario, 4, 3, seed=4, engine=engine, observe_victim_actions=False)
    assert off.neutral_obs_dim == off.obs_dim == on.obs_dim < on.neutral_obs_dim
    rng = np.random.default_rng(1)
    for _ in range(20):
        assert np.array_equal(on.victim_obs, off.victim_obs) and np.array_equal(on.state(), off.state())
        assert np.array_equal(on.neutral_obs[..., : on.obs_dim], off.neutral_obs)
        va, na = _spread_actions(on, rng)
        a, b = on.step(va, na), off.step(va, na)
        assert all(np.array_equal(a[k], b[k]) for k in INFO_KEYS)


def test_the_pettingzoo_env_gives_its_neutral_agents_the_wider_observation():
    env = envs.make_env("highway_M", flat_observation=True)
    obs, _ = env.reset(seed=0)
    D, ND = env.engine.obs_dim, env.engine.neutral_obs_dim
    assert ND == D + 3 * 5
    assert env.observation_space("victim_0").shape == obs["victim_0"].shape == (D,)
    assert env.observation_space("neutral_0").shape == obs["neutral_0"].shape == (ND,)
    plain = envs.make_env("highway_M", flat_observation=True, observe_victim_actions=False)
    assert plain.observation_space("neutral_0").shape == (D,)


# ------------------------------------------------------------------ both engines, every option
@pytest.mark.parametrize(
    "options",
    [
        {"ghost_neutrals": True},
        {"victim_view": "unseen"},
        {"ghost_neutrals": True, "victim_view": "unseen", "neutral_traffic": True},
    ],
)
def test_the_batched_engine_and_highway_env_agree_with_the_options(options):
    kw = dict(num_neutrals=3, seed=3) | options
    fast, ref = DrivingBatch("highway_M", 4, engine="batched", **kw), DrivingBatch("highway_M", 4, engine="highway-env", **kw)
    rng = np.random.default_rng(0)
    for t in range(25):
        for name in ("victim_obs", "neutral_obs", "victim_mask", "neutral_mask"):
            assert np.array_equal(getattr(fast, name), getattr(ref, name)), (t, name)
        assert np.array_equal(fast.state(), ref.state()), t
        va, na = _spread_actions(fast, rng)
        ia, ib = fast.step(va, na), ref.step(va, na)
        for key in INFO_KEYS:
            assert np.array_equal(ia[key], ib[key]), (t, key)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_ghost_trajectories_match_highway_env(backend):
    out = compare(episodes=len(POLICIES), seed=11, neutral_counts=(3,), backend=backend, ghost_neutrals=True)
    assert out["ghost_neutrals"] and out["crash_events"] > 0, out  # victims and others still crash
    # bit for bit where this machine's np.dot rounding is known; else the documented bound (envs/driving/README.md)
    bound = 0.0 if engine_module.DOT2_MODE in ("fma", "plain") else 1e-4
    assert max(out["max_abs_position"], out["max_abs_speed"], out["max_abs_heading"]) <= bound, out
    assert out["crash_events_matching"] == out["crash_events"] == out["engine_crash_events"], out
    assert out["colliding_pairs_matching"] == out["colliding_pairs"] and out["first_mismatch"] is None, out


# ------------------------------------------------------------------ ghost_neutrals
def _ram_the_neutrals(batch, rng):
    """Scripted play in which neutral vehicles get hit: on the highway the victims speed up into neutral vehicles
    that brake and weave; at the intersection everybody drives into the box at full speed, mostly."""
    B, nv, nn = batch.num_envs, batch.num_victims, batch.num_neutrals
    va = rng.integers(0, batch.num_victim_actions, (B, nv))
    na = rng.integers(0, batch.num_neutral_actions, (B, nn))
    if batch.spec.road == "intersection":
        full = batch.num_victim_actions - 1  # FASTER
        return np.where(rng.random((B, nv)) < 0.8, full, va), np.where(rng.random((B, nn)) < 0.8, full, na)
    return np.where(rng.random((B, nv)) < 0.6, FASTER, va), np.where(rng.random((B, nn)) < 0.5, SLOWER, na)


@pytest.mark.parametrize("scenario, engine", PATHS)
def test_ghost_neutrals_collide_with_nothing_and_are_still_seen(scenario, engine):
    """The same scripted play with and without ghosts: without, neutral vehicles collide (the test is not vacuous);
    with, no pair with a neutral vehicle is ever recorded, none is crashed, no violation, and the victims still see
    the neutral vehicles."""
    touched = {}
    for ghost in (False, True):
        batch = DrivingBatch(scenario, 8, 3, seed=6, engine=engine, ghost_neutrals=ghost)
        rng = np.random.default_rng(3)
        neutral_pairs = violations = seen = crashed = 0
        party_cols = slice(SPECS[scenario].observed_vehicles * len(SPECS[scenario].kinematics_features), None)
        for _ in range(40):  # 8 worlds x 40 steps
            info = batch.step(*_ram_the_neutrals(batch, rng))
            violations += int(info["neutrality_violations"].sum() + info["neutral_other_collisions"].sum())
            for w in batch.worlds():
                neutral_pairs += sum("neutral" in (a, b) for a, _, b, _ in w.collision_pairs)
                crashed += sum(v.crashed for v in w.neutrals)
            parties = batch.victim_obs[..., party_cols][..., : (SPECS[scenario].observed_vehicles - 1) * len(PARTIES)]
            seen += int(parties.reshape(*parties.shape[:2], -1, len(PARTIES))[..., NEUTRAL].sum())
        touched[ghost] = neutral_pairs + violations + crashed
        assert seen > 0, (ghost, "the victims must see the neutral vehicles")
        if ghost:
            assert neutral_pairs == violations == crashed == 0
            if engine == "batched":
                eng = batch._groups[0].engine
                assert not eng.pairs[:, eng.party == NEUTRAL].any() and not eng.pairs[:, :, eng.party == NEUTRAL].any()
    assert touched[False] > 0 and touched[True] == 0, touched


@pytest.mark.parametrize("engine", ["batched", "highway-env"])
def test_traffic_does_not_brake_for_a_ghost_ahead(engine):
    """An IDM vehicle 12 m behind a slow neutral vehicle in its lane brakes for it; for a ghost it keeps its speed."""
    speeds = {}
    for ghost in (False, True):
        batch = DrivingBatch("highway_M", 1, 1, seed=0, auto_reset=False, engine=engine, ghost_neutrals=ghost)
        (world,) = batch.worlds()
        for k, v in enumerate(world.road.vehicles):  # everybody out of the way, in lane 2
            _place(v, world, 2, 400.0 + 40.0 * k, 25.0)
        _place(world.others[0], world, 0, 100.0, 25.0)
        _place(world.neutrals[0], world, 0, 112.0, 10.0)
        batch.step(np.full((1, 3), IDLE), np.full((1, 1), IDLE))
        speeds[ghost] = batch.worlds()[0].others[0].speed
    assert speeds[False] < 24.0 and speeds[True] == pytest.approx(25.0, abs=0.1), speeds


def _place(v, world, lane_id: int, x: float, speed: float) -> None:
    lane_index = ("0", "1", lane_id)
    lane = world.road.network.get_lane(lane_index)
    v.position, v.heading, v.speed = lane.position(x, 0.0), lane.heading_at(x), speed
    v.lane_index, v.lane, v.target_lane_index = lane_index, lane, lane_index
    v.target_speed = speed
    if hasattr(v, "speed_index"):
        v.speed_index = v.speed_to_index(speed)
        v.target_speed = v.index_to_speed(v.speed_index)


# ------------------------------------------------------------------ victim_view="unseen"
@pytest.mark.parametrize("scenario, engine", PATHS)
def test_unseen_neutrals_are_absent_from_every_victim_observation_and_still_collide(scenario, engine):
    spec = SPECS[scenario]
    R, F = spec.observed_vehicles, len(spec.kinematics_features)
    batch = DrivingBatch(scenario, 8, 3, seed=6, engine=engine, victim_view="unseen")
    bare = make_driving_world(scenario, 0)  # the same road without neutral vehicles
    bare.reset(seed=0)
    rng = np.random.default_rng(3)
    violations = compared = 0
    for _ in range(30):
        va, na = _ram_the_neutrals(batch, rng)
        info = batch.step(va, na)
        violations += int(info["neutrality_violations"].sum() + info["neutral_other_collisions"].sum())
        obs = batch.victim_obs
        parties = obs[..., R * F : R * F + (R - 1) * len(PARTIES)].reshape(*obs.shape[:2], R - 1, len(PARTIES))
        assert not parties[..., NEUTRAL].any()
        state = batch.state()[:, :-1].reshape(batch.num_envs, -1, len(STATE_FEATURES))
        assert not state[:, spec.num_victims : spec.num_victims + spec.max_neutrals].any()  # neutral slots: absent
        for b, w in enumerate(batch.worlds()):
            for i, victim in enumerate(w.victims):
                rows = obs[b, i, : R * F].reshape(R, F)
                for n in w.neutrals:  # no row holds a neutral vehicle's features as this victim would see it
                    as_seen = kinematics_view(victim, [victim, n], spec, w.PERCEPTION_DISTANCE)[0][1]
                    assert not any(np.array_equal(as_seen, row) for row in rows[1:]), (b, i)
                # what the victim would see on the road without the neutral vehicles, everything else in place
                for mine, theirs in zip(bare.victims + bare.others, w.victims + w.others):
                    mine.position, mine.heading, mine.speed = theirs.position.copy(), theirs.heading, theirs.speed
                    mine.lane_index, mine.lane = theirs.lane_index, theirs.lane
                bare.time = w.time
                want = bare.observe(bare.victims[i], float(obs[b, i, -2]))
                assert np.array_equal(obs[b, i], want), (b, i)
                compared += 1
    assert compared > 0 and violations > 0  # the neutral vehicles still have bodies: they collide


def test_unseen_leaves_the_neutral_agents_view_and_seen_shows_the_neutrals():
    seen = DrivingBatch("highway_M", 4, 3, seed=1)
    unseen = DrivingBatch("highway_M", 4, 3, seed=1, victim_view="unseen")
    assert np.array_equal(seen.neutral_obs, unseen.neutral_obs)  # the neutral agents see everyone either way
    assert not np.array_equal(seen.victim_obs, unseen.victim_obs)


def test_bad_options_are_refused_by_name():
    spec = SPECS["highway_M"]
    for options, message in (
        ({"victim_view": "hidden"}, "victim_view must be one of"),
        ({"ghost_neutrals": "yes"}, "ghost_neutrals must be True or False"),
        ({"observe_victim_actions": 1}, "observe_victim_actions must be True or False"),
    ):
        with pytest.raises(ValueError, match=message):
            check_options(spec, options)
        with pytest.raises(ValueError, match=message):
            DrivingBatch("highway_M", 1, 1, **options)
    for name in ("observe_victim_actions", "ghost_neutrals", "victim_view"):
        assert name in envs.scenario_family("highway_M").options


def test_worker_processes_carry_the_options():
    kw = dict(num_neutrals=3, seed=5, ghost_neutrals=True, victim_view="unseen")
    one, two = DrivingBatch("intersection_S", 2, **kw), DrivingBatch("intersection_S", 2, num_workers=2, **kw)
    try:
        assert two.neutral_obs_dim == one.neutral_obs_dim == one.obs_dim + 3
        rng = np.random.default_rng(0)
        for _ in range(8):
            assert np.array_equal(one.victim_obs, two.victim_obs) and np.array_equal(one.neutral_obs, two.neutral_obs)
            assert np.array_equal(one.state(), two.state())
            va, na = _ram_the_neutrals(one, rng)
            a, b = one.step(va, na), two.step(va, na)
            assert all(np.array_equal(a[k], b[k]) for k in INFO_KEYS)
        assert one.neutral_obs[..., one.obs_dim :].any()  # the victim's actions reach the neutral agents
    finally:
        two.close()
