"""PPO update of Algorithm 1: KL, log-probabilities, the beta rule, the full-batch objective,
the early stop, the value epochs, fast mode, bf16. Real networks, small batches."""
import copy
import math

import numpy as np
import pytest
import torch

from drl_maca.rl.config import ConfigError, PPOConfig
from drl_maca.rl.network import PolicyNet, ValueNet, entropy, log_prob
from drl_maca.rl.ppo import (Batch, PPOLearner, gaussian_entropy, gaussian_kl,
                             gaussian_log_prob, preactivation_penalty, update_beta)

BEAMS = 64  # a smaller laser keeps these tests fast; the networks take any beam count >= 9


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(2)


def make_batch(m=96, seed=0, beams=BEAMS):
    g = torch.Generator().manual_seed(seed)
    goal = torch.randn(m, 2, generator=g)
    actions = torch.rand(m, 2, generator=g) * torch.tensor([1.0, 2.0]) - torch.tensor([0.0, 1.0])
    # advantage that rewards turning towards the goal angle: learnable from the inputs
    adv = goal[:, 1] * actions[:, 1] + 0.1 * torch.randn(m, generator=g)
    return Batch(scans=torch.randn(m, 3, beams, generator=g), goal=goal,
                 vel=torch.randn(m, 2, generator=g), actions=actions, advantages=adv,
                 returns=torch.randn(m, generator=g) * 3 + 2, values=torch.zeros(m))


def nets(seed=0, beams=BEAMS):
    return PolicyNet(beams, 3, seed=seed), ValueNet(beams, 3, seed=seed + 1)


# ---------------------------------------------------------------------------- distributions
def test_gaussian_kl_matches_torch_and_hand_value():
    g = torch.Generator().manual_seed(1)
    m0, m1 = torch.randn(10, 2, generator=g), torch.randn(10, 2, generator=g)
    s0, s1 = torch.randn(2, generator=g) * 0.3, torch.randn(2, generator=g) * 0.3
    ours = gaussian_kl(m0, s0, m1, s1)
    ref = torch.distributions.kl_divergence(
        torch.distributions.Normal(m0, s0.exp().expand_as(m0)),
        torch.distributions.Normal(m1, s1.exp().expand_as(m1))).sum(-1)
    torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-6)
    # hand value, one dimension each: N(0, 1) vs N(1, 2): log 2 + (1 + 1) / 8 - 1/2
    kl = gaussian_kl(torch.zeros(1, 2), torch.tensor([0.0, 0.0]),
                     torch.tensor([[1.0, 0.0]]), torch.tensor([math.log(2.0), 0.0]))
    assert float(kl) == pytest.approx(math.log(2.0) + 2.0 / 8.0 - 0.5, rel=1e-6)
    assert float(gaussian_kl(m0, s0, m0, s0).abs().max()) == 0.0


def test_log_prob_and_entropy_match_the_network_distribution():
    pol, _ = nets()
    b = make_batch(32)
    with torch.no_grad():
        pol.log_std.copy_(torch.tensor([-0.3, -1.1]))
        dist = pol.distribution(b.scans, b.goal, b.vel)
        mean = pol(b.scans, b.goal, b.vel)
    torch.testing.assert_close(gaussian_log_prob(b.actions, mean, pol.log_std),
                               log_prob(dist, b.actions), rtol=1e-5, atol=1e-5)
    assert float(gaussian_entropy(pol.log_std.detach())) == pytest.approx(
        float(entropy(dist)[0].detach()), rel=1e-6)


# ---------------------------------------------------------------------------- beta rule
def test_kl_coefficient_rule_table_one():
    cfg = PPOConfig()  # KL_target 1.5e-3, beta_high 2, beta_low 0.5, alpha 1.5
    assert update_beta(1.0, 3.01e-3, cfg) == pytest.approx(1.5)       # > 2 * target
    assert update_beta(1.0, 7.49e-4, cfg) == pytest.approx(1.0 / 1.5)  # < 0.5 * target
    assert update_beta(1.0, 1.5e-3, cfg) == 1.0                       # inside the band
    assert update_beta(1.0, 3.0e-3, cfg) == 1.0                       # boundaries: strict
    assert update_beta(1.0, 7.5e-4, cfg) == 1.0
    assert update_beta(0.4, 1.0, cfg) == pytest.approx(0.6)
    beta = 1.0
    for _ in range(3):
        beta = update_beta(beta, 0.0, cfg)
    assert beta == pytest.approx(1.5 ** -3)


