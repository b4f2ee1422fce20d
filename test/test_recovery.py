"""The stall recovery (drl_maca.rl.recovery): hand-computed sequences of modes and commands, the
loop reference, the settings' validation, and the evaluation's controller and command line with
it (the results page's random layout 3 stand-off)."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from drl_maca.rl.recovery import DRIVE, POLICY, SPIN, RecoveryConfig, StallRecovery, recovery_reference

#: 9 beams, -90 to 90 deg by 22.5 deg: the cone of 0.4 rad holds the three middle ones
ANGLES = np.linspace(-math.pi / 2, math.pi / 2, 9)
CFG = RecoveryConfig(stall_time=1.0, stall_distance=0.1, min_goal=0.5, spin_rate=1.0, open_range=0.8,
                     cone=0.4, drive_speed=0.3, drive_time=0.5, stop_range=0.3)
DT = 0.25  # exact in binary: the times k * DT are exact
POLICY_ACT = (0.05, 0.2)


def pocket(front=0.2, left=0.15, right=2.0):
    """A scan with ``front`` on the three beams within the cone, ``left`` / ``right`` beside."""
    s = np.full(9, right)
    s[5:] = left
    s[3:6] = front
    return s


def run(scans, goals, config=CFG, v_max=1.0, w_max=1.0):
    """One robot through StallRecovery: (commands (T, 2), modes (T,)); checked against the
    loop reference on the way."""
    rec = StallRecovery(1, ANGLES, config, v_max=v_max, w_max=w_max)
    cmds, modes = [], []
    for k, (s, g) in enumerate(zip(scans, goals)):
        c, m = rec.step(np.array([POLICY_ACT]), np.array([g]), np.array([s]), k * DT)
        cmds.append(c[0])
        modes.append(m[0])
    cmds, modes = np.array(cmds), np.array(modes)
    ref_c, ref_m = recovery_reference(np.tile(POLICY_ACT, (len(scans), 1)), goals, scans,
                                      DT * np.arange(len(scans)), ANGLES, config, v_max=v_max, w_max=w_max)
    np.testing.assert_array_equal(modes, ref_m)
    np.testing.assert_allclose(cmds, ref_c)
    return cmds, modes, rec


def test_a_stall_spins_towards_the_open_side_then_drives_out_then_hands_back():
    # no progress from t = 0: stalled at t = 1.0 (k = 4); the left half reads 0.15 (a robot),
    # the right half 2.0 on its three outer beams: spin right (w = -1) while the way ahead reads
    # 0.2; at k = 6 it reads 2.0: drive 0.3 m/s straight until t = 1.5 + 0.5 = 2.0 (k = 8), then
    # the policy again, the stall clock restarted at t = 2.0: the next stall at t = 3.0 (k = 12)
    scans = [pocket()] * 6 + [pocket(front=2.0)] * 8
    cmds, modes, rec = run(scans, [(3.0, 0.5)] * 14)
    assert list(modes) == [POLICY] * 4 + [SPIN] * 2 + [DRIVE] * 2 + [POLICY] * 4 + [DRIVE] * 2
    np.testing.assert_allclose(cmds[:4], [POLICY_ACT] * 4)
    np.testing.assert_allclose(cmds[4:6], [(0.0, -1.0)] * 2)
    np.testing.assert_allclose(cmds[6:8], [(0.3, 0.0)] * 2)
    np.testing.assert_allclose(cmds[8:12], [POLICY_ACT] * 4)
    # k = 12: stalled again with the way ahead open: straight to the drive out
    np.testing.assert_allclose(cmds[12:], [(0.3, 0.0)] * 2)
    assert rec.started == 2


def test_progress_and_the_goal_nearby_hold_the_recovery_off():
    scans = [pocket()] * 12
    # 0.1 m nearer every step: the clock restarts every step
    _, modes, _ = run(scans, [(3.0 - 0.1 * k, 0.0) for k in range(12)])
    assert set(modes) == {POLICY}
    # 0.05 m per step: 0.1 m every second step, never 1 s without it
    _, modes, _ = run(scans, [(3.0 - 0.05 * k, 0.0) for k in range(12)])
    assert set(modes) == {POLICY}
    # standing still 0.4 m from the goal (< min_goal 0.5): arriving, not stalled
    _, modes, _ = run(scans, [(0.4, 0.0)] * 12)
    assert set(modes) == {POLICY}
    # 0.09 m per second is not progress (< stall_distance): stalled at t = 1.0
    _, modes, _ = run(scans, [(3.0 - 0.0225 * k, 0.0) for k in range(12)])
    assert modes[3] == POLICY and modes[4] == SPIN


def test_the_spin_gives_up_after_a_full_turn():
    # spin_rate 2 rad/s: a full turn takes pi s; from t = 1.0 the spin ends at t >= 1 + pi
    # (k = 17, t = 4.25), the policy drives and the next stall is 1 s later (k = 21)
    cfg = RecoveryConfig(**{**CFG.to_dict(), "spin_rate": 2.0})
    cmds, modes, _ = run([pocket()] * 23, [(3.0, 0.5)] * 23, config=cfg, w_max=2.0)
    assert list(modes) == [POLICY] * 4 + [SPIN] * 13 + [POLICY] * 4 + [SPIN] * 2
    np.testing.assert_allclose(cmds[4:17], [(0.0, -2.0)] * 13)
    np.testing.assert_allclose(cmds[17:21], [POLICY_ACT] * 4)


def test_the_drive_out_ends_where_something_is_near_ahead():
    # stalled at t = 1.0 with the way ahead open: the drive out (until t = 1.5); at t = 1.25 a
    # beam ahead reads 0.25 < stop_range 0.3: the policy again
    scans = [pocket()] * 4 + [pocket(front=2.0)] + [pocket(front=0.25)] * 3
    cmds, modes, _ = run(scans, [(3.0, 0.5)] * 8)
    assert list(modes) == [POLICY] * 4 + [DRIVE] + [POLICY] * 3
    np.testing.assert_allclose(cmds[4], (0.3, 0.0))
    np.testing.assert_allclose(cmds[5:], [POLICY_ACT] * 3)


def test_a_tie_spins_to_the_goal_side_and_the_robot_bounds_clip():
    even = pocket(front=0.2, left=2.0, right=2.0)
    _, modes, _ = run([even] * 5, [(3.0, -0.3)] * 5)
    cmds, _, _ = run([even] * 5, [(3.0, -0.3)] * 5, w_max=0.5)
    assert modes[4] == SPIN and tuple(cmds[4]) == (0.0, -0.5)
    cmds, _, _ = run([even] * 5, [(3.0, 0.3)] * 5)
    assert tuple(cmds[4]) == (0.0, 1.0)
    cmds, _, _ = run([pocket(front=2.0)] * 5, [(3.0, 0.3)] * 5, v_max=0.2)
    assert tuple(cmds[4]) == (0.2, 0.0)
    # more open beams on the left than on the right: left, whatever the goal's side
    cmds, _, _ = run([pocket(left=2.0, right=0.15)] * 5, [(3.0, -0.3)] * 5)
    assert tuple(cmds[4]) == (0.0, 1.0)


def test_reset_forgets_the_stall_of_the_rows_given():
    rec = StallRecovery(2, ANGLES, CFG)
    scan = np.stack([pocket(), pocket()])
    goal = np.array([(3.0, 0.5), (3.0, 0.5)])
    for k in range(4):
        rec.step(np.tile(POLICY_ACT, (2, 1)), goal, scan, k * DT)
    rec.reset([1])  # robot 1 got a new goal at t = 0.75
    _, modes = rec.step(np.tile(POLICY_ACT, (2, 1)), goal, scan, 4 * DT)
    assert list(modes) == [SPIN, POLICY]
    rec.reset()
    _, modes = rec.step(np.tile(POLICY_ACT, (2, 1)), goal, scan, 5 * DT)
    assert list(modes) == [POLICY, POLICY] and rec.started == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vectorised_recovery_equals_the_loop_reference(seed):
    """Six robots over 120 steps of random scans (the way ahead open or not, sides uneven) and
    goal distances that stand still for a while, then fall: every mode and command equals the
    one-robot loop's."""
    rng = np.random.default_rng(seed)
    n, steps = 6, 120
    cfg = RecoveryConfig(stall_time=1.0, drive_time=0.7, spin_rate=1.5)
    scans = rng.choice([0.2, 0.5, 1.0, 3.0], size=(steps, n, 9), p=[0.3, 0.2, 0.2, 0.3])
    dist = np.maximum(4.0 - np.cumsum(rng.choice([0.0, 0.15], p=[0.875, 0.125], size=(steps, n)), axis=0), 0.3)
    goals = np.stack([dist, rng.uniform(-1, 1, size=(steps, n))], axis=2)
    acts = np.stack([rng.uniform(0, 1, (steps, n)), rng.uniform(-1, 1, (steps, n))], axis=2)
    times = 0.1 * np.arange(steps)
    rec = StallRecovery(n, ANGLES, cfg, v_max=0.8, w_max=1.2)
    got_c, got_m = [], []
    for k in range(steps):
        c, m = rec.step(acts[k], goals[k], scans[k], times[k])
        got_c.append(c)
        got_m.append(m)
    got_c, got_m = np.array(got_c), np.array(got_m)
    assert {SPIN, DRIVE} <= set(got_m.ravel())
    for i in range(n):
        ref_c, ref_m = recovery_reference(acts[:, i], goals[:, i], scans[:, i], times, ANGLES, cfg,
                                          v_max=0.8, w_max=1.2)
        np.testing.assert_array_equal(got_m[:, i], ref_m)
        np.testing.assert_allclose(got_c[:, i], ref_c)


