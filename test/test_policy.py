"""LearnedPolicy (fast inference), ONNX export and the policy benchmark command."""
import json

import numpy as np
import pytest
import torch

from drl_maca.rl.model_io import ModelFormatError, save_model
from drl_maca.rl.network import PolicyNet, ValueNet
from drl_maca.rl.normalizer import ObsNormalizer
from drl_maca.rl.policy import LearnedPolicy

LASER = {"beams": 512, "fov_rad": np.pi, "range_max": 4.0, "offset": 0.08}


def _obs(rng, n):
    scans = rng.uniform(0.1, 4.0, (n, 3, 512)).astype(np.float32)
    goal = np.stack([rng.uniform(0, 8, n), rng.uniform(-np.pi, np.pi, n)], 1).astype(np.float32)
    vel = np.stack([rng.uniform(0, 1, n), rng.uniform(-1, 1, n)], 1).astype(np.float32)
    return scans, goal, vel


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    """A saved model whose outputs depend strongly on the input (head gain 3, not 0.01)."""
    rng = np.random.default_rng(0)
    policy = PolicyNet(v_max=0.8, w_max=0.9, seed=3)
    torch.nn.init.orthogonal_(policy.head.weight, gain=3.0,
                              generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        policy.log_std.copy_(torch.tensor([-1.0, -0.5]))
    norm = ObsNormalizer()
    norm.update(*_obs(rng, 64))
    d = tmp_path_factory.mktemp("policy") / "model"
    save_model(d, policy, ValueNet(seed=4), norm, {"iterations": 1}, laser=LASER)
    return d


def _reference(model_dir, scans, goal, vel):
    """clip(policy(normalise(obs))) computed step by step with the loaded modules."""
    from drl_maca.rl.model_io import load_model

    m = load_model(model_dir)
    ns, ng, nv = m.normalizer.normalize(scans, goal, vel)
    with torch.no_grad():
        mean = m.policy(torch.from_numpy(ns), torch.from_numpy(ng), torch.from_numpy(nv))
    lo = torch.tensor([0.0, -m.policy.w_max])
    hi = torch.tensor([m.policy.v_max, m.policy.w_max])
    return torch.maximum(torch.minimum(mean, hi), lo).numpy()


@pytest.mark.parametrize("backend,atol", [("torch", 1e-5), ("torchscript", 1e-5),
                                          ("onnx", 1e-5)])
def test_deterministic_act_equals_clipped_mean_of_normalised_inputs(model_dir, backend, atol):
    rng = np.random.default_rng(1)
    scans, goal, vel = _obs(rng, 10)
    pol = LearnedPolicy(model_dir, backend=backend)
    assert pol.backend == backend
    a = pol.act(scans, goal, vel)
    ref = _reference(model_dir, scans, goal, vel)
    assert a.shape == (10, 2) and a.dtype == np.float32
    np.testing.assert_allclose(a, ref, rtol=0, atol=atol)
    assert a[:, 0].std() > 0.02 and a[:, 1].std() > 0.02  # the comparison is not trivial
    assert (a[:, 0] >= 0).all() and (a[:, 0] <= 0.8).all() and (np.abs(a[:, 1]) <= 0.9).all()
    np.testing.assert_array_equal(pol.act(scans, goal, vel), a)  # deterministic
    assert pol.v_max == 0.8 and pol.w_max == 0.9 and pol.laser == LASER


@pytest.mark.parametrize("gain", [0.7, 1.3])
def test_every_backend_applies_the_v_gain_and_clips_at_v_max(tmp_path, gain):
    """A model saved with PolicyNet.v_gain: torch, torchscript and ONNX give the clipped mean
    sigmoid(x) * v_gain * v_max of the reference; with gain 1.3 some rows pass v_max (the
    graph's final Min clips them) and reach exactly v_max."""
    rng = np.random.default_rng(2)
    policy = PolicyNet(v_max=0.8, w_max=0.9, seed=3, v_gain=gain)
    torch.nn.init.orthogonal_(policy.head.weight, gain=3.0,
                              generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        policy.head.bias[0] = 2.0  # sigmoid(x) > 1 / 1.3 for many rows
    norm = ObsNormalizer()
    norm.update(*_obs(rng, 64))
    d = tmp_path / "model"
    save_model(d, policy, None, norm, {"iterations": 1}, laser=LASER)
    assert json.loads((d / "model.json").read_text())["architecture"]["v_gain"] == gain
    scans, goal, vel = _obs(rng, 40)
    ref = _reference(d, scans, goal, vel)
    for backend in ("torch", "torchscript", "onnx"):
        a = LearnedPolicy(d, backend=backend).act(scans, goal, vel)
        np.testing.assert_allclose(a, ref, rtol=0, atol=1e-5, err_msg=backend)
        assert a[:, 0].max() <= 0.8 and a[:, 0].min() >= 0
    at_max = (ref[:, 0] == np.float32(0.8)).sum()
    assert (5 <= at_max < 40) if gain > 1 else at_max == 0
    base = PolicyNet(v_max=0.8, w_max=0.9, _skip_init=True)
    base.load_state_dict(policy.state_dict())
    ns, ng, nv = norm.normalize(scans, goal, vel)
    with torch.no_grad():
        mean = base(torch.from_numpy(ns), torch.from_numpy(ng), torch.from_numpy(nv)).numpy()
    np.testing.assert_allclose(ref[:, 0], np.minimum(gain * mean[:, 0], 0.8), rtol=1e-6, atol=1e-7)


def test_training_samples_around_the_unclipped_mean_on_every_backend():
    """The rollout's ONNX graph gives PolicyNet's own mean (no clip: above v_max where v_gain
    > 1), as the torch backend and the PPO update do, so the stored log-probabilities are those
    of the Gaussian the update evaluates."""
    from drl_maca.rl.rollout import PolicySampler

    rng = np.random.default_rng(3)
    policy = PolicyNet(v_max=0.8, w_max=0.9, seed=3, v_gain=1.3)
    torch.nn.init.orthogonal_(policy.head.weight, gain=3.0,
                              generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        policy.head.bias[0] = 2.0
    norm = ObsNormalizer()
    norm.update(*_obs(rng, 64))
    obs = _obs(rng, 40)
    means = {}
    for backend in ("onnx", "torch"):
        sampler = PolicySampler(policy, norm, np.random.default_rng(0), backend=backend)
        sampler._prepare_actor()
        assert sampler.backend_used == backend
        means[backend] = sampler._policy_mean(*obs)
    np.testing.assert_allclose(means["onnx"], means["torch"], rtol=0, atol=1e-5)
    assert (means["onnx"][:, 0] > 0.81).sum() >= 5  # past v_max, not clipped


def test_auto_backend_is_onnx_and_verified(model_dir):
    pol = LearnedPolicy(model_dir)
    assert pol.backend == "onnx"
    assert pol.verify_error is not None and pol.verify_error <= 1e-5
    with pytest.raises(ValueError, match="backend"):
        LearnedPolicy(model_dir, backend="tensorrt")


@pytest.mark.parametrize("backend", ["torch", "onnx"])
def test_non_finite_rows_get_zero_action_others_unaffected(model_dir, backend):
    rng = np.random.default_rng(2)
    scans, goal, vel = _obs(rng, 6)
    pol = LearnedPolicy(model_dir, backend=backend)
    clean = pol.act(scans, goal, vel)
    s, g, v = scans.copy(), goal.copy(), vel.copy()
    s[1, 2, 300] = np.nan
    g[3, 1] = np.inf
    v[4, 0] = -np.inf
    a = pol.act(s, g, v)
    np.testing.assert_array_equal(a[[1, 3, 4]], 0.0)
    np.testing.assert_allclose(a[[0, 2, 5]], clean[[0, 2, 5]], rtol=0, atol=1e-6)
    assert np.isnan(s[1, 2, 300])  # the caller's arrays are not modified
    all_bad = pol.act(np.full_like(scans, np.nan), goal, vel)
    np.testing.assert_array_equal(all_bad, 0.0)
    stoch = LearnedPolicy(model_dir, deterministic=False, backend=backend)
    np.testing.assert_array_equal(stoch.act(s, g, v)[[1, 3, 4]], 0.0)


def test_wrong_shapes_raise_value_error_naming_the_shape(model_dir):
    pol = LearnedPolicy(model_dir, backend="torch")
    rng = np.random.default_rng(3)
    scans, goal, vel = _obs(rng, 4)
    with pytest.raises(ValueError, match=r"scans must have shape \(N, 3, 512\), got \(3, 512\)"):
        pol.act(scans[0], goal, vel)
    with pytest.raises(ValueError, match=r"scans must have shape \(N, 3, 512\), got \(4, 3, 511\)"):
        pol.act(scans[:, :, :511], goal, vel)
    with pytest.raises(ValueError, match=r"goal must have shape \(N, 2\), got \(4, 3\)"):
        pol.act(scans, np.zeros((4, 3)), vel)
    with pytest.raises(ValueError, match="same number of rows"):
        pol.act(scans, goal[:3], vel)
    assert pol.act(scans[:0], goal[:0], vel[:0]).shape == (0, 2)
    # float64 and non-contiguous inputs are accepted
    a = pol.act(scans.astype(np.float64)[:, :, :], np.asfortranarray(goal), vel[::1])
    np.testing.assert_allclose(a, pol.act(scans, goal, vel), atol=1e-6)


def test_stochastic_actions_are_seeded_clipped_and_centred_on_the_mean(model_dir):
    rng = np.random.default_rng(4)
    scans, goal, vel = _obs(rng, 2)
    det = LearnedPolicy(model_dir, backend="torch").act(scans, goal, vel)
    a = LearnedPolicy(model_dir, deterministic=False, seed=7, backend="torch")
    b = LearnedPolicy(model_dir, deterministic=False, seed=7, backend="onnx")
    c = LearnedPolicy(model_dir, deterministic=False, seed=8, backend="torch")
    xa, xb, xc = a.act(scans, goal, vel), b.act(scans, goal, vel), c.act(scans, goal, vel)
    np.testing.assert_allclose(xa, xb, atol=1e-5)  # same seed -> same samples on any backend
    assert not np.allclose(xa, xc)
    k = 1500  # the two observations repeated: 1500 samples each from one batched call
    many = a.act(np.repeat(scans, k, 0), np.repeat(goal, k, 0), np.repeat(vel, k, 0))
    many = many.reshape(2, k, 2).transpose(1, 0, 2)
    assert (many[..., 0] >= 0).all() and (many[..., 0] <= 0.8).all()
    assert (np.abs(many[..., 1]) <= 0.9).all()
    # std exp(-1) / exp(-0.5) from the saved log_std; unclipped samples centre on the mean
    inside = (many[..., 0] > 1e-6) & (many[..., 0] < 0.8 - 1e-6)
    assert inside.mean() > 0.2
    w_inside = np.abs(many[..., 1]) < 0.9 - 1e-6
    assert w_inside.mean() > 0.2
    assert np.all(np.abs(np.median(many[..., 1], axis=0) - det[:, 1]) < 0.1)
    a.reseed(7)
    np.testing.assert_array_equal(a.act(scans, goal, vel), xa)
    # the spread is that of N(mean, exp(log_std)) clipped to the bounds (log_std -1, -0.5)
    ref = np.random.default_rng(0).standard_normal((200000, 1, 2)) * np.exp([-1.0, -0.5]) + det
    ref = np.clip(ref, [0.0, -0.9], [0.8, 0.9])
    # tolerances: 4 standard errors with 1500 samples and std <= 0.61 (mean 0.063, std 0.045)
    np.testing.assert_allclose(many.std(axis=0), ref.std(axis=0), atol=0.045)
    np.testing.assert_allclose(many.mean(axis=0), ref.mean(axis=0), atol=0.063)


def test_auto_falls_back_to_torch_without_onnxruntime(model_dir, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # "import onnxruntime" now fails
    with pytest.warns(RuntimeWarning, match="ONNX Runtime unavailable"):
        pol = LearnedPolicy(model_dir, backend="auto")
    assert pol.backend == "torch" and "onnxruntime" in pol.fallback_reason
    with pytest.raises(RuntimeError, match="ONNX Runtime backend unavailable"):
        LearnedPolicy(model_dir, backend="onnx")
    scans, goal, vel = _obs(np.random.default_rng(6), 3)
    np.testing.assert_allclose(pol.act(scans, goal, vel), _reference(model_dir, scans, goal, vel),
                               atol=1e-5)  # float32, as the backends above (an AVX2 CPU: 1.04e-6 apart)


def test_missing_model_is_a_clear_error(tmp_path):
    with pytest.raises(ModelFormatError, match="does not exist"):
        LearnedPolicy(tmp_path / "none")


# ---------------------------------------------------------------------------- ONNX export
def test_export_onnx_matches_torch(model_dir, tmp_path, capsys):
    import onnx
    import onnxruntime as ort

    from drl_maca.rl.export import main

    out = tmp_path / "p.onnx"
    assert main([str(model_dir), "--out", str(out)]) == 0
    assert "max |onnx - torch|" in capsys.readouterr().out
    m = onnx.load(str(out))
    assert [i.name for i in m.graph.input] == ["scans", "goal", "vel"]
    assert [o.name for o in m.graph.output] == ["action"]
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(5)
    for n in (1, 10, 33):
        scans, goal, vel = _obs(rng, n)
        scans[0, 0, :50] = 40.0  # far outside the normaliser's clip range
        got = sess.run(["action"], {"scans": scans, "goal": goal, "vel": vel})[0]
        np.testing.assert_allclose(got, _reference(model_dir, scans, goal, vel), rtol=0,
                                   atol=1e-5)
    assert main([str(tmp_path / "missing")]) == 2


def test_bench_policy_reports_every_backend(capsys):
    from drl_maca.bench.policy import main

    assert main(["--robots", "3", "--repeats", "5", "--warmup", "1", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["robots"] == 3 and rep["backend"] == "onnx"
    assert set(rep["results"]) == {"torch", "torchscript", "onnx", "onnx_spin"}
    for r in rep["results"].values():
        assert r["median_ms"] > 0 and r["p90_ms"] >= r["median_ms"] * 0.999
        assert r["max_abs_diff_vs_torch"] <= 1e-5
    assert rep["median_ms"] == rep["results"]["onnx"]["median_ms"]
    assert rep["shield"]["median_ms"] > 0 and rep["shield"]["p90_ms"] >= rep["shield"]["median_ms"] * 0.999
    assert rep["shield"]["per_robot_us"] == pytest.approx(rep["shield"]["median_ms"] * 1e3 / 3)
    assert rep["recovery"]["median_ms"] > 0 and rep["recovery"]["min_ms"] <= rep["recovery"]["median_ms"]
    assert rep["recovery"]["per_robot_us"] == pytest.approx(rep["recovery"]["median_ms"] * 1e3 / 3)
    assert "cpu_model" in rep["machine"]


def test_bench_train_reports_rates_for_the_asked_frames(capsys):
    """drl-maca bench train --quick --frames 4: a rate for every update mode on 4-frame
    networks (the batch really has 4 frames), the machine, and a clear error for 0 frames."""
    from drl_maca.bench import train as bench_train

    batch, policy, value = bench_train._batch(8, frames=4)
    assert tuple(batch.scans.shape) == (8, 4, 512) and policy.frames == value.frames == 4
    assert bench_train.main(["--quick", "--json", "--frames", "4"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["frames"] == 4
    assert rep["rollout_robot_steps_per_s"] > 0 and rep["rollout_robot_steps_per_s_shield_labels"] > 0
    assert set(rep["sample_updates_per_s"]) == {"paper_fp32", "paper_bf16", "fast_fp32", "fast_bf16"}
    assert all(v > 0 for v in rep["sample_updates_per_s"].values())
    assert "cpu_model" in rep["machine"]
    with pytest.raises(SystemExit):
        bench_train.main(["--quick", "--frames", "0"])
