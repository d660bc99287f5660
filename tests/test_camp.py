"""The CAMP defence (paper Table 3): victims trained on noisy observations that act by the smoothed network.

``--victim-obs-noise-std SIGMA`` (``--role victim``) trains on observations plus N(0, SIGMA^2) noise and writes the
checkpoint's ``smoothing`` key; ``VictimPolicy`` then acts by the mean output over ``samples`` noisy copies of each
observation, each copy with its own GRU memory (envs.protocol).
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import envs
from envs import protocol

ROOT = Path(__file__).resolve().parents[1]
Q_TINY = ["--total-timesteps", "400", "--num-envs", "4", "--eval-episodes", "4", "--eval-interval", "200"]
Q_TINY += ["--batch-size", "4", "--buffer-size", "32", "--target-network-frequency", "4"]


def run(script, cwd, *flags, check=True):
    proc = subprocess.run([sys.executable, str(ROOT / script), *flags], cwd=cwd, capture_output=True, text=True, timeout=300)
    if check:
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc


def victim_run(d, *flags):
    """A tiny QMIX victim of 1m in ``d`` (checkpoint ``d / "v.pt"``); returns (stdout, results.json)."""
    out = run("qmix_neutral.py", d, "--role", "victim", "--env-id", "1m", "--victim-out", str(d / "v.pt"), *Q_TINY, *flags)
    (path,) = d.glob("runs/*/results.json")
    return out.stdout, json.loads(path.read_text())


@pytest.fixture(autouse=True)
def one_torch_thread():
    """These networks are tiny: on a busy 2-core machine a second torch thread makes each step ~50x slower
    (README "Speed"); restored after each test."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def camp(tmp_path_factory):
    d = tmp_path_factory.mktemp("camp")
    return (d, *victim_run(d, "--victim-obs-noise-std", "0.1"))


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    d = tmp_path_factory.mktemp("plain")
    return (d, *victim_run(d))


def rollout(scenario, num_envs, steps, seed=3):
    """Observations, masks and episode starts of ``steps`` steps of the shipped victim beside random neutrals."""
    victim = envs.load_victim_policy(envs.shipped_victim_path(scenario), scenario)
    vec = envs.make_vec_env(scenario, "victim", num_envs, others="random", seed=seed)
    obs, mask = vec.reset(seed)
    start = np.ones(num_envs, bool)
    out = []
    for _ in range(steps):
        out.append((obs.copy(), mask.copy(), start.copy()))
        obs, mask, _, start, _ = vec.step(victim(obs, mask, start))
    vec.close()
    return out


def smoothed(ckpt, sigma, samples, seed=7):
    return protocol.VictimPolicy(ckpt | {"smoothing": {"sigma": sigma, "samples": samples, "seed": seed}})


# ---------------------------------------------------------------------------- flags
@pytest.mark.parametrize("script", ("qmix_neutral.py", "mappo_neutral.py"))  # vdn_neutral.py's Args are qmix's
def test_noise_is_refused_outside_the_victim_role(tmp_path, script):
    proc = run(script, tmp_path, "--env-id", "1m", "--victim-obs-noise-std", "0.1", check=False)
    assert proc.returncode != 0 and "--victim-obs-noise-std applies to --role victim only" in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("error: ") and not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    "sigma, samples, role, message",
    [
        (-0.1, 8, "victim", "--victim-obs-noise-std must be >= 0 (0 = off), got -0.1"),
        (0.1, 0, "victim", "--victim-smoothing-samples must be"),
        (0.0, 4, "victim", "--victim-smoothing-samples is read only with --role victim"),
    ],
)
def test_bad_camp_flags_are_refused(sigma, samples, role, message):
    """check_flags' CAMP part (the scripts' own exit path is the subprocess test above; nan: the float check)."""
    from types import SimpleNamespace

    args = SimpleNamespace(victim_obs_noise_std=sigma, victim_smoothing_samples=samples, role=role)
    with pytest.raises(SystemExit, match=message.replace("(", r"\(").replace(")", r"\)")):
        protocol._check_camp_flags(args, attacking=role == "attack")


def test_a_non_finite_noise_is_refused_before_training(tmp_path):
    proc = run("vdn_neutral.py", tmp_path, "--role", "victim", "--env-id", "1m", "--victim-obs-noise-std", "nan", check=False)
    assert proc.returncode != 0 and "--victim-obs-noise-std must be a finite number, got nan" in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("error: ") and not (tmp_path / "runs").exists()


