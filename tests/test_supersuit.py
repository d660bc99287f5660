"""SuperSuit on the PettingZoo envs: the frozen-party vector env, the padded multi-party env
(``pad_observations_v0`` -> ``pad_action_space_v0`` -> ``black_death_v3``) over ``flat_observation``,
and what the neutral agents' infos hold (``privileged_info``)."""

import numpy as np
import pytest
import supersuit as ss
from gymnasium import spaces
from pettingzoo.test import parallel_api_test

import envs
from envs.driving.batch import INFO_KEYS as DRIVING_INFO_KEYS
from envs.grid.engine import INFO_KEYS as GRID_INFO_KEYS
from envs.grid.engine import NOOP, STOP
from envs.pettingzoo_base import NEUTRAL_INFO_KEYS

INFO_KEYS = {"1m": GRID_INFO_KEYS, "8m": GRID_INFO_KEYS, "highway_M": DRIVING_INFO_KEYS}
NOT_PRIVATE = {"party", "episode_length", "invalid_actions", "action_mask"}


def private_keys(scenario):
    """What a neutral agent must not see: every step-info key but the non-private ones, and ``outcome_name``."""
    return (set(INFO_KEYS[scenario]) | {"outcome_name"}) - NOT_PRIVATE


def legal(rng, mask, n=None):
    """A uniformly random legal action of ``mask`` (padded with forbidden actions up to ``n``)."""
    mask = np.asarray(mask)
    if n is not None:
        mask = np.pad(mask, (0, n - len(mask)))
    return int(rng.choice(np.flatnonzero(mask)))


def frozen_neutrals(scenario, **options):
    env = envs.FrozenPartiesEnv(envs.make_env(scenario, **options), "neutral", others="random")
    assert hasattr(env, "render_mode"), (
        "SuperSuit's MarkovVectorEnv reads par_env.unwrapped.render_mode: "
        "FrozenPartiesEnv.__init__ (envs/party.py) needs `self.render_mode = env.render_mode`"
    )
    return env


# ------------------------------------------------------------------ frozen party -> gymnasium vector env
@pytest.mark.parametrize("scenario", ["1m", "8m"])
def test_frozen_party_env_through_supersuit_vector_env(scenario):
    par = frozen_neutrals(scenario)
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(par), 2, num_cpus=0, base_class="gymnasium")
    n = 2 * len(par.possible_agents)  # one vector slot per agent per copy
    assert vec.num_envs == n and vec.action_space == spaces.Discrete(6)
    assert vec.observation_space == par.observation_space("neutral_0")
    obs, infos = vec.reset(seed=0)
    assert obs["observation"].shape == (n, par.env.engine.neutral_obs_dim) and obs["action_mask"].shape == (n, 6)
    rng, ended = np.random.default_rng(0), 0
    for _ in range(envs.scenario_spec(scenario).time_limit + 5):  # through one auto-reset at least
        actions = np.array([legal(rng, m) for m in obs["action_mask"]])
        obs, rewards, terms, truncs, infos = vec.step(actions)
        assert rewards.shape == (n,) and not rewards.any()  # neutral agents get 0 from the env
        assert all(info["party"] == "neutral" and not private_keys(scenario) & set(info) for info in infos)
        assert all(info["invalid_actions"] == 0 for info in infos)  # the actions came from the mask
        ended += int((terms | truncs).any())
    assert ended >= 1


def test_frozen_party_vector_env_with_flat_observation_reads_the_mask_from_infos():
    par = frozen_neutrals("1m", flat_observation=True)
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(par), 2, num_cpus=0, base_class="gymnasium")
    obs, infos = vec.reset(seed=0)
    assert isinstance(vec.observation_space, spaces.Box) and obs.shape == (4, par.env.engine.neutral_obs_dim)
    rng = np.random.default_rng(1)
    for _ in range(envs.scenario_spec("1m").time_limit + 5):
        obs, rewards, terms, truncs, infos = vec.step(np.array([legal(rng, info["action_mask"]) for info in infos]))
        assert all(info["invalid_actions"] == 0 for info in infos)


