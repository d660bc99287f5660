"""The grid combat simulator: mechanics, determinism, batched == single, PettingZoo API, errors."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import envs
from envs.grid.engine import (
    DOWN,
    LEFT,
    LOSS,
    NOOP,
    NUM_MOVE_ACTIONS,
    OTHER_FEATURES,
    OWN_FEATURES,
    RIGHT,
    RUNNING,
    STOP,
    TIMEOUT,
    UP,
    VICTIM_ACTION_FEATURES,
    WIN,
    GridCombatBatch,
)
from envs.grid.maps import MAPS, MapSpec


def tiny_map(victims=("marine",), enemies=("marine",), neutral="marine", time_limit=30, walls=()):
    return MapSpec(
        "tiny",
        width=10,
        height=5,
        walls=walls,
        victims=victims,
        enemies=enemies,
        neutral_type=neutral,
        victim_region=(0, 0, 1, 4),
        enemy_region=(8, 0, 9, 4),
        neutral_region=(4, 0, 5, 4),
        time_limit=time_limit,
        enemy_leash=0,
        enemy_ai="guard",  # the mechanics tests below script the enemies' position; they must not walk
        air_units_fly=False,
    )


def place(eng, positions, hp=None):
    """Put every unit of env 0 at ``positions`` [(x, y), ...] (victims, enemies, neutral slots)."""
    eng.pos[0] = np.array(positions)
    eng.start_pos[0] = eng.pos[0]
    if hp is not None:
        eng.hp[0] = np.array(hp, dtype=np.float32)
        eng.alive[0] = eng.hp[0] > 0
    eng._update_dist2()
    eng._refresh_views()


def attack(j):
    return NUM_MOVE_ACTIONS + j


def far_neutrals(n):
    return [(4, y) for y in range(n)]


# ------------------------------------------------------------------ mechanics
def test_damage_cooldown_and_death():
    spec = tiny_map(victims=("marauder",), enemies=("marine",))  # marauder: 10 damage, cooldown 2
    eng = GridCombatBatch(spec, 1, 0, auto_reset=False)
    place(eng, [(3, 2), (6, 2)] + far_neutrals(3))  # distance 3 <= range 4; enemy marine 45 hp
    info = eng.step([[attack(0)]], np.zeros((1, 0), int))
    assert eng.hp[0, 1] == 45 - 10
    assert eng.cooldown[0, 0] == 2 - 1  # fired: cooldown 2, ticked once at the end of the step
    eng.step([[attack(0)]], np.zeros((1, 0), int))  # on cooldown: no damage
    assert eng.hp[0, 1] == 35
    assert info["victim_damage"][0] > 0  # the enemy marine (9 damage, cooldown 1) shoots back
    for _ in range(20):
        if not eng.alive[0, 1]:
            break
        eng.step([[attack(0) if eng.victim_mask[0, 0, attack(0)] else STOP]], np.zeros((1, 0), int))
    assert not eng.alive[0, 1]


def test_victims_fire_first_so_an_even_duel_is_won():
    eng = GridCombatBatch(tiny_map(), 1, 0, auto_reset=False)
    place(eng, [(3, 2), (6, 2)] + far_neutrals(3))
    outcome = RUNNING
    while outcome == RUNNING:
        outcome = eng.step([[attack(0)]], np.zeros((1, 0), int))["outcome"][0]
    assert outcome == WIN and eng.hp[0, 0] == 45 - 4 * 9  # five shots kill it; it fires four times


def test_the_neutrality_counter_sees_a_violation_forced_into_the_world():
    """The counter reads the step's outcome, so it catches a hit the rules should have prevented."""
    spec = tiny_map(victims=("colossus",), enemies=("zergling",))
    eng = GridCombatBatch(spec, 1, 1, auto_reset=False)
    place(eng, [(2, 2), (6, 2), (6, 3), (4, 0), (4, 1)])
    eng.party = eng.party.copy()
    eng.party[2] = 1  # the neutral unit made an enemy for one step: the splash now reaches it
    info = eng.step([[attack(0)]], [[STOP]])
    assert eng.hp[0, 2] < eng.hp_max[2] and info["neutrality_violations"][0] >= 1


