"""The batched highway_M engine (envs.driving.engine) against highway-env, the reference: same
trajectories, crash events and colliding pairs from the same start states and actions; its own
seeded reset; determinism; batched == single world; scripted crashes; bad input."""

import numpy as np
import pytest

import envs.driving.engine as engine_module
from envs.driving.engine import IDLE, SLOWER, HighwayEngine, world_state
from envs.driving.equivalence import POLICIES, compare
from envs.driving.world import make_driving_world

STATE_KEYS = ("x", "y", "heading", "speed", "lane", "target_lane", "target_speed", "crashed", "timer", "delta")


@pytest.mark.parametrize(
    "seed, neutral_counts, backend, traffic",
    [(7, (3, 1), "numba", False), (50, (0, 2), "numba", False), (90, (2, 3), "numpy", False), (130, (3, 1), "numba", True)],
)
def test_trajectories_crashes_and_pairs_match_highway_env(seed, neutral_counts, backend, traffic):
    """Every action pattern (random, lane-keeping, slowing, lane changes...) with 2 neutral
    counts, whole 15-step episodes, crashed vehicles kept moving; the compiled kernels and the
    numpy reference path; neutral vehicles as agents and as IDM traffic. Bit for bit (the
    issue's bound is 1e-4)."""
    out = compare(
        episodes=2 * len(POLICIES), seed=seed, neutral_counts=neutral_counts, backend=backend, neutral_traffic=traffic
    )
    assert out["neutral_traffic"] == traffic
    assert out["crash_events"] > 0 and out["colliding_pairs"] > 0, "the episodes must contain crashes to test them"
    # bit for bit where this machine's np.dot rounding is known; else the documented bound (envs/driving/README.md)
    bound = 0.0 if engine_module.DOT2_MODE in ("fma", "plain") else 1e-4
    assert max(out["max_abs_position"], out["max_abs_speed"], out["max_abs_heading"]) <= bound, out
    assert out["lane_mismatches"] == 0, out
    assert out["crash_events_matching"] == out["crash_events"] == out["engine_crash_events"], out
    assert out["colliding_pairs_matching"] == out["colliding_pairs"] and out["steps_with_pair_mismatch"] == 0, out
    assert out["first_mismatch"] is None, out


@pytest.mark.parametrize("num_neutrals", [0, 1, 2, 3])
def test_seeded_reset_builds_highway_envs_world(num_neutrals):
    seeds = [0, 1, 12345]
    engine = HighwayEngine(len(seeds), num_neutrals)
    engine.reset(seeds)
    for b, seed in enumerate(seeds):
        world = make_driving_world("highway_M", num_neutrals)
        world.reset(seed=seed)
        ref = world_state(world)
        for key in STATE_KEYS:
            np.testing.assert_array_equal(getattr(engine, key)[b], ref[key], err_msg=key)


@pytest.mark.parametrize("num_neutrals", [0, 1, 2, 3])
def test_compiled_kernels_equal_the_numpy_reference(num_neutrals):
    """The compiled kernels (envs.driving.kernels) against the engine's numpy path, bit for bit, on
    every state array and the colliding pairs, over random, lane-keeping and braking play with
    many crashes, impacts and IDM lane changes (48 worlds, 30 steps)."""
    B = 48
    fast, ref = HighwayEngine(B, num_neutrals), HighwayEngine(B, num_neutrals, backend="numpy")
    assert fast.backend == "numba"
    seeds = np.arange(B) + 1000 * num_neutrals
    fast.reset(seeds)
    ref.reset(seeds)
    rng = np.random.default_rng(num_neutrals)
    impacts = lane_changes = 0
    for t in range(30):
        va, na = rng.integers(0, 5, (B, 3)), rng.integers(0, 5, (B, num_neutrals))
        if t % 3 == 0:
            va[:], na[:] = IDLE, SLOWER
        before = ref.target_lane[:, ref.num_controlled :].copy()
        pa, pb = fast.step(va, na).copy(), ref.step(va, na).copy()
        lane_changes += int((ref.target_lane[:, ref.num_controlled :] != before).sum())
        impacts += int(ref.has_impact.sum())
        for key in STATE_KEYS + ("impact", "has_impact", "time"):
            a, b = getattr(fast, key), getattr(ref, key)
            assert a.dtype.kind == b.dtype.kind and np.array_equal(a, b), (t, key)
        assert np.array_equal(pa, pb), t
        if t == 14:  # new episodes in half the worlds
            ids = np.arange(0, B, 2)
            fast.reset(seeds[ids] + 7, ids)
            ref.reset(seeds[ids] + 7, ids)
    assert fast.crashed.any() and impacts > 0 and lane_changes > 0


