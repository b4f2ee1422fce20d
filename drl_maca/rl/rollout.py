"""Parallel data collection of Algorithm 1 (lines 3-8): every robot runs the shared policy.

:class:`RolloutCollector` owns a :class:`~drl_maca.sim.MultiRobotSim` in ``mode="train"`` (groups
are re-drawn by the simulator when they finish) and steps it with actions sampled from the
current policy, batched over all active robots at once (one network call per simulator step,
no per-robot Python loop), until the batch holds **more than** ``t_max`` valid samples
(line 7). The simulator keeps running across iterations: an episode that is cut by the end of
one batch continues in the next (its cut piece is bootstrapped with V, see :mod:`gae`).

What is stored, for valid samples only (robot acted at that step, ``info["valid"]``):
raw observations (scans, goal, vel), the action as *sampled* from N(mean, std) (before the
simulator clips it to the bounds; the log-probability is of that sampled action), its
log-probability, the reward and the flags. Invalid cells of the (T, N) grid hold nothing.

Order of operations of one iteration (the normaliser is the paper's "statistics aggregated
over the course of the entire training"):

1. collect with the policy acting on observations normalised with the statistics S_k
   (unchanged during the rollout, so the behaviour policy is one fixed function);
2. V(o) of every sample, of every truncated robot's final observation and of the observations
   after the last step, with the same S_k (the statistics the value net was fitted with);
3. GAE (:func:`gae.compute_gae`);
4. the normaliser is updated with the batch's observations -> S_{k+1};
5. the batch is normalised with S_{k+1} for the PPO update (pi_old is re-evaluated on it, so
   the importance ratio is exactly 1 before the first step).

Steps 2-5 are done by :meth:`PolicySampler.make_batch` (shared with the ROS topic collector of
:mod:`drl_maca.ros.trainer_node`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np
import torch

from drl_maca.rl.gae import compute_gae
from drl_maca.rl.ppo import Batch

#: Outcome codes of ``info["outcome"]`` (docs/sim_api.md) and their column names.
OUTCOMES = ("arrived", "robot_collision", "obstacle_collision", "timeout")
_LOG_2PI = float(np.log(2.0 * np.pi))
#: Inference backends of the rollout: ONNX Runtime (graph rebuilt from the current weights at
#: the start of every collection, ~10 ms; ~1.6x faster than torch eager for 58 robots on the
#: 2-core machine), torch eager, or "auto" (ONNX if it works, else torch).
ROLLOUT_BACKENDS = ("auto", "onnx", "torch")


@dataclass
class EpisodeStats:
    """Episodes that *ended* during one rollout.

    Attributes:
        group_names: scenario name per simulator group.
        counts: (G, 4) int episodes per group ending as OUTCOMES (arrived, robot collision,
            obstacle collision, timeout).
        returns: undiscounted episode rewards of the ended episodes (all groups).
        group_returns: per group, the list of those episode rewards.
        lengths: episode lengths in steps.
    """

    group_names: List[str]
    counts: np.ndarray
    returns: List[float] = field(default_factory=list)
    group_returns: List[List[float]] = field(default_factory=list)
    lengths: List[int] = field(default_factory=list)

    @property
    def episodes(self) -> int:
        return int(self.counts.sum())

    def rates(self, group: Optional[int] = None) -> Dict[str, float]:
        """success / collision / timeout fractions (NaN when no episode ended)."""
        c = self.counts.sum(axis=0) if group is None else self.counts[group]
        n = float(c.sum())
        if n == 0:
            return {"success": float("nan"), "collision": float("nan"), "timeout": float("nan")}
        return {"success": c[0] / n, "collision": (c[1] + c[2]) / n, "timeout": c[3] / n}

    def mean_return(self, group: Optional[int] = None) -> float:
        r = self.returns if group is None else self.group_returns[group]
        return float(np.mean(r)) if len(r) else float("nan")


@dataclass
class Rollout:
    """One iteration's samples (see module docstring).

    (T, N) grids: ``rewards``, ``valid``, ``terminated``, ``truncated``. Flattened valid samples
    (M = valid.sum(), in (t, robot) row-major order): ``scans``, ``goal``, ``vel``, ``actions``,
    ``logp``. ``trunc_*``: final observations (before the auto-reset) of the truncated cells, in
    the same order as ``np.nonzero(truncated)``. ``last_*``: the observation after the last
    step of every robot (N rows). ``shield_target`` (M, 2) / ``shield_mask`` (M,): the safety
    shield's correction of each sample's action mean (:func:`~drl_maca.rl.shield.imitation_targets`,
    ``PPOConfig.shield_imitation``), or None where the collector was not asked for them.
    ``group`` (M,): each sample's simulator group (``sim.group``), None from a collector that
    has no groups. ``teacher_target`` (M, 2) / ``teacher_mask`` (M,): a teacher model's actions
    (:class:`~drl_maca.rl.teacher.Teacher`, ``PPOConfig.teacher_imitation``), set by the trainer
    after the rollout, else None.
    """

    rewards: np.ndarray
    valid: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    scans: np.ndarray
    goal: np.ndarray
    vel: np.ndarray
    actions: np.ndarray
    logp: np.ndarray
    trunc_scans: np.ndarray
    trunc_goal: np.ndarray
    trunc_vel: np.ndarray
    last_scans: np.ndarray
    last_goal: np.ndarray
    last_vel: np.ndarray
    stats: EpisodeStats
    steps: int
    num_samples: int
    collect_s: float = 0.0
    shield_target: Optional[np.ndarray] = None
    shield_mask: Optional[np.ndarray] = None
    group: Optional[np.ndarray] = None
    teacher_target: Optional[np.ndarray] = None
    teacher_mask: Optional[np.ndarray] = None
    term_sums: Optional[dict] = None
    """Sum of each named reward term (the simulator's ``info["reward_terms"]``) over the valid
    samples; None where the simulator does not name them (the topic rollout)."""


def _values_of(value_net, normalizer, scans, goal, vel, chunk: int, bf16: bool) -> np.ndarray:
    """V of raw observations, normalised with the normaliser's current statistics."""
    n = len(scans)
    out = np.zeros(n, dtype=np.float64)
    if n == 0:
        return out
    with torch.inference_mode():
        for s in range(0, n, chunk):
            sl = slice(s, min(s + chunk, n))
            x = [torch.from_numpy(a) for a in normalizer.normalize(scans[sl], goal[sl], vel[sl])]
            if bf16:
                with torch.autocast("cpu", dtype=torch.bfloat16):
                    v = value_net(*x)
            else:
                v = value_net(*x)
            out[sl] = v.float().numpy()
    return out


class PolicySampler:
    """The shared stochastic policy, batched: action sampling and the PPO batch.

    What every collector of training samples shares -- the in-process
    :class:`RolloutCollector` and the ROS topic collector of ``drl_maca.ros.trainer_node``:
    the inference backend (:meth:`_prepare_actor`, :meth:`_policy_mean`), the Gaussian action
    noise and its log-probability (:meth:`_noise`, :meth:`_sample`) and steps 2-5 of the module
    docstring (:meth:`make_batch`).

    Args:
        policy: ``PolicyNet`` (mean network + ``log_std``).
        normalizer: ``ObsNormalizer`` (read during collection, updated in :meth:`make_batch`).
        rng: ``np.random.Generator`` for the action noise (owned by the caller, checkpointed).
    """

    def __init__(self, policy, normalizer, rng: np.random.Generator,
                 backend: str = "auto", threads: Optional[int] = None):
        if backend not in ROLLOUT_BACKENDS:
            raise ValueError(f"backend must be one of {ROLLOUT_BACKENDS}, got {backend!r}")
        self.backend = backend
        self.threads = threads
        self.backend_used = None
        self._session = None
        self.policy = policy
        self.normalizer = normalizer
        self.rng = rng
        self._std = None
        self._logp_const = 0.0

    # ------------------------------------------------------------------ collection
    def _prepare_actor(self) -> None:
        """Freeze the current policy + normaliser into the inference backend for one rollout."""
        self._session = None
        if self.backend in ("auto", "onnx"):
            try:
                import onnxruntime as ort

                from drl_maca.rl.export import build_onnx

                # the unclipped mean, as PolicyNet gives it (above v_max where v_gain > 1)
                model = build_onnx(self.policy, self.normalizer, clip_mean=False).SerializeToString()
                so = ort.SessionOptions()
                so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
                so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
                so.inter_op_num_threads = 1
                if self.threads is not None:
                    so.intra_op_num_threads = int(self.threads)
                # No busy-waiting between calls: the simulator's numba threads run in between,
                # and spinning ORT workers steal their cores (measured: 5k vs 21k robot-steps/s
                # for 58 robots on 2 cores).
                so.add_session_config_entry("session.intra_op.allow_spinning", "0")
                so.log_severity_level = 3
                self._session = ort.InferenceSession(model, sess_options=so,
                                                     providers=["CPUExecutionProvider"])
                self.backend_used = "onnx"
                return
            except Exception as exc:  # onnxruntime missing or export failing: torch
                if self.backend == "onnx":
                    raise RuntimeError(f"ONNX Runtime rollout backend unavailable: {exc}") from exc
                self.backend = "torch"
        self.backend_used = "torch"

    def _policy_mean(self, scans, goal, vel) -> np.ndarray:
        """Action means (k, 2) float64 of raw observations (normalised with the current
        statistics; the ONNX graph normalises inside, with the same float32 constants)."""
        if self._session is not None:
            m = self._session.run(None, {"scans": np.ascontiguousarray(scans),
                                         "goal": np.ascontiguousarray(goal),
                                         "vel": np.ascontiguousarray(vel)})[0]
            return np.asarray(m, dtype=np.float64)
        s, g, v = self.normalizer.normalize(scans, goal, vel)
        with torch.inference_mode():
            m = self.policy(torch.from_numpy(s), torch.from_numpy(g), torch.from_numpy(v))
        return m.numpy().astype(np.float64)

    def _noise(self) -> None:
        """Freeze the current log-std for one rollout (the behaviour policy's noise)."""
        log_std = self.policy.log_std.detach().numpy().astype(np.float64)
        self._std = np.exp(log_std)
        # 2 dims: -sum(log s) - 2 * 0.5 log 2pi
        self._logp_const = float(-(log_std.sum()) - _LOG_2PI)

    def _sample(self, mean: np.ndarray):
        """Actions ``mean + std * z`` (k, 2) float64 and their log-probabilities (k,)."""
        z = self.rng.standard_normal((len(mean), 2))
        return mean + self._std * z, self._logp_const - 0.5 * np.sum(z * z, axis=1)

    # ------------------------------------------------------------------ batch
    def make_batch(self, ro: Rollout, value_net, cfg, update_normalizer: bool = True) -> Batch:
        """Values, GAE, normaliser update, normalised torch batch (module docstring, 2-5)."""
        chunk, bf16 = cfg.chunk_size, cfg.bf16
        T, N = ro.valid.shape
        v_flat = _values_of(value_net, self.normalizer, ro.scans, ro.goal, ro.vel, chunk, bf16)
        values = np.zeros((T, N))
        values[ro.valid] = v_flat
        boot = np.zeros((T, N))
        if ro.truncated.any():
            boot[ro.truncated] = _values_of(value_net, self.normalizer, ro.trunc_scans,
                                            ro.trunc_goal, ro.trunc_vel, chunk, bf16)
        cont_last = ro.valid[-1] & ~ro.terminated[-1] & ~ro.truncated[-1]
        last = np.zeros(N)
        if cont_last.any():
            last[cont_last] = _values_of(value_net, self.normalizer, ro.last_scans[cont_last],
                                         ro.last_goal[cont_last], ro.last_vel[cont_last],
                                         chunk, bf16)
        res = compute_gae(ro.rewards, values, ro.valid, ro.terminated, ro.truncated, boot, last,
                          gamma=cfg.gamma, lam=cfg.lam)
        adv = res.advantages[ro.valid]
        target = (res.returns if cfg.value_target == "return" else res.lambda_returns)[ro.valid]
        if update_normalizer:
            self.normalizer.update(ro.scans, ro.goal, ro.vel)
        s, g, v = self.normalizer.normalize(ro.scans, ro.goal, ro.vel)
        labelled = ro.shield_target is not None
        taught = ro.teacher_target is not None
        return Batch(
            scans=torch.from_numpy(s), goal=torch.from_numpy(g), vel=torch.from_numpy(v),
            actions=torch.from_numpy(ro.actions),
            advantages=torch.from_numpy(adv.astype(np.float32)),
            returns=torch.from_numpy(target.astype(np.float32)),
            values=torch.from_numpy(v_flat.astype(np.float32)),
            shield_target=torch.from_numpy(ro.shield_target) if labelled else None,
            shield_mask=torch.from_numpy(ro.shield_mask.astype(np.float32)) if labelled else None,
            teacher_target=torch.from_numpy(ro.teacher_target) if taught else None,
            teacher_mask=torch.from_numpy(ro.teacher_mask.astype(np.float32)) if taught else None,
        )


class RolloutCollector(PolicySampler):
    """Collects batches from a train-mode simulator with the shared stochastic policy.

    Args:
        sim: a ``MultiRobotSim`` in ``mode="train"``.
        policy, normalizer, rng, backend, threads: see :class:`PolicySampler`.
        shield_labels: also label every sample with the safety shield's correction of its
            action mean (``Rollout.shield_target`` / ``shield_mask``; ``PPOConfig.shield_imitation``),
            for each robot's disc (``sim.state.radius``) and newest scan frame. Consumes no
            random numbers: a run with labels sees the same rollouts as one without until the
            policy differs.
    """

    def __init__(self, sim, policy, normalizer, rng: np.random.Generator,
                 backend: str = "auto", threads: Optional[int] = None, shield_labels: bool = False):
        super().__init__(policy, normalizer, rng, backend=backend, threads=threads)
        self.shield_labels = bool(shield_labels)
        if getattr(sim, "mode", "train") != "train":
            raise ValueError("RolloutCollector needs a simulator in mode='train' (auto-reset)")
        if not np.any(sim.controlled):
            raise ValueError("the simulator has no policy-driven robot: nothing to collect")
        self.sim = sim
        n = sim.num_robots
        self.obs = None
        self.ep_return = np.zeros(n, dtype=np.float64)
        self.ep_length = np.zeros(n, dtype=np.int64)

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """Numpy state that must survive a resume (the current observation, episode sums)."""
        d = {"ep_return": self.ep_return.copy(), "ep_length": self.ep_length.copy()}
        if self.obs is not None:
            d.update(obs_scans=self.obs.scans.copy(), obs_goal=self.obs.goal.copy(),
                     obs_vel=self.obs.vel.copy())
        return d

    def load_state_dict(self, d: dict) -> None:
        from drl_maca.sim import Observation

        self.ep_return = np.asarray(d["ep_return"], dtype=np.float64).copy()
        self.ep_length = np.asarray(d["ep_length"], dtype=np.int64).copy()
        if "obs_scans" in d:
            self.obs = Observation(np.asarray(d["obs_scans"], np.float32).copy(),
                                   np.asarray(d["obs_goal"], np.float32).copy(),
                                   np.asarray(d["obs_vel"], np.float32).copy())
        else:
            self.obs = None

    def restart_episodes(self) -> None:
        """Forget the current episodes and re-draw every group (resume without a sim state)."""
        self.obs = self.sim.reset()
        self.ep_return[:] = 0.0
        self.ep_length[:] = 0

    # ------------------------------------------------------------------ collection
    def collect(self, t_max: int) -> Rollout:
        """Step the simulator until more than ``t_max`` valid samples were collected."""
        import time

        t0 = time.perf_counter()
        sim = self.sim
        self._prepare_actor()
        if self.obs is None:
            self.obs = sim.reset()
        n = sim.num_robots
        groups = sim.group
        num_groups = len(sim.group_names)
        counts = np.zeros((num_groups, len(OUTCOMES)), dtype=np.int64)
        ep_returns: List[float] = []
        group_returns: List[List[float]] = [[] for _ in range(num_groups)]
        lengths: List[int] = []
        self._noise()
        rewards, valids, terms, truncs = [], [], [], []
        term_sums: dict = {}
        f, b = sim.config.frames, sim.config.num_beams
        cap = int(t_max) + n  # the last step adds at most n samples to the > t_max batch
        buf_scans = np.empty((cap, f, b), dtype=np.float32)
        buf_goal = np.empty((cap, 2), dtype=np.float32)
        buf_vel = np.empty((cap, 2), dtype=np.float32)
        buf_act = np.empty((cap, 2), dtype=np.float32)
        buf_logp = np.empty(cap, dtype=np.float64)
        buf_grp = np.empty(cap, dtype=np.int32)
        if self.shield_labels:
            from drl_maca.rl.shield import imitation_targets

            sc = sim.config
            beam_angles = sc.beam_angles()
            buf_tgt = np.empty((cap, 2), dtype=np.float32)
            buf_msk = np.empty(cap, dtype=bool)
        tscans_l, tgoal_l, tvel_l = [], [], []
        actions = np.zeros((n, 2), dtype=np.float64)
        total = 0
        steps = 0
        obs = self.obs
        while total <= t_max:
            acting = sim.active & sim.controlled
            idx = np.flatnonzero(acting)
            k = len(idx)
            actions[:] = 0.0
            if k:
                sl = slice(total, total + k)
                o_s = np.take(obs.scans, idx, axis=0, out=buf_scans[sl])
                o_g = np.take(obs.goal, idx, axis=0, out=buf_goal[sl])
                o_v = np.take(obs.vel, idx, axis=0, out=buf_vel[sl])
                mean = self._policy_mean(o_s, o_g, o_v)
                a, logp = self._sample(mean)
                actions[idx] = a
                buf_act[sl] = a
                buf_logp[sl] = logp
                np.take(groups, idx, out=buf_grp[sl])
                if self.shield_labels:
                    buf_tgt[sl], buf_msk[sl] = imitation_targets(
                        mean, o_s[:, -1], beam_angles, laser_offset=sc.laser_offset,
                        range_max=sc.range_max, footprint=sim.state.radius[idx], dt=sc.dt,
                        v_max=sc.v_max, w_max=sc.w_max)
            obs, reward, term, trunc, info = sim.step(actions)
            valid = np.asarray(info["valid"], dtype=bool)
            if not np.array_equal(valid, acting):
                raise RuntimeError("simulator's info['valid'] differs from active & controlled "
                                   "before the step; the rollout relies on them being equal")
            reward = np.where(valid, reward, 0.0)
            for key, value in info["reward_terms"].items():
                term_sums[key] = term_sums.get(key, 0.0) + float(np.sum(value[valid], dtype=np.float64))
            rewards.append(reward.astype(np.float64))
            valids.append(valid)
            terms.append(term & valid)
            truncs.append(trunc & valid)
            if trunc.any():
                fo = info["final_obs"]
                ti = np.flatnonzero(trunc & valid)
                tscans_l.append(fo.scans[ti])
                tgoal_l.append(fo.goal[ti])
                tvel_l.append(fo.vel[ti])
            self.ep_return += reward
            self.ep_length += valid
            ended = (term | trunc) & valid
            if ended.any():
                ei = np.flatnonzero(ended)
                oc = np.asarray(info["outcome"])[ei].astype(np.int64)
                good = (oc >= 1) & (oc <= 4)
                np.add.at(counts, (groups[ei[good]], oc[good] - 1), 1)
                rets = self.ep_return[ei]
                ep_returns.extend(rets.tolist())
                lengths.extend(self.ep_length[ei].tolist())
                for g, r in zip(groups[ei].tolist(), rets.tolist()):
                    group_returns[g].append(r)
                self.ep_return[ei] = 0.0
                self.ep_length[ei] = 0
            total += k
            steps += 1
        self.obs = obs
        self._session = None

        def cat(lst, shape, dtype):
            return np.concatenate(lst).astype(dtype, copy=False) if lst else np.zeros(shape, dtype)

        ro = Rollout(
            rewards=np.stack(rewards), valid=np.stack(valids), terminated=np.stack(terms),
            truncated=np.stack(truncs),
            scans=buf_scans[:total], goal=buf_goal[:total], vel=buf_vel[:total],
            actions=buf_act[:total], logp=buf_logp[:total],
            trunc_scans=cat(tscans_l, (0, f, b), np.float32),
            trunc_goal=cat(tgoal_l, (0, 2), np.float32), trunc_vel=cat(tvel_l, (0, 2), np.float32),
            last_scans=obs.scans.copy(), last_goal=obs.goal.copy(), last_vel=obs.vel.copy(),
            stats=EpisodeStats(list(sim.group_names), counts, ep_returns, group_returns, lengths),
            steps=steps, num_samples=total,
            shield_target=buf_tgt[:total] if self.shield_labels else None,
            shield_mask=buf_msk[:total] if self.shield_labels else None,
            group=buf_grp[:total],
            term_sums=term_sums,
        )
        ro.collect_s = time.perf_counter() - t0
        return ro