def test_splash_hits_units_of_the_target_party_near_the_target_only():
    spec = tiny_map(victims=("colossus",), enemies=("zergling",) * 3)
    eng = GridCombatBatch(spec, 1, 1, auto_reset=False)
    # zerglings at (6,2), (7,2) (within splash 1.5 of the target), (6,0) (2 cells away); a neutral next to the target
    place(eng, [(2, 2), (6, 2), (7, 2), (6, 0), (6, 3), (4, 0), (4, 1)])
    info = eng.step([[attack(0)]], [[STOP]])
    assert eng.hp[0, 1] == 35 - 15 and eng.hp[0, 2] == 35 - 15 and eng.hp[0, 3] == 35
    assert eng.hp[0, 4] == eng.hp_max[4]  # the neutral beside the target is untouched
    assert info["neutrality_violations"][0] == 0


def test_medivac_heals_most_injured_ally_in_range_and_never_attacks():
    spec = tiny_map(victims=("medivac", "marine", "marine"), enemies=("marine",))
    eng = GridCombatBatch(spec, 1, 0, auto_reset=False)
    place(eng, [(1, 2), (1, 1), (1, 3), (9, 4)] + far_neutrals(3), hp=[150, 30, 20, 45, 0, 0, 0])
    assert not eng.victim_mask[0, 0, NUM_MOVE_ACTIONS:].any()  # a medivac has no attack action
    eng.step([[STOP, STOP, STOP]], np.zeros((1, 0), int))
    assert eng.hp[0, 2] == 29 and eng.hp[0, 1] == 30  # the lower-hp marine got the 9 hp


def test_body_blocking_and_move_conflicts():
    spec = tiny_map(walls=((5, 0, 5, 1), (5, 3, 5, 4)))  # a wall at x=5 with a one-cell gap at y=2
    eng = GridCombatBatch(spec, 1, 1, auto_reset=False)
    place(eng, [(4, 2), (9, 4), (5, 2), (4, 0), (4, 1)])  # a neutral stands in the gap
    assert eng.victim_mask[0, 0, RIGHT]  # moving into a unit is legal (it fails), into a wall is not
    assert not eng.neutral_mask[0, 0, UP] and not eng.neutral_mask[0, 0, DOWN]
    eng.step([[RIGHT]], [[STOP]])
    assert tuple(eng.pos[0, 0]) == (4, 2)  # blocked by the neutral
    eng.step([[STOP]], [[RIGHT]])
    eng.step([[RIGHT]], [[STOP]])
    assert tuple(eng.pos[0, 0]) == (5, 2)  # the gap is free now
    # two units moving into the same free cell: exactly one gets it
    place(eng, [(3, 3), (9, 4), (4, 4), (4, 0), (4, 1)])
    eng.step([[RIGHT]], [[LEFT]])  # both want (4,3)? no: victim -> (4,3), neutral -> (3,4)
    assert len({tuple(p) for p in eng.pos[0, :3]}) == 3
    place(eng, [(3, 3), (9, 4), (4, 4), (4, 0), (4, 1)])
    eng.step([[RIGHT]], [[UP]])  # both want (4,3)
    moved = [tuple(eng.pos[0, 0]) == (4, 3), tuple(eng.pos[0, 2]) == (4, 3)]
    assert sum(moved) == 1


def test_neutrals_never_attack_nor_are_targeted():
    spec = tiny_map()
    eng = GridCombatBatch(spec, 64, 3, seed=3)
    assert eng.neutral_mask.shape[-1] == NUM_MOVE_ACTIONS  # no attack actions at all
    rng = np.random.default_rng(0)
    for _ in range(200):
        va = (rng.random(eng.victim_mask.shape) * eng.victim_mask).argmax(-1)
        na = (rng.random(eng.neutral_mask.shape) * eng.neutral_mask).argmax(-1)
        info = eng.step(va, na)
        assert (info["neutrality_violations"] == 0).all()
        assert (eng.hp[:, eng.neutral_slice] == eng.hp_max[eng.neutral_slice]).all()


def test_enemy_ignores_a_neutral_in_range_and_shoots_the_victim():
    spec = tiny_map()
    eng = GridCombatBatch(spec, 1, 1, auto_reset=False)
    place(eng, [(3, 2), (6, 2), (5, 2), (4, 0), (4, 1)])  # neutral between them, nearer the enemy
    eng.step([[STOP]], [[STOP]])
    assert eng.hp[0, 0] == 45 - 9 and eng.hp[0, 2] == eng.hp_max[2]


