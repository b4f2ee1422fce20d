"""The safety shield (drl_maca.rl.shield): hand-computed caps and turns, the loop reference, the
settings' validation, and the evaluation's controller and command line with it."""
import json
import math

import numpy as np
import pytest

from drl_maca.rl.shield import Footprint, ShieldConfig, imitation_targets, shield_actions, shield_reference

DISC = Footprint(radius=0.12)
KW = dict(laser_offset=0.04, range_max=4.0, dt=0.1, w_max=1.0)


def one(r, angle, v=1.0, w=0.0, footprint=DISC, config=None, **kw):
    """The shield on one robot with one beam: (v, w, info)."""
    args = {**KW, **kw}
    out, info = shield_actions(np.array([[r]]), np.array([[v, w]]), np.array([angle]),
                               footprint=footprint, config=config, **args)
    return float(out[0, 0]), float(out[0, 1]), {k: v[0] for k, v in info.items()}


def test_a_point_far_ahead_does_not_limit():
    # x = 0.04 + 0.5 = 0.54 m, gap 0.42 m: cap (0.42 - 0.02) / (0.3 * 1) = 1.333 m/s > v
    v, w, info = one(0.5, 0.0, v=1.0, w=0.3)
    assert (v, w) == (1.0, 0.3) and not info["slowed"] and not info["turned"]


def test_a_point_near_ahead_caps_v_and_turns_right():
    # x = 0.24 m, gap 0.12 m: cap (0.12 - 0.02) / 0.3 = 1/3 m/s < 0.5 v: blocked, dead ahead -> right
    v, w, info = one(0.2, 0.0, v=1.0, w=0.0)
    assert v == pytest.approx(1 / 3, abs=1e-9)
    assert w == pytest.approx(-0.5) and info["slowed"] and info["turned"]
    # not blocked (cap 1/3 >= 0.5 * 0.6): slowed only, the policy's w kept
    v, w, info = one(0.2, 0.0, v=0.6, w=0.25)
    assert w == 0.25 and info["slowed"] and not info["turned"]
    # the half-step heading: w 0.25 turns the point 0.5 * 0.25 * 0.1 = 0.0125 rad off the axis
    assert v == pytest.approx(0.1 / (0.3 * math.cos(0.0125)), abs=1e-9)


def test_a_point_beside_is_weighted_by_its_closing_factor():
    # beam at +90 deg, 0.15 m: p = (0.04, 0.15), |p| = 0.155242, closing 0.04 / |p| = 0.257663,
    # gap 0.035242: cap (0.035242 - 0.02) / (0.3 * 0.257663) = 0.197180 m/s; on the left -> turn right
    v, w, info = one(0.15, math.pi / 2, v=0.9, w=0.0)
    assert v == pytest.approx(0.197180, abs=1e-5)
    assert w == pytest.approx(-0.5) and info["turned"]
    assert one(0.15, math.pi / 2, v=0.9, w=0.8)[1] == pytest.approx(-0.8)  # max(|w|, 0.5), away
    # beam at 45 deg, 0.3 m: |p| = 0.329500, closing 0.765195, cap (0.2095 - 0.02) / (0.3 * 0.765195)
    v, _, _ = one(0.3, math.pi / 4, v=1.0)
    assert v == pytest.approx(0.825500, abs=1e-5)
    # a point on the right is left by turning left
    _, w, _ = one(0.15, -math.pi / 2, v=0.9, w=0.0)
    assert w == pytest.approx(0.5)


def test_points_beside_with_the_laser_at_the_centre_never_limit():
    # laser at the centre: a point at 90 deg has closing 0 (<= min_closing), driving does not close it
    v, w, info = one(0.13, math.pi / 2, v=1.0, w=0.1, laser_offset=0.0)
    assert (v, w) == (1.0, 0.1) and math.isinf(info["cap"])


def test_no_return_nothing_to_cap_and_a_stopped_robot_are_left_alone():
    for r in (4.0, 5.0, np.inf, np.nan):
        assert one(r, 0.0, v=1.0, w=-0.2)[:2] == (1.0, -0.2)
    assert one(0.1, 0.0, v=0.0, w=0.3)[:2] == (0.0, 0.3)  # v = 0: nothing to slow, no turn forced


