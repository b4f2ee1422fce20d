"""A trained model as a teacher: its actions label a rollout's samples (``PPOConfig.teacher_imitation``).

The teacher acts as ``policy_node`` would drive it: its own saved normaliser, the deterministic
mean clipped to the action bounds (:class:`~drl_maca.rl.policy.LearnedPolicy`, ONNX Runtime where
it works, as on the robot, else torch).
Labels are computed after a rollout from the stored raw observations, so labelling consumes no
random numbers and never changes what the robots do. Not in the paper.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np


#: Turn gain [1/s] of :func:`clear_view_labels`: w = clip(CLEAR_VIEW_TURN_GAIN * angle, ±w_max).
CLEAR_VIEW_TURN_GAIN = 2.0


def straight_to_goal(angle, v_max: float, w_max: float, turn_time: float) -> np.ndarray:
    """``(M, 2)`` actions that turn towards a goal at bearing ``angle`` (M,) [rad] and drive on
    as far as the heading allows: ``w = clip(angle / turn_time, -w_max, w_max)``,
    ``v = v_max * max(cos(angle), 0)`` (the ``straight`` baseline's law, and
    :func:`clear_view_labels`'s)."""
    ang = np.asarray(angle, dtype=np.float64)
    return np.stack([v_max * np.maximum(np.cos(ang), 0.0),
                     np.clip(ang / turn_time, -w_max, w_max)], axis=1)


def clear_view_labels(scans: np.ndarray, goal: np.ndarray, clear_range: float, v_max: float,
                      w_max: float) -> Tuple[np.ndarray, np.ndarray]:
    """Straight-to-goal labels where a robot sees nothing (``PPOConfig.teacher_clear_view``).

    A sample is labelled where every beam of every stacked frame reads at least
    ``clear_range`` [m]: nothing in view, so no reason to leave the line to the goal. Its label
    turns towards the goal and drives on as far as the heading allows:
    ``v = v_max * max(cos(angle), 0)``, ``w = clip(CLEAR_VIEW_TURN_GAIN * angle, -w_max, w_max)``,
    ``angle`` the goal's bearing in the robot frame (``goal[:, 1]``, wrapped to [-pi, pi)).

    Args:
        scans: (M, frames, beams) raw ranges [m].
        goal: (M, 2) goal (distance [m], angle [rad]) in the robot frame.
    Returns ``(targets (M, 2) float32, mask (M,) bool)``; unlabelled rows of ``targets`` are 0.
    """
    scans = np.asarray(scans)
    goal = np.asarray(goal, dtype=np.float64)
    if scans.ndim != 3 or goal.shape != (len(scans), 2):
        raise ValueError(f"clear_view_labels: need scans (M, frames, beams) and goal (M, 2), got "
                         f"{scans.shape} and {goal.shape}")
    if not (clear_range > 0 and v_max > 0 and w_max > 0):
        raise ValueError(f"clear_view_labels: clear_range, v_max and w_max must be > 0, got "
                         f"{clear_range}, {v_max}, {w_max}")
    m = len(scans)
    mask = scans.reshape(m, -1).min(axis=1) >= clear_range if m else np.zeros(0, dtype=bool)
    mask &= np.isfinite(goal).all(axis=1)
    targets = np.zeros((m, 2), dtype=np.float32)
    ang = np.mod(goal[mask, 1] + np.pi, 2.0 * np.pi) - np.pi
    targets[mask] = straight_to_goal(ang, v_max, w_max, 1.0 / CLEAR_VIEW_TURN_GAIN)
    return targets, mask


def parse_groups(text: str) -> Tuple[str, ...]:
    """``"a, b"`` -> ``("a", "b")``; ``""`` -> ``()`` (every group)."""
    return tuple(n.strip() for n in str(text).split(",") if n.strip())


class Teacher:
    """Deterministic actions of a saved model for a run's observations.

    Args:
        model_dir: the teacher's model directory (safetensors; no code runs on load).
        sim_config: the run's ``SimConfig``; the teacher must take its scans (beams, frames),
            from the same laser mount, and have the same action bounds.
        group_names: the simulator's scenario name per group (``MultiRobotSim.group_names``).
        groups: scenario names whose robots are labelled (empty = every robot).
        others: label the robots of every group *not* in ``groups`` instead
            (``PPOConfig.teacher_others``); needs ``groups``.
        free: scenario names whose robots are never labelled (``PPOConfig.teacher_free``;
            they win over ``groups`` and ``others``).
        chunk: rows per forward pass.

    Raises:
        ValueError: a teacher that does not fit the run, or a group name the mix lacks.
    """

    def __init__(self, model_dir, sim_config, group_names: Sequence[str],
                 groups: Sequence[str] = (), others: bool = False, free: Sequence[str] = (),
                 chunk: int = 2048):
        from drl_maca.rl.policy import LearnedPolicy

        self.model_dir = str(model_dir)
        pol = LearnedPolicy(model_dir, deterministic=True, backend="auto")
        sc = sim_config
        src = f"teacher_model {self.model_dir}"
        if (pol.frames, pol.num_beams) != (sc.frames, sc.num_beams):
            raise ValueError(f"{src} takes {pol.frames} x {pol.num_beams} scans, the simulator "
                             f"gives {sc.frames} x {sc.num_beams}: choose a teacher trained on "
                             f"the same scans")
        if (pol.v_max, pol.w_max) != (sc.v_max, sc.w_max):
            raise ValueError(f"{src} has action bounds ({pol.v_max}, {pol.w_max}), the simulator "
                             f"({sc.v_max}, {sc.w_max})")
        offset = (pol.laser or {}).get("offset")
        if offset is None or not np.isclose(float(offset), sc.laser_offset, rtol=0, atol=1e-9):
            raise ValueError(f"{src} was trained with its laser {offset} m ahead of the centre, "
                             f"this run's laser_offset is {sc.laser_offset} m: its actions would "
                             f"answer scans from another mount")
        names = list(group_names)
        for key, listed in (("teacher_groups", groups), ("teacher_free", free)):
            unknown = [g for g in listed if g not in names]
            if unknown:
                raise ValueError(f"{key} names {unknown}, which the run's mix does not hold; "
                                 f"its scenarios: {sorted(set(names))}")
        if others and not groups:
            raise ValueError("a teacher of the other groups needs the groups it leaves out")
        self.policy = pol
        self.groups = tuple(groups)
        self.others = bool(others)
        self.free = tuple(free)
        #: every sample labelled (no groups named either way): no group index needed
        self.every = not self.groups and not self.free
        #: per simulator group: labelled or not
        self.group_mask = np.array([(not groups or ((n in groups) != self.others)) and n not in self.free
                                    for n in names], dtype=bool)
        self.chunk = int(chunk)

    def labels(self, scans: np.ndarray, goal: np.ndarray, vel: np.ndarray,
               group: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
        """``(targets (M, 2) float32, mask (M,) bool)`` for raw observations; ``group`` (M,)
        is each sample's simulator group (needed where the teacher labels some groups only).
        Unlabelled rows of ``targets`` are 0 and are not computed."""
        m = len(scans)
        if not self.every and group is None:
            raise ValueError(f"teacher {self.model_dir} labels some groups only: give each "
                             f"sample's group")
        mask = np.ones(m, dtype=bool) if self.every else self.group_mask[np.asarray(group, dtype=np.int64)]
        targets = np.zeros((m, 2), dtype=np.float32)
        idx = np.flatnonzero(mask)
        for s in range(0, len(idx), self.chunk):
            rows = idx[s:s + self.chunk]
            targets[rows] = self.policy.act(scans[rows], goal[rows], vel[rows])
        return targets, mask
