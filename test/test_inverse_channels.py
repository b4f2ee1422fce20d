"""Inverse-range input channels (session 38): the normaliser's statistics by hand, the zero-weight
copy that computes what the model computes, the model file, every inference backend."""
import json

import numpy as np
import pytest
import torch

from drl_maca.rl.model_io import ModelFormatError, load_model, save_model
from drl_maca.rl.network import PolicyNet, ValueNet, add_inverse_channels, widen_frames
from drl_maca.rl.normalizer import ObsNormalizer
from drl_maca.rl.policy import LearnedPolicy, reference_actions


def _obs(n=12, seed=0, frames=3):
    rng = np.random.default_rng(seed)
    scans = rng.uniform(0.02, 6.0, (n, frames, 512)).astype(np.float32)
    return (scans, rng.normal(size=(n, 2)).astype(np.float32), rng.normal(size=(n, 2)).astype(np.float32))


def test_inverse_statistics_and_channels_by_hand():
    """Beams at 0.05 / 0.5 / 2 m with floor 0.1 m give inverse ranges 10 / 2 / 0.5 per metre; two
    rows of three frames: per-beam mean and population variance over the six values."""
    n = ObsNormalizer(num_beams=8, frames=3, inverse_floor=0.1)
    scans = np.empty((2, 3, 8), np.float32)
    scans[0] = 0.05
    scans[1, :2] = 0.5
    scans[1, 2] = 2.0
    n.update(scans, np.zeros((2, 2)), np.zeros((2, 2)))
    inv = np.array([10, 10, 10, 2, 2, 0.5])  # beam 0: rows 0 (3 frames) then row 1
    np.testing.assert_allclose(n.mean("scan_inv"), np.full(8, inv.mean()), rtol=1e-12)
    np.testing.assert_allclose(n.var("scan_inv"), np.full(8, inv.var()), rtol=1e-12)
    np.testing.assert_allclose(n.mean("scan"), np.full(8, np.mean([0.05] * 3 + [0.5, 0.5, 2.0])), rtol=1e-6)
    s, _, _ = n.normalize(scans, np.zeros((2, 2)), np.zeros((2, 2)))
    assert s.shape == (2, 6, 8) and n.scan_channels == 6
    std = np.sqrt(inv.var() + n.eps)
    np.testing.assert_allclose(s[0, 3:], (10 - inv.mean()) / std, rtol=1e-5)
    np.testing.assert_allclose(s[1, 5], (0.5 - inv.mean()) / std, rtol=1e-5)
    plain = ObsNormalizer(num_beams=8, frames=3)  # the range channels come first, as without
    plain.update(scans, np.zeros((2, 2)), np.zeros((2, 2)))
    np.testing.assert_array_equal(s[:, :3], plain.normalize(scans, np.zeros((2, 2)), np.zeros((2, 2)))[0])
    ts = n.normalize_torch(torch.from_numpy(scans), torch.zeros(2, 2), torch.zeros(2, 2))[0]
    np.testing.assert_allclose(ts.numpy(), s, rtol=1e-6)
    assert set(n.state_dict()) == {f"{g}_{k}" for g in ("scan", "goal", "vel", "scan_inv")
                                   for k in ("mean", "var", "count")}
    assert n.config()["inverse_floor"] == 0.1 and "inverse_floor" not in ObsNormalizer().config()


def test_with_inverse_keeps_every_statistic_and_fills_the_inverse_ones_from_the_scans():
    scans, goal, vel = _obs(20)
    base = ObsNormalizer()
    base.update(scans, goal, vel)
    other = base.with_inverse(0.2, scans[:10])
    for g in ("scan", "goal", "vel"):
        np.testing.assert_array_equal(other.mean(g), base.mean(g))
        np.testing.assert_array_equal(other.var(g), base.var(g))
    np.testing.assert_allclose(other.mean("scan_inv"), (1 / np.maximum(scans[:10], 0.2)).mean(axis=(0, 1)), rtol=1e-6)
    assert base.inverse_floor is None and other.inverse_floor == 0.2
    assert base.with_inverse(0.2).count == base.count  # empty inverse statistics: identity
    np.testing.assert_array_equal(base.with_inverse(0.2).mean("scan_inv"), np.zeros(512))
    with pytest.raises(ValueError, match="already"):
        other.with_inverse(0.2)
    for bad in (0, -1, float("nan"), True, "0.1"):
        with pytest.raises(ValueError, match="inverse_floor"):
            ObsNormalizer(inverse_floor=bad)


