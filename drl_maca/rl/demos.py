"""Demonstration datasets: recorded (observation, action) pairs to imitate inside PPO.

A :class:`DemoSet` holds what a robot saw (its stacked scans, its goal and its own velocity,
exactly as the simulator hands them to the policy) and the action a demonstrator took there.
``drl-maca demos`` records one (:mod:`drl_maca.eval.demos`: for instance the privileged
look-ahead planner's own decisions in the corridor family); ``PPOConfig.demo_path`` /
``demo_imitation`` pull the policy towards its actions in every minibatch of the PPO update (a
dataset teacher, beside the rollout's own samples). Not in the paper.

The file is a NumPy ``.npz`` (compressed) with the arrays ``scans`` (N, frames, beams) [m],
``goal`` (N, 2), ``vel`` (N, 2), ``action`` (N, 2) (v [m/s], w [rad/s]) and ``meta``, a JSON
string: ``format`` (:data:`FORMAT`), the laser and the action bounds the observations were
made with (``frames``, ``beams``, ``range_max``, ``fov``, ``laser_offset``, ``v_max``,
``w_max``, ``dt``), and where they came from (``source``: the demonstrator, scenarios, seeds).
It is read with ``allow_pickle=False``: loading one runs no code.

Recorded with ``drl-maca demos --teacher nh-orca`` (session 45) the file also holds
``teacher`` (N, 2), the action NH-ORCA would take in each state on the ground truth of every
robot (privileged: a label for ``drl-maca distill``'s pace labels, never an input), and
``clearance`` (N,), the robot's distance [m] to the nearest static obstacle (:data:`FAR`
where the scenario has none); ``meta["teacher"]`` names the teacher. With ``--teacher swirl``
(session 47) ``teacher`` is the privileged swirl's action (every robot of an antipodal circle on
an arc bulging to its left: :class:`~drl_maca.eval.policies.SwirlController`), a label for the
teach labels, and NaN NaN in every state of a scenario that is not such a circle; so are
``swirl-replan`` (session 48: the arc re-planned at every step) and ``swirl-orca`` (session 49:
NH-ORCA with the re-planned swirl as every robot's preferred velocity, which gives way).
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, List, Optional, Sequence

import numpy as np

#: ``meta["format"]`` of the files this module writes and reads.
FORMAT = "drl_maca.demos/1"

#: meta keys that describe the observations; two sets can be joined only where they agree.
LASER_KEYS = ("frames", "beams", "range_max", "fov", "laser_offset", "v_max", "w_max", "dt")

#: ``clearance`` [m] of a state whose scenario has no static obstacle (a finite stand-in for
#: "none": the arrays must be finite)
FAR = 1.0e3


@dataclass
class DemoSet:
    """Demonstrations; every array's leading axis is the sample."""

    scans: np.ndarray
    """(N, frames, beams) float32 stacked laser ranges [m], the oldest frame first."""
    goal: np.ndarray
    """(N, 2) float32 the goal as the policy sees it (the simulator's ``Observation.goal``)."""
    vel: np.ndarray
    """(N, 2) float32 the robot's own velocity as the policy sees it (``Observation.vel``)."""
    action: np.ndarray
    """(N, 2) float32 the demonstrator's action (v [m/s], w [rad/s])."""
    meta: dict = field(default_factory=dict)
    """The laser and bounds of the observations (:data:`LASER_KEYS`) and their ``source``."""
    teacher: Optional[np.ndarray] = None
    """(N, 2) float32 a privileged teacher's action in each state (``drl-maca demos --teacher``;
    ``meta["teacher"]`` names it; a NaN row where the teacher gives none: the swirl outside an
    antipodal circle), or None."""
    clearance: Optional[np.ndarray] = None
    """(N,) float32 distance [m] from the robot to the nearest static obstacle (:data:`FAR`
    where there is none), recorded with ``teacher``; both or neither."""

    def __post_init__(self):
        self.scans = np.ascontiguousarray(self.scans, dtype=np.float32)
        self.goal = np.ascontiguousarray(self.goal, dtype=np.float32)
        self.vel = np.ascontiguousarray(self.vel, dtype=np.float32)
        self.action = np.ascontiguousarray(self.action, dtype=np.float32)
        n = self.scans.shape[0] if self.scans.ndim == 3 else -1
        if n < 0:
            raise ValueError(f"DemoSet.scans must be (N, frames, beams), got shape {self.scans.shape}")
        if (self.teacher is None) != (self.clearance is None):
            raise ValueError("DemoSet.teacher and DemoSet.clearance come together (drl-maca demos --teacher "
                             "records both): give both or neither")
        keys = ["goal", "vel", "action"]
        if self.teacher is not None:
            self.teacher = np.ascontiguousarray(self.teacher, dtype=np.float32)
            self.clearance = np.ascontiguousarray(self.clearance, dtype=np.float32)
            keys.append("teacher")
            if self.clearance.shape != (n,):
                raise ValueError(f"DemoSet.clearance must be ({n},) for {n} samples, got shape "
                                 f"{self.clearance.shape}")
        for key in keys:
            a = getattr(self, key)
            if a.shape != (n, 2):
                raise ValueError(f"DemoSet.{key} must be ({n}, 2) for {n} samples, got shape {a.shape}")
        finite = ["scans", "goal", "vel", "action"] + (["clearance"] if self.clearance is not None else [])
        for key in finite:  # the teacher's rows may be NaN NaN (no label), checked below
            if not np.isfinite(getattr(self, key)).all():
                raise ValueError(f"DemoSet.{key} holds NaN or infinite values")
        if self.teacher is not None:
            nan = np.isnan(self.teacher)
            if (nan[:, 0] != nan[:, 1]).any() or np.isinf(self.teacher).any():
                raise ValueError("DemoSet.teacher holds infinite values or half-NaN rows: a row is an action or "
                                 "NaN NaN (no label there)")
        if self.clearance is not None and len(self.clearance) and self.clearance.min() < 0:
            raise ValueError("DemoSet.clearance holds negative distances")
        if not isinstance(self.meta, dict):
            raise ValueError(f"DemoSet.meta must be a dict, got {type(self.meta).__name__}")
        self.meta = {**self.meta, "format": FORMAT}
        missing = [k for k in LASER_KEYS if k not in self.meta]
        if missing:
            raise ValueError(f"DemoSet.meta lacks {missing}: record the laser and bounds the observations "
                             "were made with (drl_maca.eval.demos.collect_demos does)")
        if (int(self.meta["frames"]), int(self.meta["beams"])) != tuple(self.scans.shape[1:]):
            raise ValueError(f"DemoSet.meta says {self.meta['frames']} frames of {self.meta['beams']} beams, "
                             f"the scans are {self.scans.shape[1:]}")

    def __len__(self) -> int:
        return int(self.scans.shape[0])

    # ------------------------------------------------------------------ files
    def save(self, path) -> Path:
        """Write the set to ``path`` (``.npz``, compressed); returns the path."""
        path = Path(path)
        if path.suffix != ".npz":
            raise ValueError(f"a demonstration file must end in .npz, got {str(path)!r}")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        extra = {} if self.teacher is None else {"teacher": self.teacher, "clearance": self.clearance}
        np.savez_compressed(tmp, scans=self.scans, goal=self.goal, vel=self.vel, action=self.action,
                            meta=np.array(json.dumps(self.meta, sort_keys=True)), **extra)
        tmp.replace(path)  # a crash never leaves a half-written file under the name
        return path

    @classmethod
    def load(cls, path) -> "DemoSet":
        """Read a file written by :meth:`save` (no pickles: no code runs)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"demonstration file {str(path)!r} not found (record one with "
                                    "`drl-maca demos ... --out FILE.npz`)")
        try:  # allow_pickle=False: an object array (a pickle) is an error, never code
            with np.load(path, allow_pickle=False) as z:
                names = set(z.files)
                need = {"scans", "goal", "vel", "action", "meta"}
                if not need <= names:
                    raise KeyError(f"lacks {sorted(need - names)}")
                meta = json.loads(str(z["meta"]))
                arrays = {k: z[k] for k in ("scans", "goal", "vel", "action", "teacher", "clearance")
                          if k in names}
        except (OSError, EOFError, ValueError, KeyError) as exc:  # not an npz, damaged, pickled
            raise ValueError(f"{path}: not a readable demonstration file ({exc})") from None
        if not isinstance(meta, dict):
            raise ValueError(f"{path}: not a readable demonstration file (meta is not a JSON object)")
        if meta.get("format") != FORMAT:
            raise ValueError(f"{path}: format {meta.get('format')!r}, this version reads {FORMAT!r}")
        try:
            return cls(**arrays, meta=meta)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    @classmethod
    def load_many(cls, paths: str | Sequence[str]) -> "DemoSet":
        """The files of ``paths`` (a list, or one comma-separated string) joined (:meth:`concat`)."""
        return cls.concat([cls.load(p) for p in split_paths(paths)])

    @classmethod
    def concat(cls, sets: Iterable["DemoSet"]) -> "DemoSet":
        """One set of all of ``sets`` (same laser and bounds); ``meta["source"]`` lists theirs."""
        sets = list(sets)
        if not sets:
            raise ValueError("DemoSet.concat needs at least one set")
        ref = sets[0].meta
        for s in sets[1:]:
            diff = [k for k in LASER_KEYS if s.meta[k] != ref[k]]
            if diff:
                raise ValueError(f"demonstration sets differ in {diff} ({[s.meta[k] for k in diff]} against "
                                 f"{[ref[k] for k in diff]}): record them with the same laser and bounds")
        teachers = {(s.teacher is not None, str(s.meta.get("teacher"))) for s in sets}
        if len(teachers) != 1:
            names = sorted(name if on else "none" for on, name in teachers)
            raise ValueError(f"demonstration sets with different teachers' labels ({names}): "
                             "record every set with the same drl-maca demos --teacher (or none)")
        if len(sets) == 1:
            return sets[0]
        meta = {k: ref[k] for k in LASER_KEYS}
        meta["source"] = [s.meta.get("source") for s in sets]
        labels = {}
        if sets[0].teacher is not None:
            meta["teacher"] = ref.get("teacher")
            labels = {"teacher": np.concatenate([s.teacher for s in sets]),
                      "clearance": np.concatenate([s.clearance for s in sets])}
        return cls(np.concatenate([s.scans for s in sets]), np.concatenate([s.goal for s in sets]),
                   np.concatenate([s.vel for s in sets]), np.concatenate([s.action for s in sets]), meta,
                   **labels)

    # ------------------------------------------------------------------ checks
    def check_compatible(self, **laser) -> None:
        """Raise ValueError unless the set was recorded with ``laser`` (keys of :data:`LASER_KEYS`;
        the ones given are compared) and its actions lie within its bounds."""
        bad = []
        for k, v in laser.items():
            if k not in LASER_KEYS:
                raise KeyError(f"unknown laser key {k!r}; choose from {LASER_KEYS}")
            if not np.isclose(float(self.meta[k]), float(v), rtol=1e-6, atol=1e-9):
                bad.append(f"{k} {self.meta[k]} (the run: {v})")
        if bad:
            raise ValueError("the demonstrations were recorded with another laser or bounds: " + ", ".join(bad)
                             + "; record them again with a model of this run's laser")
        v_max, w_max = float(self.meta["v_max"]), float(self.meta["w_max"])
        tol = 1e-5
        if len(self) and (self.action[:, 0].min() < -tol or self.action[:, 0].max() > v_max + tol
                          or np.abs(self.action[:, 1]).max() > w_max + tol):
            raise ValueError(f"demonstrated actions outside the bounds v in [0, {v_max:g}] m/s, "
                             f"|w| <= {w_max:g} rad/s")

    def summary(self) -> dict:
        """Counts for logs: samples and the mean and spread of the actions."""
        return {"samples": len(self),
                "v_mean": float(self.action[:, 0].mean()) if len(self) else float("nan"),
                "w_mean": float(self.action[:, 1].mean()) if len(self) else float("nan"),
                "standing": float((np.abs(self.action).sum(1) == 0).mean()) if len(self) else float("nan")}


def split_paths(paths: str | Sequence[str]) -> List[str]:
    """``paths`` as a list (a comma-separated string split); ValueError when it names none."""
    if isinstance(paths, str):
        paths = [p.strip() for p in paths.split(",") if p.strip()]
    if not paths:
        raise ValueError("no demonstration file given")
    return [str(p) for p in paths]


def files_digest(paths: str | Sequence[str]) -> str:
    """SHA-256 over the bytes of the files of ``paths`` in order (a run's checkpoint keeps it,
    so that ``--resume`` can refuse demonstrations that changed)."""
    h = hashlib.sha256()
    for p in split_paths(paths):
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        h.update(b"\0")
    return h.hexdigest()


def laser_meta(config) -> dict:
    """The :data:`LASER_KEYS` of a :class:`~drl_maca.sim.SimConfig`."""
    return {"frames": int(config.frames), "beams": int(config.num_beams), "range_max": float(config.range_max),
            "fov": float(config.fov), "laser_offset": float(config.laser_offset), "v_max": float(config.v_max),
            "w_max": float(config.w_max), "dt": float(config.dt)}


def stack(parts: List[dict], meta: dict) -> DemoSet:
    """A set from per-episode dicts of arrays (``scans``, ``goal``, ``vel``, ``action``, and
    ``teacher`` with ``clearance`` where every part has them)."""
    if not parts:
        raise ValueError("no demonstrations to stack")
    labels = {k: np.concatenate([p[k] for p in parts]) for k in ("teacher", "clearance")
              if all(k in p for p in parts)}
    return DemoSet(*(np.concatenate([p[k] for p in parts]) for k in ("scans", "goal", "vel", "action")),
                   meta=meta, **labels)


def load_for_run(cfg, sim_config) -> tuple:
    """``(DemoSet, SHA-256)`` of ``cfg.demo_path`` (a :class:`~drl_maca.rl.config.PPOConfig`),
    checked against the run's :class:`~drl_maca.sim.SimConfig`: the same laser and bounds, the
    mount within ``cfg.laser_offset_jitter`` of ``cfg.laser_offset``; ValueError otherwise, or
    where the files hold no demonstrations."""
    demos = DemoSet.load_many(cfg.demo_path)
    if len(demos) == 0:
        raise ValueError(f"demo_path {cfg.demo_path!r} holds no demonstrations")
    # every key but the mount, which may differ by up to laser_offset_jitter (below)
    demos.check_compatible(**{k: v for k, v in laser_meta(sim_config).items() if k != "laser_offset"})
    mount, j = float(demos.meta["laser_offset"]), float(cfg.laser_offset_jitter)
    if abs(mount - float(cfg.laser_offset)) > j + 1e-6:
        raise ValueError(f"the demonstrations were recorded with the laser {mount:g} m ahead of the "
                         f"centre, the run's is {cfg.laser_offset:g} m (laser_offset_jitter {j:g}): "
                         "record them with a model of this run's laser mount")
    return demos, files_digest(cfg.demo_path)
