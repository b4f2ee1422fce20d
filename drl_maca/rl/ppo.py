"""The PPO update of paper Algorithm 1 (lines 9-28), and a faster minibatch variant.

Paper mode (``cfg.mode == "paper"``), exactly Algorithm 1 on the whole batch:

* ``pi_old <- pi_theta`` (line 9): the old means and log-std are evaluated once on the batch.
* Up to ``E_pi`` epochs (lines 11-17). Each epoch evaluates, on the full batch,
  ``L(theta) = mean_t[r_t(theta) A_t] - beta*KL - xi*max(0, KL - 2 KL_target)^2`` with
  ``KL = mean_t KL[pi_old(.|o_t) | pi_theta(.|o_t)]`` (analytic, diagonal Gaussians);
  if ``KL > 4 KL_target`` it stops (line 13) *without* stepping; else one Adam step (lr_theta)
  on ``-L``. Two readings of the paper, stated here:

  - the squared hinge is a *penalty*: line 12 prints ``+ xi*max(...)^2`` inside an objective
    that is maximised, which would reward KL growth; the source it is adapted from
    (Heess et al. 2017, "Emergence of locomotion behaviours", Algorithm "PPO" with the KL
    penalty) subtracts it, and so do we;
  - the surrogate is the *mean* over samples, not line 12's sum: with a sum over ~8000 samples
    the KL terms (means) would be ~8000x too weak for beta / KL_target to act.

* ``E_V`` full-batch Adam steps (lr_phi) on the value MSE (lines 18-22).
* The beta rule (lines 23-28) on the KL of the final policy (one more no-grad evaluation after
  the last step, so the rule sees the policy that will act next).

A "full batch" gradient is accumulated over chunks of ``cfg.chunk_size`` samples: the
surrogate and KL are linear in the per-sample terms, and the hinge's gradient is
``2 xi max(0, KL - 2 KL_target) grad KL``, so the chunks' graphs are kept only for one epoch's
backward (memory ~0.1 MB per sample in fp32).

Fast mode (``cfg.mode == "fast"``): the same data, but PPO-clip (Schulman et al. 2017, eq. 7)
on shuffled minibatches of ``cfg.minibatch_size`` for ``epochs_policy`` epochs, stopping (before
the step) at the first minibatch whose KL[pi_old | pi] exceeds ``cfg.fast_kl_stop``; the value
network gets
``epochs_value`` minibatch epochs; optional gradient-norm clipping. beta is not used (kept for
logging). Why it is faster per CPU second: full-batch Adam makes one parameter step per pass
over 8000 samples, minibatch Adam ~8 at the same cost, and the clip bounds each sample's
update instead of the whole batch's KL.

Everything random (minibatch order) comes from a ``numpy.random.Generator`` the caller owns.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np
import torch

from drl_maca.rl.config import PPOConfig
from drl_maca.rl.gae import explained_variance

LOG_2PI = math.log(2.0 * math.pi)


@dataclass
class Batch:
    """One iteration's training samples, flattened over (time, robot), as torch tensors.

    Attributes:
        scans: (M, frames, beams) float32 *normalised* scans.
        goal: (M, 2) float32 normalised goal.
        vel: (M, 2) float32 normalised velocity.
        actions: (M, 2) float32 actions as sampled (before the simulator clipped them).
        advantages: (M,) float32 GAE advantages (not yet standardised).
        returns: (M,) float32 value targets (see ``PPOConfig.value_target``).
        values: (M,) float32 value predictions made for GAE (for explained variance).
        shield_target: (M, 2) float32 the safety shield's correction of each action mean, and
        shield_mask: (M,) float32 1 where the shield corrects it, 0 elsewhere
            (``PPOConfig.shield_imitation``); None where the collector gave no labels.
        teacher_target: (M, 2) float32 a teacher model's actions, and
        teacher_mask: (M,) float32 1 where the teacher labels the sample
            (``PPOConfig.teacher_imitation``); None where no teacher labelled the batch.
        demo_scans, demo_goal, demo_vel: (D, ...) float32 *raw* observations of
        demonstrations, demo_action: (D, 2) float32 their actions, and
        demo_normalizer: the ``ObsNormalizer`` of the batch, which normalises each minibatch's
            draw (``PPOConfig.demo_imitation``; not samples of the batch: ``len`` counts the
            rollout's only); None where the run has none.
    """

    scans: torch.Tensor
    goal: torch.Tensor
    vel: torch.Tensor
    actions: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    values: torch.Tensor
    shield_target: Optional[torch.Tensor] = None
    shield_mask: Optional[torch.Tensor] = None
    teacher_target: Optional[torch.Tensor] = None
    teacher_mask: Optional[torch.Tensor] = None
    demo_scans: Optional[torch.Tensor] = None
    demo_goal: Optional[torch.Tensor] = None
    demo_vel: Optional[torch.Tensor] = None
    demo_action: Optional[torch.Tensor] = None
    demo_normalizer: Optional[object] = None

    def __len__(self) -> int:
        return int(self.actions.shape[0])


def gaussian_log_prob(actions: torch.Tensor, mean: torch.Tensor,
                      log_std: torch.Tensor) -> torch.Tensor:
    """log N(actions; mean, exp(log_std)^2), summed over action dimensions -> (M,)."""
    z = (actions - mean) * torch.exp(-log_std)
    return (-0.5 * z * z - log_std - 0.5 * LOG_2PI).sum(dim=-1)


def gaussian_kl(mean_old: torch.Tensor, log_std_old: torch.Tensor,
                mean_new: torch.Tensor, log_std_new: torch.Tensor) -> torch.Tensor:
    """KL[N_old | N_new] of diagonal Gaussians, summed over dimensions -> (M,).

    ``log s_n - log s_o + (s_o^2 + (m_o - m_n)^2) / (2 s_n^2) - 1/2`` per dimension.
    """
    var_ratio = torch.exp(2.0 * (log_std_old - log_std_new))
    d = (mean_old - mean_new) * torch.exp(-log_std_new)
    return (log_std_new - log_std_old + 0.5 * (var_ratio + d * d) - 0.5).sum(dim=-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Entropy of a diagonal Gaussian with these log-stds (state-independent), a scalar."""
    return (log_std + 0.5 * (1.0 + LOG_2PI)).sum()


def preactivation_penalty(pre: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
    """``mean over rows of sum over heads of relu(|pre| - margin)^2`` (PPOConfig.preact_penalty
    and preact_margin): zero inside ``[-margin, margin]``, quadratic beyond it."""
    return torch.relu(pre.abs() - margin).pow(2).sum(-1).mean()


def update_beta(beta: float, kl: float, cfg: PPOConfig) -> float:
    """Algorithm 1 lines 23-28: beta*alpha if KL > beta_high*KL_target, beta/alpha if KL <
    beta_low*KL_target, else unchanged."""
    if kl > cfg.beta_high * cfg.kl_target:
        return beta * cfg.alpha
    if kl < cfg.beta_low * cfg.kl_target:
        return beta / cfg.alpha
    return beta


def _autocast(enabled: bool):
    if enabled:
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


class PPOLearner:
    """The two Adam optimisers, beta, and the update of Algorithm 1 (or fast mode).

    Args:
        policy: a ``PolicyNet`` (``forward(scans, goal, vel) -> mean``, ``log_std`` parameter).
        value: a ``ValueNet`` (``forward(...) -> (M,)``).
        cfg: hyper-parameters.
        stage: curriculum stage (1 or 2); selects lr_theta.
        anchor: a frozen ``PolicyNet`` for ``PPOConfig.anchor_kl`` (the run's ``--init``
            policy); required when ``anchor_kl`` > 0, ignored otherwise.
    """

    def __init__(self, policy, value, cfg: PPOConfig, stage: int = 1, anchor=None):
        if cfg.anchor_kl > 0 and anchor is None:
            raise ValueError("PPOConfig.anchor_kl > 0 needs the anchor policy (the run's --init model)")
        self.policy = policy
        self.value = value
        self.anchor = anchor if cfg.anchor_kl > 0 else None
        self.cfg = cfg
        self.stage = int(stage)
        self.opt_policy = torch.optim.Adam(policy.parameters(), lr=cfg.policy_lr(stage))
        self.opt_value = torch.optim.Adam(value.parameters(), lr=cfg.lr_value)
        self.beta = float(cfg.beta_init)

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {"opt_policy": self.opt_policy.state_dict(),
                "opt_value": self.opt_value.state_dict(),
                "beta": float(self.beta)}

    def load_state_dict(self, state: dict) -> None:
        self.opt_policy.load_state_dict(state["opt_policy"])
        self.opt_value.load_state_dict(state["opt_value"])
        self.beta = float(state["beta"])
        # The configured learning rates win over the saved ones (e.g. a stage-2 run started
        # from --init keeps its own lr; --set lr_value=... applies on --resume).
        for g in self.opt_policy.param_groups:
            g["lr"] = self.cfg.policy_lr(self.stage)
        for g in self.opt_value.param_groups:
            g["lr"] = self.cfg.lr_value

    # ------------------------------------------------------------------ helpers
    def _means(self, batch: Batch, idx: Optional[slice] = None, net=None) -> torch.Tensor:
        """Means (fp32) of the policy (or ``net``) on a slice of the batch, through the
        configured precision."""
        s = slice(None) if idx is None else idx
        with _autocast(self.cfg.bf16):
            m = (self.policy if net is None else net)(batch.scans[s], batch.goal[s], batch.vel[s])
        return m.float()

    def _values(self, batch: Batch, idx) -> torch.Tensor:
        with _autocast(self.cfg.bf16):
            v = self.value(batch.scans[idx], batch.goal[idx], batch.vel[idx])
        return v.float()

    def _chunks(self, n: int):
        c = self.cfg.chunk_size
        return [slice(s, min(s + c, n)) for s in range(0, n, c)]

    @torch.no_grad()
    def _all_means(self, batch: Batch, net=None) -> torch.Tensor:
        return torch.cat([self._means(batch, s, net) for s in self._chunks(len(batch))])

    @torch.no_grad()
    def _all_values(self, batch: Batch) -> torch.Tensor:
        return torch.cat([self._values(batch, s) for s in self._chunks(len(batch))])

    def _clip_grad(self, params):
        if self.cfg.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(params, self.cfg.max_grad_norm)

    # ------------------------------------------------------------------ update
    def update(self, batch: Batch, rng: np.random.Generator,
               update_policy: bool = True) -> Dict[str, float]:
        """One policy + value update on ``batch``; returns the logged statistics.
        ``update_policy=False`` fits the value network only (``PPOConfig.value_warmup``): the
        policy, its optimiser and beta are left as they are (policy_epochs 0, kl 0).

        Keys: policy_loss, value_loss, kl, beta (after the rule), entropy, std_v, std_w,
        explained_variance, policy_epochs, policy_steps (optimiser steps of the policy),
        value_epochs, clip_fraction, early_stop (0/1),
        samples; with ``PPOConfig.anchor_kl``, anchor_kl (the mean KL from the anchor to the
        updated policy on the batch); with ``PPOConfig.shield_imitation``, shield_labelled (the
        fraction of samples the shield corrects) and shield_imitation (the term's mean over
        the minibatches, before the weight); with ``PPOConfig.teacher_imitation``,
        teacher_labelled and teacher_imitation (the same for the teacher's term); with
        ``PPOConfig.demo_imitation``, demo_imitation (the demonstrations' term's mean over the
        minibatches, before the weight).
        """
        if len(batch) < 2:
            raise ValueError(f"a PPO update needs at least 2 samples, got {len(batch)}")
        cfg = self.cfg
        if cfg.shield_imitation > 0 and batch.shield_target is None:
            raise ValueError("PPOConfig.shield_imitation > 0 needs the shield's labels in the batch: "
                             "collect with RolloutCollector(..., shield_labels=True)")
        if cfg.teacher_imitation > 0 and batch.teacher_target is None:
            raise ValueError("PPOConfig.teacher_imitation > 0 needs the teacher's labels in the "
                             "batch (Rollout.teacher_target, set by the Trainer)")
        if cfg.demo_imitation > 0 and (batch.demo_action is None or len(batch.demo_action) == 0
                                       or batch.demo_normalizer is None):
            raise ValueError("PPOConfig.demo_imitation > 0 needs demonstrations and their normaliser in "
                             "the batch (Batch.demo_scans ... demo_normalizer, set by the Trainer from demo_path)")
        adv = batch.advantages.float()
        if cfg.normalize_advantages:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        # Line 9: pi_old <- pi_theta (evaluated with the same precision path as the update, so
        # that the ratio is exactly 1 and the KL exactly 0 before the first step).
        old_mean = self._all_means(batch)
        old_log_std = self.policy.log_std.detach().clone()
        old_logp = gaussian_log_prob(batch.actions, old_mean, old_log_std)
        ev = explained_variance(batch.values.numpy(), batch.returns.numpy())
        anchor = None
        if self.anchor is not None and update_policy:  # (mean, log_std) of the anchor here
            anchor = (self._all_means(batch, self.anchor), self.anchor.log_std.detach())
        if not update_policy:
            stats = {"policy_loss": float("nan"), "surrogate": float("nan"),
                     "policy_epochs": 0.0, "policy_steps": 0.0, "early_stop": 0.0}
        elif cfg.mode == "paper":
            stats = self._policy_paper(batch, adv, old_mean, old_log_std, old_logp)
        else:
            stats = self._policy_fast(batch, adv, old_mean, old_log_std, old_logp, rng, anchor)
        stats.update(self._value_epochs(batch, rng, full_batch=cfg.mode == "paper"
                                        or cfg.minibatch_size == 0))
        # KL of the final policy, for the beta rule (lines 23-28) and the log.
        with torch.no_grad():
            new_mean = self._all_means(batch)
            log_std = self.policy.log_std.detach()
            kl = float(gaussian_kl(old_mean, old_log_std, new_mean, log_std).mean())
            logp = gaussian_log_prob(batch.actions, new_mean, log_std)
            ratio = torch.exp(logp - old_logp)
            clip_frac = float(((ratio - 1.0).abs() > cfg.clip_range).float().mean())
            if anchor is not None:
                stats["anchor_kl"] = float(gaussian_kl(anchor[0], anchor[1], new_mean, log_std).mean())
        if cfg.mode == "paper" and update_policy:
            self.beta = update_beta(self.beta, kl, cfg)
        std = torch.exp(self.policy.log_std.detach())
        if cfg.shield_imitation > 0:
            stats["shield_labelled"] = float(batch.shield_mask.mean())
            stats.setdefault("shield_imitation", float("nan"))
        if cfg.teacher_imitation > 0:
            stats["teacher_labelled"] = float(batch.teacher_mask.mean())
            stats.setdefault("teacher_imitation", float("nan"))
        if cfg.demo_imitation > 0:
            stats.setdefault("demo_imitation", float("nan"))
        stats.update({
            "kl": kl,
            "beta": float(self.beta),
            "entropy": float(gaussian_entropy(self.policy.log_std.detach())),
            "std_v": float(std[0]),
            "std_w": float(std[1]),
            "explained_variance": ev,
            "clip_fraction": clip_frac,
            "samples": float(len(batch)),
        })
        return stats

    def paper_objective(self, batch, adv, old_mean, old_log_std, old_logp):
        """Algorithm 1 line 12 on the full batch, built over chunks (graphs kept).

        Returns ``(objective, surrogate, kl)`` tensors with gradients:
        ``objective = mean(ratio * A) - beta*KL - xi*max(0, KL - 2 KL_target)^2``.
        """
        cfg = self.cfg
        n = len(batch)
        surr_terms, kl_terms = [], []
        log_std = self.policy.log_std
        for s in self._chunks(n):
            mean = self._means(batch, s)
            logp = gaussian_log_prob(batch.actions[s], mean, log_std)
            ratio = torch.exp(logp - old_logp[s])
            surr_terms.append((ratio * adv[s]).sum())
            kl_terms.append(gaussian_kl(old_mean[s], old_log_std, mean, log_std).sum())
        surr = torch.stack(surr_terms).sum() / n
        kl = torch.stack(kl_terms).sum() / n
        hinge = torch.clamp(kl - 2.0 * cfg.kl_target, min=0.0)
        objective = surr - self.beta * kl - cfg.xi * hinge * hinge
        return objective, surr, kl

    def _policy_paper(self, batch, adv, old_mean, old_log_std, old_logp) -> Dict[str, float]:
        cfg = self.cfg
        params = list(self.policy.parameters())
        epochs = 0
        early = 0
        loss_val = float("nan")
        surr_val = float("nan")
        for _ in range(cfg.epochs_policy):
            self.opt_policy.zero_grad(set_to_none=True)
            objective, surr, kl = self.paper_objective(batch, adv, old_mean, old_log_std, old_logp)
            if float(kl.detach()) > 4.0 * cfg.kl_target:  # line 13: stop before stepping
                early = 1
                break
            loss = -objective
            loss.backward()
            self._clip_grad(params)
            self.opt_policy.step()
            epochs += 1
            loss_val = float(loss.detach())
            surr_val = float(surr.detach())
        return {"policy_loss": loss_val, "surrogate": surr_val, "policy_epochs": float(epochs),
                "policy_steps": float(epochs), "early_stop": float(early)}

    def _policy_fast(self, batch, adv, old_mean, old_log_std, old_logp, rng,
                     anchor=None) -> Dict[str, float]:
        """PPO-clip minibatch epochs; stops (before stepping) on the first minibatch whose
        KL[pi_old | pi] exceeds ``fast_kl_stop`` (a per-step trust region, as SB3's target_kl).
        ``anchor``: (means, log_std) of the anchor policy on the batch (``PPOConfig.anchor_kl``)."""
        cfg = self.cfg
        n = len(batch)
        mb = cfg.minibatch_size if cfg.minibatch_size > 0 else n
        per_epoch = max(1, sum(1 for s in range(0, n, mb) if min(s + mb, n) - s >= 2))
        params = list(self.policy.parameters())
        steps = 0
        early = 0
        losses, imitation, taught, shown = [], [], [], []
        n_demo = 0 if batch.demo_action is None else len(batch.demo_action)
        # PPOConfig.shield_imitation: squared error in units of the action bounds
        bounds = torch.tensor([self.policy.v_max, self.policy.w_max], dtype=torch.float32)
        components = torch.tensor([1.0, cfg.shield_imitation_turn], dtype=torch.float32)
        for _ in range(cfg.epochs_policy):
            perm = torch.from_numpy(rng.permutation(n))
            for s in range(0, n, mb):
                idx = perm[s:s + mb]
                if len(idx) < 2:
                    continue
                with _autocast(cfg.bf16):
                    mean, pre = self.policy.mean_and_preactivation(
                        batch.scans[idx], batch.goal[idx], batch.vel[idx])
                mean = mean.float()
                log_std = self.policy.log_std
                with torch.no_grad():
                    kl_mb = float(gaussian_kl(old_mean[idx], old_log_std, mean,
                                              log_std.detach()).mean())
                if kl_mb > cfg.fast_kl_stop:
                    early = 1
                    break
                logp = gaussian_log_prob(batch.actions[idx], mean, log_std)
                ratio = torch.exp(logp - old_logp[idx])
                a = adv[idx]
                surr = torch.min(ratio * a,
                                 torch.clamp(ratio, 1 - cfg.clip_range, 1 + cfg.clip_range) * a)
                loss = -surr.mean()
                if cfg.preact_penalty > 0:
                    loss = loss + cfg.preact_penalty * preactivation_penalty(pre.float(),
                                                                             cfg.preact_margin)
                if anchor is not None:
                    loss = loss + cfg.anchor_kl * gaussian_kl(anchor[0][idx], anchor[1], mean,
                                                              log_std).mean()
                if cfg.shield_imitation > 0:
                    err = (((mean - batch.shield_target[idx]) / bounds).pow(2) * components).sum(1)
                    term = (batch.shield_mask[idx] * err).mean()
                    loss = loss + cfg.shield_imitation * term
                    imitation.append(float(term.detach()))
                if cfg.teacher_imitation > 0:  # both components alike, in units of the bounds
                    err = ((mean - batch.teacher_target[idx]) / bounds).pow(2).sum(1)
                    term = (batch.teacher_mask[idx] * err).mean()
                    loss = loss + cfg.teacher_imitation * term
                    taught.append(float(term.detach()))
                if cfg.demo_imitation > 0:  # demonstrations drawn with replacement, as the teacher's
                    j = torch.from_numpy(rng.integers(0, n_demo, size=cfg.demo_batch))
                    obs = batch.demo_normalizer.normalize_torch(batch.demo_scans[j], batch.demo_goal[j],
                                                                batch.demo_vel[j])
                    with _autocast(cfg.bf16):
                        dm = self.policy(*obs)
                    term = ((dm.float() - batch.demo_action[j]) / bounds).pow(2).sum(1).mean()
                    loss = loss + cfg.demo_imitation * term
                    shown.append(float(term.detach()))
                self.opt_policy.zero_grad(set_to_none=True)
                loss.backward()
                self._clip_grad(params)
                self.opt_policy.step()
                steps += 1
                losses.append(float(loss.detach()))
            if early:
                break
        stats = {"policy_loss": float(np.mean(losses)) if losses else float("nan"),
                 "surrogate": -float(np.mean(losses)) if losses else float("nan"),
                 "policy_epochs": steps / per_epoch, "policy_steps": float(steps),
                 "early_stop": float(early)}
        if imitation:
            stats["shield_imitation"] = float(np.mean(imitation))
        if taught:
            stats["teacher_imitation"] = float(np.mean(taught))
        if shown:
            stats["demo_imitation"] = float(np.mean(shown))
        return stats

    def _value_epochs(self, batch, rng, full_batch: bool) -> Dict[str, float]:
        cfg = self.cfg
        n = len(batch)
        params = list(self.value.parameters())
        target = batch.returns.float()
        losses = []
        for _ in range(cfg.epochs_value):
            if full_batch:
                self.opt_value.zero_grad(set_to_none=True)
                total = 0.0
                for s in self._chunks(n):
                    err = self._values(batch, s) - target[s]
                    part = (err * err).sum() / n
                    part.backward()
                    total += float(part.detach())
                self._clip_grad(params)
                self.opt_value.step()
                losses.append(total)
            else:
                perm = torch.from_numpy(rng.permutation(n))
                mb = cfg.minibatch_size
                for s in range(0, n, mb):
                    idx = perm[s:s + mb]
                    if len(idx) < 2:
                        continue
                    err = self._values(batch, idx) - target[idx]
                    loss = (err * err).mean()
                    self.opt_value.zero_grad(set_to_none=True)
                    loss.backward()
                    self._clip_grad(params)
                    self.opt_value.step()
                    losses.append(float(loss.detach()))
        return {"value_loss": float(np.mean(losses)) if losses else float("nan"),
                "value_epochs": float(cfg.epochs_value)}