# ---------------------------------------------------------------------------- paper mode
def test_paper_objective_full_batch_equals_chunked_and_formula():
    """Line 12 on the whole batch, any chunking, with the hinge active."""
    b = make_batch(50)
    pol, val = nets()
    cfg = PPOConfig(kl_target=1e-6, xi=50.0, beta_init=1.7)
    outs = []
    for chunk in (7, 1000):
        p = copy.deepcopy(pol)
        learner = PPOLearner(p, copy.deepcopy(val), cfg.replace(chunk_size=chunk))
        with torch.no_grad():
            old_mean = p(b.scans, b.goal, b.vel)
            old_ls = p.log_std.detach().clone()
            old_logp = gaussian_log_prob(b.actions, old_mean, old_ls)
            for q in p.parameters():  # move away from pi_old so that KL and the hinge are > 0
                q.add_(0.05 * torch.randn(q.shape, generator=torch.Generator().manual_seed(3)))
        obj, surr, kl = learner.paper_objective(b, b.advantages, old_mean, old_ls, old_logp)
        obj.backward()
        grads = torch.cat([q.grad.flatten() for q in p.parameters()])
        outs.append((float(obj.detach()), float(surr.detach()), float(kl.detach()), grads))
        # the formula, written out independently
        with torch.no_grad():
            mean = p(b.scans, b.goal, b.vel)
            dist = p.distribution(b.scans, b.goal, b.vel)
            ratio = torch.exp(log_prob(dist, b.actions) - old_logp)
            kl_ref = torch.distributions.kl_divergence(
                torch.distributions.Normal(old_mean, old_ls.exp().expand_as(old_mean)),
                torch.distributions.Normal(mean, p.log_std.exp().expand_as(mean))).sum(-1).mean()
            ref = (ratio * b.advantages).mean() - 1.7 * kl_ref - 50.0 * max(0.0, kl_ref - 2e-6) ** 2
        assert float(kl_ref) > 2e-6  # the hinge is active
        assert float(obj.detach()) == pytest.approx(float(ref), rel=1e-4)
    assert outs[0][0] == pytest.approx(outs[1][0], rel=1e-5)
    assert outs[0][2] == pytest.approx(outs[1][2], rel=1e-5)
    torch.testing.assert_close(outs[0][3], outs[1][3], rtol=1e-4, atol=1e-6)


def test_paper_mode_zero_policy_epochs_gives_zero_kl_and_beta_down():
    """pi_old is evaluated exactly like pi: before any step the ratio is 1 and KL is 0."""
    b = make_batch(40)
    pol, val = nets()
    learner = PPOLearner(pol, val, PPOConfig(epochs_policy=0, epochs_value=0))
    st = learner.update(b, np.random.default_rng(0))
    assert st["kl"] == 0.0 and st["clip_fraction"] == 0.0
    assert st["policy_epochs"] == 0 and st["early_stop"] == 0
    assert learner.beta == pytest.approx(1.0 / 1.5)  # KL < beta_low * KL_target


def test_paper_mode_early_stop_when_kl_exceeds_four_targets():
    b = make_batch(64)
    pol, val = nets()
    cfg = PPOConfig(lr_policy=3e-3, epochs_policy=20, epochs_value=1)  # big steps
    learner = PPOLearner(pol, val, cfg)
    st = learner.update(b, np.random.default_rng(0))
    assert st["early_stop"] == 1.0
    assert 1 <= st["policy_epochs"] < 20
    assert st["policy_steps"] == st["policy_epochs"]  # one full-batch step per epoch
    assert st["kl"] > 4 * cfg.kl_target          # the KL that triggered the stop (no step after)
    assert learner.beta == pytest.approx(1.5)     # and the rule raised beta


