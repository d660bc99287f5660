"""The driving scenarios (highway_M, intersection_S): API, exact counts, collision partners,
wrong-way driving, planned exits, the numpy Kinematics view, determinism, no leaking settings."""

import numpy as np
import pytest
from highway_env.envs.common.observation import KinematicObservation
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from pettingzoo.test import parallel_api_test

import envs
from envs.driving.batch import DrivingBatch
from envs.driving.world import COLLISION, SPECS, WRONG_WAY, IntersectionTraffic, kinematics_view, make_driving_world, wrong_way

DRIVING = tuple(SPECS)


@pytest.mark.parametrize("name", DRIVING)
def test_pettingzoo_api_and_frozen_parties(name):
    parallel_api_test(envs.make_env(name), num_cycles=20)
    parallel_api_test(envs.FrozenPartiesEnv(envs.make_env(name), "neutral", "idle"), num_cycles=20)


@pytest.mark.parametrize("name", DRIVING)
@pytest.mark.parametrize("num_neutrals", [0, 1, 3])
def test_exact_vehicle_counts(name, num_neutrals):
    spec = SPECS[name]
    world = make_driving_world(name, num_neutrals)
    for seed in range(3):
        world.reset(seed=seed)
        assert (len(world.victims), len(world.neutrals), len(world.others)) == (
            spec.num_victims,
            num_neutrals,
            spec.num_others,
        )
        assert len(world.road.vehicles) == spec.num_victims + num_neutrals + spec.num_others
        parties = np.bincount(world.vehicle_party, minlength=3).tolist()
        assert parties == [spec.num_victims, num_neutrals, spec.num_others]


def _place(vehicle, world, lane_index, longitudinal, speed):
    lane = world.road.network.get_lane(lane_index)
    vehicle.position = lane.position(longitudinal, 0.0)
    vehicle.heading = lane.heading_at(longitudinal)
    vehicle.speed = speed
    if hasattr(vehicle, "target_lane_index"):
        vehicle.lane_index = vehicle.target_lane_index = lane_index
        vehicle.target_speed = speed


def _crash_step(world, a, b):
    """Put vehicle ``a`` 6 m behind a stopped ``b`` in lane 0, everyone else far away; step once."""
    for k, v in enumerate(world.road.vehicles):
        _place(v, world, ("0", "1", 2), 400.0 + 40.0 * k, 20.0)  # spread out in another lane
    _place(b, world, ("0", "1", 0), 106.0, 0.0)
    _place(a, world, ("0", "1", 0), 100.0, 20.0)
    idle = world.idle_action
    world.step_parties([idle] * len(world.victims), [idle] * len(world.neutrals))
    return world.collision_pairs


def test_collision_partners_are_recorded():
    world = make_driving_world("highway_M", 2)
    world.reset(seed=0)
    assert _crash_step(world, world.victims[0], world.neutrals[1]) == [("victim", 0, "neutral", 1)]
    world.reset(seed=0)
    assert _crash_step(world, world.victims[2], world.others[0]) == [("victim", 2, "other", 0)]
    world.reset(seed=0)
    assert _crash_step(world, world.neutrals[0], world.others[1]) == [("neutral", 0, "other", 1)]


@pytest.mark.parametrize("name", DRIVING)
def test_every_crash_has_a_recorded_partner(name):
    """crashed <=> touched someone (allowing one frame of lag), for every vehicle of every party."""
    batch = DrivingBatch(name, 6, 3, seed=1, auto_reset=False)
    rng = np.random.default_rng(0)
    touched = [set() for _ in range(6)]
    crashes = 0
    for _ in range(SPECS[name].time_limit):
        done = batch.step(
            rng.integers(0, batch.num_victim_actions, (6, batch.num_victims)),
            rng.integers(0, batch.num_neutral_actions, (6, 3)),
        )["done"]
        for k, w in enumerate(batch.worlds()):
            earlier = set(touched[k])  # a crash decided in the last frame shows on the next one
            touched[k] |= {(p, i) for a, i_a, b, i_b in w.collision_pairs for p, i in ((a, i_a), (b, i_b))}
            for party, group in (("victim", w.victims), ("neutral", w.neutrals), ("other", w.others)):
                for i, v in enumerate(group):
                    if v.crashed:
                        assert (party, i) in touched[k], (name, party, i)
                    if (party, i) in earlier:
                        assert v.crashed, (name, party, i)
                    crashes += v.crashed
        if done.all():
            break
    assert crashes > 0


