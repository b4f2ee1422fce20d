"""The paper's networks (Sec. IV-B) and the running observation normaliser (Sec. IV-A)."""
import math

import numpy as np
import pytest
import torch

from drl_maca.rl.network import (PolicyNet, ValueNet, entropy, flatten_size, log_prob,
                                 widen_frames)
from drl_maca.rl.normalizer import ObsNormalizer


def _inputs(b=4, seed=0, scale=1.0, beams=512, frames=3):
    g = torch.Generator().manual_seed(seed)
    return (scale * torch.randn(b, frames, beams, generator=g),
            scale * torch.randn(b, 2, generator=g), scale * torch.randn(b, 2, generator=g))


# ---------------------------------------------------------------------------- architecture
def test_parameter_count_equals_hand_computed_paper_architecture():
    conv1 = 3 * 32 * 5 + 32                       # 512
    conv2 = 32 * 32 * 3 + 32                      # 3104
    l1 = (512 - 5) // 2 + 1                       # 254
    l2 = (l1 - 3) // 2 + 1                        # 126
    flat = 32 * l2                                # 4032
    fc1 = flat * 256 + 256                        # 1032448
    fc2 = (256 + 2 + 2) * 128 + 128               # 33408
    head = 128 * 2 + 2
    log_std = 2
    assert (l1, l2, flat) == (254, 126, 4032)
    assert flatten_size(512) == 4032
    policy, value = PolicyNet(), ValueNet()
    assert sum(p.numel() for p in policy.parameters()) == conv1 + conv2 + fc1 + fc2 + head + log_std
    assert sum(p.numel() for p in policy.parameters()) == 1069732
    assert sum(p.numel() for p in value.parameters()) == conv1 + conv2 + fc1 + fc2 + 128 + 1
    shapes = {k: tuple(v.shape) for k, v in policy.state_dict().items()}
    assert shapes == {
        "log_std": (2,),
        "conv1.weight": (32, 3, 5), "conv1.bias": (32,),
        "conv2.weight": (32, 32, 3), "conv2.bias": (32,),
        "fc1.weight": (256, 4032), "fc1.bias": (256,),
        "fc2.weight": (128, 260), "fc2.bias": (128,),
        "head.weight": (2, 128), "head.bias": (2,),
    }
    assert policy.conv1.stride == (2,) and policy.conv2.stride == (2,)
    assert policy.conv1.padding == (0,) and policy.conv2.padding == (0,)


def test_layer_output_shapes():
    policy = PolicyNet()
    seen = {}
    hooks = [getattr(policy, n).register_forward_hook(
        lambda m, i, o, n=n: seen.__setitem__(n, tuple(o.shape)))
        for n in ("conv1", "conv2", "fc1", "fc2", "head")]
    mean = policy(*_inputs(5))
    for h in hooks:
        h.remove()
    assert seen == {"conv1": (5, 32, 254), "conv2": (5, 32, 126), "fc1": (5, 256),
                    "fc2": (5, 128), "head": (5, 2)}
    assert mean.shape == (5, 2)
    assert ValueNet()(*_inputs(5)).shape == (5,)


def test_other_beam_counts_build_consistent_layers():
    policy = PolicyNet(num_beams=90, frames=2)
    # L1 = (90-5)//2+1 = 43, L2 = (43-3)//2+1 = 21 -> 672
    assert policy.fc1.in_features == 32 * 21 == flatten_size(90)
    assert policy(*_inputs(3, beams=90, frames=2)).shape == (3, 2)
    with pytest.raises(ValueError, match="num_beams"):
        PolicyNet(num_beams=8)
    with pytest.raises(ValueError, match="v_max"):
        PolicyNet(v_max=0.0)
    with pytest.raises(ValueError, match="init_log_std"):
        PolicyNet(init_log_std=[0.0, 0.0, 0.0])


