"""Conflict starts: training episodes that begin a few seconds before a collision.

Not in the paper (session 37). A *conflict bank* is a JSON file of layouts cut out of episodes
in which a model collided (``drl-maca conflicts``, :mod:`drl_maca.eval.conflicts`): every robot
of the episode ``lead`` steps before a collision, still driving, with its pose and goal there;
every robot that had already ended (arrived, collided) standing where it stood, as a disc
obstacle; the layout's walls and obstacles. :class:`ConflictGenerator` draws from a bank, so
that the stage-2 group ``train_conflicts`` (``PPOConfig.conflict_bank``) starts its episodes
in the situations where the policy fails, and PPO learns them on its own reward. The robots
start at rest (the simulator has no acceleration limit: the first action sets the speed) with
their scan stack filled with the first scan, as in every episode.

A bank's layouts have different numbers of driving robots; the group has a fixed count
(``train_conflicts:N``), so a draw adds *fillers*: lone robots far from the layout (10 m apart,
beyond each other's laser), each 4 m from a goal straight ahead, which arrive in about 4 s.

Pure numpy; never imports rclpy.
"""
from __future__ import annotations

import copy
import json
import math
import os
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np

from .scenario import DEFAULT_RADIUS, RobotSpec, Scenario, ScenarioError

#: ``format`` of a conflict-bank file, and its version.
BANK_FORMAT = "drl_maca/conflict-bank"
BANK_VERSION = 1
#: Scenario name of the conflict group (the stage-2 mix entry ``train_conflicts:N``).
CONFLICT_GROUP = "train_conflicts"
#: Filler robots: spacing [m], trip [m] and distance from the layout [m].
FILLER_PITCH = 10.0
FILLER_TRIP = 4.0
FILLER_MARGIN = 10.0
#: Jitter draws tried before a draw falls back to the exact layout (which was validated).
JITTER_TRIES = 10


def snapshot_scenario(layout: Scenario, pose: np.ndarray, active: np.ndarray,
                      name: str = CONFLICT_GROUP) -> Optional[Scenario]:
    """The layout ``layout`` as it stood at one step of an episode: ``pose`` (N, 3) every robot's
    x, y, theta then, ``active`` (N,) which robots still drove. The driving robots start there
    (their own footprint, goal and, for a non-cooperative one, speed), every other robot becomes
    a disc obstacle of its bounding radius where it stood; the training time limit of the
    remaining distances. None where no policy-driven robot still drives; raises
    :class:`~drl_maca.sim.scenario.ScenarioError` where the result is not a valid layout (a
    stopped robot on a driving robot's goal, say)."""
    from .scenarios import time_limit_for

    pose = np.asarray(pose, dtype=np.float64).reshape(-1, 3)
    active = np.asarray(active, dtype=bool).reshape(-1)
    if len(pose) != layout.num_robots or len(active) != layout.num_robots:
        raise ValueError(f"snapshot of {layout.name!r}: {layout.num_robots} robots, got {len(pose)} poses "
                         f"and {len(active)} flags")
    robots, parked, trips = [], [], []
    for r, p, a in zip(layout.robots, pose, active):
        if a:
            robots.append(RobotSpec(start=(float(p[0]), float(p[1]), float(p[2])), goal=tuple(map(float, r.goal)),
                                    shape=r.shape, radius=r.radius, size=r.size, vertices=r.vertices,
                                    noncooperative=r.noncooperative, speed=r.speed))
            trips.append(math.hypot(r.goal[0] - p[0], r.goal[1] - p[1]))
        else:
            parked.append((float(p[0]), float(p[1]), r.bounding_radius()))
    if not any(not r.noncooperative for r in robots):
        return None
    circles = np.concatenate([layout.circles.reshape(-1, 3), np.asarray(parked, dtype=np.float64).reshape(-1, 3)])
    sc = Scenario(name, robots, segments=layout.segments.copy(), circles=circles,
                  polygons=[p.copy() for p in layout.polygons], time_limit=time_limit_for(trips, train=True))
    return sc.validate()


def save_bank(path: Union[str, os.PathLike], scenarios: Sequence[Scenario], sources: Sequence[dict],
              meta: dict) -> Path:
    """Write a conflict bank: ``scenarios`` (validated) with one ``sources`` record each (where it
    was cut from) and ``meta`` (how the bank was mined). JSON, no code."""
    from .scenario_io import _plain, scenario_to_dict

    if len(scenarios) != len(sources):
        raise ValueError(f"{len(scenarios)} scenarios and {len(sources)} sources")
    entries = [{"scenario": _plain(scenario_to_dict(sc.validate())), "source": dict(src)}
               for sc, src in zip(scenarios, sources)]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"format": BANK_FORMAT, "version": BANK_VERSION, "meta": meta, "entries": entries},
                              indent=1), encoding="utf-8")
    os.replace(tmp, path)
    return path


def load_bank(path: Union[str, os.PathLike]) -> Tuple[List[Scenario], List[dict], dict]:
    """``(scenarios, sources, meta)`` of a conflict-bank file; ValueError naming the file and the
    problem where it is not one (missing, not JSON, another format or version, no entries, an
    invalid layout)."""
    from .scenario_io import scenario_from_dict

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"conflict bank {path}: no such file (write one with drl-maca conflicts --out {path})")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"conflict bank {path}: not a JSON file ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != BANK_FORMAT:
        raise ValueError(f"conflict bank {path}: not a conflict bank (its 'format' must be {BANK_FORMAT!r})")
    if data.get("version") != BANK_VERSION:
        raise ValueError(f"conflict bank {path}: version {data.get('version')!r}, this drl_maca reads "
                         f"version {BANK_VERSION}")
    entries = data.get("entries")
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"conflict bank {path}: no entries (mine more episodes, or episodes with collisions)")
    scenarios, sources = [], []
    for k, e in enumerate(entries):
        try:
            if not isinstance(e, dict) or "scenario" not in e:
                raise ScenarioError("expected {'scenario': ..., 'source': ...}")
            scenarios.append(scenario_from_dict(e["scenario"]))
        except ScenarioError as exc:
            raise ValueError(f"conflict bank {path}: entries[{k}]: {exc}") from None
        sources.append(dict(e.get("source") or {}))
    return scenarios, sources, dict(data.get("meta") or {})