def test_inside_the_min_gap_the_robot_stops_and_turns_away():
    v, w, _ = one(0.09, 0.3, v=0.7, w=0.2)  # gap < 0.02 m, on the left
    assert v == 0.0 and w == pytest.approx(-0.5)
    v, w, _ = one(0.09, -0.3, v=0.7, w=0.9, config=ShieldConfig(turn_rate=0.6))
    assert v == 0.0 and w == pytest.approx(0.9)  # already faster than turn_rate: keeps |w|, turns away
    v, w, _ = one(0.09, 0.0, v=0.7, w=0.2, config=ShieldConfig(block_ratio=0.0))
    assert v == 0.0 and w == 0.2  # block_ratio 0: never turns


def test_a_box_footprint():
    box = Footprint(radius=0.0, half_x=0.2, half_y=0.125)
    # a point beside the box's side (|x| < half_x): driving does not close it -> no cap; but it lies
    # within the corner radius hypot(0.2, 0.125) = 0.2358 (+ min_gap) of the centre: no turning
    v, w, info = one(0.2, math.pi / 2, v=0.8, w=0.4, footprint=box)
    assert v == 0.8 and w == 0.0 and info["held"]
    # the same point for the disc: a cap from its closing factor, turning allowed
    # (half a step at w 0.4 turns it 0.02 rad: closing 0.2157, cap 0.989 m/s)
    v, w, info = one(0.2, math.pi / 2, v=1.0, w=0.4)
    assert v == pytest.approx(0.989, abs=2e-3) and w == 0.4 and not info["held"]
    # a point ahead of the box front: x = 0.34, gap 0.14: cap (0.14 - 0.02) / 0.3 = 0.4 m/s
    v, _, _ = one(0.3, 0.0, v=1.0, footprint=box)
    assert v == pytest.approx(0.4, abs=1e-9)
    # a disc footprint grown around a box: the gap is the box's minus the radius
    v, _, _ = one(0.3, 0.0, v=1.0, footprint=Footprint(radius=0.05, half_x=0.2, half_y=0.125))
    assert v == pytest.approx((0.14 - 0.05 - 0.02) / 0.3, abs=1e-9)


def test_imitation_targets_replace_what_the_shield_corrects():
    """imitation_targets: a wall 0.2 m ahead -> v is the cap 1/3 m/s and w the right turn -0.5
    (hand-computed in test_a_point_near_ahead_caps_v_and_turns_right); the mean's v above v_max
    (v_gain) is executed as v_max; free space -> no label, the target is the mean itself; a
    radius array is the same as a list of discs."""
    ranges = np.array([[0.2], [4.0], [0.2]])
    means = np.array([[1.04, 0.0], [1.04, 0.3], [0.6, 0.25]])
    tgt, mask = imitation_targets(means, ranges, np.array([0.0]), footprint=np.full(3, 0.12),
                                  v_max=1.0, **KW)
    assert mask.tolist() == [True, False, True]
    assert tgt[0] == pytest.approx([1 / 3, -0.5], abs=1e-9)
    assert tgt[1].tolist() == [1.04, 0.3]  # untouched: the mean as the network gave it
    # slowed but not blocked: v is the shield's, w the policy's own
    assert tgt[2] == pytest.approx([0.1 / (0.3 * math.cos(0.0125)), 0.25], abs=1e-9)
    same, _ = imitation_targets(means, ranges, np.array([0.0]), footprint=[DISC] * 3, v_max=1.0, **KW)
    np.testing.assert_array_equal(same, tgt)
    with pytest.raises(ValueError, match="disc radii"):
        imitation_targets(means, ranges, np.array([0.0]), footprint=np.array([0.12, -1.0, 0.12]),
                          v_max=1.0, **KW)
    with pytest.raises(ValueError, match="means"):
        imitation_targets(means[:, :1], ranges, np.array([0.0]), footprint=DISC, v_max=1.0, **KW)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vectorised_shield_equals_the_loop_reference(seed):
    rng = np.random.default_rng(seed)
    n, k = 24, 64
    ang = np.linspace(-math.pi / 2, math.pi / 2, k)
    r = rng.uniform(0.05, 1.5, (n, k))
    r[rng.random((n, k)) < 0.3] = 4.0
    r[rng.random((n, k)) < 0.05] = np.nan
    r[:3] = 4.0  # robots that see nothing
    act = np.stack([rng.uniform(0, 1, n), rng.uniform(-1, 1, n)], axis=1)
    act[3, 0] = 0.0
    fps = [DISC, Footprint(radius=0.2), Footprint(radius=0.0, half_x=0.15, half_y=0.15),
           Footprint(radius=0.02, half_x=0.2, half_y=0.1)]
    fp = [fps[i % 4] for i in range(n)]
    cfg = ShieldConfig(horizon=float(rng.uniform(0.1, 1.0)), min_gap=float(rng.uniform(0, 0.05)))
    got, info = shield_actions(r, act, ang, footprint=fp, config=cfg, **KW)
    want = shield_reference(r, act, ang, footprint=fp, config=cfg, **KW)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert info["slowed"].any() and info["turned"].any() and info["held"].any()  # every rule ran
    assert np.all(got[:, 0] <= act[:, 0]) and np.all(got[:, 0] >= 0) and np.all(np.abs(got[:, 1]) <= 1.0)
    assert np.array_equal(got[:3], act[:3])