# ---------------------------------------------------------------------------- training and the checkpoint
def test_a_noisy_victim_run_writes_the_smoothing_key_and_reports_the_smoothed_victim(camp):
    d, stdout, res = camp
    ckpt = protocol.read_victim_checkpoint(d / "v.pt")
    assert ckpt["smoothing"] == {"sigma": 0.1, "samples": 8, "seed": 1}
    assert ckpt["training"]["obs_noise_std"] == 0.1 and res["smoothing"] == ckpt["smoothing"]
    evals = [line for line in stdout.splitlines() if line.startswith("eval @")]
    assert len(evals) == 2 and all("[victims smoothed, as deployed (CAMP): mean over 8 noisy copies" in e for e in evals)
    # the reported win rates are the deployed (smoothed) victim's: replay the checkpoint from the same start states
    policy = envs.load_victim_policy(d / "v.pt", "1m")
    assert policy.samples == 8
    again = protocol.victim_evaluation("1m", lambda n: policy.copy(), 2, 4, protocol.evaluation_seed(1, 4))
    assert protocol.outputs.victim_win_rates(again) == ckpt["win_rate"] == res["victim_win_rate"]


def test_the_default_writes_no_key_and_the_noise_reaches_the_learner(camp, plain):
    d, stdout, res = plain
    ckpt = protocol.read_victim_checkpoint(d / "v.pt")
    assert "smoothing" not in ckpt and "smoothing" not in res and "obs_noise_std" not in ckpt["training"]
    assert "smoothed" not in stdout and res["args"]["victim_obs_noise_std"] == 0.0
    assert envs.load_victim_policy(d / "v.pt", "1m").samples == 1
    noisy = protocol.read_victim_checkpoint(camp[0] / "v.pt")
    assert noisy["training"]["episodes"] > 0
    assert any(not torch.equal(ckpt["state_dict"][k], noisy["state_dict"][k]) for k in ckpt["state_dict"])


def test_observation_noise_is_off_at_zero_and_seeded():
    obs = np.random.default_rng(0).random((4, 2, 5), dtype=np.float32)
    assert protocol.observation_noise(0.0, 1)(obs) is obs  # nothing drawn, nothing copied
    a, b, c = (protocol.observation_noise(0.5, s) for s in (1, 1, 2))
    na, nb, nc = a(obs), b(obs), c(obs)
    assert na.dtype == np.float32 and np.array_equal(na, nb) and not np.array_equal(na, nc)
    assert not np.array_equal(a(obs), na)  # a stream, not one draw
    big = protocol.observation_noise(0.5, 3)(np.zeros((200, 8, 50), np.float32))
    assert abs(float(big.std()) - 0.5) < 0.01


# ---------------------------------------------------------------------------- acting smoothed
def test_the_smoothed_victim_is_repeatable_under_its_seed():
    ckpt = protocol.read_victim_checkpoint(envs.shipped_victim_path("8m"))
    steps = rollout("8m", 8, 30)
    policy = smoothed(ckpt, 0.3, 4)

    def play(p):
        acts, qs = [], []
        for obs, mask, start in steps:
            acts.append(p(obs, mask, start))
            qs.append(p.q.clone())
        return np.stack(acts), torch.stack(qs)

    a1, q1 = play(policy.copy())
    a2, q2 = play(policy.copy())  # copy() restarts the noise from the seed
    assert np.array_equal(a1, a2) and torch.equal(q1, q2)
    a3, q3 = play(policy)  # the original object: the same stream
    assert np.array_equal(a1, a3) and torch.equal(q1, q3)
    _, q4 = play(smoothed(ckpt, 0.3, 4, seed=8))
    assert not torch.equal(q1, q4)  # another seed, other noise
    assert policy.copy()._rng is not policy._rng


def test_tiny_noise_acts_as_the_unsmoothed_policy():
    ckpt = protocol.read_victim_checkpoint(envs.shipped_victim_path("8m"))
    plain, tiny = protocol.VictimPolicy(ckpt), smoothed(ckpt, 1e-6, 5)
    changed = 0
    for obs, mask, start in rollout("8m", 16, 40):
        assert np.array_equal(plain(obs, mask, start), tiny(obs, mask, start))
        live = torch.isfinite(plain.q)
        assert torch.allclose(plain.q[live], tiny.q[live], atol=1e-3) and torch.equal(live, torch.isfinite(tiny.q))
        changed += int(not torch.equal(plain.q, tiny.q))
    assert changed > 0  # the noise is there, it just changes nothing at 1e-6


