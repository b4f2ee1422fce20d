"""Run evaluation episodes: one scenario, one controller, ``repeats`` seeded repeats.

Seeds: repeat ``k`` of an evaluation with base seed ``s`` uses :func:`repeat_seed` ``(s, k)``
for the simulator (the scenario's start jitter) and for the controller's own randomness. It
does not depend on the method, so every method sees the same starts and goals in repeat ``k``.
Episodes are independent, so the results do not depend on the number of worker processes.
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from .metrics import (OUTCOME_OBSTACLE_COLLISION, OUTCOME_ROBOT_COLLISION, aggregate, collision_impact,
                      episode_metrics)


def repeat_seed(seed: int, k: int) -> int:
    """Seed of repeat ``k`` of an evaluation with base seed ``seed`` (method-independent)."""
    return int(np.random.SeedSequence([int(seed), int(k)]).generate_state(1, np.uint32)[0])


@dataclass(frozen=True)
class ScenarioSpec:
    """A scenario to evaluate, resolvable in any process (picklable)."""

    spec: str
    """Registry name (``drl_maca.sim.scenarios.SCENARIOS``) or path to a ``.yaml`` scenario file."""
    num_robots: Optional[int] = None
    """Robot count for scaling scenarios (circle), None = the scenario's default."""
    options: tuple = ()
    """Extra generator options as ``(key, value)`` pairs, e.g. ``(("index", 3),)``."""
    label: str = ""
    """Case name in reports (e.g. ``circle_8``); defaults to the spec."""

    @property
    def name(self) -> str:
        return self.label or str(self.spec)

    def generator(self):
        from drl_maca.sim.scenario_io import resolve_scenario

        return resolve_scenario(self.spec, self.num_robots, **dict(self.options))


@dataclass(frozen=True)
class ControllerSpec:
    """How to build a controller (picklable, so that worker processes can build their own)."""

    policy: str
    """``nh-orca``, ``orca``, ``straight``, a model directory or ``planner:`` / ``yield:`` + a model directory."""
    deterministic: bool = True
    """Learned policy: mean action (True) or sampled (False)."""
    nh_params: Optional[object] = None
    """:class:`~drl_maca.eval.nh_orca.NHORCAParams` for ``nh-orca`` / ``orca`` (None = defaults)."""
    scanner: Optional[object] = None
    """Learned policy: the robots' :class:`~drl_maca.eval.policies.SimulatedScanner` (None = the
    model's laser); the baselines ignore it (they use ground truth, not scans)."""
    scan_noise: float = 0.0
    """Learned policy: std of the range noise of the robots' scans [m] (``SimConfig.scan_noise``)."""
    scan_dropout: float = 0.0
    """Learned policy: probability of a missing return (``SimConfig.scan_dropout``)."""
    fill_gaps: int = 0
    """Learned policy: close gaps of up to this many beams in a surface (0 = off)."""
    shield: Optional[object] = None
    """Learned policy: a :class:`~drl_maca.rl.shield.ShieldConfig` to pass its actions through
    the safety shield (None = the policy alone)."""
    recovery: Optional[object] = None
    """Learned policy: a :class:`~drl_maca.rl.recovery.RecoveryConfig` for the stall recovery
    (None = none)."""

    def __call__(self, seed: int = 0):
        from .policies import BASELINES, make_controller

        if self.policy.strip().lower() in BASELINES:
            return make_controller(self.policy, seed=seed, nh_params=self.nh_params)
        return make_controller(self.policy, seed=seed, deterministic=self.deterministic, threads=1,
                               scanner=self.scanner, scan_noise=self.scan_noise,
                               scan_dropout=self.scan_dropout, fill_gaps=self.fill_gaps,
                               shield=self.shield, recovery=self.recovery)


@dataclass
class EpisodeResult:
    """One episode's outcome."""

    scenario_name: str
    """Name of the scenario the simulator ran."""
    seed: int
    """Seed of the episode (simulator and controller)."""
    metrics: dict
    """:func:`~drl_maca.eval.metrics.episode_metrics` of the policy-driven robots, plus
    ``impacts``: :func:`~drl_maca.eval.metrics.collision_impact` of each of them that collided,
    in the order they did, and ``outcomes``: every robot's outcome code in the scenario's order
    as one digit each, ``.`` for a robot the controller does not drive (e.g. ``"113311"``;
    :func:`~drl_maca.eval.metrics.failures_by_robot`)."""
    outcome: np.ndarray
    """(N,) outcome code of every robot (non-cooperative robots included)."""
    controlled: np.ndarray
    """(N,) bool: robot driven by the controller."""
    travel_time: np.ndarray
    """(N,) time [s] each robot drove until it ended (arrival time for arrived robots)."""
    path_length: np.ndarray
    """(N,) travelled distance [m]."""
    steps: int
    """Simulator steps of the episode."""
    traj: Optional[np.ndarray] = None
    """(T + 1, N, 3) poses x, y, theta from the start to the end (if recorded)."""
    scenario: Optional[object] = None
    """The drawn :class:`~drl_maca.sim.scenario.Scenario` (if recorded)."""