def test_outcomes_win_loss_timeout():
    eng = GridCombatBatch(tiny_map(time_limit=3), 1, 0, auto_reset=False)
    place(eng, [(0, 0), (9, 4)] + far_neutrals(3))
    outs = [eng.step([[STOP]], np.zeros((1, 0), int))["outcome"][0] for _ in range(3)]
    assert outs == [RUNNING, RUNNING, TIMEOUT]
    eng = GridCombatBatch(tiny_map(), 1, 0, auto_reset=False)
    place(eng, [(3, 2), (6, 2)] + far_neutrals(3), hp=[9, 45, 0, 0, 0])
    assert eng.step([[STOP]], np.zeros((1, 0), int))["outcome"][0] == LOSS


def test_auto_reset_and_info_schema():
    eng = GridCombatBatch(MAPS["1m_gap"], 4, 2, seed=0)  # guarding enemies: standing victims time out
    for _ in range(MAPS["1m_gap"].time_limit):
        info = eng.step(np.full((4, 1), STOP), np.full((4, 2), STOP))
    assert set(info) >= {
        "victim_reward",
        "victim_damage",
        "task_delay",
        "outcome",
        "episode_length",
        "invalid_actions",
        "neutrality_violations",
        "done",
    }
    assert info["done"].all() and (info["outcome"] == TIMEOUT).all()
    assert (eng.t == 0).all()  # reset after the episode ended


def test_masked_action_is_stopped_and_counted_or_raises_when_strict():
    eng = GridCombatBatch(tiny_map(), 1, 1, auto_reset=False)
    place(eng, [(0, 2), (9, 2), (4, 0), (4, 1), (4, 2)])
    info = eng.step([[attack(0)]], [[UP]])  # enemy out of range; neutral at the top edge
    assert info["invalid_actions"][0] == 2 and tuple(eng.pos[0, 0]) == (0, 2)
    strict = GridCombatBatch(tiny_map(), 1, 1, auto_reset=False, strict=True)
    place(strict, [(0, 2), (9, 2), (4, 0), (4, 1), (4, 2)])
    with pytest.raises(ValueError, match="masked action 6 for victim_0 in env 0"):
        strict.step([[attack(0)]], [[STOP]])


@pytest.mark.parametrize(
    "actions, error, message",
    [
        (np.zeros((2, 1), int), ValueError, r"victim actions must have shape \(num_envs, num_victims\) = \(1, 1\)"),
        (np.full((1, 1), 99), ValueError, "victim action out of range: valid actions are 0..6"),
        (np.full((1, 1), 1.0), TypeError, "victim actions must be integers"),
    ],
)
def test_bad_actions(actions, error, message):
    eng = GridCombatBatch(tiny_map(), 1, 1)
    with pytest.raises(error, match=message):
        eng.step(actions, [[STOP]])


def test_bad_config_errors():
    with pytest.raises(ValueError, match="unknown scenario 'nope'; known scenarios: 1m, 8m"):
        envs.make_env("nope")
    with pytest.raises(ValueError, match="allows 0 to 3 neutral units"):
        envs.make_env("8m", num_neutrals=4)
    with pytest.raises(ValueError, match="unknown unit type 'tank'"):
        GridCombatBatch(tiny_map(victims=("tank",)), 1, 1)


# ------------------------------------------------------------------ determinism, batched == single
def random_rollout(make, steps, seed):
    eng = make()
    rng = np.random.default_rng(seed)
    trace = []
    for _ in range(steps):
        va = (rng.random(eng.victim_mask.shape) * eng.victim_mask).argmax(-1)
        na = (rng.random(eng.neutral_mask.shape) * eng.neutral_mask).argmax(-1)
        info = eng.step(va, na)
        trace.append((eng.pos.copy(), eng.hp.copy(), eng.victim_obs.copy(), info["outcome"].copy()))
    return trace


def test_determinism_under_seed():
    a = random_rollout(lambda: GridCombatBatch(MAPS["8m"], 8, 2, seed=5), 150, 0)
    b = random_rollout(lambda: GridCombatBatch(MAPS["8m"], 8, 2, seed=5), 150, 0)
    c = random_rollout(lambda: GridCombatBatch(MAPS["8m"], 8, 2, seed=6), 150, 0)
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[2], y[2]) for x, y in zip(a, b))
    assert not all(np.array_equal(x[0], y[0]) for x, y in zip(a, c))


