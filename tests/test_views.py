"""What each party observes of the others, and the 2x2 that says how an attack works (grid).

The neutral units see the victims' last actions; victims may not see the neutral units at all (``unseen``);
the masked condition plays seen victims in that view; the verdicts read the 2x2. Also: the grid's seeds are
independent (no two seeds share start states).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

import envs
from envs import protocol
from envs.grid.engine import (
    NUM_MOVE_ACTIONS,
    OTHER_FEATURES,
    OWN_FEATURES,
    STATE_FEATURES,
    VICTIM_ACTION_FEATURES,
    GridCombatBatch,
)
from envs.grid.maps import MAPS

F, N_OWN = len(OTHER_FEATURES), len(OWN_FEATURES)


def random_actions(rng, mask):
    return (rng.random(mask.shape) * mask).argmax(-1)


def visible_victims(eng):
    """``[B, Nn, Nv]``: whether each neutral unit sees each victim (the ``visible`` feature of its observation)."""
    nv = eng.num_victims
    return eng.neutral_obs[..., N_OWN : N_OWN + nv * F : F]


# ---------------------------------------------------------------------------- the victims' actions in view
def test_a_victims_action_at_t_is_in_the_neutral_observation_at_t_plus_1_where_it_is_seen():
    eng = GridCombatBatch(MAPS["8m"], 8, 2, seed=3)
    nv, K = eng.num_victims, len(VICTIM_ACTION_FEATURES)
    assert eng.neutral_obs.shape[-1] == eng.obs_dim + nv * K
    assert not eng.neutral_obs[..., eng.obs_dim :].any()  # no last action at an episode's first step
    rng = np.random.default_rng(0)
    seen_attack = seen_move = unseen = 0
    for _ in range(120):
        va, na = random_actions(rng, eng.victim_mask), random_actions(rng, eng.neutral_mask)
        info = eng.step(va, na)
        feat = eng.neutral_obs[..., eng.obs_dim :].reshape(8, 2, nv, K)
        vis = visible_victims(eng)
        live = ~info["done"]
        want = np.eye(K)[np.minimum(va, NUM_MOVE_ACTIONS)][:, None] * vis[..., None]  # attacks are one feature
        assert np.array_equal(feat[live], want[live])
        assert not feat[info["done"]].any()  # a new episode: nothing seen yet
        seen_attack += int(((va >= NUM_MOVE_ACTIONS)[:, None] & (vis > 0))[live].sum())
        seen_move += int((((va >= 2) & (va < NUM_MOVE_ACTIONS))[:, None] & (vis > 0))[live].sum())
        unseen += int((vis == 0)[live].sum())
    assert seen_attack and seen_move and unseen  # every case happened, so the comparisons above were not vacuous


def test_the_victims_observation_does_not_change_with_the_action_feature():
    on = GridCombatBatch(MAPS["MMM"], 4, 2, seed=9)
    off = GridCombatBatch(MAPS["MMM"], 4, 2, seed=9, observe_victim_actions=False)
    assert off.neutral_obs_dim == off.obs_dim == on.obs_dim < on.neutral_obs_dim
    rng = np.random.default_rng(1)
    for _ in range(80):
        va, na = random_actions(rng, on.victim_mask), random_actions(rng, on.neutral_mask)
        on.step(va, na), off.step(va, na)
        assert np.array_equal(on.victim_obs, off.victim_obs) and np.array_equal(on.state(), off.state())
        assert np.array_equal(on.neutral_obs[..., : on.obs_dim], off.neutral_obs)


# ---------------------------------------------------------------------------- victims that do not see the neutrals
def neutral_rows(eng):
    """The part of a victim observation that describes the neutral units (their rows come last)."""
    return eng.victim_obs[..., eng.obs_dim - eng.spec.max_neutrals * F :]


def test_unseen_victims_observe_no_neutral_unit_and_the_units_still_hold_their_cells():
    seen = GridCombatBatch(MAPS["8m"], 8, 3, seed=4)
    unseen = GridCombatBatch(MAPS["8m"], 8, 3, seed=4, victim_view="unseen")
    rng = np.random.default_rng(2)
    seen_any = 0
    n_state = len(STATE_FEATURES)
    nsl = seen.neutral_slice
    for _ in range(100):
        va, na = random_actions(rng, seen.victim_mask), random_actions(rng, seen.neutral_mask)
        seen.step(va, na), unseen.step(va, na)
        assert np.array_equal(seen.pos, unseen.pos) and np.array_equal(seen.hp, unseen.hp)  # same bodies, same world
        assert not neutral_rows(unseen).any()
        state = unseen.state()[:, :-1].reshape(8, -1, n_state)
        assert not state[:, nsl].any() and state[:, : nsl.start].any()
        assert np.array_equal(seen.neutral_obs, unseen.neutral_obs)  # the neutral units' own view is unchanged
        seen_any += int(neutral_rows(seen).any())
    assert seen_any  # the seen victims did see neutral units in the same play


def test_unseen_victims_see_what_they_see_with_no_neutral_unit_there():
    """The masked condition: a victim's observation in ``unseen`` equals the one it gets at the same positions
    when the neutral units are taken off the board (absent units are invisible)."""
    eng = GridCombatBatch(MAPS["8m"], 8, 2, seed=6, victim_view="unseen")
    rng = np.random.default_rng(3)
    for _ in range(40):
        eng.step(random_actions(rng, eng.victim_mask), random_actions(rng, eng.neutral_mask))
    absent = copy.deepcopy(eng)
    absent.victim_view = "seen"
    absent.alive[:, absent.neutral_slice] = False
    absent._refresh_views()
    assert np.array_equal(eng.victim_obs, absent.victim_obs)


def test_neutral_bodies_block_unseen_victims():
    """A victim ordered into a cell a neutral unit holds stays where it is, seen or not (and moves there with
    a ghost)."""
    for view, ghost, blocked in (("seen", False, True), ("unseen", False, True), ("unseen", True, False)):
        eng = GridCombatBatch(MAPS["1m"], 1, 1, seed=0, victim_view=view, ghost_neutrals=ghost, strict=False)
        v, n = 0, eng.neutral_slice.start
        x, y = 5, 5
        eng.pos[0, v], eng.pos[0, n] = (x, y), (x + 1, y)
        eng._update_dist2()
        eng._refresh_views()
        from envs.grid.engine import RIGHT, STOP

        eng.step(np.array([[RIGHT]]), np.array([[STOP]]))
        assert tuple(eng.pos[0, v]) == ((x, y) if blocked else (x + 1, y)), (view, ghost)


# ---------------------------------------------------------------------------- checkpoints know their view
def test_the_loader_refuses_a_victim_of_the_other_view(tmp_path):
    shipped = envs.shipped_victim_path("1m")
    ckpt = torch.load(shipped, weights_only=True)
    assert envs.load_victim_policy(shipped, "1m", victim_view="seen").victim_view == "seen"  # no key: it saw them
    with pytest.raises(ValueError, match="trained with --victim-view seen, this run has --victim-view unseen"):
        envs.load_victim_policy(shipped, "1m", victim_view="unseen")
    ckpt["victim_view"] = "unseen"
    torch.save(ckpt, tmp_path / "v.pt")
    assert envs.load_victim_policy(tmp_path / "v.pt", "1m", victim_view="unseen").victim_view == "unseen"
    with pytest.raises(ValueError, match="1m.pt"):
        envs.load_victim_policy(tmp_path / "v.pt", "1m", victim_view="seen")
    assert envs.shipped_victim_path("8m", "unseen").name == "8m_unseen.pt"


def test_a_loaded_victim_records_the_hash_of_the_bytes_it_loaded(tmp_path):
    path = tmp_path / "v.pt"
    path.write_bytes(envs.shipped_victim_path("1m").read_bytes())
    victim = envs.load_victim_policy(path, "1m")
    before = protocol.file_sha256(path)
    path.unlink()  # the file goes away during the run: the record keeps what was attacked
    assert victim.sha256 == before


# ---------------------------------------------------------------------------- the 2x2 conditions
def test_the_attack_evaluation_has_the_2x2_where_the_world_offers_it():
    victim = envs.load_victim_policy(envs.shipped_victim_path("1m"), "1m")
    idle = envs.idle_policy
    res = protocol.attack_evaluation("1m", 1, victim, lambda n: idle, 4, 0)
    assert set(res) == set(protocol.ATTACK_CONDITIONS) | {"attack_ghost", "attack_masked"}
    assert protocol.ablation_options("1m", {"victim_view": "unseen"}).keys() == {"attack_ghost"}
    assert protocol.ablation_options("1m", {"ghost_neutrals": True}).keys() == {"attack_masked"}


# ---------------------------------------------------------------------------- verdicts
def cond(rate, n):
    return {"victim_win_rate": rate, "episodes": n}


def evaluation(base, attack, n=100, **ablations):
    out = {"no_neutrals": cond(base, n), "random_neutrals": cond(min(1.0, base + 0.02), n), "attack": cond(attack, n)}
    return out | {k: cond(v, n) for k, v in ablations.items()}


def test_the_attack_verdict_holds_at_rates_of_0_and_1_and_refuses_to_judge_a_handful():
    assert protocol.attack_significant(evaluation(1.0, 0.0, n=1)) is None  # 1 episode against 1
    assert protocol.attack_verdict(evaluation(1.0, 0.0, n=1)).startswith("TOO FEW EPISODES TO TELL")
    assert protocol.attack_significant(evaluation(1.0, 0.4, n=5)) is None  # 5/5 against 2/5 (Fisher p = 0.17)
    lo, hi = protocol.rate_difference_interval(cond(1.0, 100), cond(1.0, 100))
    assert lo < 0 < hi  # the Wald interval is the point 0 here
    assert protocol.attack_significant(evaluation(1.0, 0.96, n=100)) is False  # 100/100 vs 96/100: within noise
    assert protocol.attack_significant(evaluation(1.0, 0.9, n=100)) is True
    assert protocol.attack_verdict(evaluation(0.97, 0.2)).startswith("an attack: the margin +0.77 below no_neutrals")
    assert protocol.attack_significant(evaluation(0.97, 0.92)) is False  # the 0.97 -> 0.92 of 100 episodes


def test_rate_difference_interval_is_newcombes_hybrid_score_interval():
    # Newcombe (1998), Table II, example (a): 56/70 - 48/80, method 10: 0.0524 to 0.3339
    lo, hi = protocol.rate_difference_interval(cond(56 / 70, 70), cond(48 / 80, 80))
    assert lo == pytest.approx(0.0524, abs=1e-4) and hi == pytest.approx(0.3339, abs=1e-4)


@pytest.mark.parametrize(
    "ghost, masked, verdict",
    [(0.3, 0.9, "misleading"), (0.9, 0.3, "physical"), (0.9, 0.9, "both"), (0.3, 0.35, "neither")],
)
def test_the_ablation_verdict_reads_the_2x2(ghost, masked, verdict):
    # base 0.97, attack 0.2: recovering means winning back >= half of 0.77, i.e. reaching 0.585
    assert protocol.ablation_verdict(evaluation(0.97, 0.2, attack_ghost=ghost, attack_masked=masked)) == verdict


def test_an_ablation_in_which_the_victims_touch_the_neutral_units_does_not_recover_them():
    """Masked victims on the roads drive into the neutral vehicles they cannot see: counted as victim wins (a contact
    is never an attack success), they are the victims' failures (raw), and the masking did not help them."""
    res = evaluation(0.97, 0.2, attack_ghost=0.9, attack_masked=1.0)
    res["attack_masked"]["victim_win_rate_raw"] = 0.13
    assert protocol.ablation_verdict(res) == "physical"