def test_paper_mode_small_steps_run_all_epochs_and_improve_surrogate():
    b = make_batch(64)
    pol, val = nets()
    cfg = PPOConfig(lr_policy=1e-5, epochs_policy=20, epochs_value=1)
    learner = PPOLearner(pol, val, cfg)
    st = learner.update(b, np.random.default_rng(0))
    assert st["early_stop"] == 0.0 and st["policy_epochs"] == 20
    assert st["surrogate"] > 0.0          # mean ratio * normalised A went up from exactly 0
    assert 0.0 < st["kl"] < 4 * cfg.kl_target


def test_value_epochs_reduce_the_squared_error():
    b = make_batch(80)
    pol, val = nets()
    with torch.no_grad():
        before = float(((val(b.scans, b.goal, b.vel) - b.returns) ** 2).mean())
    learner = PPOLearner(pol, val, PPOConfig(epochs_policy=0, epochs_value=10, lr_value=1e-3))
    learner.update(b, np.random.default_rng(0))
    with torch.no_grad():
        after = float(((val(b.scans, b.goal, b.vel) - b.returns) ** 2).mean())
    assert after < 0.7 * before


@pytest.mark.parametrize("mode", ["paper", "fast"])
def test_value_only_update_leaves_policy_optimiser_and_beta_alone(mode):
    """update_policy=False (PPOConfig.value_warmup): the policy's weights, its Adam state and
    beta are untouched, KL is exactly 0, and the value network still fits the returns."""
    b = make_batch(80)
    pol, val = nets()
    cfg = PPOConfig(mode=mode, minibatch_size=16 if mode == "fast" else 0, epochs_policy=4,
                    epochs_value=10, lr_policy=1e-3, lr_value=1e-3)
    learner = PPOLearner(pol, val, cfg)
    before = copy.deepcopy(pol.state_dict())
    with torch.no_grad():
        err0 = float(((val(b.scans, b.goal, b.vel) - b.returns) ** 2).mean())
    st = learner.update(b, np.random.default_rng(0), update_policy=False)
    for k, t in pol.state_dict().items():
        assert torch.equal(t, before[k]), k
    assert learner.opt_policy.state_dict()["state"] == {}   # no Adam step taken
    assert learner.beta == 1.0 and st["kl"] == 0.0 and st["policy_epochs"] == 0
    assert math.isnan(st["policy_loss"]) and st["value_epochs"] == 10
    with torch.no_grad():
        err1 = float(((val(b.scans, b.goal, b.vel) - b.returns) ** 2).mean())
    assert err1 < 0.7 * err0
    # and the next full update moves the policy again
    learner.update(b, np.random.default_rng(1))
    assert any(not torch.equal(t, before[k]) for k, t in pol.state_dict().items())


# ---------------------------------------------------------------------------- fast mode
def test_fast_mode_clip_objective_learns_and_stops_on_kl():
    b = make_batch(128)
    pol, val = nets()
    cfg = PPOConfig(mode="fast", minibatch_size=32, epochs_policy=4, epochs_value=2,
                    lr_policy=1e-3, max_grad_norm=0.5, fast_kl_stop=10.0)
    learner = PPOLearner(pol, val, cfg)
    st = learner.update(b, np.random.default_rng(0))
    assert st["policy_epochs"] == 4 and st["policy_steps"] == 16 and st["early_stop"] == 0
    assert st["kl"] > 0 and st["beta"] == 1.0  # fast mode leaves beta alone
    # the mean of w moved towards the goal angle (the advantage rewards w * angle)
    with torch.no_grad():
        w = pol(b.scans, b.goal, b.vel)[:, 1]
    assert float(np.corrcoef(w.numpy(), b.goal[:, 1].numpy())[0, 1]) > 0.2
    # a tiny KL bound stops within the first epoch (4 minibatches of 32): the first minibatch
    # sees pi == pi_old (KL ~ 0) and steps, the next one is past the bound and does not
    pol2, val2 = nets()
    st2 = PPOLearner(pol2, val2, cfg.replace(fast_kl_stop=1e-9)).update(b, np.random.default_rng(0))
    assert st2["policy_epochs"] == 0.25 and st2["policy_steps"] == 1 and st2["early_stop"] == 1


