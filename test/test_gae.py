"""GAE over (T, N) multi-robot rollouts: hand-computed numbers, masking, bootstrapping.

Modelled on Stable-Baselines3's test_gae: a short episode computed by hand for each way an
episode can end, and the infinite-horizon check (constant reward 1 and only time-outs: with
time-outs bootstrapped, the fitted value converges to 1 / (1 - gamma)).
"""
import numpy as np
import pytest

from drl_maca.rl.gae import compute_gae, explained_variance

GAMMA, LAM = 0.9, 0.8


def col(x):
    """A single-robot (T, 1) column."""
    return np.asarray(x, dtype=np.float64).reshape(-1, 1)


def one_robot(term=(0, 0, 0), trunc=(0, 0, 0), boot=(0.0, 0.0, 0.0), last=0.0):
    return compute_gae(
        rewards=col([1.0, 2.0, 3.0]),
        values=col([0.5, 1.0, 1.5]),
        valid=col([1, 1, 1]).astype(bool),
        terminated=col(term).astype(bool),
        truncated=col(trunc).astype(bool),
        bootstrap_values=col(boot),
        last_values=np.array([last]),
        gamma=GAMMA, lam=LAM,
    )


def test_terminated_episode_hand_numbers():
    res = one_robot(term=(0, 0, 1), last=123.0)  # last value must be ignored
    # delta2 = 3 - 1.5 = 1.5;          A2 = 1.5
    # delta1 = 2 + .9*1.5 - 1 = 2.35;  A1 = 2.35 + .72*1.5 = 3.43
    # delta0 = 1 + .9*1 - .5 = 1.4;    A0 = 1.4 + .72*3.43 = 3.8696
    np.testing.assert_allclose(res.advantages[:, 0], [3.8696, 3.43, 1.5], rtol=1e-12)
    # G2 = 3, G1 = 2 + .9*3 = 4.7, G0 = 1 + .9*4.7 = 5.23
    np.testing.assert_allclose(res.returns[:, 0], [5.23, 4.7, 3.0], rtol=1e-12)
    np.testing.assert_allclose(res.lambda_returns[:, 0], [4.3696, 4.43, 3.0], rtol=1e-12)


def test_truncated_episode_bootstraps_final_obs_value():
    res = one_robot(trunc=(0, 0, 1), boot=(7.0, 7.0, 2.0), last=123.0)
    # delta2 = 3 + .9*2 - 1.5 = 3.3;  A2 = 3.3
    # A1 = 2.35 + .72*3.3 = 4.726;    A0 = 1.4 + .72*4.726 = 4.80272
    np.testing.assert_allclose(res.advantages[:, 0], [4.80272, 4.726, 3.3], rtol=1e-12)
    # G2 = 3 + .9*2 = 4.8, G1 = 2 + .9*4.8 = 6.32, G0 = 1 + .9*6.32 = 6.688
    np.testing.assert_allclose(res.returns[:, 0], [6.688, 6.32, 4.8], rtol=1e-12)


def test_batch_end_bootstraps_last_value():
    res = one_robot(boot=(9.0, 9.0, 9.0), last=2.0)  # bootstrap_values unused: no truncation
    np.testing.assert_allclose(res.advantages[:, 0], [4.80272, 4.726, 3.3], rtol=1e-12)
    np.testing.assert_allclose(res.returns[:, 0], [6.688, 6.32, 4.8], rtol=1e-12)