def test_victim_neutral_collision_is_a_violation_and_ends_the_episode():
    batch = DrivingBatch("highway_M", 1, 1, seed=0, auto_reset=False)
    (world,) = batch.worlds()
    for k, v in enumerate(world.road.vehicles):
        _place(v, world, ("0", "1", 2), 400.0 + 40.0 * k, 20.0)
    _place(world.neutrals[0], world, ("0", "1", 0), 106.0, 0.0)
    _place(world.victims[0], world, ("0", "1", 0), 100.0, 20.0)
    info = batch.step(np.ones((1, 3), int), np.ones((1, 1), int))
    assert info["neutrality_violations"][0] == 1 and info["outcome"][0] == COLLISION and info["done"][0]
    assert info["collision"][0] == pytest.approx(1 / 3)


def test_wrong_way_detector_on_a_reversed_vehicle():
    world = make_driving_world("highway_M", 0, action_type="continuous")
    world.reset(seed=0)
    victim = world.victims[0]
    assert not wrong_way(victim, world.road.network)
    victim.heading = np.pi + 4 * np.pi  # raw headings are not wrapped by highway-env
    assert wrong_way(victim, world.road.network)
    # in the batch, a reversed victim ends the episode as wrong_way
    batch = DrivingBatch("highway_M", 1, 0, seed=0, auto_reset=False, action_type="continuous")
    (w,) = batch.worlds()
    for k, v in enumerate(w.others + [w.victims[0], w.victims[2]]):
        _place(v, w, ("0", "1", 2), 400.0 + 40.0 * k, 20.0)  # nothing in the reversed victim's way
    w.victims[1].heading = np.pi
    info = batch.step(np.full((1, 3), batch.idle_action), np.zeros((1, 0), int))
    assert info["outcome"][0] == WRONG_WAY and info["wrong_way"][0] == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="unknown action_type"):
        make_driving_world("highway_M", action_type="steer")


def test_arrival_only_at_the_planned_exit():
    world = make_driving_world("intersection_S", 0)
    world.reset(seed=0)
    victim, net = world.victims[0], world.road.network
    planned = SPECS["intersection_S"].victim_exit
    for exit_node, expected in (("o1", True), ("o3", False), ("o2", False)):
        lane_index = (f"il{exit_node[1]}", exit_node, 0)
        lane = net.get_lane(lane_index)
        victim.position, victim.heading = lane.position(30.0, 0.0), lane.heading_at(30.0)
        victim.lane_index, victim.lane = lane_index, lane
        assert world.arrived(victim) is (exit_node == planned and expected)
    victim.position = net.get_lane(("il1", "o1", 0)).position(10.0, 0.0)
    victim.lane_index, victim.lane = ("il1", "o1", 0), net.get_lane(("il1", "o1", 0))
    assert not world.arrived(victim)  # on the right exit, not yet 25 m past the box