def test_preact_penalty_pulls_a_saturated_sigmoid_back():
    """preact_penalty: with zero advantages the surrogate has no gradient, so only the penalty
    moves the head; a v pre-activation of +8 (sigmoid slope 3e-4) comes down, and the mean
    of v is still the sigmoid of it. Off (0): the head does not move."""
    b = make_batch(128)
    b = Batch(scans=b.scans, goal=b.goal, vel=b.vel, actions=b.actions,
              advantages=torch.zeros(128), returns=b.returns, values=b.values)
    moved = {}
    for c in (0.0, 3e-3):
        pol, val = nets()
        with torch.no_grad():
            pol.head.bias.copy_(torch.tensor([8.0, 0.0]))
        cfg = PPOConfig(mode="fast", minibatch_size=32, epochs_policy=4, epochs_value=1,
                        lr_policy=1e-3, fast_kl_stop=10.0, normalize_advantages=False,
                        preact_penalty=c)
        PPOLearner(pol, val, cfg).update(b, np.random.default_rng(0))
        with torch.no_grad():
            mean, pre = pol.mean_and_preactivation(b.scans, b.goal, b.vel)
        torch.testing.assert_close(mean[:, 0], torch.sigmoid(pre[:, 0]))
        moved[c] = float(pre[:, 0].mean()) - 8.0
    assert abs(moved[0.0]) < 0.05 and moved[3e-3] < -0.01
    with pytest.raises(ConfigError):
        PPOConfig(preact_penalty=-1.0)


def test_anchor_kl_holds_the_policy_near_its_anchor():
    """anchor_kl: the same learnable batch, the same seeds; the KL from the anchor (the starting
    policy) after the update is reported, equals the KL computed from the nets, and is smaller
    the larger the weight. A weight of 0 ignores the anchor (no anchor_kl reported)."""
    b = make_batch(128)
    kls = {}
    for w in (0.0, 3.0, 30.0):
        pol, val = nets()
        anchor = copy.deepcopy(pol)
        cfg = PPOConfig(mode="fast", minibatch_size=32, epochs_policy=4, epochs_value=1,
                        lr_policy=3e-3, fast_kl_stop=10.0, anchor_kl=w)
        st = PPOLearner(pol, val, cfg, anchor=anchor).update(b, np.random.default_rng(0))
        with torch.no_grad():
            kl = float(gaussian_kl(anchor(b.scans, b.goal, b.vel), anchor.log_std, pol(b.scans, b.goal, b.vel),
                                   pol.log_std).mean())
        if w == 0:
            assert "anchor_kl" not in st
        else:
            assert st["anchor_kl"] == pytest.approx(kl, rel=1e-5, abs=1e-9)
        kls[w] = kl
    assert kls[0.0] > 0.0
    assert kls[30.0] < kls[3.0] < kls[0.0]
    # an anchor is needed, and only fast mode has the term
    with pytest.raises(ValueError, match="anchor"):
        PPOLearner(*nets(), PPOConfig(mode="fast", anchor_kl=1.0))
    with pytest.raises(ConfigError, match="anchor_kl"):
        PPOConfig(mode="paper", anchor_kl=1.0).validate()
    with pytest.raises(ConfigError, match="anchor_kl"):
        PPOConfig(mode="fast", anchor_kl=-0.1).validate()


def shield_labelled_batch(offset):
    """128 samples without advantage signal, every 4th labelled: target = the initial policy's
    mean + offset (dv, dw); the others labelled with the mean itself."""
    b = make_batch(128)
    b.advantages = torch.zeros(128)
    pol0, _ = nets()
    with torch.no_grad():
        mean0 = pol0(b.scans, b.goal, b.vel)
    mask = torch.zeros(128)
    mask[::4] = 1.0
    b.shield_target = mean0 + torch.tensor(offset) * mask[:, None]
    b.shield_mask = mask
    return b, mask