def episode_config(controller):
    """The paper's ``SimConfig()`` with the scan frames and the laser ``controller`` asks for
    (``controller.frames`` and ``controller.sim_laser``; the defaults where it has none)."""
    from drl_maca.sim import SimConfig

    frames = getattr(controller, "frames", None)
    kw = {} if frames is None else {"frames": int(frames)}
    kw.update(getattr(controller, "sim_laser", None) or {})
    return SimConfig(**kw)


def run_episode(controller, generator, seed: int, config=None, record: bool = True,
                step_hook: Optional[Callable] = None) -> EpisodeResult:
    """Run one episode of ``generator`` (a Scenario or ``rng -> Scenario``) in ``mode="eval"``
    until every policy-driven robot has arrived, collided or timed out.

    ``step_hook``: called as ``step_hook(obs, actions, state)`` before every simulator step with
    the robots' observations, the controller's actions and the
    :class:`~drl_maca.eval.policies.GroundTruth` it acted on (e.g. to record demonstrations,
    :mod:`drl_maca.eval.demos`).

    ``config`` defaults to the paper's ``SimConfig()`` with the scan frames and the laser the
    controller asks for (``controller.frames`` and ``controller.sim_laser``: a learned policy's
    input and its model's laser mount, or the scanner it re-projects from; the defaults
    otherwise). An explicit ``config`` sets the laser itself."""
    from drl_maca.sim import MultiRobotSim

    from .policies import GroundTruth

    frames = getattr(controller, "frames", None)
    if config is None:
        config = episode_config(controller)
    elif frames is not None and int(frames) != config.frames:
        raise ValueError(f"the controller takes {frames} scan frames, the SimConfig gives "
                         f"{config.frames}: pass config=None or SimConfig(frames={frames})")
    sim = MultiRobotSim([generator], seed=int(seed), mode="eval", config=config)
    obs = sim.reset()
    controller.reset(sim, int(seed))
    st = sim.state
    poses = [np.concatenate([st.pos, st.theta[:, None]], axis=1)] if record else None
    limit = int(sim.group_limit.max()) + 2
    steps = 0
    impacts = []
    layout = sim.scenarios[0]
    walls, discs = layout.all_segments(), layout.circles
    while not sim.all_done:
        if steps >= limit:  # cannot happen with a correct simulator; never loop forever
            raise RuntimeError(f"episode of {sim.group_names[0]} did not end after {steps} steps")
        state = GroundTruth.from_sim(sim)
        actions = controller.act(obs, state)
        if step_hook is not None:
            step_hook(obs, actions, state)
        obs, _, _, _, info = sim.step(actions)
        steps += 1
        hit = np.flatnonzero(sim.controlled & np.isin(info["outcome"], (OUTCOME_ROBOT_COLLISION,
                                                                         OUTCOME_OBSTACLE_COLLISION)))
        for i in hit.tolist():
            kind = "robot" if info["outcome"][i] == OUTCOME_ROBOT_COLLISION else "obstacle"
            impacts.append(collision_impact(i, kind, st.pos, st.theta, st.radius, st.vel_cmd[i, 0],
                                            walls, discs))
        if record:
            poses.append(np.concatenate([st.pos, st.theta[:, None]], axis=1))
    cfg = sim.config
    ctl = sim.controlled.copy()
    travel = st.steps.astype(np.float64) * cfg.dt
    length = st.path_length.copy()
    m = episode_metrics(sim.outcome[ctl], travel[ctl], length[ctl], st.start[ctl, :2], st.goal[ctl],
                        v_max=cfg.v_max, arrival_radius=cfg.arrival_radius)
    m["impacts"] = impacts
    m["outcomes"] = "".join(str(int(o)) if c else "." for o, c in zip(sim.outcome.tolist(), ctl.tolist()))
    return EpisodeResult(
        scenario_name=sim.group_names[0], seed=int(seed), metrics=m, outcome=sim.outcome.copy(),
        controlled=ctl, travel_time=travel, path_length=length, steps=steps,
        traj=np.stack(poses) if record else None, scenario=sim.scenarios[0] if record else None,
    )


