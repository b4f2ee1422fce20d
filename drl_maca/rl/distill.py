"""``drl-maca distill``: fold the safety shield's corrections into the policy network by regression.

Not in the paper (session 38). The learned policy's remaining collisions are a reaction away:
the safety shield (:mod:`drl_maca.rl.shield`, a rule on the robot's own newest scan) removes
nearly all of them, but PPO with the shield's labels in its loss (``PPOConfig.shield_imitation``)
does not take the reaction on (session 37: the labels stay at ~1 % of the samples). This module
fits it directly, the way a student copies a fixed teacher:

1. **States.** The model's own deterministic episodes, every step of every robot (``drl-maca
   demos --policy MODEL --all-steps`` on training scenarios, seeds of one's own): what the
   network sees where the shield would act, and everywhere else.
2. **Labels.** The model's action means on those states; where the shield would slow or turn a
   mean (:func:`~drl_maca.rl.shield.imitation_targets`, ``ShieldConfig()``, disc robots of
   ``radius``) its corrected action is the target, elsewhere the mean itself (the student must
   not drift where nothing is near). With ``go_speed`` (session 40, :func:`go_labels`) also
   *go* labels where the model stalls beside a surface with the way ahead clear: drive on at
   that speed, as far as the shield lets it (the distilled models' timeouts). With
   ``cruise_clear`` (session 41, :func:`cruise_labels`) also *cruise* labels where nothing is
   within that range and the goal is ahead: drive at ``v_max`` (the distilled models cruised at
   ~0.95 m/s in the open). With ``pace_near`` (session 45, :func:`pace_labels`) also *pace*
   labels where robots meet: NH-ORCA's speed there, where it is faster (a privileged teacher's
   actions recorded beside the states, ``drl-maca demos --teacher nh-orca``; the model's own
   turn); with ``arrive_goal`` (:func:`arrive_labels`) *arrive* labels: stand and turn to a goal
   that is near and off the heading; with ``anchor_goal`` the model's own means weighted as
   labels near the goal (the arrival held while the rest speeds up). With ``teach_goal``
   (session 47, :func:`teach_labels`) also *teach* labels, made first: a privileged teacher's
   whole action where it gives one (``drl-maca demos --teacher swirl``: the swirl's on an
   antipodal circle, NaN elsewhere), optionally only where others are in view but not near.
3. **Inverse-range channels** (``inverse_floor``, default 0.1 m): the network gets the scans'
   inverse ranges ``1 / max(r, floor)`` beside the ranges (:func:`~drl_maca.rl.network.add_inverse_channels`,
   zero weights at first, so the student starts as the model; their statistics come from the
   states, the model's own statistics stay as they were). Without them the same fit moves the
   labelled means a fifth of the way (session 38: the shield's gap on held-out labelled states
   0.51 -> 0.40 m/s + rad/s against 0.51 -> 0.32 with them) and drifts 0.022 m/s elsewhere,
   enough to lose the corridor passes (validation A's corridor 0.117).
4. **Fit.** Adam on the squared error, actions scaled by their bounds, labelled samples weighted
   ``weight``; ``hold_out`` of the states (a seeded split) only measured. Each epoch logs the
   share of states the shield would still correct (re-labelled with the student's own means),
   the gap (|dv| + |dw|) to the original targets on the labelled training and held-out states
   and the drift of the unlabelled means.

The result is an ordinary model directory (the value network, if the model has one, widened the
same way) with ``progress.csv``, the epochs' log; ``training.distill`` in its model.json records
the settings, the states' paths, sources and SHA-256 and the same log; ``init_model`` names the
model it was distilled from (the lineage).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

__all__ = ["DistillConfig", "shield_labels", "go_labels", "cruise_labels", "pace_labels", "teach_labels",
           "arrive_labels", "distill", "main"]


@dataclass(frozen=True)
class DistillConfig:
    """Settings of a distillation (validated at construction)."""

    weight: float = 10.0
    """Loss weight of the states the shield corrects (1 for the others)."""
    epochs: int = 5
    """Passes over the training states."""
    lr: float = 1e-4
    """Adam learning rate."""
    batch: int = 512
    """Minibatch size [states]."""
    hold_out: float = 0.2
    """Share of the states kept out of the fit and only measured (0 = none)."""
    inverse_floor: Optional[float] = 0.1
    """Floor [m] of the inverse-range channels added to a model without them (None: keep the
    model's input; a model with them keeps its own floor, which must then be this one)."""
    radius: float = 0.12
    """Disc radius [m] of the robots whose footprint the shield guards (the paper's robots)."""
    seed: int = 0
    """Seed of the hold-out split and of the minibatch order."""
    go_speed: Optional[float] = None
    """Speed [m/s] of the *go* labels (session 40; None: none, as in sessions 38-39): where the
    model stands beside a surface with the way ahead clear (:func:`go_labels`), the target drives
    on at this speed with the model's own turn, as far as the shield lets it."""
    go_clear: float = 1.5
    """A go label needs every beam within ``go_cone`` of straight ahead, in every stacked frame,
    to read at least this range [m]."""
    go_cone: float = 0.5
    """Half-width [rad] of the sector ahead that must be clear."""
    go_near: float = 0.4
    """... and a surface nearer than this range [m] beside the robot (beyond ``go_side`` of
    straight ahead) in the newest frame: the robot hugs it."""
    go_side: float = 1.0
    """Angle [rad] from straight ahead beyond which a surface counts as beside the robot
    (at least ``go_cone``)."""
    go_goal: float = 1.0
    """... and the goal farther than this [m] (near the goal standing slow is arriving)."""
    cruise_clear: Optional[float] = None
    """Range [m] of the *cruise* labels (session 41; None: none, as in sessions 38-40): where
    every beam of every stacked frame reads at least this, the goal lies within
    ``cruise_bearing`` of straight ahead and farther than ``cruise_goal``, the target drives at
    ``v_max`` with the model's own turn (:func:`cruise_labels`: the distilled models cruise in
    the open at ~0.95 m/s)."""
    cruise_bearing: float = 0.5
    """Largest goal bearing [rad] of a cruise label (at v_max the robot turns on a 1 m circle)."""
    cruise_goal: float = 0.5
    """Least goal distance [m] of a cruise label."""
    cruise_cone: Optional[float] = None
    """Where given: a cruise label needs only the beams within this half-angle [rad] of straight
    ahead to read ``cruise_clear`` (in every stacked frame), not every beam: top speed with
    robots or walls beside the robot and the way ahead clear (session 44; None: every beam, as in
    session 41)."""
    pace_near: Optional[float] = None
    """Range [m] of the *pace* labels (session 45; None: none, as in sessions 38-44): in a state
    whose newest frame has a return nearer than this, whose robot was farther than
    ``pace_clearance`` from every static obstacle and whose goal is farther than ``pace_goal``,
    where the privileged teacher recorded with the states (``drl-maca demos --teacher nh-orca``:
    NH-ORCA on the ground truth of every robot) drives faster than the executed mean by
    ``pace_margin``, the target is ``(the teacher's v, the mean's w)`` as the shield would let it
    be executed (:func:`pace_labels`: the distilled models brake where robots meet; NH-ORCA
    keeps its speed there)."""
    pace_clearance: float = 2.0
    """Least distance [m] of a pace label's robot from every static obstacle (the recorded
    ``clearance``): among robots only."""
    pace_goal: float = 1.0
    """Least goal distance [m] of a pace label."""
    pace_margin: float = 0.05
    """The teacher's v must pass the executed mean's by more than this [m/s]."""
    teach_goal: Optional[float] = None
    """Least goal distance [m] of the *teach* labels (session 47; None: none): wherever the
    privileged teacher recorded with the states gives an action (``drl-maca demos --teacher
    swirl``: a NaN row where it gives none) and the goal is farther than this, the target is the
    teacher's whole action as the shield would let it be executed (:func:`teach_labels`). Made
    before the other extra labels, which take only the states it leaves free."""
    teach_near: Optional[float] = None
    """Where given, a teach label needs a return nearer than this range [m] in the newest frame
    (None: any state): with nothing in view a robot cannot tell a circle from an empty room."""
    teach_clear: float = 0.0
    """... and every beam of the newest frame to read at least this range [m] (0: any): the
    teacher's course where others are in view but not near, the model's own reactions near them
    (the teacher avoids nobody)."""
    teach_turn: bool = False
    """Teach the teacher's turn only (session 48): the target is ``(the model's own mean v, the
    teacher's w)``, so the student keeps its own pace and takes the teacher's way round."""
    arrive_goal: Optional[float] = None
    """Range [m] of the *arrive* labels (session 45; None: none): where the goal is nearer than
    this and more than ``arrive_bearing`` off the heading, the target stands and turns to it,
    ``(0, the bearing clipped to w_max)`` (a pace round's robots circled their goals 0.10-0.15 m
    away in the group crossing, turning round it at ~0.1 m/s)."""
    arrive_bearing: float = 1.0
    """Least goal bearing [rad] of an arrive label."""
    anchor_goal: Optional[float] = None
    """Where given (session 45): every state with the goal nearer than this [m] that no other
    label takes keeps the model's own mean as its target with the labels' ``weight`` (the
    arrival held: without it the first pace round's robots circled their goals 0.1-0.2 m away)."""
    bf16: bool = False
    """Run the fit's forward/backward passes under CPU bfloat16 autocast (weights, Adam state,
    targets and loss stay float32; the teacher's means and every measurement are float32).
    ~2x faster where the CPU has bf16 instructions (AVX-512 BF16 / AMX), slower elsewhere; it
    changes the fitted weights (session 44). Not in the paper."""
    measure_every: int = 1
    """Measure the student (its means on every state, the shield's labels of them: the
    ``progress.csv`` row) after every ``measure_every``-th epoch and after the last; 0 = only
    before the fit and after the last epoch. Changes only the log, not the weights (session
    44: a measurement cost as much as an epoch's fit)."""

    def __post_init__(self):
        def need(ok, name, text):
            if not ok:
                raise ValueError(f"DistillConfig.{name} {getattr(self, name)!r}: {text}")

        def number(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        need(number(self.weight) and self.weight > 0, "weight", "must be a number > 0")
        need(isinstance(self.epochs, int) and not isinstance(self.epochs, bool) and self.epochs >= 1,
             "epochs", "must be an integer >= 1")
        need(number(self.lr) and self.lr > 0, "lr", "must be a number > 0")
        need(isinstance(self.batch, int) and not isinstance(self.batch, bool) and self.batch >= 1,
             "batch", "must be an integer >= 1")
        need(number(self.hold_out) and 0 <= self.hold_out < 1, "hold_out", "must be in [0, 1)")
        need(self.inverse_floor is None or (number(self.inverse_floor) and self.inverse_floor > 0),
             "inverse_floor", "must be None or a range > 0 [m]")
        need(number(self.radius) and self.radius > 0, "radius", "must be a radius > 0 [m]")
        need(isinstance(self.seed, int) and not isinstance(self.seed, bool), "seed", "must be an integer")
        need(self.go_speed is None or (number(self.go_speed) and self.go_speed > 0), "go_speed",
             "must be None or a speed > 0 [m/s]")
        for name in ("go_clear", "go_cone", "go_near", "go_goal"):
            need(number(getattr(self, name)) and getattr(self, name) > 0, name, "must be a number > 0")
        need(number(self.go_side) and self.go_cone <= self.go_side < 0.5 * math.pi, "go_side",
             f"must be an angle [rad] in [go_cone, pi/2) (go_cone is {self.go_cone!r})")
        need(self.cruise_clear is None or (number(self.cruise_clear) and self.cruise_clear > 0),
             "cruise_clear", "must be None or a range > 0 [m]")
        need(number(self.cruise_bearing) and 0 < self.cruise_bearing <= math.pi, "cruise_bearing",
             "must be an angle [rad] in (0, pi]")
        need(number(self.cruise_goal) and self.cruise_goal >= 0, "cruise_goal", "must be a distance >= 0 [m]")
        need(self.cruise_cone is None or (number(self.cruise_cone) and 0 < self.cruise_cone <= 0.5 * math.pi),
             "cruise_cone", "must be None or an angle [rad] in (0, pi/2]")
        need(self.pace_near is None or (number(self.pace_near) and self.pace_near > 0), "pace_near",
             "must be None or a range > 0 [m]")
        for name in ("pace_clearance", "pace_goal", "pace_margin"):
            need(number(getattr(self, name)) and getattr(self, name) >= 0, name, "must be a number >= 0")
        need(self.teach_goal is None or (number(self.teach_goal) and self.teach_goal >= 0), "teach_goal",
             "must be None or a distance >= 0 [m]")
        need(self.teach_near is None or (number(self.teach_near) and self.teach_near > 0), "teach_near",
             "must be None or a range > 0 [m]")
        need(number(self.teach_clear) and self.teach_clear >= 0, "teach_clear", "must be a range >= 0 [m]")
        need(isinstance(self.teach_turn, bool), "teach_turn", "must be True or False")
        need(not self.teach_turn or self.teach_goal is not None, "teach_turn",
             "changes the teach labels: give teach_goal (--teach-goal M) too")
        need(self.arrive_goal is None or (number(self.arrive_goal) and self.arrive_goal > 0), "arrive_goal",
             "must be None or a distance > 0 [m]")
        need(number(self.arrive_bearing) and 0 <= self.arrive_bearing < math.pi, "arrive_bearing",
             "must be an angle [rad] in [0, pi)")
        need(self.anchor_goal is None or (number(self.anchor_goal) and self.anchor_goal > 0), "anchor_goal",
             "must be None or a distance > 0 [m]")
        need(isinstance(self.bf16, bool), "bf16", "must be True or False")
        need(isinstance(self.measure_every, int) and not isinstance(self.measure_every, bool)
             and self.measure_every >= 0, "measure_every", "must be an integer >= 0 (0: only after the last epoch)")

    def measured_epochs(self) -> list:
        """The epochs after which the student is measured, 0 (before the fit) first: the rows
        of the history and of ``progress.csv``."""
        every = self.measure_every
        return [0] + [e for e in range(1, self.epochs + 1) if e == self.epochs or (every and e % every == 0)]


#: rows per forward pass of the means: 512 rows run ~3x faster than 4,096 on the 2-core EPYC
#: (the activations stay in cache; session 44), with the same results bit for bit
_CHUNK = 512


def _means(policy, normalizer, scans, goal, vel, chunk: int = _CHUNK) -> np.ndarray:
    """The policy's action means (N, 2) (float64; v may pass v_max where v_gain > 1) of raw
    states: the reference :func:`_normalized_means` is tested against."""
    import torch

    out = []
    with torch.inference_mode():
        for k in range(0, len(scans), chunk):
            x = normalizer.normalize(scans[k:k + chunk], goal[k:k + chunk], vel[k:k + chunk])
            out.append(policy(*(torch.from_numpy(a) for a in x)).numpy())
    return np.concatenate(out).astype(np.float64) if out else np.zeros((0, 2))


def _normalized_means(policy, xs, xg, xv, chunk: int = _CHUNK) -> np.ndarray:
    """:func:`_means` of inputs already normalised (torch tensors): the same numbers without
    normalising every state again."""
    import torch

    with torch.inference_mode():  # (a chunk of a channel slice is copied to one block first)
        out = [policy(xs[k:k + chunk].contiguous(), xg[k:k + chunk], xv[k:k + chunk]).numpy()
               for k in range(0, len(xs), chunk)]
    return np.concatenate(out).astype(np.float64) if out else np.zeros((0, 2))


#: rows labelled / normalised at a time (bounds the float64 temporaries; session 38: 18.8 -> 5.6 GB)
_BLOCK = 8192


def _beam_angles(laser: dict, beams: int) -> np.ndarray:
    """The beams' angles [rad] from the heading, right to left, of a ``laser`` with ``fov`` [rad]
    (as ``SimConfig.beam_angles``)."""
    return -0.5 * laser["fov"] + (laser["fov"] / (beams - 1)) * np.arange(beams)


def shield_labels(means, scans, laser: dict, policy, radius: float, chunk: int = _BLOCK):
    """``(targets (N, 2), mask (N,))``: the shield's correction of ``means`` on the newest frame
    of ``scans`` (N, frames, beams) [m] for disc robots of ``radius`` [m]; ``laser`` holds
    ``fov`` [rad], ``range_max`` [m], ``laser_offset`` [m] and ``dt`` [s]. In blocks of ``chunk``
    rows (the shield's float64 temporaries of a quarter million states would take ~10 GB)."""
    from drl_maca.rl.shield import imitation_targets

    angles = _beam_angles(laser, scans.shape[2])
    targets, mask = np.empty((len(means), 2)), np.empty(len(means), dtype=bool)
    for k in range(0, len(means), chunk):
        sl = slice(k, k + chunk)
        targets[sl], mask[sl] = imitation_targets(
            means[sl], scans[sl, -1], angles, laser_offset=float(laser["laser_offset"]),
            range_max=float(laser["range_max"]), footprint=np.full(len(means[sl]), float(radius)),
            dt=float(laser["dt"]), v_max=policy.v_max, w_max=policy.w_max)
    return targets, mask


def go_labels(means, scans, goal, laser: dict, policy, radius: float, config: DistillConfig,
              chunk: int = _BLOCK):
    """``(targets (N, 2), mask (N,))``: *go* labels (``config.go_speed``; session 40).

    The distilled models time out where they stall beside a surface: a robot whose way to the
    goal is past a block or a disc, with the surface at its side and nothing ahead, creeps at
    ~0.03 m/s, turning to and fro (the thirteenth on random layout 4). A state is labelled where
    the executed mean's ``v`` is below ``go_speed``, the goal is farther than ``go_goal``, every beam
    within ``go_cone`` of straight ahead reads ``go_clear`` or more in every stacked frame, and
    the newest frame has a return nearer than ``go_near`` beyond ``go_side`` of straight
    ahead. Its target is ``(go_speed, the mean's w)`` as the shield would let it be executed
    (:func:`shield_labels` on it), kept only where that still drives faster than the mean by
    0.05 m/s. ``scans`` (N, frames, beams) [m], ``goal`` (N, 2) (distance [m], angle [rad]),
    ``laser`` as for :func:`shield_labels`."""
    cfg = config
    if cfg.go_speed is None:
        return np.zeros((len(means), 2)), np.zeros(len(means), dtype=bool)
    angles = _beam_angles(laser, scans.shape[2])
    ahead = np.abs(angles) <= cfg.go_cone
    side = np.abs(angles) > cfg.go_side
    v_exec = np.clip(means[:, 0], 0.0, policy.v_max)
    mask = np.zeros(len(means), dtype=bool)
    for k in range(0, len(means), chunk):
        sl = slice(k, k + chunk)
        s = scans[sl]
        mask[sl] = ((v_exec[sl] < cfg.go_speed) & (goal[sl, 0] > cfg.go_goal)
                    & (s[:, :, ahead].min(axis=(1, 2)) >= cfg.go_clear)
                    & (s[:, -1][:, side].min(axis=1) < cfg.go_near))
    return _drive_at(min(cfg.go_speed, policy.v_max), 0.05, means, mask, v_exec, scans, laser, policy, radius, chunk)


def _drive_at(speed, margin, means, mask, v_exec, scans, laser, policy, radius, chunk):
    """``(targets, mask)`` of the go and cruise labels: where ``mask``, ``(speed, the mean's w)``
    as the shield would let it be executed; ``mask`` cleared (in place) where that does not
    drive more than ``margin`` [m/s] faster than the executed mean ``v_exec``."""
    rows = np.flatnonzero(mask)
    targets = np.zeros((len(means), 2))
    if rows.size:
        act = np.stack([np.full(rows.size, float(speed)), means[rows, 1]], axis=1)
        t, _ = shield_labels(act, scans[rows], laser, policy, radius, chunk)
        targets[rows] = t
        mask[rows[~(t[:, 0] > v_exec[rows] + margin)]] = False
    return targets, mask


def cruise_labels(means, scans, goal, laser: dict, policy, radius: float, config: DistillConfig,
                  chunk: int = _BLOCK):
    """``(targets (N, 2), mask (N,))``: *cruise* labels (``config.cruise_clear``; session 41).

    Alone in the open the distilled models drive at ~0.95 m/s, not ``v_max`` (the fifteenth:
    0.96 m/s, 0.50 s of extra time on an 8 m trip with nothing in view; the paper's 4-robot
    circle 0.148 s). A state is labelled where every beam of every stacked frame reads at least
    ``cruise_clear``, the goal's bearing is within ``cruise_bearing`` and its distance above
    ``cruise_goal``; its target is ``(v_max, the mean's w)`` as the shield would let it be
    executed (:func:`shield_labels` on it), kept only where that drives faster than the
    executed mean. ``scans`` (N, frames, beams) [m], ``goal`` (N, 2) (distance [m], angle [rad]),
    ``laser`` as for :func:`shield_labels`."""
    cfg = config
    mask = np.zeros(len(means), dtype=bool)
    if cfg.cruise_clear is None:
        return np.zeros((len(means), 2)), mask
    v_exec = np.clip(means[:, 0], 0.0, policy.v_max)
    beams = (slice(None) if cfg.cruise_cone is None
             else np.abs(_beam_angles(laser, scans.shape[2])) <= cfg.cruise_cone)
    for k in range(0, len(means), chunk):
        sl = slice(k, k + chunk)
        mask[sl] = ((scans[sl][:, :, beams].min(axis=(1, 2)) >= cfg.cruise_clear)
                    & (np.abs(goal[sl, 1]) <= cfg.cruise_bearing)
                    & (goal[sl, 0] > cfg.cruise_goal) & (v_exec[sl] < policy.v_max))
    return _drive_at(policy.v_max, 0.0, means, mask, v_exec, scans, laser, policy, radius, chunk)


def pace_labels(means, scans, goal, teacher, clearance, laser: dict, policy, radius: float,
                config: DistillConfig, chunk: int = _BLOCK):
    """``(targets (N, 2), mask (N,))``: *pace* labels (``config.pace_near``; session 45).

    Where robots meet, the distilled models brake (the seventeenth to ~0.5 m/s in the middle of
    the 8-robot circle) where NH-ORCA keeps ~0.9 m/s. A state is labelled where the newest frame
    has a return nearer than ``pace_near``, the robot was farther than ``pace_clearance`` from
    every static obstacle (``clearance``, recorded), the goal is farther than ``pace_goal`` and the
    teacher's v (``teacher`` (N, 2), its recorded action) passes the executed mean's by more than
    ``pace_margin``; its target is ``(the teacher's v, the mean's w)`` as the shield would let it
    be executed (:func:`shield_labels` on it: only the teacher's speed is taken, never its turn,
    which steers by ground truth). ``scans`` (N, frames, beams) [m], ``goal`` (N, 2) (distance
    [m], angle [rad]), ``laser`` as for :func:`shield_labels`."""
    cfg = config
    mask = np.zeros(len(means), dtype=bool)
    targets = np.zeros((len(means), 2))
    if cfg.pace_near is None:
        return targets, mask
    v_exec = np.clip(means[:, 0], 0.0, policy.v_max)
    v_teach = np.asarray(teacher, dtype=np.float64)[:, 0]
    for k in range(0, len(means), chunk):
        sl = slice(k, k + chunk)
        mask[sl] = ((scans[sl, -1].min(axis=1) < cfg.pace_near) & (clearance[sl] > cfg.pace_clearance)
                    & (goal[sl, 0] > cfg.pace_goal) & (v_teach[sl] > v_exec[sl] + cfg.pace_margin))
    rows = np.flatnonzero(mask)
    if rows.size:
        act = np.stack([v_teach[rows], means[rows, 1]], axis=1)
        targets[rows], _ = shield_labels(act, scans[rows], laser, policy, radius, chunk)
    return targets, mask


def teach_labels(goal, teacher, scans, laser: dict, policy, radius: float, config: DistillConfig,
                 chunk: int = _BLOCK, means=None):
    """``(targets (N, 2), mask (N,))``: *teach* labels (``config.teach_goal``; session 47): where
    the recorded teacher's action (``teacher`` (N, 2), NaN rows where it gave none) is given and
    the goal (N, 2) (distance [m], angle [rad]) is farther than ``teach_goal`` (with
    ``teach_near``: the newest frame has a return nearer than that; with ``teach_clear``: none
    nearer than that), the teacher's action, clipped to the bounds, as the shield would let it
    be executed on ``scans`` (:func:`shield_labels`; ``laser`` as there). With ``teach_turn``
    the action's v is the model's own mean's (``means`` (N, 2), needed then). The teacher steers
    by ground truth; the student learns what it can of that from its own scans."""
    cfg = config
    targets = np.zeros((len(goal), 2))
    if cfg.teach_goal is None:
        return targets, np.zeros(len(goal), dtype=bool)
    act = np.array(teacher, dtype=np.float64)
    mask = np.isfinite(act).all(axis=1) & (goal[:, 0] > cfg.teach_goal)
    if cfg.teach_turn:
        means = None if means is None else np.asarray(means, dtype=np.float64)
        if means is None or means.shape != act.shape:
            raise ValueError(f"teach_turn needs the model's own means (the v of its targets), one (v, w) row per "
                             f"teacher row {act.shape}, got {None if means is None else means.shape}")
        act[:, 0] = means[:, 0]
    near = math.inf if cfg.teach_near is None else cfg.teach_near
    for k in range(0, len(goal), chunk):
        sl = slice(k, k + chunk)
        nearest = scans[sl, -1].min(axis=1)
        mask[sl] &= (nearest < near) & (nearest >= cfg.teach_clear)
    rows = np.flatnonzero(mask)
    if rows.size:
        a = np.stack([np.clip(act[rows, 0], 0.0, policy.v_max), np.clip(act[rows, 1], -policy.w_max, policy.w_max)],
                     axis=1)
        targets[rows], _ = shield_labels(a, scans[rows], laser, policy, radius, chunk)
    return targets, mask


def arrive_labels(goal, policy, config: DistillConfig):
    """``(targets (N, 2), mask (N,))``: *arrive* labels (``config.arrive_goal``; session 45):
    where the goal (N, 2) (distance [m], angle [rad]) is nearer than ``arrive_goal`` and more
    than ``arrive_bearing`` off the heading, stand and turn to it: ``(0, the bearing clipped to
    [-w_max, w_max])``."""
    cfg = config
    targets = np.zeros((len(goal), 2))
    if cfg.arrive_goal is None:
        return targets, np.zeros(len(goal), dtype=bool)
    mask = (goal[:, 0] < cfg.arrive_goal) & (np.abs(goal[:, 1]) > cfg.arrive_bearing)
    targets[mask, 1] = np.clip(goal[mask, 1], -policy.w_max, policy.w_max)
    return targets, mask


def distill(loaded, states, config: DistillConfig = DistillConfig(), log=None):
    """Fit ``loaded`` (a :class:`~drl_maca.rl.model_io.LoadedModel`) to the shield's corrections
    of its own means on ``states`` (a :class:`~drl_maca.rl.demos.DemoSet` recorded with the
    model's laser). Returns ``(policy, value, normalizer, history)``: the student's networks and
    normaliser (``loaded`` is not changed) and one dict per epoch (plus ``epoch`` 0, before)."""
    import copy

    import torch

    from drl_maca.rl.network import add_inverse_channels
    from drl_maca.rl.ppo import _autocast

    cfg = config
    log = log or (lambda text: None)
    pol, val, norm = copy.deepcopy(loaded.policy), copy.deepcopy(loaded.value), copy.deepcopy(loaded.normalizer)
    laser = loaded.laser
    states.check_compatible(frames=pol.frames, beams=pol.num_beams, range_max=float(laser["range_max"]),
                            fov=float(laser["fov_rad"]), laser_offset=float(laser["offset"]),
                            v_max=pol.v_max, w_max=pol.w_max)
    n = len(states)
    if cfg.pace_near is not None and states.teacher is None:
        raise ValueError("pace labels (pace_near) need a teacher's actions in the states: record them with "
                         "drl-maca demos --teacher nh-orca")
    if cfg.teach_goal is not None and states.teacher is None:
        raise ValueError("teach labels (teach_goal) need a teacher's actions in the states: record them with "
                         "drl-maca demos --teacher swirl")
    if n < 2:
        raise ValueError(f"the states hold {n} samples; record episodes with drl-maca demos --all-steps")
    rng = np.random.default_rng(cfg.seed)
    order = rng.permutation(n)
    n_hold = int(round(cfg.hold_out * n))
    hold, train = np.sort(order[:n_hold]), order[n_hold:]
    S, G, V = states.scans, states.goal, states.vel
    teacher = pol
    if norm.inverse_floor is None and cfg.inverse_floor is not None:
        pol = add_inverse_channels(pol)
        val = add_inverse_channels(val) if val is not None else None
        norm = norm.with_inverse(cfg.inverse_floor, S[train])
        log(f"added inverse-range channels (floor {cfg.inverse_floor:g} m) with zero weights")
    elif norm.inverse_floor is not None and cfg.inverse_floor not in (None, norm.inverse_floor):
        raise ValueError(f"the model has inverse-range channels with floor {norm.inverse_floor:g} m, "
                         f"not {cfg.inverse_floor:g} m: give its floor (or none)")
    # every state normalised once, in blocks, for the student (the teacher's means, the fit and
    # the measurements use them)
    xs = np.empty((n, norm.scan_channels, S.shape[2]), np.float32)
    xg, xv = np.empty((n, 2), np.float32), np.empty((n, 2), np.float32)
    for k in range(0, n, _BLOCK):
        sl = slice(k, k + _BLOCK)
        xs[sl], xg[sl], xv[sl] = norm.normalize(S[sl], G[sl], V[sl])
    xs, xg, xv = torch.from_numpy(xs), torch.from_numpy(xg), torch.from_numpy(xv)
    # the teacher's means: its input is the student's first channels (the statistics are kept)
    mu0 = _normalized_means(teacher, xs if teacher is pol else xs[:, :teacher.frames], xg, xv)
    meta = states.meta  # the laser the states were recorded with: the model's (checked above)
    tgt, msk = shield_labels(mu0, S, meta, pol, cfg.radius)
    # the other labels, each where the ones before it leave the state free: (name, mask, targets)
    extras = []
    labelled = msk.copy()
    for name, on, make in (
            ("teach", cfg.teach_goal is not None,
             lambda: teach_labels(G, states.teacher, S, meta, pol, cfg.radius, cfg, means=mu0)),
            ("go", cfg.go_speed is not None, lambda: go_labels(mu0, S, G, meta, pol, cfg.radius, cfg)),
            ("cruise", cfg.cruise_clear is not None, lambda: cruise_labels(mu0, S, G, meta, pol, cfg.radius, cfg)),
            ("pace", cfg.pace_near is not None,
             lambda: pace_labels(mu0, S, G, states.teacher, states.clearance, meta, pol, cfg.radius, cfg)),
            ("arrive", cfg.arrive_goal is not None, lambda: arrive_labels(G, pol, cfg)),
            ("anchor", cfg.anchor_goal is not None, lambda: (mu0, G[:, 0] < cfg.anchor_goal))):
        if not on:
            continue
        t, m = make()
        m &= ~labelled
        if m.any():
            log(f"{name} labels on {m.mean():.2%} of the states ({int(m.sum())})")
        extras.append((name, m, t))
        labelled |= m
    target = mu0.copy()
    for _, m, t in extras:
        target[m] = t[m]
    target[msk] = tgt[msk]
    target = target.astype(np.float32)
    weight = np.where(labelled, cfg.weight, 1.0).astype(np.float32)
    free = ~labelled  # the states whose means the student should keep
    held_labelled = np.zeros(n, dtype=bool)
    held_labelled[hold] = msk[hold]
    train_labelled = msk.copy()
    train_labelled[hold] = False

    def gap(mu, where, targets=tgt):
        return float(np.abs(targets - mu)[where].sum(1).mean()) if where.any() else float("nan")

    def measure(epoch, mu, seconds, m1=None):
        if m1 is None:
            _, m1 = shield_labels(mu, S, meta, pol, cfg.radius)
        row = {"epoch": epoch, "labelled_train": float(m1[train].mean()),
               "labelled_hold_out": float(m1[hold].mean()) if n_hold else float("nan"),
               "gap_train": gap(mu, train_labelled), "gap_hold_out": gap(mu, held_labelled),
               "drift_v": float(np.abs(mu - mu0)[free, 0].mean()) if free.any() else 0.0,
               "drift_w": float(np.abs(mu - mu0)[free, 1].mean()) if free.any() else 0.0,
               "seconds": float(seconds)}
        for name, m, t in extras:
            row[f"{name}_labelled"] = float(m.mean())
            row[f"gap_{name}"] = gap(mu, m, t)
        log(f"epoch {epoch}: the shield corrects {row['labelled_train']:.2%} of the training states, "
            f"{row['labelled_hold_out']:.2%} held out; gap train {row['gap_train']:.3f}, held out "
            f"{row['gap_hold_out']:.3f}; "
            f"drift v {row['drift_v']:.4f} m/s, w {row['drift_w']:.4f} rad/s"
            + "".join(f"; {name} gap {row[f'gap_{name}']:.3f}" for name, _, _ in extras) + f" ({seconds:.0f} s)")
        return row

    history = [measure(0, mu0, 0.0, msk)]
    history[0]["labelled"] = float(msk.mean())
    t_target, t_weight = torch.from_numpy(target), torch.from_numpy(weight)
    scale = torch.tensor([pol.v_max, pol.w_max], dtype=torch.float32)
    pol.train()
    opt = torch.optim.Adam(pol.parameters(), lr=cfg.lr)

    measured = set(cfg.measured_epochs())
    t0 = time.perf_counter()
    for epoch in range(1, cfg.epochs + 1):
        perm = rng.permutation(train)
        for k in range(0, len(perm), cfg.batch):
            b = torch.from_numpy(perm[k:k + cfg.batch])
            with _autocast(cfg.bf16):
                mean = pol(xs[b], xg[b], xv[b])
            err = (mean.float() - t_target[b]) / scale
            loss = (t_weight[b] * (err ** 2).sum(1)).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        if epoch in measured:
            pol.eval()
            history.append(measure(epoch, _normalized_means(pol, xs, xg, xv), time.perf_counter() - t0))
            pol.train()
    return pol.eval(), (val.eval() if val is not None else None), norm, history


#: columns of the distillation's ``progress.csv`` (one row per epoch, 0 = before the fit)
HISTORY_COLUMNS = ("epoch", "labelled_train", "labelled_hold_out", "gap_train", "gap_hold_out",
                   "drift_v", "drift_w", "seconds")
#: the extra labels in the order they are made (each where the ones before leave the state
#: free; ``distill``), and the two columns each adds where the distillation has it
LABEL_KINDS = ("teach", "go", "cruise", "pace", "arrive", "anchor")


def label_columns(name: str) -> tuple:
    """The ``progress.csv`` columns of one of :data:`LABEL_KINDS`: its share and its gap."""
    return (f"{name}_labelled", f"gap_{name}")


#: the columns of the go labels (``DistillConfig.go_speed``) and of the cruise labels (``cruise_clear``)
GO_COLUMNS, CRUISE_COLUMNS = label_columns("go"), label_columns("cruise")


def write_history(path, history) -> None:
    """The epochs' log as a CSV (the distilled model's curve; ``ship-model`` copies it)."""
    import csv

    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        cols = HISTORY_COLUMNS + tuple(c for name in LABEL_KINDS if history and f"{name}_labelled" in history[0]
                                       for c in label_columns(name))
        w.writerow(cols)
        for row in history:
            w.writerow([row["epoch"]] + [f"{row[k]:.6g}" for k in cols[1:]])


#: the go and cruise labels' float options of ``drl-maca distill``: (DistillConfig field, help)
_LABEL_OPTIONS = (
    ("go_clear", "range [m] ahead a go label needs clear"),
    ("go_cone", "half-width [rad] of that sector ahead"),
    ("go_near", "range [m] of the surface beside the robot"),
    ("go_side", "angle [rad] from straight ahead beyond which that surface lies"),
    ("go_goal", "least goal distance [m] of a go label"),
    ("cruise_bearing", "largest goal bearing [rad] of a cruise label"),
    ("cruise_goal", "least goal distance [m] of a cruise label"),
    ("pace_clearance", "least distance [m] of a pace label's robot from every static obstacle"),
    ("pace_goal", "least goal distance [m] of a pace label"),
    ("pace_margin", "speed [m/s] by which the teacher's v must pass the mean's for a pace label"),
    ("teach_clear", "range [m] every beam of the newest frame must read for a teach label"),
    ("arrive_bearing", "least goal bearing [rad] of an arrive label"),
)


#: the options that switch a label kind on (or change which beams one needs), each off by
#: default: (DistillConfig field, metavar, help)
_OPTIONAL_LABELS = (
    ("go_speed", "M_PER_S", "speed [m/s] of the go labels where the model stalls beside a surface with the way "
                            "ahead clear (default: none)"),
    ("cruise_clear", "M", "range [m] every beam must read for a cruise label: drive at v_max in the open "
                          "(default: none)"),
    ("cruise_cone", "RAD", "a cruise label needs only the beams within RAD of straight ahead clear (default: "
                           "every beam)"),
    ("pace_near", "M", "range [m] of the pace labels: where a return is nearer (robots only, goal ahead) and "
                       "the states' teacher (drl-maca demos --teacher nh-orca) drives faster, its speed "
                       "(default: none)"),
    ("teach_goal", "M", "least goal distance [m] of the teach labels: the states' teacher's whole action "
                        "where it gives one (drl-maca demos --teacher swirl), first of the extra labels "
                        "(default: none)"),
    ("teach_near", "M", "a teach label needs a return nearer than M [m] in the newest frame (default: any "
                        "state)"),
    ("arrive_goal", "M", "range [m] of the arrive labels: where the goal is nearer and more than arrive-bearing "
                         "off the heading, stand and turn to it (default: none)"),
    ("anchor_goal", "M", "keep the model's own means, weighted as labels, where the goal is nearer than M "
                         "[m] and no other label applies (default: none)"),
)


def build_parser() -> argparse.ArgumentParser:
    d = DistillConfig()
    p = argparse.ArgumentParser(
        prog="drl-maca distill",
        description="Fold the safety shield's corrections of a model's own actions into its network by "
                    "regression on recorded states (drl-maca demos --policy MODEL --all-steps), with "
                    "inverse-range input channels added; writes a new model directory.")
    p.add_argument("--model", required=True, metavar="DIR", help="the model to distil (its own means are the teacher)")
    p.add_argument("--states", required=True, metavar="FILE.npz[,...]",
                   help="the model's recorded states (drl-maca demos --policy MODEL --all-steps); comma-separated")
    p.add_argument("--out", required=True, metavar="DIR", help="the model directory to write")
    p.add_argument("--weight", type=float, default=d.weight, help=f"loss weight of corrected states (default {d.weight:g})")
    p.add_argument("--epochs", type=int, default=d.epochs, help=f"passes over the states (default {d.epochs})")
    p.add_argument("--lr", type=float, default=d.lr, help=f"Adam learning rate (default {d.lr:g})")
    p.add_argument("--batch", type=int, default=d.batch, help=f"minibatch size (default {d.batch})")
    p.add_argument("--hold-out", type=float, default=d.hold_out,
                   help=f"share of the states only measured (default {d.hold_out:g})")
    p.add_argument("--inverse-floor", type=float, default=d.inverse_floor,
                   help=f"floor [m] of the inverse-range channels (default {d.inverse_floor:g})")
    p.add_argument("--no-inverse", action="store_true", help="keep the model's input (no inverse-range channels)")
    p.add_argument("--radius", type=float, default=d.radius, help=f"robot disc radius [m] (default {d.radius:g})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"split and minibatch seed (default {d.seed})")
    for field, metavar, text in _OPTIONAL_LABELS:
        p.add_argument("--" + field.replace("_", "-"), type=float, default=getattr(d, field), metavar=metavar,
                       help=text)
    for field, text in _LABEL_OPTIONS:
        p.add_argument("--" + field.replace("_", "-"), type=float, default=getattr(d, field),
                       help=f"{text} (default {getattr(d, field):g})")
    p.add_argument("--teach-turn", action="store_true",
                   help="teach labels take the teacher's turn only, with the model's own speed (default: "
                        "the teacher's whole action)")
    p.add_argument("--bf16", action="store_true",
                   help="fit under CPU bfloat16 autocast (~2x faster with AVX-512 BF16 / AMX; other weights)")
    p.add_argument("--measure-every", type=int, default=d.measure_every, metavar="EPOCHS",
                   help=f"measure the student every EPOCHS epochs and after the last, 0 = after the last only "
                        f"(the progress.csv rows; default {d.measure_every})")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    return p


def config_from_args(args) -> DistillConfig:
    """The :class:`DistillConfig` of parsed ``drl-maca distill`` arguments (validated)."""
    return DistillConfig(weight=args.weight, epochs=args.epochs, lr=args.lr, batch=args.batch,
                         hold_out=args.hold_out, inverse_floor=None if args.no_inverse else args.inverse_floor,
                         radius=args.radius, seed=args.seed, bf16=args.bf16, measure_every=args.measure_every,
                         teach_turn=args.teach_turn,
                         **{f: getattr(args, f) for f, _, _ in _OPTIONAL_LABELS},
                         **{f: getattr(args, f) for f, _ in _LABEL_OPTIONS})


def run(args) -> dict:
    import torch

    from drl_maca.bench import machine_info
    from drl_maca.rl.demos import DemoSet, files_digest, split_paths
    from drl_maca.rl.model_io import load_model, model_exists, save_model

    cfg = config_from_args(args)
    if args.threads is not None:
        if args.threads < 1:
            raise ValueError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(int(args.threads))
    if model_exists(args.out):
        raise ValueError(f"{args.out} already holds a model; give a new directory")
    loaded = load_model(args.model)
    paths = split_paths(args.states)
    states = DemoSet.load_many(paths)
    t0 = time.perf_counter()
    policy, value, norm, history = distill(loaded, states, cfg, log=lambda text: print(text, file=sys.stderr, flush=True))
    wall = time.perf_counter() - t0
    src = loaded.meta
    meta = {"stage": src.get("stage"), "init_model": str(args.model), "iterations": 0,
            "robot_steps": len(states), "wall_time_s": wall, "config": src.get("config"),
            "laser": loaded.laser, "machine": machine_info(),
            "distill": {"settings": asdict(cfg), "states": paths, "states_sha256": files_digest(paths),
                        "states_source": states.meta.get("source"), "samples": len(states), "history": history}}
    save_model(args.out, policy, value, norm, meta, laser=loaded.laser)
    write_history(Path(args.out) / "progress.csv", history)
    return {"out": str(args.out), "samples": len(states), "wall_s": wall, "first": history[0], "last": history[-1]}


def main(argv: Optional[Sequence[str]] = None) -> int:
    from drl_maca.eval.runner import parse_and_run

    out, status = parse_and_run("drl-maca distill", build_parser(), run, argv)
    if out is None:
        return status
    a, b = out["first"], out["last"]
    print(f"wrote {out['out']}: {out['samples']} states, the shield corrects {a['labelled']:.2%} of the model's "
          f"actions there; the student's held out {a['labelled_hold_out']:.2%} -> {b['labelled_hold_out']:.2%}, "
          f"gap {a['gap_hold_out']:.3f} -> {b['gap_hold_out']:.3f} ({out['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