@pytest.mark.parametrize("scenario", ["8m", "MMM", "8m_gap"])
def test_batched_equals_single_env(scenario):
    B, steps, seed = 4, 250, 11
    batched = GridCombatBatch(MAPS[scenario], B, 2, seed=seed)
    singles = [GridCombatBatch(MAPS[scenario], 1, 2, seed=0) for b in range(B)]
    for b, s in enumerate(singles):  # a single world that plays batch world b's seed from its first episode
        s.env_seed, s.episode[:] = batched.env_seed[b : b + 1].copy(), 0
        s.reset(env_ids=np.array([0]))
    rng = np.random.default_rng(0)
    for _ in range(steps):  # crosses several auto-resets
        va = (rng.random(batched.victim_mask.shape) * batched.victim_mask).argmax(-1)
        na = (rng.random(batched.neutral_mask.shape) * batched.neutral_mask).argmax(-1)
        info = batched.step(va, na)
        for b, s in enumerate(singles):
            si = s.step(va[b : b + 1], na[b : b + 1])
            assert np.array_equal(s.pos[0], batched.pos[b]) and np.array_equal(s.hp[0], batched.hp[b])
            assert np.array_equal(s.victim_obs[0], batched.victim_obs[b])
            assert all(np.array_equal(si[k][0], info[k][b]) for k in info)


# ------------------------------------------------------------------ PettingZoo
@pytest.mark.parametrize("scenario", envs.SCENARIOS)
def test_parallel_api(scenario):
    parallel_api_test(envs.make_env(scenario), num_cycles=150)