# ----------------------------------------------------------------------------- workers
_WORKER_CACHE: dict = {}


def _worker_init() -> None:
    """One thread per worker process (the machine's cores are shared by the workers)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    import numba

    numba.set_num_threads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # torch is only needed for learned policies
        pass


def _controller_for(factory):
    key = repr(factory)
    ctrl = _WORKER_CACHE.get(key)
    if ctrl is None:
        ctrl = factory(0)
        _WORKER_CACHE.clear()  # one controller per process at a time (a model can be large)
        _WORKER_CACHE[key] = ctrl
    return ctrl


def _run_task(task):
    factory, scenario, seed, record = task
    ctrl = _controller_for(factory)
    gen = scenario.generator() if isinstance(scenario, ScenarioSpec) else scenario
    return run_episode(ctrl, gen, seed, record=record)


def make_pool(workers: int):
    """A process pool (spawn context, one thread per worker) for :func:`evaluate`."""
    import multiprocessing as mp

    return mp.get_context("spawn").Pool(int(workers), initializer=_worker_init)


def parse_and_run(prog: str, parser, run: Callable, argv=None):
    """The ``main`` of an evaluation command: ``(run(args), 0)`` for ``argv`` parsed by
    ``parser``, or ``(None, 2)`` after printing ``prog: error: ...`` where ``run`` raised
    ValueError (a ScenarioError is one) or FileNotFoundError."""
    args = parser.parse_args(list(argv) if argv is not None else None)
    try:
        return run(args), 0
    except (ValueError, FileNotFoundError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return None, 2


def check_count(name: str, value) -> None:
    """ValueError unless ``value`` (named ``name`` in the message) is an integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def map_tasks(fn: Callable, tasks: list, workers: int = 1, progress: Optional[Callable[[int, int], None]] = None,
              pool=None) -> list:
    """``[fn(t) for t in tasks]`` in order: in ``pool`` if given (:func:`make_pool`), else in
    ``workers`` processes of their own (1 = in this process); ``progress(done, total)`` after
    every finished task. ``fn`` and the tasks must be picklable for processes."""
    results = []

    def done(r):
        results.append(r)
        if progress:
            progress(len(results), len(tasks))

    if pool is not None:
        for r in pool.imap(fn, tasks, chunksize=1):
            done(r)
    elif workers == 1 or len(tasks) <= 1:
        for t in tasks:
            done(fn(t))
    else:
        with make_pool(min(int(workers), len(tasks))) as own:
            for r in own.imap(fn, tasks, chunksize=1):
                done(r)
    return results


def evaluate(controller_factory: Callable, scenario_spec, repeats: int = 50, seed: int = 0,
             workers: int = 1, record_first: bool = True,
             progress: Optional[Callable[[int, int], None]] = None, pool=None) -> dict:
    """Evaluate one controller on one scenario for ``repeats`` seeded repeats.

    Args:
        controller_factory: picklable ``f(seed) -> Controller`` (e.g. :class:`ControllerSpec`);
            each worker builds one controller and resets it for every episode.
        scenario_spec: :class:`ScenarioSpec` (or a picklable Scenario / generator).
        repeats: number of repeats; repeat ``k`` uses seed :func:`repeat_seed` ``(seed, k)``.
        seed: base seed.
        workers: processes (spawn context, one thread each); 1 = run in this process.
        record_first: keep the trajectory of repeat 0 (for the plots).
        progress: called as ``progress(done, repeats)`` after every finished episode.
        pool: an existing pool from :func:`make_pool` to reuse (then ``workers`` is ignored).
    Returns ``{"episodes": [metrics per repeat], "seeds": [...], "aggregate": {...},
    "first": EpisodeResult of repeat 0}``.
    """
    check_count("repeats", repeats)
    check_count("workers", workers)
    seeds = [repeat_seed(seed, k) for k in range(int(repeats))]
    tasks = [(controller_factory, scenario_spec, s, record_first and k == 0) for k, s in enumerate(seeds)]
    results = map_tasks(_run_task, tasks, workers, progress, pool)
    episodes = [r.metrics for r in results]
    return {"episodes": episodes, "seeds": seeds, "aggregate": aggregate(episodes), "first": results[0]}