def test_shield_imitation_pulls_the_masked_means_to_their_targets():
    """shield_imitation: with no advantage signal, the term moves the action mean of the masked
    samples towards their targets (in units of the bounds) and leaves the loss of the others
    alone; the weight 0 ignores the labels; a batch without labels is refused."""
    b, mask = shield_labelled_batch([-0.3, 0.5])  # slower, more to the left
    errs = {}
    for w in (0.0, 5.0):
        pol, val = nets()
        cfg = PPOConfig(mode="fast", minibatch_size=32, epochs_policy=4, epochs_value=1,
                        lr_policy=3e-3, fast_kl_stop=10.0, shield_imitation=w)
        st = PPOLearner(pol, val, cfg).update(b, np.random.default_rng(0))
        with torch.no_grad():
            m = pol(b.scans, b.goal, b.vel)
        errs[w] = float((((m - b.shield_target) / torch.tensor([pol.v_max, pol.w_max])) ** 2).sum(1)[mask > 0].mean())
        if w:
            assert st["shield_labelled"] == pytest.approx(0.25)
            assert st["shield_imitation"] > 0
        else:
            assert "shield_labelled" not in st
    assert errs[5.0] < 0.5 * errs[0.0]
    plain = make_batch(64)
    with pytest.raises(ValueError, match="shield_labels=True"):
        PPOLearner(*nets(), PPOConfig(mode="fast", shield_imitation=1.0)).update(plain, np.random.default_rng(0))


def test_shield_imitation_turn_weighs_the_angular_component():
    """shield_imitation_turn 0: labels that differ from the mean only in the angular velocity
    add nothing (the update equals the one without the term, bit for bit); with 1 they pull."""
    b, _ = shield_labelled_batch([0.0, 0.5])  # a turn, no slowing
    params, stats = {}, {}
    for key, w, turn in (("off", 0.0, 1.0), ("turn0", 5.0, 0.0), ("turn1", 5.0, 1.0)):
        pol, val = nets()
        cfg = PPOConfig(mode="fast", minibatch_size=32, epochs_policy=2, epochs_value=1,
                        lr_policy=3e-3, fast_kl_stop=10.0, shield_imitation=w,
                        shield_imitation_turn=turn)
        stats[key] = PPOLearner(pol, val, cfg).update(b, np.random.default_rng(0))
        params[key] = [p.detach().clone() for p in pol.parameters()]
    assert stats["turn0"]["shield_imitation"] == 0.0 < stats["turn1"]["shield_imitation"]
    assert all(torch.equal(p, q) for p, q in zip(params["off"], params["turn0"]))
    assert not all(torch.equal(p, q) for p, q in zip(params["off"], params["turn1"]))
    with pytest.raises(ConfigError, match="shield_imitation_turn"):
        PPOConfig(mode="fast", shield_imitation_turn=-1.0).validate()


def test_preactivation_penalty_hand_computed():
    """relu(|x| - m)^2 summed over the two heads, averaged over rows; m = 0 is x^2."""
    pre = torch.tensor([[4.0, -1.0], [2.0, -3.5]])
    # m = 0: (16 + 1 + 4 + 12.25) / 2
    assert float(preactivation_penalty(pre)) == pytest.approx(33.25 / 2)
    # m = 3: row 1 -> (4-3)^2 + 0 = 1, row 2 -> 0 + 0.5^2 = 0.25
    assert float(preactivation_penalty(pre, 3.0)) == pytest.approx(1.25 / 2)
    assert float(preactivation_penalty(pre, 10.0)) == 0.0