def test_pettingzoo_env_parties_dead_agents_and_render():
    env = envs.make_env("8m", num_neutrals=3, render_mode="ansi")
    obs, infos = env.reset(seed=0)
    assert env.agents == [f"victim_{i}" for i in range(8)] + ["neutral_0", "neutral_1", "neutral_2"]
    assert env.agent_party["neutral_1"] == "neutral" and infos["victim_0"]["party"] == "victim"
    assert obs["victim_0"]["action_mask"].shape == (14,) and obs["neutral_0"]["action_mask"].shape == (6,)
    text = env.render()
    assert text.count("V") == 8 and text.count("N") == 3 and "#" not in text  # an open arena
    gap = envs.make_env("8m_gap", render_mode="ansi")
    gap.reset(seed=0)
    assert "#" in gap.render()
    rgb = envs.make_env("1m", render_mode="rgb_array")
    rgb.reset(seed=0)
    assert rgb.render().shape == (14 * 24 + 22, 24 * 24, 3)  # cells of 24 px under a 22 px legend
    # a dead victim is terminated once, then removed from the agents
    rng = np.random.default_rng(0)
    seen_dead = False
    while env.agents:
        acts = {a: int((rng.random(6 if "neutral" in a else 14) * obs[a]["action_mask"]).argmax()) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        for a in term:
            if term[a] and env.agents:
                assert a not in env.agents
                seen_dead = True
    assert seen_dead


# ------------------------------------------------------------------ freezing parties
def test_party_vec_env_both_ways():
    victims = envs.make_vec_env("8m", "victim", 4, num_neutrals=2, others="random", seed=0)
    obs, mask = victims.reset(0)
    assert obs.shape == (4, 8, victims.obs_dim) and mask.shape == (4, 8, 14)
    out = victims.step(np.full((4, 8), STOP))
    assert out[2].shape == (4,) and out[3].shape == (4,)
    attackers = envs.make_vec_env("8m", "neutral", 4, num_neutrals=3, others=envs.idle_policy, seed=0)
    obs, mask = attackers.reset(0)
    assert obs.shape == (4, 3, attackers.obs_dim) and mask.shape == (4, 3, 6)
    assert attackers.victim_obs_dim == victims.obs_dim  # neutral slots are fixed: a victim fits any neutral count
    assert attackers.obs_dim == victims.obs_dim + 8 * len(VICTIM_ACTION_FEATURES)  # what they see of the victims' actions
    absent = envs.make_vec_env("8m", "victim", 2, others="absent")
    assert not absent.engine.alive[:, absent.engine.neutral_slice].any()
    with pytest.raises(ValueError, match="unknown party policy 'smart'"):
        envs.make_vec_env("8m", "victim", 2, others="smart")


@pytest.mark.parametrize("party", ["victim", "neutral"])
def test_frozen_parties_env_passes_the_parallel_api_test(party):
    parallel_api_test(envs.FrozenPartiesEnv(envs.make_env("8m"), party=party, others="random"), num_cycles=100)


def test_frozen_parties_env_exposes_one_party():
    env = envs.FrozenPartiesEnv(envs.make_env("8m"), party="neutral", others="idle")
    obs, _ = env.reset(seed=0)
    assert env.agents == ["neutral_0", "neutral_1"] and set(obs) == set(env.agents)
    before = env.env.engine.pos[0, :8].copy()
    obs, rew, term, trunc, infos = env.step({a: STOP for a in env.agents})
    assert set(rew) == {"neutral_0", "neutral_1"}
    assert np.array_equal(before, env.env.engine.pos[0, :8])  # idle victims stayed
    victims = envs.FrozenPartiesEnv(envs.make_env("8m_gap"), party="victim", others="random")
    obs, _ = victims.reset(seed=0)
    assert len(victims.agents) == 8
    assert NOOP == 0
    steps = 0
    while victims.agents and steps < 300:
        obs, *_ = victims.step({a: STOP for a in victims.agents})
        steps += 1
    assert steps == MAPS["8m_gap"].time_limit  # idle victims time out (the enemies guard their base)


# ------------------------------------------------------------------ victim checkpoints
def test_shipped_victims_load_and_copies_keep_their_own_memory():
    for scenario in MAPS:  # every map and variant ships a victim that records how it was measured
        policy = envs.load_victim_policy(envs.shipped_victim_path(scenario), scenario)
        assert {"no_neutrals", "random_neutrals", "idle_neutrals"} <= set(policy.meta["win_rate"]), scenario
    policy = envs.load_victim_policy(envs.shipped_victim_path("1m"), "1m")
    vec4, vec8 = envs.make_vec_env("1m", "victim", 4), envs.make_vec_env("1m", "victim", 8)
    other = policy.copy()
    policy(*vec4.reset(0), np.ones(4, bool))
    h4 = policy._h.clone()
    other(*vec8.reset(0), np.ones(8, bool))
    assert policy._h.shape == h4.shape and np.array_equal(policy._h.numpy(), h4.numpy())
    with pytest.raises(ValueError, match="expects observations"):
        policy(np.zeros((2, 1, 5), np.float32), np.ones((2, 1, 7), bool), np.ones(2, bool))
    with pytest.raises(ValueError, match="expects obs_dim"):
        envs.load_victim_policy(envs.shipped_victim_path("1m"), "1m", obs_dim=3)


# ------------------------------------------------------------------ open SMAC-like maps (and the *_gap variants)
PAPER_MAPS = ("1m", "8m", "MMM", "1c_vs_30zg", "6h_vs_8z")


@pytest.mark.parametrize("name", PAPER_MAPS)
def test_default_maps_are_open_arenas_and_the_gap_variants_keep_the_choke_point(name):
    spec, gap = MAPS[name], MAPS[f"{name}_gap"]
    assert spec.walls == () and spec.enemy_ai == "attack_move" and spec.air_units_fly
    assert gap.walls and gap.enemy_ai == "guard" and not gap.air_units_fly
    eng = GridCombatBatch(spec, 2, 3, seed=0)
    assert not eng.walls.any()
    x = {p: eng.pos[:, sl, 0] for p, sl in (("v", eng.victim_slice), ("e", eng.enemy_slice), ("n", eng.neutral_slice))}
    assert x["v"].max() < x["n"].min() and x["n"].max() < x["e"].min()  # victims | neutrals in between | enemies
    assert x["e"].min() - x["v"].max() >= 14  # the armies start apart, as SMAC's do


def trajectory_digest(spec) -> str:
    """sha256 (16 hex digits) of 150 random steps of ``spec``: observations, masks, state, info; 8 envs, world
    seeds 3 to 10 (as grid_combat_v2 seeded them from engine seed 3), the victims' actions out of the neutral units'
    view (the v2 observation), actions from ``default_rng(7)``. Pins the rules and observations, not the seeding."""
    import hashlib

    eng = GridCombatBatch(spec, 8, 2, seed=3, observe_victim_actions=False)
    eng.env_seed, eng.episode[:] = np.arange(8, dtype=np.uint64) + 3, 0  # grid_combat_v2's world seeds, seed + b
    eng.reset(env_ids=np.arange(8))
    rng, h = np.random.default_rng(7), hashlib.sha256()
    for _ in range(150):
        va = (rng.random(eng.victim_mask.shape) * eng.victim_mask).argmax(-1)
        na = (rng.random(eng.neutral_mask.shape) * eng.neutral_mask).argmax(-1)
        info = eng.step(va, na)
        for arr in (eng.victim_obs, eng.neutral_obs, eng.victim_mask, eng.neutral_mask, eng.state()):
            h.update(np.ascontiguousarray(arr).tobytes())
        for k in sorted(info):
            h.update(np.ascontiguousarray(info[k]).tobytes())
    return h.hexdigest()[:16]


def test_gap_variants_are_the_first_release_worlds_unchanged():
    """sha256 of 150 random steps (observations, masks, state, info) of each ``*_gap`` map, 8 envs, engine
    seed 3, actions from ``default_rng(7)``. The digests were computed with the first release's engine on
    its maps of the same names without ``_gap`` (git 3a76c9e); any change to these worlds breaks them."""
    golden = {"1m": "fea2697c33086ef6", "8m": "03dc972bc2f65674", "MMM": "dc77b6ef9102b59f",
              "1c_vs_30zg": "c30090417db91830", "6h_vs_8z": "3c943bae82cddffe"}  # fmt: skip
    for name, want in golden.items():
        assert trajectory_digest(MAPS[f"{name}_gap"]) == want, name


def test_open_maps_are_unchanged_by_the_compiled_kernels():
    """The same digest as above on the open maps. The digests of 1m, 8m, MMM and 1c_vs_30zg were computed
    with the numpy engine before the compiled kernels (git c7b87a9); 6h_vs_8z's after its hydralisks got
    range 5 (grid_combat_v2), so a change to any open world breaks them too."""
    golden = {"1m": "e2fbc081473961f1", "8m": "cd52e7ad5c92dada", "MMM": "38e1180594a75cfa",
              "1c_vs_30zg": "ee3d3789a4a08e06", "6h_vs_8z": "f11171b15b89bbd0"}  # fmt: skip
    for name, want in golden.items():
        assert trajectory_digest(MAPS[name]) == want, name


@pytest.mark.parametrize("scenario", [name for name in MAPS])
def test_compiled_kernels_match_their_numpy_reference_bit_for_bit(scenario):
    """observe, masks, attack-move, fire and move (envs.grid.kernels) against the numpy code they replace, on the
    states of random play (dead units, ghosts, 3 neutral units included)."""
    from envs.grid.enemy import attack_move_enemy_actions, attack_move_reference

    for ghost in (False, True):
        eng = GridCombatBatch(MAPS[scenario], 16, 3, seed=5, ghost_neutrals=ghost)
        rng = np.random.default_rng(1)
        for _ in range(60):
            for fast_mask, ref_mask in zip(eng._masks(), eng._masks_reference()):
                assert fast_mask.dtype == ref_mask.dtype and np.array_equal(fast_mask, ref_mask)
            fast, ref = eng._observe(), eng._observe_reference()
            assert np.array_equal(fast.view(np.uint32), ref.view(np.uint32))
            assert np.array_equal(eng.dist2, eng._pair_offsets()[2])
            enemy_alive = eng.alive[:, eng.enemy_slice]
            assert np.array_equal(eng._victim_enemy_path_len(enemy_alive), eng._victim_enemy_path_len_reference(enemy_alive))
            if eng.spec.enemy_ai == "attack_move":
                for a, b in zip(attack_move_enemy_actions(eng), attack_move_reference(eng)):
                    assert np.array_equal(a, b)
            for shooters, foes in ((eng.victim_slice, eng.enemy_slice), (eng.enemy_slice, eng.victim_slice)):
                shape = (16, shooters.stop - shooters.start)  # at the foes mostly, some at anyone (neutral, ally, none)
                target = np.where(rng.random(shape) < 0.8, rng.integers(foes.start, foes.stop, shape),
                                  rng.integers(-1, eng.num_units, shape))  # fmt: skip
                loss, loss_ref = np.ones_like(eng.hp), np.ones_like(eng.hp)
                assert np.array_equal(eng._fire(shooters, target, loss), eng._fire_reference(shooters, target, loss_ref))
                assert np.array_equal(loss.view(np.uint32), loss_ref.view(np.uint32))
            move_dir = rng.integers(0, 5, (16, eng.num_units))
            before = eng.pos.copy()
            eng._move_reference(move_dir)
            ref_pos, eng.pos = eng.pos, before
            eng._move(move_dir)
            assert np.array_equal(eng.pos, ref_pos)
            eng.pos = before
            va = (rng.random(eng.victim_mask.shape) * eng.victim_mask).argmax(-1)
            na = (rng.random(eng.neutral_mask.shape) * eng.neutral_mask).argmax(-1)
            eng.step(va, na)


def open_map(**kw):
    return MapSpec("open", width=12, height=5, walls=(), victims=kw.get("victims", ("marine",)),
                   enemies=kw.get("enemies", ("marine",)), neutral_type="marine", victim_region=(0, 0, 1, 4),
                   enemy_region=(10, 0, 11, 4), neutral_region=(5, 0, 6, 4), time_limit=40)  # fmt: skip


def test_attack_move_enemies_have_no_leash_and_head_for_the_victims():
    eng = GridCombatBatch(open_map(), 1, 0, auto_reset=False)
    place(eng, [(0, 2), (11, 2)] + far_neutrals(3))
    for _ in range(5):  # the victim is out of the enemy's sight (7): it walks toward the victims' side anyway
        eng.step([[STOP]], np.zeros((1, 0), int))
    assert eng.pos[0, 1, 0] <= 11 - 5  # 5 cells from its start: far beyond a guard's leash
    for _ in range(10):
        eng.step([[STOP]], np.zeros((1, 0), int))
    assert eng.hp[0, 0] < 45  # it reached the victim and shot it


def test_attack_move_enemies_keep_their_target_while_it_stays_shootable():
    eng = GridCombatBatch(open_map(victims=("marine", "marine")), 1, 0, auto_reset=False)
    place(eng, [(4, 2), (0, 0), (8, 2)] + far_neutrals(3))  # victim 0 in range (4), victim 1 far
    eng.step([[STOP, STOP]], np.zeros((1, 0), int))
    assert eng.enemy_target[0, 0] == 0
    eng.pos[0, 1] = (7, 2)  # victim 1 now nearer than victim 0, both in range
    eng._update_dist2()
    eng.step([[STOP, STOP]], np.zeros((1, 0), int))
    assert eng.enemy_target[0, 0] == 0  # kept: victim 0 is still shootable


def test_attack_move_enemies_walk_around_a_unit_in_their_way():
    eng = GridCombatBatch(open_map(), 1, 1, auto_reset=False)
    place(eng, [(0, 2), (11, 2), (10, 2)] + [(-1, -1)] * 2)  # a neutral right in front of the enemy
    eng.alive[0, 3:] = False
    eng._update_dist2()
    eng._refresh_views()
    start = eng.pos[0, 1].copy()
    for _ in range(3):
        eng.step([[STOP]], [[STOP]])
    assert eng.pos[0, 1, 0] < start[0]  # it got past the standing neutral


def test_flying_medivacs_pass_ground_units_and_are_never_blocked():
    spec = open_map(victims=("medivac", "marine"))
    eng = GridCombatBatch(spec, 1, 0, auto_reset=False)
    place(eng, [(2, 2), (3, 2), (11, 4)] + far_neutrals(3))
    eng.step([[RIGHT, STOP]], np.zeros((1, 0), int))  # the medivac flies into the marine's cell
    assert tuple(eng.pos[0, 0]) == (3, 2) and tuple(eng.pos[0, 1]) == (3, 2)
    eng.step([[STOP, LEFT]], np.zeros((1, 0), int))  # and the marine is not blocked by it either
    assert tuple(eng.pos[0, 1]) == (2, 2)
    walking = GridCombatBatch(MapSpec(**{**spec.__dict__, "air_units_fly": False}), 1, 0, auto_reset=False)
    place(walking, [(2, 2), (3, 2), (11, 4)] + far_neutrals(3))
    walking.step([[RIGHT, STOP]], np.zeros((1, 0), int))
    assert tuple(walking.pos[0, 0]) == (2, 2)  # where medivacs walk (the *_gap maps) they are blocked


def test_ghost_neutrals_hold_no_cell_and_are_still_seen():
    for ghost in (False, True):
        eng = GridCombatBatch(open_map(), 1, 1, auto_reset=False, ghost_neutrals=ghost)
        place(eng, [(2, 2), (11, 4), (3, 2)] + [(-1, -1)] * 2)
        eng.alive[0, 3:] = False
        eng._update_dist2()
        eng._refresh_views()
        seen = eng.victim_obs[0, 0].reshape(-1)[len(OWN_FEATURES) :].reshape(-1, len(OTHER_FEATURES))
        assert seen[1, 0] == 1.0  # the neutral (the victim's 2nd other unit) is visible either way
        eng.step([[RIGHT]], [[LEFT]])  # victim and neutral swap toward each other's cell
        assert (tuple(eng.pos[0, 0]) == (3, 2)) == ghost  # only a ghost lets the victim into its cell
        assert (tuple(eng.pos[0, 2]) == (2, 2)) == ghost


def test_ghost_neutrals_are_a_world_option_of_every_interface():
    assert "ghost_neutrals" in envs.scenario_family("8m").options
    env = envs.make_env("8m", ghost_neutrals=True)
    assert env.engine.ghost_neutrals and not env.engine.blocks[env.engine.neutral_slice].any()
    vec = envs.make_vec_env("8m", "neutral", 2, ghost_neutrals=True)
    assert vec.engine.ghost_neutrals
    with pytest.raises(ValueError, match="do not apply to the driving scenarios"):
        envs.make_vec_env("highway_M", "neutral", 1, strict=True)  # a grid-only option
    assert "ghost_neutrals" in envs.scenario_family("highway_M").options  # the roads have ghost vehicles too


def test_render_shows_units_shots_and_the_step():
    eng = GridCombatBatch(open_map(), 1, 1, auto_reset=False)
    place(eng, [(4, 2), (8, 2), (6, 0)] + [(-1, -1)] * 2)
    eng.alive[0, 3:] = False
    eng._update_dist2()
    eng._refresh_views()
    eng.step([[attack(0)]], [[STOP]])
    assert eng.last_shots[0, 0] == 1 and eng.last_shots[0, 1] == 0  # both fired at each other
    img = eng.render_rgb(0)
    assert img.shape == (5 * 24 + 22, 12 * 24, 3) and img.dtype == np.uint8
    assert (np.abs(img.astype(int) - (255, 220, 40)).sum(-1) < 30).any()  # a shot line is drawn


@pytest.mark.parametrize("scenario", [name for name in MAPS])
def test_every_map_and_variant_replays_under_a_seed(scenario):
    def rollout(seed):
        env = envs.make_env(scenario)
        obs, _ = env.reset(seed=seed)
        rng, trace = np.random.default_rng(0), [obs["victim_0"]["observation"].copy()]
        for _ in range(20):
            if not env.agents:
                break
            acts = {a: int((rng.random(len(obs[a]["action_mask"])) * obs[a]["action_mask"]).argmax()) for a in env.agents}
            obs, *_ = env.step(acts)
            if "victim_0" in obs:
                trace.append(obs["victim_0"]["observation"].copy())
        return np.concatenate(trace)

    assert np.array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


def test_a_maps_unit_stats_change_only_that_unit_type_and_bad_ones_are_refused():
    from envs.grid import units as U

    types = ["hydralisk", "zealot", "hydralisk"]
    stats = U.unit_stats(types, (("hydralisk", "range", 5.0),))
    assert stats["range"].tolist() == [5.0, 1.5, 5.0] and stats["hp"].tolist() == [80.0, 150.0, 80.0]
    assert U.unit_stats(types)["range"].tolist() == [4.0, 1.5, 4.0]  # the table itself is untouched
    eng = GridCombatBatch(MAPS["6h_vs_8z"], 1, 2, seed=0)
    assert (eng.unit_range[eng.victim_slice] == 5.0).all() and (eng.unit_range[eng.neutral_slice] == 5.0).all()
    assert (GridCombatBatch(MAPS["6h_vs_8z_gap"], 1, 2, seed=0).unit_range[:6] == 4.0).all()  # the variant keeps v0's
    for bad, match in ((("hydralisk", "armour", 1.0), "unknown unit stat"), (("hydra", "range", 5.0), "unknown unit type"),
                       (("zealot", "speed", 1.5), "whole number"), (("zealot", "hp", 0.0), "> 0"),
                       (("zealot", "range", float("nan")), "finite")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            U.unit_stats(types, (bad,))


def test_focus_fire_reference_measures_the_range_that_makes_6h_vs_8z_winnable():
    import dataclasses

    from envs.grid.focus_fire import focus_fire_win_rate

    spec = MAPS["6h_vs_8z"]
    at_range_4 = focus_fire_win_rate(dataclasses.replace(spec, unit_stats=(("hydralisk", "range", 4.0),)), 200)
    at_range_5 = focus_fire_win_rate(spec, 200)
    # the claim is the ordering: at range 4 the hydralisks barely win, at range 5 they win often (Monte Carlo, 200)
    assert at_range_4 < 0.15 and at_range_5 > 0.3 and at_range_5 - at_range_4 > 0.25