@pytest.mark.parametrize("field,value,text", [
    ("stall_time", 0.0, "> 0 s"), ("stall_distance", -0.1, "> 0 m"), ("min_goal", -1.0, ">= 0 m"),
    ("spin_rate", 0.0, "> 0 rad/s"), ("open_range", 0.0, "> 0 m"), ("cone", 2.0, r"\(0, pi/2\]"),
    ("drive_speed", 0.0, "> 0 m/s"), ("drive_time", -1.0, "> 0 s"), ("stop_range", 0.9, "open_range"),
    ("stall_time", float("nan"), "finite"), ("cone", True, "finite")])
def test_bad_settings_are_refused_with_the_field_named(field, value, text):
    with pytest.raises(ValueError, match=f"RecoveryConfig.{field}.*{text}"):
        RecoveryConfig(**{field: value})


def test_bad_construction_is_refused():
    with pytest.raises(ValueError, match="n >= 1"):
        StallRecovery(0, ANGLES)
    with pytest.raises(ValueError, match="at least two beams"):
        StallRecovery(1, [0.0])
    with pytest.raises(ValueError, match="holds no beam"):
        StallRecovery(1, [-1.5, 1.5], RecoveryConfig(cone=0.4))
    with pytest.raises(ValueError, match="RecoveryConfig"):
        StallRecovery(1, ANGLES, config={"stall_time": 1})
    with pytest.raises(ValueError, match="v_max > 0"):
        StallRecovery(1, ANGLES, v_max=0.0)