def split_banks(paths: Union[str, Sequence[str]]) -> List[str]:
    """The file names of a comma-separated ``paths`` (or a sequence of them), blanks dropped."""
    items = paths.split(",") if isinstance(paths, str) else list(paths)
    return [str(p).strip() for p in items if str(p).strip()]


def with_fillers(sc: Scenario, num_robots: int) -> Scenario:
    """``sc`` with lone filler robots appended up to ``num_robots`` (module docstring): in a row
    :data:`FILLER_MARGIN` beyond the layout's extent, :data:`FILLER_PITCH` apart, each
    :data:`FILLER_TRIP` from a goal straight ahead (+x). The time limit is kept (at least 15 s,
    the training floor, which a 4 m trip needs less than)."""
    k = int(num_robots) - sc.num_robots
    if k < 0:
        raise ValueError(f"{sc.name}: {sc.num_robots} robots, more than the group's {num_robots}")
    if k == 0:
        return sc
    pts = [np.array([r.start[:2] for r in sc.robots]), np.array([r.goal for r in sc.robots])]
    if len(sc.circles):  # their extents
        pts += [sc.circles[:, :2] + sc.circles[:, 2:3], sc.circles[:, :2] - sc.circles[:, 2:3]]
    pts += [sc.segments[:, :2], sc.segments[:, 2:]] + list(sc.polygons)
    ymax = float(max(np.max(p[:, 1]) for p in pts if len(p)))
    xmin = float(min(np.min(p[:, 0]) for p in pts if len(p)))
    y = ymax + FILLER_MARGIN
    discs = [float(r.radius) for r in sc.robots if r.shape == "disc"]
    radius = discs[0] if discs else DEFAULT_RADIUS
    fill = [RobotSpec(start=(xmin + j * FILLER_PITCH, y, 0.0), goal=(xmin + j * FILLER_PITCH + FILLER_TRIP, y),
                      radius=radius) for j in range(k)]
    return Scenario(sc.name, list(sc.robots) + fill, segments=sc.segments, circles=sc.circles,
                    polygons=sc.polygons, time_limit=sc.time_limit)


class ConflictGenerator:
    """A training generator drawing the layouts of conflict banks (module docstring).

    Args:
        banks: bank file(s), comma-separated or a sequence (:func:`load_bank`).
        num_robots: the group's robot count; every layout is filled up to it
            (:func:`with_fillers`); a layout with more driving robots is an error.
        jitter: start-pose noise std [m, rad] of every draw (a draw that would overlap is drawn
            again, :data:`JITTER_TRIES` times, then the layout is taken exactly).
        name: the scenario name of the draws (the group's name in the trainer's logs).

    Each call draws a layout uniformly from the banks with ``rng`` only."""

    supports_respawn = False

    def __init__(self, banks: Union[str, Sequence[str]], num_robots: int, jitter: float = 0.02,
                 name: str = CONFLICT_GROUP):
        from .scenarios import _check_jitter

        self.paths = split_banks(banks)
        if not self.paths:
            raise ValueError(f"{name} draws from conflict banks: give at least one file (drl-maca conflicts "
                             "--out FILE.json; PPOConfig.conflict_bank)")
        if isinstance(num_robots, bool) or not isinstance(num_robots, (int, np.integer)) or num_robots < 1:
            raise ValueError(f"{name}: num_robots must be a positive integer, got {num_robots!r}")
        self.num_robots = int(num_robots)
        self.jitter = _check_jitter(jitter)
        self.name = str(name)
        self.scenarios: List[Scenario] = []
        for p in self.paths:
            scs, _, _ = load_bank(p)
            for k, sc in enumerate(scs):
                if sc.num_robots > self.num_robots:
                    raise ValueError(f"conflict bank {p}: entries[{k}] has {sc.num_robots} robots, the group "
                                     f"{self.name}:{self.num_robots} fewer; give the group at least as many "
                                     f"robots as the bank's largest layout ({max(s.num_robots for s in scs)})")
                sc.name = self.name
                self.scenarios.append(sc)

    def __len__(self) -> int:
        return len(self.scenarios)

    def __call__(self, rng) -> Scenario:
        from .scenarios import apply_jitter

        if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
            rng = np.random.default_rng(int(rng))
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"{self.name}: expected a numpy.random.Generator (or an int seed), got {type(rng).__name__}")
        base = self.scenarios[int(rng.integers(len(self.scenarios)))]
        sc = copy.deepcopy(base)
        for _ in range(JITTER_TRIES if self.jitter > 0 else 0):
            cand = apply_jitter(base, rng, self.jitter)
            try:
                sc = cand.validate()
                break
            except ScenarioError:
                continue
        return with_fillers(sc, self.num_robots).validate()

    def __repr__(self) -> str:
        return (f"ConflictGenerator({','.join(self.paths)!r}, num_robots={self.num_robots}, "
                f"jitter={self.jitter}, layouts={len(self.scenarios)})")