def test_added_channels_start_at_zero_weight_and_compute_the_model_whatever_they_hold():
    scans, goal, vel = _obs()
    pol, val = PolicyNet(seed=1), ValueNet(seed=2)
    with torch.no_grad():
        pol.head.weight.mul_(50.0)
    norm = ObsNormalizer()
    norm.update(scans, goal, vel)
    pi, vi, ni = add_inverse_channels(pol), add_inverse_channels(val), norm.with_inverse(0.1, scans)
    assert pi.conv1.weight.shape == (32, 6, 5) and pi.inverse and pi.architecture()["inverse_channels"]
    assert torch.equal(pi.conv1.weight[:, 3:], torch.zeros(32, 3, 5))
    np.testing.assert_array_equal(reference_actions(pi, ni, scans, goal, vel), reference_actions(pol, norm, scans, goal, vel))
    x = [torch.from_numpy(a) for a in ni.normalize(scans, goal, vel)]
    torch.testing.assert_close(vi(*x), val(*[torch.from_numpy(a) for a in norm.normalize(scans, goal, vel)]),
                               rtol=0, atol=1e-5)
    pi(*x).sum().backward()
    assert pi.conv1.weight.grad[:, 3:].abs().sum() > 0  # training can use them
    with pytest.raises(ValueError, match="already"):
        add_inverse_channels(pi)
    # more frames: both blocks get their older frames in front, with zero weights
    wide = widen_frames(pi, 4)
    assert wide.conv1.weight.shape == (32, 8, 5) and wide.inverse
    assert torch.equal(wide.conv1.weight[:, 1:4], pi.conv1.weight[:, :3])
    assert torch.equal(wide.conv1.weight[:, 5:], pi.conv1.weight[:, 3:])
    assert not wide.conv1.weight[:, [0, 4]].any()


@pytest.fixture(scope="module")
def inverse_model(tmp_path_factory):
    scans, goal, vel = _obs(64, seed=3)
    pol, val = add_inverse_channels(PolicyNet(seed=4)), add_inverse_channels(ValueNet(seed=5))
    with torch.no_grad():  # weights on the inverse channels, a mean away from the initial one
        pol.conv1.weight[:, 3:].normal_(0, 0.2, generator=torch.Generator().manual_seed(6))
        pol.head.weight.mul_(30.0)
    norm = ObsNormalizer(inverse_floor=0.1)
    norm.update(scans, goal, vel)
    d = tmp_path_factory.mktemp("inverse") / "model"
    save_model(d, pol, val, norm, {"note": "test"})
    return d, pol, norm


@pytest.mark.parametrize("backend", ["torch", "torchscript", "onnx"])
def test_every_backend_computes_the_inverse_channels(inverse_model, backend):
    d, pol, norm = inverse_model
    scans, goal, vel = _obs(16, seed=7)
    scans[0, :, :40] = 0.0   # returns at the floor and below it
    scans[1] = 1e4           # far beyond every range
    ref = reference_actions(pol, norm, scans, goal, vel)
    got = LearnedPolicy(d, backend=backend).act(scans, goal, vel)
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-6)
    without = reference_actions(pol, norm, scans, goal, vel)  # the inverse channels matter
    with torch.no_grad():
        pol2 = PolicyNet(_skip_init=True, inverse=True)
        pol2.load_state_dict(pol.state_dict())
        pol2.conv1.weight[:, 3:] = 0
    assert np.abs(reference_actions(pol2, norm, scans, goal, vel) - without).max() > 1e-3


def test_model_file_round_trip_and_refusals(inverse_model, tmp_path):
    d, pol, norm = inverse_model
    m = load_model(d)
    assert m.policy.inverse and m.value.inverse and m.normalizer.inverse_floor == 0.1
    for k, v in pol.state_dict().items():
        assert torch.equal(m.policy.state_dict()[k], v), k
    np.testing.assert_array_equal(m.normalizer.mean("scan_inv"), norm.mean("scan_inv"))
    with pytest.raises(ValueError, match="does not take inverse-range channels but the normaliser gives"):
        save_model(tmp_path / "x", PolicyNet(seed=0), None, norm, {})
    with pytest.raises(ValueError, match="takes inverse-range channels but the normaliser does not"):
        save_model(tmp_path / "x", pol, None, ObsNormalizer(), {})
    info = json.loads((d / "model.json").read_text())
    info["normalizer"].pop("inverse_floor")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "model.safetensors").write_bytes((d / "model.safetensors").read_bytes())
    (bad / "model.json").write_text(json.dumps(info))
    with pytest.raises(ModelFormatError, match="inverse_channels is True but normalizer.inverse_floor is None"):
        load_model(bad)