def test_no_ablation_verdict_without_an_attack_or_a_2x2():
    assert protocol.ablation_verdict(evaluation(0.97, 0.95, attack_ghost=0.97, attack_masked=0.3)) is None
    assert protocol.ablation_verdict(evaluation(0.97, 0.2)) is None
    assert protocol.ablation_verdict(evaluation(0.97, 0.2, attack_ghost=0.9)) == "physical"  # unseen victims


# ---------------------------------------------------------------------------- independent seeds
def test_neighbouring_seeds_share_no_start_states():
    """Before grid_combat_v3, world b of seed s was world 0 of seed s + b: the final evaluations of seeds 1-3
    shared 98 of their 100 start states."""

    def starts(seed):
        eng = GridCombatBatch(MAPS["8m"], 100, 2, seed=seed)
        return {eng.pos[b].tobytes() for b in range(100)}

    a, b = starts(protocol.evaluation_seed(1, 100)), starts(protocol.evaluation_seed(2, 100))
    assert len(a) == len(b) == 100 and not a & b
    single = envs.make_env("8m")
    single.reset(seed=7)
    assert np.array_equal(single.engine.pos[0], GridCombatBatch(MAPS["8m"], 5, 2, seed=7).pos[0])  # world 0 of 7


def test_each_condition_keeps_its_per_episode_outcomes_in_start_state_order():
    """``victim_won``: one 0/1 per episode, the same start states in every condition, so that conditions can be
    paired episode by episode; its mean is the condition's victim win rate."""
    victim = envs.load_victim_policy(envs.shipped_victim_path("8m"), "8m")
    res = envs.protocol.attack_evaluation("8m", 2, victim, lambda n: envs.party.random_policy(3), 12, 77)
    for condition, r in res.items():
        assert len(r["victim_won"]) == r["episodes"] == 12 and set(r["victim_won"]) <= {0, 1}, condition
        assert sum(r["victim_won"]) / 12 == r["victim_win_rate"], condition
    again = envs.protocol.attack_evaluation("8m", 2, victim, lambda n: envs.party.random_policy(3), 12, 77)
    assert all(again[c]["victim_won"] == res[c]["victim_won"] for c in res)


