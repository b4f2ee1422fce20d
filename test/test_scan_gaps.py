"""The gap filter (drl_maca.sim.scan_gaps): hand-made gaps, the loop reference, scans the
simulator rendered with missing returns, and the evaluation option."""
import math

import numpy as np
import pytest

from drl_maca.sim import MultiRobotSim, SimConfig
from drl_maca.sim.reference import fill_scan_gaps_reference
from drl_maca.sim.scan_gaps import fill_scan_gaps

CFG = SimConfig()
A0, INC, RMAX = -0.5 * CFG.fov, CFG.angle_increment, CFG.range_max


def wall(x=1.5):
    """Ranges of the 512 beams to a wall x metres ahead of the laser (no return beyond 4 m)."""
    c = np.cos(CFG.beam_angles())
    return np.where(c > x / RMAX, x / np.maximum(c, 1e-9), RMAX).astype(np.float32)


def test_gaps_in_a_wall_are_closed_where_the_wall_is():
    truth = wall()
    r = truth.copy()
    r[[100, 250, 251, 300, 301, 302]] = RMAX
    out = fill_scan_gaps(r, A0, INC, RMAX, 3)
    assert out == pytest.approx(truth, abs=1e-4)
    assert np.all(r[[100, 250]] == RMAX)  # the input is not changed
    assert out.dtype == np.float32 and fill_scan_gaps(r[None, None], A0, INC, RMAX, 3).shape == (1, 1, 512)


def test_longer_runs_ends_of_the_scan_and_depth_jumps_stay_open():
    r = wall()
    r[200:204] = RMAX  # 4 beams: longer than max_gap 3
    r[0:3] = RMAX      # at the end of the scan: one side only
    r[400] = RMAX      # between a near object and the wall: a depth jump
    r[395:400] = 0.6
    out = fill_scan_gaps(r, A0, INC, RMAX, 3)
    assert np.all(out[200:204] == RMAX) and np.all(out[0:3] == RMAX) and out[400] == RMAX
    assert np.array_equal(fill_scan_gaps(r, A0, INC, RMAX, 4)[200:204] < RMAX, [True] * 4)
    assert np.array_equal(fill_scan_gaps(r, A0, INC, RMAX, 0), r)  # 0 = off
    free = np.full(512, RMAX, dtype=np.float32)
    assert np.array_equal(fill_scan_gaps(free, A0, INC, RMAX, 3), free)


def test_equals_the_loop_reference_on_simulated_scans_with_missing_returns():
    """Scans of the random evaluation layouts rendered with 5 % of the returns missing: the
    filter equals the beam-by-beam reference, closes nearly every missing return to within a
    few centimetres of the exact scan, and leaves the exact scan as it was."""
    from drl_maca.sim.scenarios import get_generator

    exact_sim = MultiRobotSim([get_generator("random_eval", 15)], seed=3, mode="eval")
    lossy_sim = MultiRobotSim([get_generator("random_eval", 15)], seed=3, mode="eval",
                              config=SimConfig(scan_dropout=0.05))
    exact, lossy = exact_sim.reset().scans[:, -1], lossy_sim.reset().scans[:, -1]
    out = fill_scan_gaps(lossy, A0, INC, RMAX, 3)
    ref = np.stack([fill_scan_gaps_reference(s, A0, INC, RMAX, 3) for s in lossy])
    np.testing.assert_allclose(out, ref, atol=1e-5)
    lost = (lossy == RMAX) & (exact < RMAX)
    closed = lost & (out < RMAX)
    assert lost.sum() > 50 and closed.sum() >= 0.9 * lost.sum()
    assert np.abs(out - exact)[closed].max() < 0.05
    assert np.array_equal(fill_scan_gaps(exact, A0, INC, RMAX, 3), exact)


def test_bad_arguments_are_clear_errors():
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="max_gap"):
            fill_scan_gaps(wall(), A0, INC, RMAX, bad)
    with pytest.raises(ValueError, match="range_max"):
        fill_scan_gaps(wall(), A0, INC, math.nan, 3)


def test_eval_fills_the_gaps_for_the_learned_policy(tmp_path):
    """--fill-gaps N: the learned controller's policy sees the filled scan (a spy on the
    policy's input) and the option is recorded with the method."""
    import json

    from drl_maca.eval.cli import main
    from drl_maca.eval.policies import LearnedController
    from drl_maca.eval.runner import run_episode
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer
    from drl_maca.sim import RobotSpec, Scenario

    model = tmp_path / "m"
    save_model(model, PolicyNet(512, 3, 1.0, 1.0, seed=0), None, ObsNormalizer(512, 3), {"note": "t"},
               laser={"beams": 512, "fov_rad": np.pi, "range_max": 4.0, "offset": 0.04})
    sc = Scenario("wall", [RobotSpec(start=(0.0, 0.0, 0.0), goal=(1.0, 0.0))],
                  segments=np.array([[1.6, -3.0, 1.6, 3.0]]), time_limit=0.5).validate()

    def first_scan(ctrl):
        seen = []
        act = ctrl.policy.act
        ctrl.policy.act = lambda scans, goal, vel: (seen.append(scans.copy()), act(scans, goal, vel))[1]
        run_episode(ctrl, sc, seed=0)
        return seen[0][0, -1]

    lossy = first_scan(LearnedController(str(model), scan_dropout=0.1))
    ctrl = LearnedController(str(model), scan_dropout=0.1, fill_gaps=3)
    filled = first_scan(ctrl)
    assert np.sum(lossy[200:312] == RMAX) >= 3  # the wall 1.56 m ahead, with holes
    assert np.all(filled[200:312] < RMAX)  # and without
    assert ctrl.settings()["fill_gaps"] == 3
    with pytest.raises(ValueError, match="fill_gaps"):
        LearnedController(str(model), fill_gaps=-1)
    out = tmp_path / "o"
    assert main(["--policy", str(model), "--suite", "circle", "--robots", "4", "--repeats", "1",
                 "--workers", "1", "--no-plots", "--fill-gaps", "2", "--out", str(out)]) == 0
    assert json.loads((out / "results.json").read_text())["settings"]["methods"]["m"]["fill_gaps"] == 2