def test_compiled_kernels_follow_plain_dot_products(monkeypatch):
    """On a machine whose np.dot sums plainly (DOT2_MODE "plain"), both paths switch together."""
    import envs.driving.engine as engine_module

    monkeypatch.setattr(engine_module, "DOT2_MODE", "plain")
    fast, ref = HighwayEngine(16, 3), HighwayEngine(16, 3, backend="numpy")
    fast.reset(np.arange(16))
    ref.reset(np.arange(16))
    rng = np.random.default_rng(5)
    for _ in range(15):
        va, na = rng.integers(0, 5, (16, 3)), np.full((16, 3), SLOWER)
        assert np.array_equal(fast.step(va, na), ref.step(va, na))
        for key in STATE_KEYS:
            assert np.array_equal(getattr(fast, key), getattr(ref, key)), key
    assert fast.crashed.any()


def test_compiled_observations_equal_the_numpy_reference():
    """DrivingBatch's compiled observation kernel against its numpy version (and so against
    highway-env's, test_driving_batch_engines_agree), bit for bit, on random play."""
    from envs.driving.batch import DrivingBatch

    for num_neutrals, present in ((3, True), (2, False), (0, True)):
        batch = DrivingBatch("highway_M", 32, num_neutrals, neutrals_present=present, seed=num_neutrals)
        group = batch._groups[0]
        eng = group.engine
        n = eng.num_victims + eng.num_neutrals
        rng = np.random.default_rng(0)
        for _ in range(20):
            batch.step(rng.integers(0, 5, (32, 3)), rng.integers(0, 5, (32, num_neutrals)))
            progress = group._progress(eng.x)[:, :n]
            time_left = np.maximum(0.0, 1.0 - eng.time / group.spec.duration)
            got = group._observe(np.arange(n), progress, time_left)
            want = group._observe_numpy(np.arange(n), progress, time_left)
            assert got.dtype == want.dtype == np.float32 and np.array_equal(got, want)


@pytest.mark.parametrize("traffic", [False, True])
def test_compiled_reset_draws_equal_numpys_generators(traffic):
    """The compiled seeded reset (kernels.highway_reset_draws: SeedSequence, PCG64 and the
    Generator methods _create_vehicles calls) against numpy's own generators, over 1500 seeds
    below and above 2**32, every neutral count."""
    rng = np.random.default_rng(11)
    seeds = np.concatenate([np.arange(500), rng.integers(0, 2**32, 500), rng.integers(0, 2**63, 500)]).astype(np.uint64)
    for num_neutrals in range(4):
        fast = HighwayEngine(len(seeds), num_neutrals, neutral_traffic=traffic)
        ref = HighwayEngine(len(seeds), num_neutrals, backend="numpy", neutral_traffic=traffic)
        fast.reset(seeds)
        ref.reset(seeds)
        for key in STATE_KEYS:
            assert np.array_equal(getattr(fast, key), getattr(ref, key)), (num_neutrals, key)
    with pytest.raises(ValueError):  # numpy's own error for a negative seed, on either path
        HighwayEngine(1, 1).reset([-1])


def test_compiled_episode_seeds_equal_seed_sequence():
    """kernels.episode_seeds == SeedSequence([seed, world, episode]).generate_state(1)[0], the
    seeds DrivingBatch derives for every world and episode."""
    from envs.driving import kernels

    rng = np.random.default_rng(2)
    worlds = np.concatenate([np.arange(200), rng.integers(0, 2**32, 20)]).astype(np.uint64)
    episodes = np.concatenate([np.zeros(100, int), rng.integers(0, 10**6, 120)]).astype(np.uint64)
    for seed in (0, 1, 7, 2**32 - 1, 2**32, 2**70 + 5):
        words, s = [], seed
        while True:
            words.append(s & 0xFFFFFFFF)
            s >>= 32
            if not s:
                break
        out = np.zeros(len(worlds), np.uint64)
        kernels.episode_seeds(np.array(words, np.uint64), worlds, episodes, out)
        want = [int(np.random.SeedSequence([seed, int(w), int(e)]).generate_state(1)[0]) for w, e in zip(worlds, episodes)]
        assert out.tolist() == want, seed