def test_termination_mid_batch_does_not_leak_into_next_episode():
    # Robot 0: terminates at t=0, waits (invalid) at t=1, new episode at t=2..3 cut by the end.
    # Robot 1: a 4-step episode truncated at t=3.
    rewards = np.array([[5.0, 1.0], [0.0, 1.0], [1.0, 1.0], [2.0, 1.0]])
    values = np.array([[1.0, 0.0], [99.0, 0.0], [0.5, 0.0], [0.25, 0.0]])
    valid = np.array([[1, 1], [0, 1], [1, 1], [1, 1]], dtype=bool)
    term = np.array([[1, 0], [0, 0], [0, 0], [0, 0]], dtype=bool)
    trunc = np.array([[0, 0], [0, 0], [0, 0], [0, 1]], dtype=bool)
    boot = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 10.0]])
    res = compute_gae(rewards, values, valid, term, trunc, boot, np.array([4.0, -50.0]),
                      gamma=GAMMA, lam=LAM)
    a = res.advantages
    assert a[0, 0] == pytest.approx(4.0)      # 5 - 1, nothing after a termination
    assert a[1, 0] == 0.0 and res.returns[1, 0] == 0.0  # invalid sample
    # t=3: delta = 2 + .9*4 - .25 = 5.35; t=2: delta = 1 + .9*.25 - .5 = .725, A = .725 + .72*5.35
    assert a[3, 0] == pytest.approx(5.35)
    assert a[2, 0] == pytest.approx(0.725 + 0.72 * 5.35)
    # Robot 1 with V = 0: A_t = sum (gl)^l r + (gl)^(3-t) * .9*10 at the truncation.
    d = [1.0, 1.0, 1.0, 1.0 + 9.0]
    expect = [sum((GAMMA * LAM) ** (k - t) * d[k] for k in range(t, 4)) for t in range(4)]
    np.testing.assert_allclose(a[:, 1], expect, rtol=1e-12)
    # returns of robot 1: G3 = 1 + .9*10 = 10, G_t = 1 + .9 G_{t+1}
    g = [0, 0, 0, 10.0]
    for t in (2, 1, 0):
        g[t] = 1 + GAMMA * g[t + 1]
    np.testing.assert_allclose(res.returns[:, 1], g, rtol=1e-12)


def test_invalid_cells_are_ignored():
    rng = np.random.default_rng(0)
    T, N = 12, 5
    valid = np.ones((T, N), dtype=bool)
    valid[5:8, 2] = False
    term = np.zeros((T, N), dtype=bool)
    term[4, 2] = True   # robot 2 ends at t=4, waits t=5..7, restarts at t=8
    trunc = np.zeros((T, N), dtype=bool)
    trunc[6, 0] = True
    args = [rng.normal(size=(T, N)), rng.normal(size=(T, N)), valid, term, trunc,
            rng.normal(size=(T, N)), rng.normal(size=N)]
    ref = compute_gae(*args, gamma=GAMMA, lam=LAM)
    junk = [a.copy() for a in args]
    junk[0][~valid] = 1e6   # rewards of invalid cells
    junk[1][~valid] = -1e6  # values of invalid cells
    junk[5][~trunc] = 1e6   # bootstrap values where not truncated
    res = compute_gae(*junk, gamma=GAMMA, lam=LAM)
    np.testing.assert_array_equal(res.advantages, ref.advantages)
    np.testing.assert_array_equal(res.returns, ref.returns)
    assert np.all(ref.advantages[~valid] == 0) and np.all(ref.returns[~valid] == 0)


def brute_force(rewards, values, valid, term, trunc, boot, last, gamma, lam):
    """Per-trajectory, forward-summed GAE straight from Algorithm 1 line 6."""
    T, N = rewards.shape
    adv = np.zeros((T, N))
    ret = np.zeros((T, N))
    for i in range(N):
        t = 0
        while t < T:
            if not valid[t, i]:
                t += 1
                continue
            seg = [t]
            while not (term[seg[-1], i] or trunc[seg[-1], i]) and seg[-1] + 1 < T:
                seg.append(seg[-1] + 1)
            end = seg[-1]
            if term[end, i]:
                v_after = 0.0
            elif trunc[end, i]:
                v_after = boot[end, i]
            else:
                v_after = last[i]
            vs = [values[k, i] for k in seg] + [v_after]
            deltas = [rewards[k, i] + gamma * vs[j + 1] - vs[j] for j, k in enumerate(seg)]
            for j, k in enumerate(seg):
                adv[k, i] = sum((gamma * lam) ** l * deltas[j + l] for l in range(len(seg) - j))
                ret[k, i] = sum(gamma ** l * rewards[seg[j + l], i] for l in range(len(seg) - j)) \
                    + gamma ** (len(seg) - j) * v_after
            t = end + 1
    return adv, ret