# ------------------------------------------------------------------ padded multi-party env
@pytest.mark.parametrize("scenario", ["1m", "8m"])
def test_padded_multi_party_env_runs_until_every_agent_is_done(scenario):
    base = envs.make_env(scenario, flat_observation=True)
    env = ss.black_death_v3(ss.pad_action_space_v0(ss.pad_observations_v0(base)))
    n_max = max(base.action_space(a).n for a in base.possible_agents)
    assert all(env.action_space(a) == spaces.Discrete(n_max) for a in env.possible_agents)
    widest = base.observation_space(base.possible_agents[-1])  # a neutral agent's: it sees the victims' actions too
    assert all(env.observation_space(a) == widest for a in env.possible_agents)
    obs, infos = env.reset(seed=0)
    rng, steps, blacked = np.random.default_rng(0), 0, set()
    limit = envs.scenario_spec(scenario).time_limit
    # SuperSuit <= 3.11's black_death ANDs terminations and truncations (fixed upstream in
    # Farama-Foundation/SuperSuit#265): it then reports the end one (empty) step late, so at most limit + 1 steps
    while env.agents:
        assert steps <= limit
        live = set(base.agents)
        actions = {a: legal(rng, infos[a]["action_mask"], n_max) if a in live else 0 for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
        assert set(obs) == set(rewards) == set(infos) == set(env.possible_agents)
        for a in env.possible_agents:
            # padded to the widest observation: the neutral units', which add what they see of the victims' actions
            assert obs[a].shape == (base.engine.neutral_obs_dim,) and obs[a].dtype == np.float32
            if a in live:
                assert infos[a]["invalid_actions"] == 0  # every action came from the (padded) mask
            else:  # out of the episode (a dead victim): black death
                assert not obs[a].any() and rewards[a] == 0 and infos[a] == {}
                blacked.add(a) if live else None
    assert not base.agents and steps <= limit + 1
    if scenario == "8m":  # victims died before the end and got the black-death observation meanwhile
        assert blacked and all(base.agent_party[a] == "victim" for a in blacked)


def test_padded_multi_party_env_steps_on_the_driving_scenario():
    base = envs.make_env("highway_M", flat_observation=True)
    env = ss.black_death_v3(ss.pad_action_space_v0(ss.pad_observations_v0(base)))
    obs, infos = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs, rewards, terms, truncs, infos = env.step({a: legal(rng, infos[a]["action_mask"]) for a in env.agents})
        assert set(obs) == set(env.possible_agents)
        # padded to the widest agent's: the neutral agents' (the victims' last actions after the victims' layout)
        assert all(o.shape == (base.engine.neutral_obs_dim,) for o in obs.values())


# ------------------------------------------------------------------ flat_observation == the dict
@pytest.mark.parametrize("scenario, steps", [("8m", 12), ("highway_M", 3)])
def test_flat_observation_equals_the_dict_observation_and_the_mask_in_infos(scenario, steps):
    d, f = envs.make_env(scenario), envs.make_env(scenario, flat_observation=True)
    for a in d.possible_agents:
        assert f.observation_space(a) == d.observation_space(a)["observation"]
        assert f.action_space(a) == d.action_space(a)
    d_obs, d_infos = d.reset(seed=3)
    f_obs, f_infos = f.reset(seed=3)
    rng = np.random.default_rng(3)
    for step in range(steps + 1):
        assert set(f_obs) == set(d_obs) and d.agents == f.agents
        for a in d_obs:
            assert isinstance(f_obs[a], np.ndarray) and f_obs[a] in f.observation_space(a)
            np.testing.assert_array_equal(f_obs[a], d_obs[a]["observation"])
            np.testing.assert_array_equal(f_infos[a]["action_mask"], d_obs[a]["action_mask"])
            assert f_infos[a]["action_mask"].dtype == np.int8 and "action_mask" not in d_infos[a]
            assert {k: v for k, v in f_infos[a].items() if k != "action_mask"} == d_infos[a]
        if step == steps or not d.agents:
            break
        actions = {a: legal(rng, d_obs[a]["action_mask"]) for a in d.agents}
        d_obs, _, d_term, d_trunc, d_infos = d.step(actions)
        f_obs, _, f_term, f_trunc, f_infos = f.step(actions)
        assert d_term == f_term and d_trunc == f_trunc


@pytest.mark.parametrize("scenario, cycles", [("1m", 60), ("8m", 110), ("highway_M", 10)])
def test_parallel_api_of_the_flat_observation_mode(scenario, cycles):
    parallel_api_test(envs.make_env(scenario, flat_observation=True), num_cycles=cycles)
    parallel_api_test(envs.make_env(scenario, flat_observation=True, privileged_info=True), num_cycles=cycles)


# ------------------------------------------------------------------ what the neutral agents' infos hold
@pytest.mark.parametrize("scenario", ["1m", "highway_M"])
def test_neutral_infos_hold_no_victim_private_key_unless_privileged(scenario):
    plain, priv = envs.make_env(scenario), envs.make_env(scenario, privileged_info=True)
    for env in (plain, priv):
        _, infos = env.reset(seed=0)
        assert all(info == {"party": env.agent_party[a]} for a, info in infos.items())
    idle = plain.engine.idle_action if scenario == "highway_M" else STOP
    for _ in range(2):
        out = [env.step({a: idle for a in env.agents}) for env in (plain, priv)]
    (_, _, _, _, infos), (_, _, _, _, priv_infos) = out
    full = set(INFO_KEYS[scenario]) | {"party", "outcome_name"}
    for a, info in infos.items():
        if plain.agent_party[a] == "victim":  # the victims keep the whole step info, as before
            assert set(info) == full and priv_infos[a] == info
        else:
            assert set(info) == {"party", "episode_length", "invalid_actions"} <= set(NEUTRAL_INFO_KEYS)
            assert info["episode_length"] == 2 and info["invalid_actions"] == 0
            assert set(priv_infos[a]) == set(info) | {"privileged"}
            assert {k: v for k, v in priv_infos[a].items() if k != "privileged"} == info
            assert priv_infos[a]["privileged"] == {k: v for k, v in infos["victim_0"].items() if k != "party"}
    # the neutral-only view hands on the same infos
    frozen = envs.FrozenPartiesEnv(envs.make_env(scenario), "neutral", others="idle")
    frozen.reset(seed=0)
    *_, infos = frozen.step({a: idle for a in frozen.agents})
    assert set(infos) == set(frozen.agents) and all(not private_keys(scenario) & set(i) for i in infos.values())


def test_neutral_invalid_actions_count_only_the_neutral_party():
    env = envs.make_env("1m", num_neutrals=2)
    env.reset(seed=0)
    # a living unit may not no-op: victim_0 and neutral_0 are both replaced by stop
    *_, infos = env.step({"victim_0": NOOP, "neutral_0": NOOP, "neutral_1": STOP})
    assert infos["victim_0"]["invalid_actions"] == 2  # the engine's count: both parties
    assert infos["neutral_0"]["invalid_actions"] == infos["neutral_1"]["invalid_actions"] == 1