def test_preact_margin_leaves_a_cruise_preactivation_alone():
    """With zero advantages only the penalty moves the head: a v pre-activation of +2 (v =
    0.88 v_max) is pulled down by the plain quadratic, hardly with a margin of 3, while +8
    (saturated) is pulled down by both."""
    b = make_batch(128)
    b = Batch(scans=b.scans, goal=b.goal, vel=b.vel, actions=b.actions,
              advantages=torch.zeros(128), returns=b.returns, values=b.values)
    moved = {}
    for start in (2.0, 8.0):
        for margin in (0.0, 3.0):
            pol, val = nets()
            with torch.no_grad():
                pol.head.bias.copy_(torch.tensor([start, 0.0]))
            cfg = PPOConfig(mode="fast", minibatch_size=32, epochs_policy=4, epochs_value=1,
                            lr_policy=1e-3, fast_kl_stop=10.0, normalize_advantages=False,
                            preact_penalty=3e-3, preact_margin=margin)
            PPOLearner(pol, val, cfg).update(b, np.random.default_rng(0))
            with torch.no_grad():
                _, pre = pol.mean_and_preactivation(b.scans, b.goal, b.vel)
            moved[start, margin] = float(pre[:, 0].mean()) - start
    # (rows spread around the bias: the few beyond 3 still feel a little of the penalty)
    assert moved[2.0, 0.0] < -0.5 and abs(moved[2.0, 3.0]) < 0.02
    assert moved[8.0, 0.0] < -0.01 and moved[8.0, 3.0] < -0.005
    with pytest.raises(ConfigError):
        PPOConfig(preact_margin=-1.0)


def test_same_seed_same_update():
    b = make_batch(64)
    res = []
    for _ in range(2):
        pol, val = nets(seed=5)
        learner = PPOLearner(pol, val, PPOConfig(mode="fast", minibatch_size=16, epochs_policy=2,
                                                 epochs_value=2))
        st = learner.update(b, np.random.default_rng(9))
        res.append((st, torch.cat([p.detach().flatten() for p in pol.parameters()]),
                    torch.cat([p.detach().flatten() for p in val.parameters()])))
    assert res[0][0] == res[1][0]
    assert torch.equal(res[0][1], res[1][1]) and torch.equal(res[0][2], res[1][2])


def test_bf16_gradient_close_to_fp32():
    b = make_batch(64)
    pol, _ = nets()
    grads = []
    for bf16 in (False, True):
        pol.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            mean = pol(b.scans, b.goal, b.vel)
        logp = gaussian_log_prob(b.actions, mean.float(), pol.log_std)
        (-(logp * b.advantages).mean()).backward()
        grads.append(torch.cat([p.grad.flatten() for p in pol.parameters()]))
    cos = torch.nn.functional.cosine_similarity(grads[0], grads[1], dim=0)
    assert float(cos) > 0.999


def test_bf16_update_runs_and_keeps_fp32_weights():
    b = make_batch(64)
    pol, val = nets()
    st = PPOLearner(pol, val, PPOConfig(bf16=True, epochs_policy=3, epochs_value=2)).update(
        b, np.random.default_rng(0))
    assert all(p.dtype == torch.float32 for p in pol.parameters())
    assert math.isfinite(st["policy_loss"]) and math.isfinite(st["value_loss"])


def test_learner_state_roundtrip_keeps_configured_lr():
    pol, val = nets()
    learner = PPOLearner(pol, val, PPOConfig(), stage=1)
    learner.update(make_batch(32), np.random.default_rng(0))
    learner.beta = 2.25
    state = learner.state_dict()
    other = PPOLearner(copy.deepcopy(pol), copy.deepcopy(val), PPOConfig(), stage=2)
    other.load_state_dict(state)
    assert other.beta == 2.25
    assert other.opt_policy.param_groups[0]["lr"] == 2e-5  # stage 2's lr_theta wins
    assert (other.opt_policy.state_dict()["state"].keys()
            == learner.opt_policy.state_dict()["state"].keys())


def test_update_rejects_tiny_batch():
    pol, val = nets()
    with pytest.raises(ValueError, match="at least 2 samples"):
        PPOLearner(pol, val, PPOConfig()).update(make_batch(1), np.random.default_rng(0))