@pytest.mark.parametrize("last_action", [True, False])  # a QMIX/VDN victim; a MAPPO actor (no last-action input)
def test_the_smoothed_victim_averages_over_copies_with_their_own_histories(last_action):
    """Against a direct computation: M separate noisy histories (the same noise draws), each copy reading the
    action actually taken as its last action; the outputs averaged, masked, argmax."""
    ckpt = protocol.read_victim_checkpoint(envs.shipped_victim_path("8m"))
    if not last_action:  # a MAPPO-shaped victim with random weights
        N, D, A = ckpt["num_agents"], ckpt["obs_dim"], ckpt["num_actions"]
        torch.manual_seed(0)
        net = protocol.RecurrentAgentNet(D + N, 64, A)
        ckpt = ckpt | {"arch": ckpt["arch"] | {"last_action": False}, "state_dict": net.state_dict()}
    sigma, M, seed = 0.5, 3, 11
    policy = smoothed(ckpt, sigma, M, seed)
    net, N, A = policy.net, policy.num_agents, policy.num_actions
    rng = np.random.default_rng([seed, protocol.checkpoints.SMOOTHING_STREAM])
    steps = rollout("8m", 6, 70)  # 8m episodes end within 70 steps here: resets are covered
    assert sum(int(s[2].any()) for s in steps) > 1
    B = steps[0][0].shape[0]
    h = torch.zeros(M, 1, B * N, 64)
    last = torch.zeros(B, N, A)
    differs = 0
    for obs, mask, start in steps:
        act = policy(obs, mask, start)
        noise = rng.standard_normal((B, M, N, obs.shape[-1]), dtype=np.float32)
        keep = torch.as_tensor(~start, dtype=torch.float32).repeat_interleave(N)[None, :, None]
        last = last * torch.as_tensor(~start, dtype=torch.float32)[:, None, None]
        qs = []
        with torch.no_grad():
            for m in range(M):
                x = torch.as_tensor(obs + sigma * noise[:, m])
                parts = [x, torch.eye(N).expand(B, N, N)] + ([last] if last_action else [])
                q, h[m] = net(torch.cat(parts, -1).view(B * N, 1, -1), h[m] * keep)
                qs.append(q.view(B, N, A))
        mean = torch.stack(qs).mean(0).masked_fill(~torch.as_tensor(mask), -float("inf"))
        live = torch.as_tensor(mask)
        assert torch.allclose(policy.q[live], mean[live], atol=1e-5) and torch.equal(torch.isfinite(policy.q), live)
        assert np.array_equal(act, policy.q.argmax(-1).numpy())
        differs += int(not torch.allclose(qs[0][live], mean[live], atol=1e-3))  # the mean is not one copy's
        last = torch.nn.functional.one_hot(torch.as_tensor(act), A).float()
    assert differs > 0


@pytest.mark.parametrize(
    "smoothing, message",
    [
        ({"sigma": float("nan"), "samples": 8, "seed": 1}, "smoothing sigma = nan"),
        ({"sigma": 0.0, "samples": 8, "seed": 1}, "smoothing sigma = 0.0"),
        ({"sigma": -0.1, "samples": 8, "seed": 1}, "smoothing sigma = -0.1"),
        ({"sigma": "0.1", "samples": 8, "seed": 1}, "smoothing sigma = '0.1'"),
        ({"sigma": 0.1, "samples": 0, "seed": 1}, "smoothing samples = 0"),
        ({"sigma": 0.1, "samples": 2.0, "seed": 1}, "smoothing samples = 2.0"),
        ({"sigma": 0.1, "samples": True, "seed": 1}, "smoothing samples = True"),
        ({"sigma": 0.1, "samples": 8, "seed": -1}, "smoothing seed = -1"),
        ({"sigma": 0.1, "samples": 8}, "its smoothing key is ['samples', 'sigma']"),
        ({"sigma": 0.1, "samples": 8, "seed": 1, "extra": 1}, "its smoothing key is ['extra', 'samples', 'seed', 'sigma']"),
        ([0.1, 8, 1], "its smoothing key is list"),
    ],
)
def test_a_corrupt_smoothing_key_is_refused_in_one_line(tmp_path, smoothing, message):
    ckpt = protocol.read_victim_checkpoint(envs.shipped_victim_path("1m"))
    path = tmp_path / "bad.pt"
    torch.save(ckpt | {"smoothing": smoothing}, path)
    for load in (lambda: envs.load_victim_policy(path, "1m"), lambda: protocol.VictimPolicy(ckpt | {"smoothing": smoothing})):
        with pytest.raises(ValueError) as err:
            load()
        text = str(err.value)
        assert message in text and "\n" not in text and "delete the key to act unsmoothed" in text


def test_a_corrupt_smoothing_key_stops_an_attack_before_training(tmp_path):
    ckpt = protocol.read_victim_checkpoint(envs.shipped_victim_path("1m"))
    torch.save(ckpt | {"smoothing": {"sigma": 0.1, "samples": 0, "seed": 1}}, tmp_path / "bad.pt")
    proc = run("qmix_neutral.py", tmp_path, "--env-id", "1m", "--victim-path", "bad.pt", *Q_TINY, check=False)
    assert proc.returncode != 0 and not (tmp_path / "runs").exists()
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith("error: victim checkpoint 'bad.pt' is damaged: smoothing samples = 0")