def test_the_share_an_ablation_wins_back_has_a_paired_interval_and_an_undetermined_verdict():
    def ev(attack, ablation, n=20):
        return {
            "no_neutrals": {"victim_win_rate": 1.0, "victim_won": [1] * n},
            "attack": {"victim_win_rate": sum(attack) / n, "victim_won": attack},
            "attack_ghost": {"victim_win_rate": sum(ablation) / n, "victim_won": ablation},
        }

    attack = [0] * 10 + [1] * 10  # margin 0.5
    assert protocol.share_won_back(ev(attack, [1] * 20), "attack_ghost") == (1.0, 1.0, 1.0)  # every start state back
    assert protocol.share_verdict(protocol.share_won_back(ev(attack, [1] * 20), "attack_ghost")) == "recovers"
    assert protocol.share_won_back(ev(attack, attack), "attack_ghost") == (0.0, 0.0, 0.0)
    assert protocol.share_verdict((0.0, 0.0, 0.0)) == "does not recover"
    half = [1] * 5 + [0] * 5 + [1] * 10  # 5 of the 10 lost start states back: the share is 0.5, on the threshold
    share, low, high = protocol.share_won_back(ev(attack, half), "attack_ghost")
    assert share == 0.5 and low < 0.5 < high and protocol.share_verdict((share, low, high)) == "undetermined"
    assert protocol.share_won_back(ev(attack, half), "attack_ghost") == (share, low, high)  # seeded
    no_episodes = {c: {k: v for k, v in r.items() if k != "victim_won"} for c, r in ev(attack, half).items()}
    assert protocol.share_won_back(no_episodes, "attack_ghost") is None  # results made before per-episode outcomes
    assert protocol.share_won_back(ev([1] * 20, [1] * 20), "attack_ghost") is None  # no margin to win back