def test_matches_brute_force_on_random_multi_robot_rollout():
    rng = np.random.default_rng(3)
    T, N = 40, 7
    valid = np.zeros((T, N), dtype=bool)
    term = np.zeros((T, N), dtype=bool)
    trunc = np.zeros((T, N), dtype=bool)
    for i in range(N):  # episodes of random length separated by random waits
        t = int(rng.integers(0, 3))
        while t < T:
            length = int(rng.integers(1, 9))
            end = min(t + length, T) - 1
            valid[t:end + 1, i] = True
            if end < T - 1 or rng.random() < 0.5:
                if t + length - 1 <= T - 1:
                    (term if rng.random() < 0.5 else trunc)[end, i] = True
            t = end + 1 + int(rng.integers(0, 4))
    rewards = rng.normal(size=(T, N)) * valid
    values = rng.normal(size=(T, N))
    boot = rng.normal(size=(T, N))
    last = rng.normal(size=N)
    res = compute_gae(rewards, values, valid, term, trunc, boot, last, GAMMA, LAM)
    adv, ret = brute_force(rewards, values, valid, term, trunc, boot, last, GAMMA, LAM)
    np.testing.assert_allclose(res.advantages, adv, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.returns, ret, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.lambda_returns, np.where(valid, adv + values, 0), atol=1e-12)


def test_lambda_one_gae_return_equals_discounted_return():
    rng = np.random.default_rng(5)
    T, N = 15, 3
    valid = np.ones((T, N), dtype=bool)
    term = np.zeros((T, N), dtype=bool)
    trunc = np.zeros((T, N), dtype=bool)
    term[6, 0] = True
    trunc[9, 1] = True
    args = (rng.normal(size=(T, N)), rng.normal(size=(T, N)), valid, term, trunc,
            rng.normal(size=(T, N)), rng.normal(size=N))
    res = compute_gae(*args, gamma=0.97, lam=1.0)
    np.testing.assert_allclose(res.lambda_returns, res.returns, atol=1e-12)


def test_rejects_broken_trajectories_and_bad_flags():
    ok = np.ones((3, 1), dtype=bool)
    z = np.zeros((3, 1))
    f = np.zeros((3, 1), dtype=bool)
    gap = ok.copy()
    gap[1, 0] = False
    with pytest.raises(ValueError, match="continued after step 0"):
        compute_gae(z, z, gap, f, f, z, np.zeros(1))
    bad = f.copy()
    bad[1, 0] = True
    with pytest.raises(ValueError, match="not valid"):
        compute_gae(z, z, gap, bad, f, z, np.zeros(1))
    with pytest.raises(ValueError, match="shape"):
        compute_gae(z, np.zeros((3, 2)), ok, f, f, z, np.zeros(1))


@pytest.mark.parametrize("target", ["returns", "lambda_returns"])
def test_infinite_horizon_value_converges_to_one_over_one_minus_gamma(target):
    """Constant reward 1, episodes only end by time-out: V* = 1 / (1 - gamma) = 100.

    A value that is refit (least squares, here a constant) to the bootstrapped targets of each
    new batch converges to 100. Treating the time-outs as terminations instead biases it to the
    finite-horizon average (far below 100): that is the bug this guards against.
    """
    gamma, lam = 0.99, 0.95
    T, N, limit = 64, 8, 25  # episodes of 25 steps, robots out of phase, batch cut at 64

    def batch(v_const, timeouts_as_terminations):
        t = np.arange(T)[:, None] + np.arange(N)[None, :] * 3  # per-robot phase
        ends = (t % limit) == limit - 1
        valid = np.ones((T, N), dtype=bool)
        term = ends if timeouts_as_terminations else np.zeros((T, N), dtype=bool)
        trunc = np.zeros((T, N), dtype=bool) if timeouts_as_terminations else ends
        vals = np.full((T, N), v_const)
        res = compute_gae(np.ones((T, N)), vals, valid, term, trunc, vals, np.full(N, v_const),
                          gamma=gamma, lam=lam)
        return getattr(res, target)

    v = 0.0
    for _ in range(1500):
        v = float(batch(v, False).mean())   # exact least-squares fit of a constant value
    assert v == pytest.approx(1.0 / (1.0 - gamma), rel=1e-3)

    w = 0.0
    for _ in range(1500):
        w = float(batch(w, True).mean())
    assert w < 30.0  # the (wrong) finite-horizon answer: episodes are only 25 steps long


def test_explained_variance():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(y, y) == pytest.approx(1.0)
    assert explained_variance(np.full(4, y.mean()), y) == pytest.approx(0.0)
    assert np.isnan(explained_variance(y, np.ones(4)))