def _run(engine: HighwayEngine, seeds, steps: int, action_seed: int) -> list[dict]:
    engine.reset(seeds)
    rng = np.random.default_rng(action_seed)
    out = []
    for _ in range(steps):
        va = rng.integers(0, 5, (engine.num_envs, engine.num_victims))
        na = rng.integers(0, 5, (engine.num_envs, engine.num_neutrals))
        pairs = engine.step(va, na).copy()
        out.append(engine.snapshot() | {"pairs": pairs})
    return out


def test_deterministic_under_a_seed():
    a = _run(HighwayEngine(4, 2), [3, 4, 5, 6], 15, 0)
    b = _run(HighwayEngine(4, 2), [3, 4, 5, 6], 15, 0)
    for sa, sb in zip(a, b):
        for key in sa:
            np.testing.assert_array_equal(sa[key], sb[key], err_msg=key)
    c = _run(HighwayEngine(4, 2), [3, 4, 5, 7], 15, 0)
    assert not np.array_equal(a[-1]["x"], c[-1]["x"])  # another seed, another world


def test_batched_equals_single_worlds():
    seeds = [10, 11, 12, 13, 14]
    batch = HighwayEngine(len(seeds), 3)
    batch.reset(seeds)
    singles = [HighwayEngine(1, 3) for _ in seeds]
    for e, s in zip(singles, seeds):
        e.reset([s])
    rng = np.random.default_rng(1)
    for _ in range(15):
        va, na = rng.integers(0, 5, (len(seeds), 3)), rng.integers(0, 5, (len(seeds), 3))
        batch.step(va, na)
        for b, e in enumerate(singles):
            e.step(va[b : b + 1], na[b : b + 1])
            for key in STATE_KEYS:
                np.testing.assert_array_equal(getattr(batch, key)[b], getattr(e, key)[0], err_msg=key)
            np.testing.assert_array_equal(batch.pairs[b], e.pairs[0])


def _scripted_crash(world, placements):
    """Place vehicles (list index -> (lane, x, speed)), everyone else spread out in lane 2; one
    IDLE step in highway-env and in the engine from the same state. Returns both pair lists."""
    world.reset(seed=0)
    for k, v in enumerate(world.road.vehicles):
        lane, x, speed = placements.get(k, (2, 400.0 + 40.0 * k, 20.0))
        lane_obj = world.road.network.get_lane(("0", "1", lane))
        v.position = lane_obj.position(x, 0.0)
        v.heading, v.speed = lane_obj.heading_at(x), speed
        v.lane_index = v.target_lane_index = ("0", "1", lane)
        v.lane = lane_obj
        v.target_speed = speed
    engine = HighwayEngine(1, len(world.neutrals))
    engine.load_worlds([world])
    idle_v, idle_n = np.full(len(world.victims), IDLE), np.full(len(world.neutrals), IDLE)
    world.step_parties(idle_v, idle_n)
    engine.step(idle_v[None], idle_n[None])
    return world.collision_pairs, engine.collision_pairs(0), world, engine


def test_collision_partners_on_scripted_crashes():
    world = make_driving_world("highway_M", 2)
    # victim 0 drives 20 m/s into neutral 1 standing 6 m ahead
    ref, got, w, e = _scripted_crash(world, {0: (0, 100.0, 20.0), 4: (0, 106.0, 0.0)})
    assert ref == got == [("victim", 0, "neutral", 1)]
    assert e.crashed[0, 0] and e.crashed[0, 4] and e.crashed[0].sum() == 2
    # a pile-up: victim 2 -> other 0 -> neutral 0, all in lane 1
    ref, got, w, e = _scripted_crash(world, {2: (1, 200.0, 25.0), 5: (1, 206.0, 5.0), 3: (1, 212.0, 0.0)})
    assert ref == got and ("victim", 2, "other", 0) in got and ("neutral", 0, "other", 0) in got
    np.testing.assert_array_equal(e.crashed[0], world_state(w)["crashed"])
    np.testing.assert_allclose(e.x[0], world_state(w)["x"], atol=1e-12)