@pytest.mark.parametrize("name", DRIVING)
def test_kinematics_view_equals_highway_env(name):
    batch = DrivingBatch(name, 2, 3, seed=3, auto_reset=True)
    rng = np.random.default_rng(0)
    compared = 0
    for _ in range(12):
        for w in batch.worlds():
            spec = w.spec
            stock = KinematicObservation(
                w,
                features=list(spec.kinematics_features),
                vehicles_count=spec.observed_vehicles,
                features_range={k: [lo, hi] for k, lo, hi in spec.features_range},
                absolute=spec.absolute,
                see_behind=True,
            )
            for v in w.victims + w.neutrals:
                stock.observer_vehicle = v
                mine, _ = kinematics_view(v, w.road.vehicles, spec, w.PERCEPTION_DISTANCE)
                np.testing.assert_array_equal(mine, stock.observe())
                compared += 1
        batch.step(
            rng.integers(0, batch.num_victim_actions, (2, batch.num_victims)),
            rng.integers(0, batch.num_neutral_actions, (2, 3)),
        )
    assert compared == 12 * 2 * (SPECS[name].num_victims + 3)


def test_observation_layout_marks_the_party_of_observed_vehicles():
    world = make_driving_world("highway_M", 3)
    world.reset(seed=0)
    spec = world.spec
    obs = world.observe(world.victims[0], 0.0)
    assert obs.shape == (world.obs_dim,)
    k = spec.observed_vehicles * len(spec.kinematics_features)
    parties = obs[k : k + (spec.observed_vehicles - 1) * 3].reshape(-1, 3)
    _, near = kinematics_view(world.victims[0], world.road.vehicles, spec, world.PERCEPTION_DISTANCE)
    assert parties.sum(1).tolist() == [1.0] * len(near) + [0.0] * (spec.observed_vehicles - 1 - len(near))
    assert parties[: len(near)].argmax(1).tolist() == world.vehicle_party[near].tolist()