def test_bad_settings_and_inputs_say_what_is_wrong():
    with pytest.raises(ValueError, match="horizon"):
        ShieldConfig(horizon=0.0)
    with pytest.raises(ValueError, match="block_ratio"):
        ShieldConfig(block_ratio=1.5)
    with pytest.raises(ValueError, match="min_gap"):
        ShieldConfig(min_gap=float("nan"))
    with pytest.raises(ValueError, match="all 0"):
        Footprint(radius=0.0)
    with pytest.raises(ValueError, match="half_x"):
        Footprint(half_x=-0.1)
    with pytest.raises(ValueError, match="actions must be"):
        shield_actions(np.ones((2, 3)), np.ones((3, 2)), np.zeros(3), footprint=DISC, **KW)
    with pytest.raises(ValueError, match="one per robot"):
        shield_actions(np.ones((2, 3)), np.ones((2, 2)), np.zeros(3), footprint=[DISC], **KW)


# ----------------------------------------------------------------------------- evaluation
def test_learned_controller_passes_its_actions_through_the_shield():
    """The evaluation's controller with a shield: each step's action is shield_actions of the
    policy's own action on the newest frame, with each robot's footprint from the simulator."""
    from drl_maca.eval.policies import GroundTruth, LearnedController, robot_footprints
    from drl_maca.paths import default_model_dir
    from drl_maca.sim import MultiRobotSim
    from drl_maca.sim.scenarios import get_generator

    model = default_model_dir()
    plain = LearnedController(model)
    shielded = LearnedController(model, shield=ShieldConfig(horizon=0.6))
    sim = MultiRobotSim([get_generator("heterogeneous")], seed=3, mode="eval",
                        config=plain_config(plain))
    obs = sim.reset()
    for c in (plain, shielded):
        c.reset(sim, 3)
    fps = robot_footprints(sim)
    assert any(not f.is_disc for f in fps) and any(f.is_disc for f in fps)
    cfg = sim.config
    seen = 0
    for _ in range(400):
        gt = GroundTruth.from_sim(sim)
        raw = plain.act(obs, gt)
        got = shielded.act(obs, gt)
        want, info = shield_actions(obs.scans[:, -1], raw, cfg.beam_angles(), laser_offset=cfg.laser_offset,
                                    range_max=cfg.range_max, footprint=fps, dt=cfg.dt, w_max=cfg.w_max,
                                    config=ShieldConfig(horizon=0.6))
        want[~(gt.active & gt.controlled)] = 0.0
        np.testing.assert_allclose(got, want, atol=1e-6)
        seen += int(info["slowed"].sum())
        obs, *_ = sim.step(got)
        if sim.all_done or seen > 20:
            break
    assert seen > 0  # the shield acted at some step (robots meet at the centre)
    assert shielded.settings()["shield"]["horizon"] == 0.6 and plain.settings()["shield"] is None


def plain_config(controller):
    from drl_maca.sim import SimConfig

    return SimConfig(frames=controller.frames, **controller.sim_laser)


def test_eval_cli_with_the_shield(tmp_path):
    from drl_maca.eval import cli

    out = tmp_path / "ev"
    res = cli.run(cli.build_parser().parse_args(
        ["--policy", "models/stage2", "--suite", "corridor", "--repeats", "1", "--workers", "1",
         "--no-plots", "--shield-set", "horizon=0.4", "--out", str(out)]))
    rec = res["records"][0]
    assert rec["policy"] == "stage2+shield"
    assert res["settings"]["methods"]["stage2+shield"]["shield"]["horizon"] == 0.4
    assert json.loads((out / "results.json").read_text())["records"][0]["policy"] == "stage2+shield"
    with pytest.raises(ValueError, match="KEY=VALUE"):
        cli.run(cli.build_parser().parse_args(["--policy", "models/stage2", "--suite", "corridor",
                                               "--shield-set", "speed=1", "--out", str(out)]))
    with pytest.raises(ValueError, match="turn_rate"):
        cli.run(cli.build_parser().parse_args(["--policy", "models/stage2", "--suite", "corridor",
                                               "--shield-set", "turn_rate=-1", "--out", str(out)]))