def test_mean_bounds_for_extreme_inputs():
    policy = PolicyNet(seed=0)
    # make the head decisive so that saturation is actually exercised
    with torch.no_grad():
        policy.head.weight.mul_(1000.0)
    for scale in (10.0, -10.0, 1e4, -1e4):
        s, g, v = _inputs(64, seed=1, scale=scale)
        m = policy(s, g, v)
        assert torch.isfinite(m).all()
        assert (m[:, 0] >= 0).all() and (m[:, 0] <= 1).all()
        assert (m[:, 1] >= -1).all() and (m[:, 1] <= 1).all()
    # normalised inputs live in [-clip, clip]: with the initial head the bounds are strict
    fresh = PolicyNet(seed=0)
    for scale in (10.0, -10.0):
        m = fresh(*_inputs(64, seed=2, scale=scale))
        assert (m[:, 0] > 0).all() and (m[:, 0] < 1).all()
        assert (m[:, 1] > -1).all() and (m[:, 1] < 1).all()
    # the bounds scale with v_max / w_max
    small = PolicyNet(v_max=0.5, w_max=0.25, seed=0)
    with torch.no_grad():
        small.head.weight.mul_(1000.0)
    m = small(*_inputs(64, seed=3, scale=10.0))
    assert m[:, 0].max() <= 0.5 and m[:, 0].min() >= 0 and m[:, 1].abs().max() <= 0.25
    assert m[:, 0].max() > 0.4 and m[:, 1].abs().max() > 0.2  # saturated towards the bounds


def test_v_gain_scales_the_v_mean_only_and_is_validated():
    """mean v = sigmoid(x) * v_gain * v_max with the same weights (w unchanged); the gain is
    part of the architecture (model.json) and kept by widen_frames."""
    from drl_maca.rl.network import check_v_gain, widen_frames

    base = PolicyNet(v_max=0.8, seed=0)
    fast = PolicyNet(v_max=0.8, seed=0, v_gain=1.05)
    x = _inputs(16, seed=5, scale=3.0)
    with torch.no_grad():
        (mb, pb), (mf, pf) = base.mean_and_preactivation(*x), fast.mean_and_preactivation(*x)
    assert torch.equal(pb, pf) and torch.equal(mb[:, 1], mf[:, 1])
    torch.testing.assert_close(mf[:, 0], torch.sigmoid(pf[:, 0]) * 0.84, rtol=1e-6, atol=0)
    torch.testing.assert_close(mf[:, 0], 1.05 * mb[:, 0], rtol=1e-6, atol=0)
    assert base.architecture()["v_gain"] == 1.0 and fast.architecture()["v_gain"] == 1.05
    assert widen_frames(fast, 4).v_gain == 1.05
    with torch.no_grad():  # saturated: the mean passes v_max (the executor clips it)
        fast.head.bias[0] = 20.0
    assert fast(*x)[:, 0].min() > 0.8
    for bad in (0.4, 2.5, float("nan"), float("inf"), True, "1.05", None):
        with pytest.raises(ValueError, match="v_gain must be a number in"):
            PolicyNet(v_gain=bad, _skip_init=True)
        with pytest.raises(ValueError, match="v_gain"):
            check_v_gain(bad)
    assert check_v_gain(1) == 1.0 and isinstance(check_v_gain(1), float)


def test_initial_mean_is_half_speed_straight_and_seeded_init_is_reproducible():
    a, b, c = PolicyNet(seed=7), PolicyNet(seed=7), PolicyNet(seed=8)
    for (k, x), y in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(x, y), k
    assert not torch.equal(a.fc1.weight, c.fc1.weight)
    m = a(*_inputs(32, seed=4, scale=3.0))
    # head gain 0.01 -> mean ~ (sigmoid(0), tanh(0)) = (0.5, 0) for every input
    assert torch.allclose(m[:, 0], torch.full((32,), 0.5), atol=0.05)
    assert m[:, 1].abs().max() < 0.1


def test_log_std_is_state_independent_parameter():
    policy = PolicyNet(seed=0)
    assert isinstance(policy.log_std, torch.nn.Parameter) and policy.log_std.requires_grad
    assert torch.allclose(policy.log_std, torch.full((2,), math.log(0.5)))
    d1 = policy.distribution(*_inputs(3, seed=1))
    d2 = policy.distribution(*_inputs(3, seed=2, scale=100.0))
    assert torch.allclose(d1.stddev, torch.full((3, 2), 0.5))
    assert torch.equal(d1.stddev, d2.stddev)
    # the std's gradient reaches log_std only, and the mean does not depend on log_std
    with torch.no_grad():
        policy.log_std.fill_(-1.0)
    d3 = policy.distribution(*_inputs(3, seed=1))
    assert torch.equal(d3.mean, d1.mean)
    assert torch.allclose(d3.stddev, torch.full((3, 2), math.exp(-1.0)))
    custom = PolicyNet(init_log_std=(-0.5, -1.5))
    assert torch.allclose(custom.log_std, torch.tensor([-0.5, -1.5]))