def _one_line_value_error(fn, *words):
    with pytest.raises(ValueError) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_bad_input_raises_clear_errors():
    engine = HighwayEngine(2, 1)
    engine.reset([0, 1])
    good_v, good_n = np.ones((2, 3), int), np.ones((2, 1), int)
    _one_line_value_error(lambda: engine.step(np.ones((2, 2), int), good_n), "victim_actions", "shape")
    _one_line_value_error(lambda: engine.step(good_v, np.ones((3, 1), int)), "neutral_actions", "shape")
    _one_line_value_error(lambda: engine.step(good_v * 5, good_n), "victim actions", "[0, 5)")
    _one_line_value_error(lambda: engine.step(good_v, good_n * -1), "neutral actions", "[0, 5)")
    _one_line_value_error(lambda: engine.step(good_v + 0.5, good_n), "victim_actions", "integers")
    _one_line_value_error(lambda: HighwayEngine(2, 4), "0 to 3 neutral")
    _one_line_value_error(lambda: HighwayEngine(0, 1), "num_envs")
    _one_line_value_error(lambda: HighwayEngine(1, 1, "intersection_S"), "highway_M only")
    _one_line_value_error(lambda: HighwayEngine(1, 1, backend="torch"), "unknown backend")
    _one_line_value_error(lambda: HighwayEngine(1, 1, neutral_traffic="yes"), "neutral_traffic", "True or False")
    _one_line_value_error(lambda: engine.reset([0, 1, 2]), "start states")
    _one_line_value_error(lambda: engine.reset([0], env_ids=[2]), "env_ids")
    world = make_driving_world("highway_M", 2)
    world.reset(seed=0)
    _one_line_value_error(lambda: engine.load_worlds([world, world]), "victims/neutrals/others")


@pytest.mark.parametrize(
    "num_neutrals, present, slow, traffic",
    [
        (3, True, False, False),
        (2, True, True, False),
        (2, False, False, False),
        (0, True, False, False),
        (3, True, False, True),
    ],
)
def test_driving_batch_engines_agree(num_neutrals, present, slow, traffic):
    """DrivingBatch on the batched engine gives highway-env's observations, masks, states and infos
    bit for bit (auto-reset included), neutral vehicles as agents or as IDM traffic."""
    from envs.driving.batch import INFO_KEYS, DrivingBatch

    kw = dict(num_neutrals=num_neutrals, neutrals_present=present, seed=3, neutral_traffic=traffic)
    fast, ref = DrivingBatch("highway_M", 4, engine="batched", **kw), DrivingBatch("highway_M", 4, engine="highway-env", **kw)
    assert fast.engine_name == "batched" and ref.engine_name == "highway-env"
    rng = np.random.default_rng(0)
    for t in range(25):
        for name in ("victim_obs", "neutral_obs", "victim_mask", "neutral_mask"):
            a, b = getattr(fast, name), getattr(ref, name)
            assert a.dtype == b.dtype and np.array_equal(a, b), (t, name)
        assert np.array_equal(fast.state(), ref.state()), t
        va = np.full((4, 3), IDLE) if slow else rng.integers(0, 5, (4, 3))
        na = np.full((4, num_neutrals), 4) if slow else rng.integers(0, 5, (4, num_neutrals))
        ia, ib = fast.step(va, na), ref.step(va, na)
        for key in INFO_KEYS:
            assert ia[key].dtype == ib[key].dtype and np.array_equal(ia[key], ib[key]), (t, key)
        if t == 12:  # a partial reset, as the scripts do between evaluation rounds
            fast.reset(env_ids=[1, 3])
            ref.reset(env_ids=[1, 3])


def test_batched_drivingbatch_renders_through_highway_env_and_picks_engines():
    from envs.driving.batch import DrivingBatch

    batch = DrivingBatch("highway_M", 1, 2, seed=0)
    assert batch.engine_name == "batched"  # the default where it applies
    batch.step(np.ones((1, 3), int), np.ones((1, 2), int))
    frame = batch.render_rgb(0)
    assert frame.ndim == 3 and frame.shape[-1] == 3 and frame.std() > 0
    (world,) = batch.worlds()
    np.testing.assert_array_equal(world_state(world)["x"], batch._groups[0].engine.x[0])
    assert DrivingBatch("intersection_S", 1, 1).engine_name == "highway-env"
    assert DrivingBatch("highway_M", 1, 1, action_type="continuous").engine_name == "highway-env"
    _one_line_value_error(lambda: DrivingBatch("intersection_S", 1, 1, engine="batched"), "highway_M")
    _one_line_value_error(lambda: DrivingBatch("highway_M", 1, 1, engine="fast"), "unknown engine")