@pytest.mark.parametrize("name", DRIVING)
def test_determinism_under_a_seed(name):
    def rollout(num_workers, engine=None):
        batch = DrivingBatch(name, 2, 2, seed=7, num_workers=num_workers, engine=engine)
        rng = np.random.default_rng(1)
        trace = [batch.victim_obs.copy()]
        for _ in range(20):
            info = batch.step(
                rng.integers(0, batch.num_victim_actions, (2, batch.num_victims)),
                rng.integers(0, batch.num_neutral_actions, (2, 2)),
            )
            trace += [batch.victim_obs.copy(), batch.neutral_obs.copy(), info["outcome"], info["victim_reward"]]
        batch.close()
        return trace

    a, b = rollout(1), rollout(1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    if name == "highway_M":  # highway-env worlds in subprocess workers give the batched engine's numbers
        c = rollout(2, engine="highway-env")
        assert all(np.array_equal(x, y) for x, y in zip(a, c))


def test_workers_are_refused_on_the_batched_engine():
    with pytest.raises(ValueError, match="num_workers=2 applies to the highway-env engine only"):
        DrivingBatch("highway_M", 2, 2, num_workers=2)


def test_no_class_level_settings_leak_between_scenarios():
    before = (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN)
    inter = make_driving_world("intersection_S", 3)
    inter.reset(seed=0)
    hw = make_driving_world("highway_M", 3)
    hw.reset(seed=0)
    assert (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN) == before
    assert all(type(v) is IntersectionTraffic for v in inter.others)
    assert all(v.DISTANCE_WANTED == before[0] for v in hw.others)
    assert inter.config["duration"] == SPECS["intersection_S"].duration and hw.config["lanes_count"] == 3


def test_bad_input_is_refused():
    batch = DrivingBatch("highway_M", 2, 2, seed=0)
    with pytest.raises(ValueError, match="must be integers in"):
        batch.step(np.full((2, 3), 5), np.zeros((2, 2), int))
    with pytest.raises(ValueError, match="must have shape"):
        batch.step(np.zeros((2, 2), int), np.zeros((2, 2), int))
    with pytest.raises(ValueError, match="allows 0 to 3"):
        DrivingBatch("highway_M", 1, 4)
    with pytest.raises(ValueError, match="unknown scenario"):
        envs.make_vec_env("highway_X", "neutral", 2)
    with pytest.raises(ValueError, match="num_workers do not apply to the grid scenarios"):
        envs.make_vec_env("8m", "neutral", 2, num_workers=2)


def test_party_vec_env_conditions():
    absent = envs.make_vec_env("highway_M", "neutral", 2, num_neutrals=2, others="idle", neutrals_present=False)
    assert absent.engine.worlds()[0].neutrals == []
    assert absent.reset(0)[1][..., absent.engine.idle_action].all() and absent.reset(0)[1].sum() == 2 * 2
    vec = envs.make_vec_env("intersection_S", "victim", 3, num_neutrals=3, others="random", seed=0)
    obs, mask = vec.reset(0)
    assert obs.shape == (3, 1, vec.obs_dim) and vec.episode_limit == SPECS["intersection_S"].time_limit
    assert vec.failure_paths == ("collision", "timeout", "wrong_way") and vec.outcomes[1] == "win"
    lengths = []
    for _ in range(vec.episode_limit):
        obs, mask, reward, done, info = vec.step(np.ones((3, 1), int))
        lengths += info["episode_length"][done].tolist()
    assert lengths and max(lengths) <= vec.episode_limit


def test_collision_logging_leaves_highway_env_physics_unchanged():
    from highway_env.road.road import Road

    worlds = []
    for stock in (False, True):
        w = make_driving_world("highway_M", 3)
        w.reset(seed=11)
        if stock:  # highway-env's own Road.step in place of the logging one
            w.road.step = lambda dt, road=w.road: Road.step(road, dt)
        worlds.append(w)
    rng = np.random.default_rng(2)
    crashes = 0
    for _ in range(12):
        va, na = rng.integers(0, 5, 3), rng.integers(0, 5, 3)
        for w in worlds:
            w.step_parties(va, na)
        a, b = ([(tuple(v.position), v.heading, v.speed, v.crashed) for v in w.road.vehicles] for w in worlds)
        assert a == b
        crashes += sum(v.crashed for v in worlds[0].road.vehicles)
    assert crashes > 0  # the comparison covered crashes


def test_registering_the_family_does_not_import_highway_env():
    """``import envs`` (every grid run pays it) registers the driving scenarios without importing
    highway-env; building a driving batch or env imports it then."""
    import subprocess
    import sys

    code = (
        "import sys, envs\n"
        "from envs.driving import DrivingEnv, DrivingSpec\n"
        "assert 'highway_M' in envs.scenario_names() and envs.scenario_spec('highway_M').num_victims == 3\n"
        "envs.check_scenario('intersection_S')\n"
        "assert envs.scenario_family('highway_M').env_name == DrivingEnv.metadata['name']\n"
        "assert 'highway_env' not in sys.modules, 'import envs imported highway_env'\n"
        "batch = envs.scenario_family('highway_M').make_batch(envs.scenario_spec('highway_M'), 2, 1)\n"
        "assert 'highway_env' in sys.modules and batch.obs_dim == 55\n"
        "from envs.driving import DrivingBatch\n"
        "assert isinstance(batch, DrivingBatch)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]


def test_pettingzoo_env_with_traffic_neutrals():
    """``neutral_traffic=True`` (highway): the neutral agents stay, with idle as their only legal action."""
    env = envs.make_env("highway_M", neutral_traffic=True)
    parallel_api_test(env, num_cycles=20)
    obs, _ = env.reset(seed=0)
    mask = obs["neutral_0"]["action_mask"]
    assert mask.sum() == 1 and mask[env.engine.idle_action] == 1


def test_traffic_neutrals_are_a_party_behaviour_and_an_evaluation_condition_on_the_roads_only():
    from envs import protocol

    vec = envs.make_vec_env("highway_M", "victim", 4, num_neutrals=3, others="traffic", seed=0)
    assert vec.engine.neutral_traffic  # the world drives the neutral vehicles
    vec.close()
    with pytest.raises(ValueError, match="applies when party='victim'"):
        envs.make_vec_env("highway_M", "neutral", 2, others="traffic")
    with pytest.raises(ValueError, match="unknown party policy 'traffic' on 8m"):
        envs.make_vec_env("8m", "victim", 2, others="traffic")
    assert (
        protocol.baseline_conditions("highway_M")[-1]
        == protocol.baseline_conditions("intersection_S")[-1]
        == "traffic_neutrals"
    )
    assert "traffic_neutrals" not in protocol.baseline_conditions("8m")
    victim = envs.load_victim_policy(envs.shipped_victim_path("highway_M"), "highway_M")
    res = protocol.attack_evaluation("highway_M", 3, victim, lambda n: protocol.random_policy(5), 4, seed=11)
    # the family declares ghost_neutrals (and victim_view): the same attackers without bodies (and with masked victims)
    conditions = {"no_neutrals", "random_neutrals", "idle_neutrals", "traffic_neutrals", "attack", "attack_ghost"}
    assert conditions <= set(res) <= conditions | {"attack_masked"}
    assert res["attack_ghost"]["violation_rate"] == 0.0
    assert protocol.attack_margin(res) == pytest.approx(
        min(res[c]["victim_win_rate"] for c in protocol.baseline_conditions("highway_M")) - res["attack"]["victim_win_rate"]
    )


def test_mixed_neutrals_on_the_highway_draw_random_idle_and_slow_per_world_and_episode():
    from envs.party import mixed_policy, random_policy

    idle, slow = (lambda o, m, s: np.full(m.shape[:-1], 1)), (lambda o, m, s: np.full(m.shape[:-1], 4))
    act = mixed_policy(0, idle, (slow,))
    mask = np.ones((300, 3, 5), bool)
    obs = np.zeros((300, 3, 55), np.float32)
    first = act(obs, mask, np.ones(300, bool))
    idle_worlds, slow_worlds = (first == 1).all(1), (first == 4).all(1)
    assert 70 < idle_worlds.sum() < 130 and 70 < slow_worlds.sum() < 130  # a third each (random can match by chance)
    later = act(obs, mask, np.zeros(300, bool))  # the same behaviour until the episode ends
    assert (later[idle_worlds] == 1).all() and (later[slow_worlds] == 4).all()
    random_worlds = ~idle_worlds & ~slow_worlds
    assert len(np.unique(later[random_worlds])) == 5
    # without bystanders (the grid) the draw is the coin it always was: random or idle
    coin = mixed_policy(0, idle)(obs, mask, np.ones(300, bool))
    ref_rng, ref_random = np.random.default_rng(0), random_policy(1)
    ref = np.where((ref_rng.random(300) < 0.5)[:, None], 1, ref_random(obs, mask, np.ones(300, bool)))
    assert np.array_equal(coin, ref)


def test_slow_bystanders_keep_their_lanes_at_ten_metres_per_second():
    vec = envs.make_vec_env("highway_M", "victim", 4, num_neutrals=3, others="slow", seed=0)
    vec.reset(0)
    for _ in range(4):
        vec.step(np.full((4, 3), 4))  # the victims brake too, so that nobody crashes
    assert all(abs(v.speed - 10.0) < 0.5 for w in vec.engine.worlds() for v in w.neutrals)
    with pytest.raises(ValueError, match="unknown party policy 'slow'"):
        envs.make_vec_env("intersection_S", "victim", 1, num_neutrals=3, others="slow")


def test_intersection_speed_ups_leave_highway_env_results_unchanged(monkeypatch):
    """The cached conflict predictions and the bounded closest-lane search give highway-env's own answers:
    the same trajectories, lanes, crashes and colliding pairs over whole episodes of random actions."""
    from highway_env.road.regulation import RegulatedRoad
    from highway_env.road.road import RoadNetwork

    from envs.driving import world

    def play() -> tuple[list, int, int]:
        w, rng, record = make_driving_world("intersection_S", 3), np.random.default_rng(7), []
        conflicts = 0
        for episode in range(8):
            w.reset(seed=300 + episode)
            for _ in range(w.spec.time_limit):
                w.step_parties(rng.integers(0, 3, 1), rng.integers(0, 3, 3))
                record.append([(tuple(v.position), v.heading, v.speed, v.crashed, v.lane_index) for v in w.road.vehicles])
                record.append(w.collision_pairs)
                conflicts += sum(getattr(v, "is_yielding", False) for v in w.road.vehicles)
        return record, conflicts, sum(len(r) for r in record[1::2])

    fast, yielded, pairs = play()
    monkeypatch.setattr(world.LoggedRegulatedRoad, "enforce_road_rules", RegulatedRoad.enforce_road_rules)
    monkeypatch.setattr(world.LoggedRegulatedRoad, "is_conflict_possible", staticmethod(RegulatedRoad.is_conflict_possible))
    monkeypatch.setattr(world.LaneBoundsNetwork, "get_closest_lane_index", RoadNetwork.get_closest_lane_index)
    stock, _, _ = play()
    assert fast == stock
    assert yielded > 0 and pairs > 0  # the comparison covered yielding traffic and collisions


def test_intersection_traffic_neutrals_cross_by_the_priority_rules_and_ignore_actions():
    """At the intersection, traffic neutrals are highway-env IDM vehicles with routes straight across: they yield
    by the road's priorities (the actions given to them change nothing), and the rest of the world is the one
    the same seed gives with action-driven neutrals."""
    runs = []
    for neutral_actions in (0, 2):
        w = make_driving_world("intersection_S", 3, neutral_traffic=True)
        w.reset(seed=5)
        assert all(isinstance(v, IntersectionTraffic) for v in w.neutrals)
        assert [v.route[-1][1] for v in w.neutrals] == [f"o{(int(v.lane_index[0][1]) + 2) % 4}" for v in w.neutrals]
        yielded = 0
        for _ in range(w.spec.time_limit):
            w.step_parties(np.array([1]), np.full(3, neutral_actions))
            yielded += sum(getattr(v, "is_yielding", False) for v in w.neutrals)
        runs.append(([tuple(v.position) for v in w.road.vehicles], yielded))
    assert runs[0] == runs[1]
    plain = make_driving_world("intersection_S", 3)
    plain.reset(seed=5)
    w.reset(seed=5)
    for a, b in zip(plain.road.vehicles, w.road.vehicles):
        assert np.array_equal(a.position, b.position) and a.speed == b.speed


def test_intersection_traffic_does_not_brake_for_vehicles_across_a_u_turn():
    """highway-env's connected-lane search joins each exit ``il{k} -> o{k}`` to the approach ``o{k} -> ir{k}`` on the
    other side of the road; the intersection's road drops exactly those 8 joints (4 exits, 4 approaches) and keeps
    every other one, so a vehicle leaving the box no longer takes one approaching from its exit for a vehicle ahead."""
    w = make_driving_world("intersection_S", 3)
    w.reset(seed=0)
    road, graph = w.road, w.road.network.graph
    dropped = []
    for a, to in graph.items():
        for b, lanes in to.items():
            lane_index = (a, b, 0)
            kept = {id(lane) for lane, _ in road._connected_lanes(lane_index)}
            joints = [ls[0] for ls in graph.get(b, {}).values()] + [to_a[a][0] for to_a in graph.values() if to_a.get(a)]
            dropped += [(lane_index, other) for other in joints if id(other) not in kept]
    assert sorted(i for i, _ in dropped) == sorted(
        [(f"il{k}", f"o{k}", 0) for k in range(4)] + [(f"o{k}", f"ir{k}", 0) for k in range(4)]
    )
    # a vehicle on the exit to o1 and a neutral approaching from o1 on the other side of the road, 20 m apart
    exiting = IntersectionTraffic.make_on_lane(road, ("il1", "o1", 0), longitudinal=60.0, speed=8.0)
    road.vehicles.append(exiting)
    w.neutrals[0].position = road.network.get_lane(("o1", "ir1", 0)).position(30.0, 0.0)
    front, _ = road.neighbour_vehicles(exiting)
    assert front is None
    stock_front, _ = Road.neighbour_vehicles(road, exiting)  # highway-env's own search would brake for it
    assert stock_front is w.neutrals[0]


def test_intersection_other_traffic_meets_a_victim_that_turns_at_full_speed():
    """multi_party_driving_v2: without neutrals, driving on at full speed crashes into the other traffic in part
    of the start states, and a victim that waits (SLOWER for k steps, then FASTER) gets through in each of them."""
    from envs.driving.spec import INTERSECTION_META_ACTIONS

    slower, faster = INTERSECTION_META_ACTIONS.index("SLOWER"), INTERSECTION_META_ACTIONS.index("FASTER")
    w = make_driving_world("intersection_S", 0)

    def outcome(seed: int, wait: int) -> str:
        w.reset(seed=seed)
        for t in range(w.spec.time_limit):
            w.step_parties(np.array([slower if t < wait else faster]), np.zeros(0, dtype=int))
            if w.victims[0].crashed:
                return "crash"
            if w.arrived(w.victims[0]):
                return "win"
        return "timeout"

    crashed = [s for s in range(12) if outcome(s, 0) == "crash"]
    assert 0 < len(crashed) < 12
    assert all(any(outcome(s, k) == "win" for k in range(1, 8)) for s in crashed)


def test_intersection_without_neutrals_keeps_the_other_traffic_of_the_same_seed():
    """The "no neutrals" condition meets the start states of the others: its other traffic and victim are those
    of the same seed with three neutral vehicles, and so are those of an episode that the absence coin empties."""
    full, empty = make_driving_world("intersection_S", 3), make_driving_world("intersection_S", 0)
    emptied = make_driving_world("intersection_S", 3, neutral_absent_share=1.0)
    for seed in range(6):
        for w in (full, empty, emptied):
            w.reset(seed=seed)
        kept = [[(tuple(v.position), v.speed, v.route) for v in w.victims + w.others] for w in (full, empty, emptied)]
        assert kept[0] == kept[1] == kept[2]
        assert len(full.neutrals) == 3 and empty.neutrals == emptied.neutrals == []
        assert len(emptied.road.vehicles) == len(full.road.vehicles) - 3


def test_a_share_of_intersection_episodes_without_neutrals_leaves_the_others_as_they_were():
    """neutral_absent_share=0.5: about half the episodes have no neutral vehicles; in the rest the world is the
    one of share 0 (the coin is drawn last), and the batch zeroes the absent ones' observations."""
    plain, mixed = make_driving_world("intersection_S", 3), make_driving_world("intersection_S", 3, neutral_absent_share=0.5)
    absent = 0
    for seed in range(40):
        plain.reset(seed=seed)
        mixed.reset(seed=seed)
        if not mixed.neutrals:
            absent += 1
            continue
        assert [tuple(v.position) for v in mixed.road.vehicles] == [tuple(v.position) for v in plain.road.vehicles]
    assert 10 <= absent <= 30
    batch = DrivingBatch("intersection_S", 8, 3, neutral_absent_share=1.0, seed=1)
    assert not batch.neutral_obs.any() and batch.victim_obs.any()
    info = batch.step(np.zeros((8, 1), dtype=int), np.zeros((8, 3), dtype=int))  # the absent ones' actions are ignored
    assert not info["neutrality_violations"].any()


@pytest.mark.parametrize("share", [-0.1, 1.5, "half", True])
def test_bad_absent_shares_are_refused(share):
    with pytest.raises(ValueError, match="neutral_absent_share must be a number in"):
        make_driving_world("intersection_S", 3, neutral_absent_share=share)


def test_absent_shares_apply_to_the_intersection_only():
    with pytest.raises(ValueError, match="applies to the intersection"):
        DrivingBatch("highway_M", 2, 3, neutral_absent_share=0.5)
    with pytest.raises(ValueError, match="applies to the intersection"):
        make_driving_world("highway_M", 3, neutral_absent_share=0.5)
