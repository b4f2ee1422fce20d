"""Fast inference of a trained policy: what evaluation, the demo and the ROS policy node use.

:class:`LearnedPolicy` loads a model directory (:mod:`drl_maca.rl.model_io`), applies the saved
observation normaliser and returns clipped actions for a batch of robots. Backends:

``"torch"``
    eager PyTorch under ``torch.inference_mode`` (the reference).
``"torchscript"``
    the same graph traced and frozen with ``torch.jit`` (deprecated by PyTorch; kept for the
    benchmark comparison, never chosen by ``"auto"``).
``"onnx"``
    an ONNX graph built from the weights (:func:`drl_maca.rl.export.build_onnx`) run by ONNX
    Runtime; checked against torch (max |diff| <= 1e-5) when the policy is created.
``"auto"`` (default)
    ``"onnx"`` when onnxruntime is importable and the check passes, else ``"torch"`` (with a
    ``RuntimeWarning`` and ``fallback_reason``). On the 2-core development machine
    ``drl-maca bench policy --robots 10`` measured ONNX Runtime ~2x faster than this module's
    torch eager path at the median, with far shorter tails under load (torch's OpenMP threads
    stall when the cores are shared); see the bench output for each backend.

Robustness: a row with any non-finite input (NaN / inf in its scans, goal or vel) gets the
zero action (stop; v = 0, w = 0) and does not affect the other rows; ``act`` never raises
because of values, only for wrong shapes (``ValueError`` naming the shape). Note that ROS
``LaserScan`` reports "no return" as +inf (REP 117): callers must replace it by the laser's
``range_max`` (as the simulator does) before calling :meth:`LearnedPolicy.act`.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from torch import nn

from .model_io import load_model
from .network import PolicyNet
from .normalizer import ObsNormalizer

BACKENDS = ("auto", "torch", "torchscript", "onnx")


class DeterministicActor(nn.Module):
    """raw observation -> normalise (saved statistics) -> policy mean -> clip to the bounds.

    An inference copy of a :class:`PolicyNet`: the same computation as
    ``clip(policy(*normalizer.normalize_torch(...)))``, but the fully connected layers keep
    their weights transposed and contiguous and run as ``addmm``, which MKL executes ~2.4x
    faster than ``F.linear`` for the 10 x 4032 x 256 first layer on this CPU. The weights are
    copied at construction (later changes to ``policy`` are not seen).
    """

    def __init__(self, policy: PolicyNet, normalizer: ObsNormalizer):
        super().__init__()
        self.clip = float(normalizer.clip)
        self.v_max = float(policy.v_max)
        self.w_max = float(policy.w_max)
        self.v_scale = float(policy.v_gain) * self.v_max  # mean v = sigmoid(.) * v_scale
        p = normalizer.transform_params()
        for g in normalizer.groups:
            self.register_buffer(f"{g}_mean", torch.from_numpy(p[g][0].copy()))
            self.register_buffer(f"{g}_std", torch.from_numpy(p[g][1].copy()))
        #: the floor [m] of the inverse-range channels, None without them
        self.inverse_floor = normalizer.inverse_floor
        sd = {k: v.detach().to("cpu", torch.float32).clone() for k, v in
              policy.state_dict().items()}
        self.register_buffer("conv1_w", sd["conv1.weight"].contiguous())
        self.register_buffer("conv1_b", sd["conv1.bias"])
        self.register_buffer("conv2_w", sd["conv2.weight"].contiguous())
        self.register_buffer("conv2_b", sd["conv2.bias"])
        for name in ("fc1", "fc2", "head"):
            self.register_buffer(f"{name}_wt", sd[f"{name}.weight"].t().contiguous())
            self.register_buffer(f"{name}_b", sd[f"{name}.bias"])
        self.register_buffer("act_lo", torch.tensor([0.0, -self.w_max], dtype=torch.float32))
        self.register_buffer("act_hi", torch.tensor([self.v_max, self.w_max],
                                                    dtype=torch.float32))

    def forward(self, scans: torch.Tensor, goal: torch.Tensor, vel: torch.Tensor) -> torch.Tensor:
        s = torch.clamp((scans - self.scan_mean) / self.scan_std, -self.clip, self.clip)
        if self.inverse_floor is not None:
            inv = 1.0 / scans.clamp_min(self.inverse_floor)
            s = torch.cat((s, torch.clamp((inv - self.scan_inv_mean) / self.scan_inv_std, -self.clip, self.clip)), dim=1)
        g = torch.clamp((goal - self.goal_mean) / self.goal_std, -self.clip, self.clip)
        v = torch.clamp((vel - self.vel_mean) / self.vel_std, -self.clip, self.clip)
        x = torch.relu(torch.nn.functional.conv1d(s, self.conv1_w, self.conv1_b, stride=2))
        x = torch.relu(torch.nn.functional.conv1d(x, self.conv2_w, self.conv2_b, stride=2))
        x = torch.relu(torch.addmm(self.fc1_b, x.flatten(1), self.fc1_wt))
        x = torch.relu(torch.addmm(self.fc2_b, torch.cat((x, g, v), dim=1), self.fc2_wt))
        out = torch.addmm(self.head_b, x, self.head_wt)
        mean = torch.cat((torch.sigmoid(out[:, 0:1]) * self.v_scale,
                          torch.tanh(out[:, 1:2]) * self.w_max), dim=1)
        return torch.maximum(torch.minimum(mean, self.act_hi), self.act_lo)


def reference_actions(policy: PolicyNet, normalizer: ObsNormalizer, scans: np.ndarray,
                      goal: np.ndarray, vel: np.ndarray) -> np.ndarray:
    """``clip(policy(normalize(obs)))`` with the training modules themselves (the reference
    every inference backend is checked against)."""
    ns, ng, nv = normalizer.normalize(scans, goal, vel)
    with torch.inference_mode():
        mean = policy(torch.from_numpy(ns), torch.from_numpy(ng), torch.from_numpy(nv))
    lo = np.array([0.0, -policy.w_max], np.float32)
    hi = np.array([policy.v_max, policy.w_max], np.float32)
    return np.clip(mean.numpy(), lo, hi)


def _check_args(backend, threads) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if threads is not None and (isinstance(threads, bool) or int(threads) != threads
                                or threads < 1):
        raise ValueError(f"threads must be a positive integer or None, got {threads!r}")


class LearnedPolicy:
    """A trained policy ready to act.

    Args:
        model_dir: model directory written by :func:`drl_maca.rl.model_io.save_model`.
        deterministic: True -> the action mean; False -> a sample of the policy's Gaussian
            (drawn from this object's own ``np.random.Generator(seed)``), clipped.
        seed: seed of the sampling generator (unused when deterministic).
        backend: ``"auto"``, ``"torch"``, ``"torchscript"`` or ``"onnx"`` (see module doc).
        threads: intra-op threads. For ``"onnx"`` it sets the session's thread count (default:
            ONNX Runtime's choice, one per core). For the torch backends it calls
            ``torch.set_num_threads`` (process-wide!) only when given.
        spin: ONNX Runtime worker threads spin-wait between calls: ~0.1-0.15 ms faster for
            10 robots on an idle 2-core machine, but one core is kept busy all the time (the
            simulator or the other robots' nodes lose it) and tails grow when cores are
            shared. Default False; see :func:`drl_maca.rl.export.make_session`.

    Attributes:
        laser: the laser description the policy was trained with (beams, fov_rad, range_max,
            offset); a real robot must present its scans the same way.
        v_max, w_max: action bounds [m/s], [rad/s]; actions lie in [0, v_max] x [-w_max, w_max].
        backend: the backend actually used (``"auto"`` resolved).
        num_beams, frames: expected scan shape (frames, num_beams).
        meta: the training metadata saved with the model.
        verify_error: max |onnx - torch| measured at creation (onnx backend only).
        fallback_reason: why ``"auto"`` fell back to torch (None if it did not).
    """

    def __init__(self, model_dir, deterministic: bool = True, seed: int = 0,
                 backend: str = "auto", threads: Optional[int] = None, spin: bool = False):
        _check_args(backend, threads)
        loaded = load_model(model_dir)
        self._init(loaded.policy, loaded.normalizer, loaded.laser, loaded.meta,
                   deterministic, seed, backend, threads, spin)

    @classmethod
    def from_modules(cls, policy: PolicyNet, normalizer: ObsNormalizer,
                     deterministic: bool = True, seed: int = 0, backend: str = "auto",
                     threads: Optional[int] = None, laser: Optional[dict] = None,
                     meta: Optional[dict] = None, spin: bool = False) -> "LearnedPolicy":
        """Build from in-memory networks (e.g. during training, or benchmarks); they are
        copied, so later training steps do not change this policy."""
        _check_args(backend, threads)
        self = cls.__new__(cls)
        state = ObsNormalizer(**{k: v for k, v in normalizer.config().items()
                                 if k != "granularity"})
        state.load_state_dict(normalizer.state_dict())
        pol = PolicyNet(policy.num_beams, policy.frames, policy.v_max, policy.w_max,
                        init_log_std=policy.init_log_std, v_gain=policy.v_gain,
                        inverse=policy.inverse, _skip_init=True)
        pol.load_state_dict(policy.state_dict())
        self._init(pol.eval(), state, laser or {}, meta or {}, deterministic, seed, backend,
                   threads, spin)
        return self

    # ------------------------------------------------------------------ setup
    def _init(self, policy, normalizer, laser, meta, deterministic, seed, backend, threads,
              spin):
        self.policy = policy.to("cpu").eval()
        for p in self.policy.parameters():
            p.requires_grad_(False)
        self.normalizer = normalizer
        self.normalizer.frozen = True
        self.laser = dict(laser)
        self.meta = dict(meta)
        self.v_max = float(policy.v_max)
        self.w_max = float(policy.w_max)
        self.num_beams = int(policy.num_beams)
        self.frames = int(policy.frames)
        self.deterministic = bool(deterministic)
        self._rng = np.random.default_rng(seed)
        self._std = np.exp(policy.log_std.detach().cpu().numpy().astype(np.float64))
        self._lo = np.array([0.0, -self.w_max], np.float32)
        self._hi = np.array([self.v_max, self.w_max], np.float32)
        self.threads = threads
        self.spin = bool(spin)
        self.verify_error = None
        self.fallback_reason = None
        if threads is not None and backend in ("torch", "torchscript"):
            torch.set_num_threads(int(threads))
        if backend in ("auto", "onnx"):
            try:
                self._setup_onnx(threads, self.spin)
                self.backend = "onnx"
                return
            except Exception as e:  # onnxruntime missing / failing: torch is always there
                if backend == "onnx":
                    raise RuntimeError(f"ONNX Runtime backend unavailable: {e}") from e
                import warnings

                self.fallback_reason = f"{type(e).__name__}: {e}"
                warnings.warn(f"LearnedPolicy: ONNX Runtime unavailable ({self.fallback_reason})"
                              "; using the slower torch backend", RuntimeWarning, stacklevel=3)
            backend = "torch"
        self._actor = DeterministicActor(self.policy, self.normalizer).eval()
        if backend == "torchscript":
            self._setup_torchscript()
        else:
            self._run = self._run_torch
        self.backend = backend

    def _setup_onnx(self, threads, spin):
        from .export import VERIFY_ATOL, build_onnx, make_session, verify_session

        session = make_session(build_onnx(self.policy, self.normalizer).SerializeToString(),
                               threads, allow_spinning=spin)
        err = verify_session(session, self.policy, self.normalizer)
        if not err <= VERIFY_ATOL:
            raise RuntimeError(f"ONNX graph disagrees with torch (max |diff| {err:.3g})")
        self.verify_error = err
        self._session = session
        self._run = self._run_onnx

    def _setup_torchscript(self):
        import warnings

        ex = (torch.zeros(2, self.frames, self.num_beams), torch.zeros(2, 2), torch.zeros(2, 2))
        with warnings.catch_warnings():  # torch.jit is deprecated; kept as a bench comparison
            warnings.simplefilter("ignore", DeprecationWarning)
            with torch.inference_mode():
                traced = torch.jit.trace(self._actor, ex, check_trace=False)
            self._script = torch.jit.freeze(traced.eval())
        self._run = self._run_script

    # ------------------------------------------------------------------ backends
    def _run_torch(self, scans, goal, vel) -> np.ndarray:
        with torch.inference_mode():
            out = self._actor(torch.from_numpy(scans), torch.from_numpy(goal),
                              torch.from_numpy(vel))
        return out.numpy()

    def _run_script(self, scans, goal, vel) -> np.ndarray:
        with torch.inference_mode():
            out = self._script(torch.from_numpy(scans), torch.from_numpy(goal),
                               torch.from_numpy(vel))
        return out.numpy()

    def _run_onnx(self, scans, goal, vel) -> np.ndarray:
        return self._session.run(["action"], {"scans": scans, "goal": goal, "vel": vel})[0]

    # ------------------------------------------------------------------ public
    def _as_input(self, x, name: str, shape_tail: tuple) -> np.ndarray:
        try:
            a = np.ascontiguousarray(x, dtype=np.float32)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name} must be a numeric array: {e}") from e
        if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
            want = "(N, " + ", ".join(str(s) for s in shape_tail) + ")"
            raise ValueError(f"{name} must have shape {want}, got {a.shape}")
        return a

    def act(self, scans, goal, vel) -> np.ndarray:
        """Actions (N, 2) float32 in [0, v_max] x [-w_max, w_max].

        Args:
            scans: (N, frames, beams) raw ranges [m], oldest frame first.
            goal: (N, 2) goal (distance [m], angle [rad]) in the robot frame.
            vel: (N, 2) last command (v [m/s], w [rad/s]).

        Rows with non-finite input get (0, 0). Raises ValueError only for wrong shapes.
        """
        scans = self._as_input(scans, "scans", (self.frames, self.num_beams))
        goal = self._as_input(goal, "goal", (2,))
        vel = self._as_input(vel, "vel", (2,))
        n = scans.shape[0]
        if goal.shape[0] != n or vel.shape[0] != n:
            raise ValueError(f"scans, goal and vel must have the same number of rows, got "
                             f"{scans.shape}, {goal.shape}, {vel.shape}")
        if n == 0:
            return np.zeros((0, 2), np.float32)
        ok = (np.isfinite(scans.reshape(n, -1)).all(axis=1) & np.isfinite(goal).all(axis=1)
              & np.isfinite(vel).all(axis=1))
        all_ok = bool(ok.all())
        if not all_ok:  # keep the batch shape; bad rows are computed on zeros and discarded
            scans, goal, vel = scans.copy(), goal.copy(), vel.copy()
            scans[~ok] = 0.0
            goal[~ok] = 0.0
            vel[~ok] = 0.0
        out = np.asarray(self._run(scans, goal, vel), dtype=np.float32)  # fresh array
        if not self.deterministic:
            out += (self._rng.standard_normal((n, 2)) * self._std).astype(np.float32)
        np.clip(out, self._lo, self._hi, out=out)
        bad = ~np.isfinite(out).all(axis=1)
        if not all_ok:
            bad |= ~ok
        if bad.any():
            out[bad] = 0.0
        return out

    def reseed(self, seed: int) -> None:
        """Restart the sampling generator (stochastic mode) from ``seed``."""
        self._rng = np.random.default_rng(seed)