# ----------------------------------------------------------------------------- evaluation
def _layout3_episode(model, repeat, recovery):
    """The results page's random layout 3, repeat ``repeat`` (seed 0) with the shield: robots 2
    and 7 of ``model`` stand off (the seventeenth's side by side against a block, each with its
    goal beyond the other, session 42; the eighteenth's face to face in a gap, session 45)."""
    from drl_maca.eval.policies import LearnedController
    from drl_maca.eval.runner import repeat_seed, run_episode
    from drl_maca.rl.shield import ShieldConfig
    from drl_maca.sim.scenarios import get_generator

    c = LearnedController(Path(__file__).resolve().parents[1] / "models" / model, threads=1, shield=ShieldConfig(),
                          recovery=recovery)
    return c, run_episode(c, get_generator("random_eval", index=3), repeat_seed(0, repeat), record=False)


@pytest.mark.parametrize("model, repeat", [("stage2_seventeenth", 2), ("stage2_eighteenth", 3)])
def test_the_recovery_breaks_the_stand_off_of_random_layout_3(model, repeat):
    _, plain = _layout3_episode(model, repeat, None)
    assert list(np.flatnonzero(plain.outcome != 1)) == [2, 7], \
        f"{model} no longer stands off here: find the recovery another stand-off"
    c, rec = _layout3_episode(model, repeat, RecoveryConfig())
    assert np.all(rec.outcome == 1)
    assert c._recovery.started >= 2
    assert c.settings()["recovery"]["stall_time"] == RecoveryConfig().stall_time


def test_eval_cli_with_the_recovery(tmp_path):
    from drl_maca.eval import cli

    out = tmp_path / "ev"
    res = cli.run(cli.build_parser().parse_args(
        ["--policy", "models/stage2", "--suite", "corridor", "--repeats", "1", "--workers", "1",
         "--no-plots", "--shield", "--recovery-set", "stall_time=3", "--out", str(out)]))
    rec = res["records"][0]
    assert rec["policy"] == "stage2+shield+recovery"
    assert res["settings"]["methods"]["stage2+shield+recovery"]["recovery"]["stall_time"] == 3.0
    assert json.loads((out / "results.json").read_text())["records"][0]["policy"] == "stage2+shield+recovery"
    with pytest.raises(ValueError, match="KEY=VALUE"):
        cli.run(cli.build_parser().parse_args(["--policy", "models/stage2", "--suite", "corridor",
                                               "--shield", "--recovery-set", "speed=1", "--out", str(out)]))
    with pytest.raises(ValueError, match="drive_time"):
        cli.run(cli.build_parser().parse_args(["--policy", "models/stage2", "--suite", "corridor",
                                               "--shield", "--recovery-set", "drive_time=0", "--out", str(out)]))
    with pytest.raises(ValueError, match="--recovery needs --shield"):
        cli.run(cli.build_parser().parse_args(["--policy", "models/stage2", "--suite", "corridor",
                                               "--recovery", "--out", str(out)]))
    from drl_maca.eval.policies import LearnedController

    with pytest.raises(ValueError, match="drives out through the safety shield"):
        LearnedController("models/stage2", recovery=RecoveryConfig())