def test_log_prob_and_entropy_match_hand_computation():
    # Known Gaussian: mean (0.5, 0), std 0.5; action (1.0, -0.5) is +1 / -1 std away.
    dist = torch.distributions.Normal(torch.tensor([[0.5, 0.0]]), torch.tensor([[0.5, 0.5]]))
    per_dim = -0.5 * 1.0 - math.log(0.5) - 0.5 * math.log(2 * math.pi)  # -0.7257913
    assert log_prob(dist, torch.tensor([[1.0, -0.5]])).item() == pytest.approx(2 * per_dim,
                                                                               abs=1e-6)
    assert 2 * per_dim == pytest.approx(-1.4515827, abs=1e-6)
    ent = 0.5 + 0.5 * math.log(2 * math.pi) + math.log(0.5)
    assert entropy(dist).item() == pytest.approx(2 * ent, abs=1e-6)

    # Through the network: zero head weights -> mean = (sigmoid(b0) v_max, tanh(b1) w_max).
    policy = PolicyNet(v_max=1.0, w_max=1.0, init_log_std=(math.log(0.2), math.log(0.3)))
    with torch.no_grad():
        policy.head.weight.zero_()
        policy.head.bias.copy_(torch.tensor([0.3, -0.7]))
    mv, mw = 1 / (1 + math.exp(-0.3)), math.tanh(-0.7)
    d = policy.distribution(*_inputs(2, seed=5))
    acts = torch.tensor([[0.9, 0.1], [0.2, -0.8]])
    lp = log_prob(d, acts)
    for i in range(2):
        hand = sum(-0.5 * ((acts[i, j].item() - m) / s) ** 2 - math.log(s)
                   - 0.5 * math.log(2 * math.pi)
                   for j, (m, s) in enumerate(((mv, 0.2), (mw, 0.3))))
        assert lp[i].item() == pytest.approx(hand, abs=1e-5)
    assert lp.shape == (2,) and entropy(d).shape == (2,)
    assert entropy(d)[0].item() == pytest.approx(
        1.0 + math.log(2 * math.pi) + math.log(0.2) + math.log(0.3), abs=1e-6)


def test_gradients_reach_every_policy_parameter_and_nets_share_nothing():
    policy, value = PolicyNet(seed=0), ValueNet(seed=0)
    d = policy.distribution(*_inputs(8, seed=6))
    (log_prob(d, torch.rand(8, 2)).sum() + entropy(d).sum()).backward()
    for name, p in policy.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    pids = {id(p) for p in policy.parameters()}
    assert not pids & {id(p) for p in value.parameters()}
    value(*_inputs(8, seed=6)).sum().backward()
    for name, p in value.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_widen_frames_keeps_the_outputs_whatever_the_older_frames_hold():
    """widen_frames(net, 7): older frames in front with zero conv1 weights -> the same mean,
    std and value as the 3-frame net on the newest 3 frames; training can still move them."""
    policy, value = PolicyNet(seed=1), ValueNet(seed=2)
    with torch.no_grad():  # a trained-looking policy: mean away from the initial (0.5, 0)
        policy.head.weight.mul_(100.0)
        policy.log_std.fill_(-1.3)
    wide_p, wide_v = widen_frames(policy, 7), widen_frames(value, 7)
    assert (wide_p.frames, wide_v.frames) == (7, 7)
    assert wide_p.conv1.weight.shape == (32, 7, 5)
    assert torch.equal(wide_p.conv1.weight[:, :4], torch.zeros(32, 4, 5))
    assert torch.equal(wide_p.conv1.weight[:, 4:], policy.conv1.weight)
    assert wide_p.architecture()["frames"] == 7 and wide_p.init_log_std == policy.init_log_std
    scans, goal, vel = _inputs(6, seed=3)
    older = 5.0 * torch.randn(6, 4, 512, generator=torch.Generator().manual_seed(4))
    wide_scans = torch.cat((older, scans), dim=1)  # oldest first, newest last
    torch.testing.assert_close(wide_p(wide_scans, goal, vel), policy(scans, goal, vel), rtol=0, atol=1e-6)
    assert torch.equal(wide_p.log_std, policy.log_std)
    torch.testing.assert_close(wide_v(wide_scans, goal, vel), value(scans, goal, vel), rtol=0, atol=1e-5)
    assert wide_p.training == policy.training
    # the copy shares no parameter, and the zero weights get a gradient
    assert not {id(p) for p in wide_p.parameters()} & {id(p) for p in policy.parameters()}
    wide_p(wide_scans, goal, vel).sum().backward()
    assert wide_p.conv1.weight.grad[:, :4].abs().sum() > 0
    assert widen_frames(policy, 3).frames == 3
    with pytest.raises(ValueError, match="fewer"):
        widen_frames(wide_p, 3)
    with pytest.raises(ValueError, match="frames"):
        widen_frames(policy, 0)
    with pytest.raises(TypeError, match="PolicyNet or a ValueNet"):
        widen_frames(torch.nn.Linear(2, 2), 4)


