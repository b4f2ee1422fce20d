"""Running observation normaliser (paper Sec. IV-A: "normalized by subtracting the mean and
dividing by the standard deviation using the statistics aggregated over the course of the
entire training").

Statistic granularity (the paper does not state it):

* scans: one mean/variance **per beam**, shared by the 3 frames (``scan_granularity="beam"``,
  the default). The frames are the same sensor delayed by 0.1 s and 0.2 s, so their per-beam
  distributions are identical; pooling them gives 3x the samples. Per-beam (rather than one
  scalar) follows the per-element running normalisation of the PPO implementations of the
  paper's time (OpenAI baselines ``RunningMeanStd(shape=ob_shape)``) and lets the network see
  "shorter than usual at this bearing" (beams ahead of a robot are short much more often than
  beams to its sides). ``scan_granularity="scalar"`` pools every beam into one statistic
  instead, which keeps the convolution's shift equivariance exact; it is an ablation switch.
* goal (distance, angle) and vel (v, w): one statistic per component (they have different
  units).

Statistics are accumulated in float64 with the parallel (Chan et al.) update, so the result
equals the mean / population variance of all data ever fed, in any batching. The applied
transform is ``clip((x - mean) / std, -clip, clip)`` in float32 with
``std = max(sqrt(var + eps), min_std)``; ``min_std`` (1 cm, 0.01 rad, 0.01 m/s by default; every
input is in SI units) keeps a beam that was constant during training (e.g. always max range)
from turning centimetre deviations into +-clip. Before the first update the transform is the
identity (mean 0, std 1).

Inverse-range channels (``inverse_floor`` set; not in the paper, session 38): every scan value
``r`` also gives ``1 / max(r, inverse_floor)`` [1/m] with its own per-beam statistics (group
``scan_inv``), and :meth:`ObsNormalizer.normalize` returns the scans as ``2 * frames`` channels
(the normalised ranges, then the normalised inverse ranges) for a network built with
``inverse=True``. A range of 5 m and one of 6 m differ by 0.03 / m there, 0.2 m and 0.3 m by 1.7
/ m: the near field that decides a collision is spread out instead of squeezed into a few
hundredths of the ranges' spread.

Rows with a non-finite value in any input are skipped by :meth:`ObsNormalizer.update` (and
counted in ``rows_skipped``) so one bad reading cannot poison the statistics forever. When
``frozen`` is True, :meth:`update` does nothing (inference / evaluation). ``frozen`` is not part
of the saved state.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple

import numpy as np

SCAN_GRANULARITIES = ("beam", "scalar")
_GROUPS = ("scan", "goal", "vel")
_INVERSE = "scan_inv"
#: Rows per float64 block in :meth:`ObsNormalizer.update` (2048 x 3 x 512 x 8 B = 25 MB).
_CHUNK = 2048


def _granularity_string(scan_granularity: str) -> str:
    scan = "per_beam_shared_by_frames" if scan_granularity == "beam" else "scalar"
    return f"scan:{scan};goal:per_component;vel:per_component"


class ObsNormalizer:
    """Running mean/std normaliser of (scans, goal, vel).

    Args:
        num_beams: beams per scan frame (512).
        frames: scan frames per observation (3).
        clip: normalised values are clipped to ``[-clip, clip]``.
        eps: added to the variance before the square root.
        min_std: lower bound of the std applied (same for every component, SI units).
        scan_granularity: ``"beam"`` (per-beam statistics shared by the frames) or
            ``"scalar"`` (one statistic for all scan values).
        inverse_floor: None (the paper) or the floor [m] of the inverse-range channels
            ``1 / max(r, inverse_floor)`` (see the module docstring).

    Attributes:
        frozen: when True, :meth:`update` is a no-op.
        rows_skipped: number of rows :meth:`update` ignored because of non-finite values.
    """

    def __init__(self, num_beams: int = 512, frames: int = 3, clip: float = 10.0,
                 eps: float = 1e-8, min_std: float = 1e-2, scan_granularity: str = "beam",
                 inverse_floor: Optional[float] = None):
        if int(num_beams) != num_beams or num_beams < 1:
            raise ValueError(f"num_beams must be a positive integer, got {num_beams!r}")
        if int(frames) != frames or frames < 1:
            raise ValueError(f"frames must be a positive integer, got {frames!r}")
        if not (np.isfinite(clip) and clip > 0):
            raise ValueError(f"clip must be a finite positive number, got {clip!r}")
        if not (np.isfinite(eps) and eps >= 0):
            raise ValueError(f"eps must be a finite number >= 0, got {eps!r}")
        if not (np.isfinite(min_std) and min_std >= 0):
            raise ValueError(f"min_std must be a finite number >= 0, got {min_std!r}")
        if eps == 0 and min_std == 0:
            raise ValueError("eps and min_std cannot both be 0 (division by a zero std)")
        if scan_granularity not in SCAN_GRANULARITIES:
            raise ValueError(f"scan_granularity must be one of {SCAN_GRANULARITIES}, "
                             f"got {scan_granularity!r}")
        if inverse_floor is not None and (isinstance(inverse_floor, bool) or not isinstance(inverse_floor, (int, float))
                                          or not (np.isfinite(inverse_floor) and inverse_floor > 0)):
            raise ValueError(f"inverse_floor must be None (no inverse-range channels) or a finite range > 0 "
                             f"[m] (e.g. 0.1), got {inverse_floor!r}")
        self.num_beams = int(num_beams)
        self.frames = int(frames)
        self.inverse_floor = None if inverse_floor is None else float(inverse_floor)
        #: the statistics kept: scan, goal, vel (and scan_inv with inverse channels)
        self.groups = _GROUPS + ((_INVERSE,) if self.inverse_floor is not None else ())
        self.clip = float(clip)
        self.eps = float(eps)
        self.min_std = float(min_std)
        self.scan_granularity = scan_granularity
        self.frozen = False
        self.rows_skipped = 0
        scan_dim = self.num_beams if scan_granularity == "beam" else 1
        self._shapes = {"scan": (scan_dim,), "goal": (2,), "vel": (2,), _INVERSE: (scan_dim,)}
        self._mean: Dict[str, np.ndarray] = {}
        self._var: Dict[str, np.ndarray] = {}
        self._count: Dict[str, float] = {}
        for g in self.groups:
            self._mean[g] = np.zeros(self._shapes[g], np.float64)
            self._var[g] = np.ones(self._shapes[g], np.float64)
            self._count[g] = 0.0
        self._cache = None

    # ------------------------------------------------------------------ description
    @property
    def granularity(self) -> str:
        """Human/JSON description of the statistic granularity."""
        return _granularity_string(self.scan_granularity)

    @property
    def scan_channels(self) -> int:
        """Channels of the normalised scans: ``frames``, ``2 * frames`` with inverse ranges."""
        return self.frames * (2 if self.inverse_floor is not None else 1)

    def config(self) -> dict:
        """Constructor arguments (JSON-serialisable), as stored in model.json."""
        out = {"num_beams": self.num_beams, "frames": self.frames, "clip": self.clip,
               "eps": self.eps, "min_std": self.min_std,
               "scan_granularity": self.scan_granularity, "granularity": self.granularity}
        if self.inverse_floor is not None:
            out["inverse_floor"] = self.inverse_floor
        return out

    def inverse(self, scans):
        """``1 / max(scans, inverse_floor)`` [1/m] (numpy or torch, the input's type)."""
        if isinstance(scans, np.ndarray):
            return 1.0 / np.maximum(scans, scans.dtype.type(self.inverse_floor))  # the input's precision
        return 1.0 / scans.clamp_min(self.inverse_floor)

    def with_inverse(self, inverse_floor: float, scans: Optional[np.ndarray] = None) -> "ObsNormalizer":
        """A copy with inverse-range channels (``inverse_floor`` [m]) and every statistic kept;
        the inverse ranges' statistics from ``scans`` (B, frames, beams) when given (the
        distillation: the other statistics stay those the weights were trained with), else
        empty (a trainer's updates fill them). ValueError if this one has them already."""
        if self.inverse_floor is not None:
            raise ValueError("the normaliser already has inverse-range channels")
        import copy

        other = copy.deepcopy(self)
        ref = ObsNormalizer(self.num_beams, self.frames, inverse_floor=inverse_floor)  # validates
        other.inverse_floor, other.groups = ref.inverse_floor, ref.groups
        other._mean[_INVERSE] = np.zeros(self._shapes[_INVERSE], np.float64)
        other._var[_INVERSE] = np.ones(self._shapes[_INVERSE], np.float64)
        other._count[_INVERSE] = 0.0
        other._cache = None
        if scans is not None:
            s = np.asarray(scans)
            other._check(s, np.zeros((len(s), 2)), np.zeros((len(s), 2)))
            for i in range(0, len(s), _CHUNK):
                part = s[i:i + _CHUNK].astype(np.float64)
                part = part[np.isfinite(part.reshape(len(part), -1)).all(axis=1)]
                other._merge(_INVERSE, other._flat(other.inverse(part)))
        return other

    def with_frames(self, frames: int) -> "ObsNormalizer":
        """A copy for observations of ``frames`` stacked scans, with the same statistics (both
        granularities share the scan statistics between frames, so they carry over)."""
        if int(frames) != frames or frames < 1:
            raise ValueError(f"frames must be a positive integer, got {frames!r}")
        import copy

        other = copy.deepcopy(self)
        other.frames = int(frames)
        other._cache = None
        return other

    @property
    def count(self) -> float:
        """Number of observations (rows) aggregated so far."""
        return self._count["goal"]

    def mean(self, group: str) -> np.ndarray:
        """Running mean (float64 copy) of ``"scan"``, ``"goal"`` or ``"vel"``."""
        return self._mean[group].copy()

    def var(self, group: str) -> np.ndarray:
        """Running population variance (float64 copy) of a group."""
        return self._var[group].copy()

    # ------------------------------------------------------------------ update
    def _check(self, scans, goal, vel) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        scans = np.asarray(scans)
        goal = np.asarray(goal)
        vel = np.asarray(vel)
        if scans.ndim != 3 or scans.shape[1:] != (self.frames, self.num_beams):
            raise ValueError(f"scans must have shape (B, {self.frames}, {self.num_beams}), "
                             f"got {scans.shape}")
        b = scans.shape[0]
        if goal.shape != (b, 2):
            raise ValueError(f"goal must have shape ({b}, 2) to match scans, got {goal.shape}")
        if vel.shape != (b, 2):
            raise ValueError(f"vel must have shape ({b}, 2) to match scans, got {vel.shape}")
        return scans, goal, vel

    def _merge(self, group: str, batch: np.ndarray) -> None:
        """Chan et al. parallel update with a batch (n, dims...) reduced over axis 0."""
        n = float(batch.shape[0])
        if n == 0:
            return
        b_mean = batch.mean(axis=0)
        b_var = batch.var(axis=0)
        c = self._count[group]
        tot = c + n
        delta = b_mean - self._mean[group]
        if c == 0:
            new_mean, new_var = b_mean, b_var
        else:
            new_mean = self._mean[group] + delta * (n / tot)
            m2 = self._var[group] * c + b_var * n + delta * delta * (c * n / tot)
            new_var = m2 / tot
        self._mean[group] = np.asarray(new_mean, np.float64).reshape(self._shapes[group])
        self._var[group] = np.asarray(new_var, np.float64).reshape(self._shapes[group])
        self._count[group] = tot

    def update(self, scans: np.ndarray, goal: np.ndarray, vel: np.ndarray) -> None:
        """Aggregate a batch: scans (B, frames, beams), goal (B, 2), vel (B, 2).

        No-op when ``frozen``. Rows with any non-finite value are skipped.
        """
        if self.frozen:
            return
        scans, goal, vel = self._check(scans, goal, vel)
        b = scans.shape[0]
        if b > _CHUNK:  # bounded float64 temporaries; Chan's merge makes chunking exact
            for i in range(0, b, _CHUNK):
                self.update(scans[i:i + _CHUNK], goal[i:i + _CHUNK], vel[i:i + _CHUNK])
            return
        if b == 0:
            return
        scans = scans.astype(np.float64, copy=False)
        goal = goal.astype(np.float64, copy=False)
        vel = vel.astype(np.float64, copy=False)
        ok = (np.isfinite(scans.reshape(b, -1)).all(axis=1) & np.isfinite(goal).all(axis=1)
              & np.isfinite(vel).all(axis=1))
        if not ok.all():
            self.rows_skipped += int(b - ok.sum())
            scans, goal, vel = scans[ok], goal[ok], vel[ok]
        self._merge("scan", self._flat(scans))
        self._merge("goal", goal)
        self._merge("vel", vel)
        if self.inverse_floor is not None:
            self._merge(_INVERSE, self._flat(self.inverse(scans)))
        self._cache = None

    def _flat(self, scans: np.ndarray) -> np.ndarray:
        """(B, frames, beams) -> the rows of the scan statistic (per beam or one scalar)."""
        return scans.reshape(-1, self.num_beams if self.scan_granularity == "beam" else 1)

    # ------------------------------------------------------------------ transform
    def transform_params(self) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
        """float32 (mean, std) per group, shaped to broadcast: scan (beams or 1,), goal/vel (2,).

        These are exactly the constants :meth:`normalize`, :meth:`normalize_torch` and the
        ONNX export use.
        """
        if self._cache is None:
            params = {}
            for g in self.groups:
                std = np.maximum(np.sqrt(self._var[g] + self.eps), self.min_std)
                params[g] = (self._mean[g].astype(np.float32), std.astype(np.float32))
            self._cache = {"np": params, "torch": None}
        return self._cache["np"]

    def normalize(self, scans, goal, vel) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Normalised float32 copies of (scans (B, F, beams), goal (B, 2), vel (B, 2)); with
        inverse channels the scans come back as (B, 2F, beams)."""
        scans, goal, vel = self._check(scans, goal, vel)
        p = self.transform_params()
        out = []
        for g, x in zip(_GROUPS, (scans, goal, vel)):
            m, s = p[g]
            y = (x.astype(np.float32, copy=False) - m) / s
            np.clip(y, -self.clip, self.clip, out=y)
            out.append(y)
        if self.inverse_floor is not None:
            m, s = p[_INVERSE]
            y = (self.inverse(scans.astype(np.float32, copy=False)) - m) / s
            np.clip(y, -self.clip, self.clip, out=y)
            out[0] = np.concatenate((out[0], y), axis=1)
        return tuple(out)

    def torch_params(self):
        """float32 CPU tensors (mean, std) per group (cached; invalidated by updates)."""
        import torch

        p = self.transform_params()
        if self._cache["torch"] is None:
            self._cache["torch"] = {g: (torch.from_numpy(m.copy()), torch.from_numpy(s.copy()))
                                    for g, (m, s) in p.items()}
        return self._cache["torch"]

    def normalize_torch(self, scans, goal, vel):
        """Tensor version of :meth:`normalize` (float32 result on the inputs' device)."""
        import torch

        if scans.dim() != 3 or tuple(scans.shape[1:]) != (self.frames, self.num_beams):
            raise ValueError(f"scans must have shape (B, {self.frames}, {self.num_beams}), "
                             f"got {tuple(scans.shape)}")
        b = scans.shape[0]
        for name, x in (("goal", goal), ("vel", vel)):
            if tuple(x.shape) != (b, 2):
                raise ValueError(f"{name} must have shape ({b}, 2) to match scans, "
                                 f"got {tuple(x.shape)}")
        p = self.torch_params()
        out = []
        for g, x in zip(_GROUPS, (scans, goal, vel)):
            m, s = p[g]
            x = x.to(torch.float32)
            y = (x - m.to(x.device)) / s.to(x.device)
            out.append(torch.clamp(y, -self.clip, self.clip))
        if self.inverse_floor is not None:
            m, s = p[_INVERSE]
            x = self.inverse(scans.to(torch.float32))
            y = torch.clamp((x - m.to(x.device)) / s.to(x.device), -self.clip, self.clip)
            out[0] = torch.cat((out[0], y), dim=1)
        return tuple(out)

    # ------------------------------------------------------------------ state
    def state_dict(self) -> Dict[str, np.ndarray]:
        """float64 arrays: ``{scan,goal,vel}_{mean,var,count}`` (counts are shape (1,)), and
        ``scan_inv_*`` with inverse channels."""
        d = {}
        for g in self.groups:
            d[f"{g}_mean"] = self._mean[g].copy()
            d[f"{g}_var"] = self._var[g].copy()
            d[f"{g}_count"] = np.array([self._count[g]], np.float64)
        return d

    def expected_shapes(self) -> Dict[str, tuple]:
        """Shape of every array of :meth:`state_dict`."""
        d = {}
        for g in self.groups:
            d[f"{g}_mean"] = self._shapes[g]
            d[f"{g}_var"] = self._shapes[g]
            d[f"{g}_count"] = (1,)
        return d

    def load_state_dict(self, d: Dict[str, np.ndarray]) -> None:
        """Restore statistics saved by :meth:`state_dict`; validates names, shapes and values."""
        expected = self.expected_shapes()
        missing = sorted(set(expected) - set(d))
        if missing:
            raise ValueError(f"normaliser state is missing {missing}")
        unexpected = sorted(set(d) - set(expected))
        if unexpected:
            raise ValueError(f"normaliser state has unexpected entries {unexpected}")
        new = {}
        for k, shape in expected.items():
            a = np.asarray(d[k], dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"normaliser state {k!r} has shape {a.shape}, expected {shape} "
                                 f"(num_beams={self.num_beams}, "
                                 f"scan_granularity={self.scan_granularity!r})")
            if not np.isfinite(a).all():
                raise ValueError(f"normaliser state {k!r} contains non-finite values")
            if (k.endswith("_var") or k.endswith("_count")) and (a < 0).any():
                raise ValueError(f"normaliser state {k!r} contains negative values")
            new[k] = a.copy()
        for g in self.groups:
            self._mean[g] = new[f"{g}_mean"]
            self._var[g] = new[f"{g}_var"]
            self._count[g] = float(new[f"{g}_count"][0])
        self._cache = None
