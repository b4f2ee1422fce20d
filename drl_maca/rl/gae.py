"""Generalized advantage estimation over a multi-robot rollout (paper Algorithm 1, line 6).

A rollout is a (T, N) grid: T simulator steps of N robots. A cell (t, i) is a real sample only
where ``valid[t, i]`` (robot i acted at step t); robots that were waiting for their group to be
re-drawn, or are not controlled, contribute nothing (advantage and returns 0, and the
trajectories on both sides of such a gap are never linked).

How each trajectory piece ends decides what is bootstrapped (Pardo et al. 2018, "Time limits in
reinforcement learning"):

* **terminated** (arrival or collision: a true end of the MDP): nothing after it,
  ``delta = r - V(s)``;
* **truncated** (the time limit: the MDP itself would go on): bootstrap with the value of the
  observation *after* the step, ``delta = r + gamma V(s_final) - V(s)``, where ``s_final`` is
  the simulator's ``info["final_obs"]`` (before the auto-reset);
* **cut by the end of the batch** (robot still driving at step T-1): bootstrap with the value of
  the current observation after the last step, ``last_values``.

Recursion, per robot, backwards over its valid steps::

    delta_t = r_t + gamma * (1 - term_t) * V_next - V_t
    A_t     = delta_t + gamma * lam * c_t * A_{t+1}        c_t = not (term_t or trunc_t)
    G_t     = r_t + gamma * (1 - term_t) * (G_{t+1} if c_t else V_next)

with ``V_next`` = ``V_{t+1}`` for a continuing robot, ``bootstrap_values[t]`` after a
truncation, ``last_values`` at t = T-1. ``G`` is the discounted return of the paper's value loss
(line 20), bootstrapped where the trajectory was cut; ``A + V`` is the GAE lambda-return.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class GAEResult:
    """Outputs of :func:`compute_gae`, each (T, N) float64, 0 where the sample is not valid.

    Attributes:
        advantages: GAE(gamma, lambda) advantage estimates A_t.
        lambda_returns: A_t + V_t, the TD(lambda) value target.
        returns: bootstrapped discounted returns G_t (the paper's value target, line 20).
    """

    advantages: np.ndarray
    lambda_returns: np.ndarray
    returns: np.ndarray


def compute_gae(rewards, values, valid, terminated, truncated, bootstrap_values, last_values,
                gamma: float = 0.99, lam: float = 0.95) -> GAEResult:
    """GAE and discounted returns for a (T, N) rollout; see the module docstring.

    Args:
        rewards: (T, N) reward of step t (0 where not valid).
        values: (T, N) V(o_t) of the observation robot i acted on at step t.
        valid: (T, N) bool, robot i acted at step t.
        terminated: (T, N) bool, the episode ended at step t (arrival / collision).
        truncated: (T, N) bool, the episode hit its time limit at step t (and did not
            terminate).
        bootstrap_values: (T, N) V(final_obs_t), read where ``truncated``; anything elsewhere.
        last_values: (N,) V(o_T) of the observation after the last step, read for robots valid
            and not done at step T-1; anything elsewhere.
        gamma: discount factor; lam: GAE lambda.

    Raises:
        ValueError: on shape mismatches, flags on invalid samples, or a robot that continued
            (valid, not done) at step t but is not valid at step t+1 (a broken trajectory).
    """
    r = np.asarray(rewards, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    term = np.asarray(terminated, dtype=bool)
    trunc = np.asarray(truncated, dtype=bool)
    vb = np.asarray(bootstrap_values, dtype=np.float64)
    vl = np.asarray(last_values, dtype=np.float64)
    if r.ndim != 2:
        raise ValueError(f"rewards must be (T, N), got shape {r.shape}")
    T, N = r.shape
    for name, a in (("values", v), ("valid", ok), ("terminated", term), ("truncated", trunc),
                    ("bootstrap_values", vb)):
        if a.shape != (T, N):
            raise ValueError(f"{name} must have the rewards' shape {(T, N)}, got {a.shape}")
    if vl.shape != (N,):
        raise ValueError(f"last_values must be (N,) = {(N,)}, got {vl.shape}")
    if not (0.0 <= gamma <= 1.0 and 0.0 <= lam <= 1.0):
        raise ValueError(f"gamma and lam must be in [0, 1], got {gamma}, {lam}")
    if np.any((term | trunc) & ~ok):
        raise ValueError("terminated/truncated set on a sample that is not valid")
    cont = ok & ~term & ~trunc
    if T > 1 and np.any(cont[:-1] & ~ok[1:]):
        t, i = np.argwhere(cont[:-1] & ~ok[1:])[0]
        raise ValueError(
            f"robot {i} continued after step {t} (valid, neither terminated nor truncated) but is "
            f"not valid at step {t + 1}: the rollout is missing samples")

    adv = np.zeros((T, N), dtype=np.float64)
    ret = np.zeros((T, N), dtype=np.float64)
    next_v = vl.copy()            # V of the next observation of a continuing robot
    next_adv = np.zeros(N)
    next_ret = vl.copy()          # bootstrapped return from the next observation on
    gl = gamma * lam
    for t in range(T - 1, -1, -1):
        # Value of what follows step t: V_{t+1} (continuing), V(final_obs) (truncated), 0 (term).
        boot = np.where(trunc[t], vb[t], next_v)
        boot = np.where(term[t], 0.0, boot)
        delta = r[t] + gamma * boot - v[t]
        a = delta + gl * np.where(cont[t], next_adv, 0.0)
        g = r[t] + gamma * np.where(cont[t], next_ret, boot)
        a = np.where(ok[t], a, 0.0)
        g = np.where(ok[t], g, 0.0)
        adv[t] = a
        ret[t] = g
        next_v = v[t]
        next_adv = a
        next_ret = g
    lam_ret = np.where(ok, adv + v, 0.0)
    return GAEResult(advantages=adv, lambda_returns=lam_ret, returns=ret)


def explained_variance(y_pred, y_true) -> float:
    """1 - Var[y_true - y_pred] / Var[y_true] (1 perfect, 0 no better than the mean; NaN if
    y_true is constant)."""
    y_pred = np.asarray(y_pred, dtype=np.float64)
    y_true = np.asarray(y_true, dtype=np.float64)
    var = float(np.var(y_true))
    if var == 0.0:
        return float("nan")
    return float(1.0 - np.var(y_true - y_pred) / var)