# ---------------------------------------------------------------------------- normaliser
def _obs(rng, b, offset=0.0):
    scans = offset + rng.uniform(0.0, 4.0, (b, 3, 512)) * rng.uniform(0.5, 1.5, 512)
    goal = np.stack([rng.uniform(0, 10, b), rng.normal(0, 1.5, b)], 1) + offset
    vel = np.stack([rng.uniform(0, 1, b), rng.normal(0, 0.5, b)], 1)
    return scans.astype(np.float32), goal.astype(np.float32), vel.astype(np.float32)


def test_running_stats_equal_numpy_over_all_batches():
    rng = np.random.default_rng(0)
    norm = ObsNormalizer()
    batches = [_obs(rng, b, offset=1000.0) for b in (1, 7, 64, 3, 20, 2100)]  # 2100: chunked
    for s, g, v in batches:
        norm.update(s, g, v)
    s_all = np.concatenate([b[0] for b in batches]).astype(np.float64)
    g_all = np.concatenate([b[1] for b in batches]).astype(np.float64)
    v_all = np.concatenate([b[2] for b in batches]).astype(np.float64)
    assert norm.count == 2195
    np.testing.assert_allclose(norm.mean("scan"), s_all.mean(axis=(0, 1)), rtol=1e-12)
    np.testing.assert_allclose(norm.var("scan"), s_all.var(axis=(0, 1)), rtol=1e-9)
    np.testing.assert_allclose(norm.mean("goal"), g_all.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(norm.var("goal"), g_all.var(axis=0), rtol=1e-9)
    np.testing.assert_allclose(norm.mean("vel"), v_all.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(norm.var("vel"), v_all.var(axis=0), rtol=1e-9)
    assert norm.mean("scan").shape == (512,)

    scalar = ObsNormalizer(scan_granularity="scalar")
    for s, g, v in batches:
        scalar.update(s, g, v)
    assert scalar.mean("scan").shape == (1,)
    assert scalar.mean("scan")[0] == pytest.approx(s_all.mean(), rel=1e-12)
    assert scalar.var("scan")[0] == pytest.approx(s_all.var(), rel=1e-9)


def test_normalize_matches_hand_formula_and_clips():
    rng = np.random.default_rng(1)
    norm = ObsNormalizer(clip=3.0)
    s, g, v = _obs(rng, 50)
    norm.update(s, g, v)
    ns, ng, nv = norm.normalize(s, g, v)
    assert ns.dtype == ng.dtype == nv.dtype == np.float32
    std = np.maximum(np.sqrt(norm.var("scan") + 1e-8), 1e-2)
    want = np.clip((s.astype(np.float64) - norm.mean("scan")) / std, -3.0, 3.0)
    np.testing.assert_allclose(ns, want, atol=1e-5)
    gstd = np.sqrt(norm.var("goal") + 1e-8)
    np.testing.assert_allclose(ng, np.clip((g - norm.mean("goal")) / gstd, -3, 3), atol=1e-5)
    # the per-beam statistics standardise the data fed in
    assert np.abs(ns.reshape(-1, 512).mean(axis=0)).max() < 1e-3
    far = norm.normalize(s + 1e6, g, v)[0]
    assert far.max() == 3.0
    # torch path computes the very same float32 numbers
    ts, tg, tv = norm.normalize_torch(torch.from_numpy(s), torch.from_numpy(g),
                                      torch.from_numpy(v))
    assert np.array_equal(ts.numpy(), ns) and np.array_equal(tg.numpy(), ng)
    assert np.array_equal(tv.numpy(), nv)


def test_normalizer_identity_before_updates_frozen_and_min_std():
    rng = np.random.default_rng(2)
    s, g, v = _obs(rng, 4)
    norm = ObsNormalizer()
    ns, ng, nv = norm.normalize(s, g, v)
    np.testing.assert_allclose(ns, np.clip(s, -10, 10), rtol=1e-6)
    np.testing.assert_allclose(ng, g, rtol=1e-6)
    norm.frozen = True
    norm.update(s, g, v)
    assert norm.count == 0
    norm.frozen = False
    const = np.full((10, 3, 512), 4.0, np.float32)  # a beam that never changes: std floor
    norm.update(const, g[:1].repeat(10, 0), v[:1].repeat(10, 0))
    ns = norm.normalize(const - 0.02, g[:1].repeat(10, 0), v[:1].repeat(10, 0))[0]
    np.testing.assert_allclose(ns, -2.0, rtol=1e-5)  # 2 cm / 1 cm floor, not 2 cm / 1e-4


def test_update_skips_non_finite_rows():
    rng = np.random.default_rng(3)
    s, g, v = _obs(rng, 6)
    s[1, 2, 100] = np.nan
    g[3, 0] = np.inf
    norm = ObsNormalizer()
    norm.update(s, g, v)
    keep = [0, 2, 4, 5]
    ref = ObsNormalizer()
    ref.update(s[keep], g[keep], v[keep])
    assert norm.count == 4 and norm.rows_skipped == 2
    np.testing.assert_array_equal(norm.mean("scan"), ref.mean("scan"))
    assert np.isfinite(norm.var("goal")).all()


def test_normalizer_with_frames_keeps_the_statistics_per_frame():
    """with_frames(5): the same per-beam statistics applied to every one of 5 frames; the
    original is untouched."""
    rng = np.random.default_rng(7)
    norm = ObsNormalizer()
    norm.update(*_obs(rng, 40))
    wide = norm.with_frames(5)
    assert (wide.frames, norm.frames) == (5, 3) and wide.count == norm.count == 40
    s, g, v = _obs(rng, 4)
    s5 = np.concatenate((s[:, :2], s), axis=1)  # 5 frames: two older ones, then the 3
    ws, wg, wv = wide.normalize(s5, g, v)
    ns, ng, nv = norm.normalize(s, g, v)
    np.testing.assert_array_equal(ws[:, 2:], ns)
    np.testing.assert_array_equal(ws[:, :2], ns[:, :2])
    np.testing.assert_array_equal(wg, ng)
    np.testing.assert_array_equal(wv, nv)
    wide.update(s5, g, v)
    assert wide.count == 44 and norm.count == 40
    with pytest.raises(ValueError, match=r"scans must have shape \(B, 3, 512\)"):
        norm.normalize(s5, g, v)
    with pytest.raises(ValueError, match="frames"):
        norm.with_frames(0)


def test_normalizer_state_round_trip_and_validation():
    rng = np.random.default_rng(4)
    norm = ObsNormalizer()
    norm.update(*_obs(rng, 30))
    other = ObsNormalizer()
    other.load_state_dict(norm.state_dict())
    s, g, v = _obs(rng, 5)
    for a, b in zip(norm.normalize(s, g, v), other.normalize(s, g, v)):
        assert np.array_equal(a, b)
    assert other.count == 30
    bad = norm.state_dict()
    bad["scan_mean"] = np.zeros(511)
    with pytest.raises(ValueError, match="scan_mean.*shape"):
        other.load_state_dict(bad)
    bad = norm.state_dict()
    bad["goal_var"][0] = -1.0
    with pytest.raises(ValueError, match="negative"):
        other.load_state_dict(bad)
    bad = norm.state_dict()
    del bad["vel_count"]
    with pytest.raises(ValueError, match="missing"):
        other.load_state_dict(bad)
    with pytest.raises(ValueError, match=r"scans must have shape \(B, 3, 512\)"):
        norm.update(np.zeros((2, 512)), np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="scan_granularity"):
        ObsNormalizer(scan_granularity="frame")