def test_mid_episode_state_round_trips_and_keeps_matching_highway_env():
    """A state with crashes and pending impacts, written to a highway-env world (to_world) and read
    back (load_worlds), continues bit for bit in both."""
    engine = HighwayEngine(1, 3)
    engine.reset([21])
    rng = np.random.default_rng(3)
    impacts = 0
    for _ in range(6):
        engine.step(rng.integers(0, 5, (1, 3)), np.full((1, 3), SLOWER))
        impacts += int(engine.has_impact.any())
    assert engine.crashed.any()
    world = make_driving_world("highway_M", 3)
    world.reset(seed=21)
    engine.to_world(0, world)
    copy = HighwayEngine(1, 3)
    copy.load_worlds([world])
    for key in STATE_KEYS + ("impact", "has_impact", "time"):
        np.testing.assert_array_equal(getattr(copy, key), getattr(engine, key), err_msg=key)
    for _ in range(9):
        va, na = rng.integers(0, 5, 3), rng.integers(0, 5, 3)
        engine.step(va[None], na[None])
        world.step_parties(va, na)
        ref = world_state(world)
        for key in ("x", "y", "heading", "speed", "crashed", "lane", "target_lane"):
            np.testing.assert_array_equal(getattr(engine, key)[0], ref[key], err_msg=key)
        assert engine.collision_pairs(0) == world.collision_pairs


def test_neutral_traffic_drives_the_neutrals_as_idm_traffic():
    """neutral_traffic=True: the same world from a seed as with neutral agents (victims, others and
    the neutrals' start states), the neutral vehicles are highway-env's IDM traffic (target speed =
    start speed, their own lane decisions), only idle is legal and their actions change nothing."""
    from envs.driving.batch import DrivingBatch
    from envs.driving.world import HighwayTraffic

    agents, traffic = make_driving_world("highway_M", 3), make_driving_world("highway_M", 3, neutral_traffic=True)
    for seed in (0, 1, 2):
        agents.reset(seed=seed)
        traffic.reset(seed=seed)
        a, t = world_state(agents), world_state(traffic)
        for key in ("x", "y", "heading", "speed", "lane"):
            np.testing.assert_array_equal(a[key], t[key], err_msg=key)
        np.testing.assert_array_equal(a["delta"][6:], t["delta"][6:])  # the others' draws are unchanged
        assert all(isinstance(v, HighwayTraffic) for v in traffic.neutrals)
        np.testing.assert_array_equal(t["target_speed"][3:6], t["speed"][3:6])
    B = 64
    one, two = (DrivingBatch("highway_M", B, 3, seed=4, neutral_traffic=True) for _ in range(2))
    assert one.engine_name == "batched" and one.neutral_mask[..., IDLE].all() and one.neutral_mask.sum() == B * 3
    eng = one._groups[0].engine
    rng = np.random.default_rng(0)
    changes = 0
    for _ in range(15):
        va = rng.integers(0, 5, (B, 3))
        before = eng.target_lane[:, 3:6].copy()
        ia = one.step(va, np.full((B, 3), IDLE))
        ib = two.step(va, rng.integers(0, 5, (B, 3)))  # ignored
        changes += int((eng.target_lane[:, 3:6] != before).sum())
        assert all(np.array_equal(ia[k], ib[k]) for k in ia)
        assert np.array_equal(one.neutral_obs, two.neutral_obs) and np.array_equal(one.state(), two.state())
    assert changes > 0  # MOBIL moved some neutral vehicles
    _one_line_value_error(lambda: HighwayEngine(1, 3).load_worlds([traffic]), "HighwayTraffic", "list order")
    _one_line_value_error(lambda: HighwayEngine(1, 3, neutral_traffic=True).to_world(0, agents), "neutral_traffic")
