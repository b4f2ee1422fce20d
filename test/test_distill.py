"""``drl-maca distill`` (drl_maca.rl.distill): the shield's label by hand, a real fit on the shipped
model's recorded states (the labelled gap falls, the rest stays), the command's model file and
its refusals."""
import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

from drl_maca.eval.demos import collect_demos
from drl_maca.eval.runner import ControllerSpec, ScenarioSpec
from drl_maca.rl.demos import DemoSet, files_digest
from drl_maca.rl.distill import (CRUISE_COLUMNS, GO_COLUMNS, HISTORY_COLUMNS, DistillConfig, cruise_labels, distill,
                                 go_labels, main, shield_labels)
from drl_maca.rl.model_io import load_model
from drl_maca.rl.policy import LearnedPolicy, reference_actions

ROOT = Path(__file__).resolve().parents[1]
MODEL = str(ROOT / "models" / "stage2_eleventh")  # a model without inverse-range channels


@pytest.fixture(scope="module")
def states(tmp_path_factory):
    """Every step of the shipped model's episodes on two crowded training groups (real sim)."""
    demos, _ = collect_demos(ControllerSpec(MODEL), [ScenarioSpec("train_group_swap", 12),
                                                     ScenarioSpec("train_random_dense", 15)],
                             2, seed=38000, workers=1, all_steps=True)
    path = tmp_path_factory.mktemp("distill") / "states.npz"
    demos.save(path)
    return demos, path


def test_shield_label_of_a_wall_ahead_by_hand():
    """One return 0.3 m straight ahead of the laser (the two middle beams, +-fov/1022), a disc of
    0.12 m, ShieldConfig() (horizon 0.3 s, min gap 0.02 m): v may be at most
    (|p| - 0.12 - 0.02) / (0.3 * x / |p|); a mean of 1 m/s is cut to it, w kept (not blocked:
    the cap is above half of v); a mean of 0.3 m/s is left alone (no label)."""
    model = load_model(MODEL)
    laser = {"fov": math.pi, "range_max": 6.0, "laser_offset": 0.04, "dt": 0.1}
    scans = np.full((2, 3, 512), 6.0, np.float32)
    scans[:, -1, 255:257] = 0.3
    a = math.pi / 1022  # the middle beams' angle from the heading
    x, y = 0.04 + 0.3 * math.cos(a), 0.3 * math.sin(a)
    e = math.hypot(x, y)
    cap = (e - 0.12 - 0.02) / (0.3 * x / e)
    assert 0.5 < cap < 1.0
    tgt, msk = shield_labels(np.array([[1.0, 0.0], [0.3, 0.2]]), scans, laser, model.policy, 0.12)
    assert msk.tolist() == [True, False]
    np.testing.assert_allclose(tgt[0], [cap, 0.0], rtol=1e-5)
    np.testing.assert_allclose(tgt[1], [0.3, 0.2])


def test_go_labels_by_hand():
    """A robot stalled beside a wall (returns 0.25 m away at 80-90 deg to its right in the newest
    frame, 6 m everywhere else) with its goal 3 m off: the go label drives on at go_speed with the
    mean's own turn (the shield lets it: nothing ahead). No label where the mean already drives,
    where something is within go_clear ahead (in any stacked frame), where nothing is beside it,
    where the goal is near, where the shield would cut the go action to the mean's speed, or
    with go_speed None."""
    model = load_model(MODEL)
    laser = {"fov": math.pi, "range_max": 6.0, "laser_offset": 0.04, "dt": 0.1}
    cfg = DistillConfig(go_speed=0.5)
    ang = -0.5 * math.pi + (math.pi / 511) * np.arange(512)
    right = (ang > -0.5 * math.pi + 1e-9) & (ang < -0.5 * math.pi + math.radians(10))
    scans = np.full((7, 3, 512), 6.0, np.float32)
    scans[:, -1, right] = 0.25
    scans[2, 0, 256] = 1.2          # something ahead in the oldest frame
    scans[3, -1, right] = 6.0        # nothing beside
    scans[5, -1, np.abs(ang) < 0.05] = 0.5  # a return ahead at 0.5 m: inside go_clear anyway
    means = np.array([[0.03, -0.2], [0.6, 0.0], [0.03, 0.0], [0.03, 0.0], [0.03, 0.0], [0.03, 0.0],
                      [-0.1, 0.3]])
    goal = np.array([[3.0, -1.2], [3.0, 0.0], [3.0, 0.0], [3.0, 0.0], [0.8, 0.0], [3.0, 0.0], [3.0, 0.0]])
    tgt, msk = go_labels(means, scans, goal, laser, model.policy, 0.12, cfg)
    assert msk.tolist() == [True, False, False, False, False, False, True]
    np.testing.assert_allclose(tgt[0], [0.5, -0.2])
    np.testing.assert_allclose(tgt[6], [0.5, 0.3])  # a negative mean runs at 0 and is lifted
    # a wall along the right flank (beyond 1.05 rad right, the newest frame): at 0.3 m the go
    # action passes the shield; at 0.15 m the shield slows it and turns it away (the label is
    # the shield's action); at 0.13 m it stops it, no faster than the mean: no label
    side = (ang > -0.5 * math.pi + 1e-9) & (ang < -1.05)
    flank = np.full((3, 3, 512), 6.0, np.float32)
    for k, r in enumerate((0.3, 0.15, 0.13)):
        flank[k, -1, side] = r
    m3 = np.array([[0.03, -1.0]] * 3)
    t1, m1 = go_labels(m3, flank, np.array([[3.0, -1.0]] * 3), laser, model.policy, 0.12, cfg)
    shielded, cut = shield_labels(np.array([[0.5, -1.0]] * 3), flank, laser, model.policy, 0.12)
    assert cut.tolist() == [False, True, True] and 0.08 < shielded[1, 0] < 0.5 and shielded[2, 0] < 0.08
    assert m1.tolist() == [True, True, False]
    np.testing.assert_allclose(t1[:2], [[0.5, -1.0], shielded[1]])
    none_t, none_m = go_labels(means, scans, goal, laser, model.policy, 0.12, DistillConfig())
    assert not none_m.any() and not none_t.any()
    with pytest.raises(ValueError, match="DistillConfig.go_speed"):
        DistillConfig(go_speed=0.0)
    with pytest.raises(ValueError, match="DistillConfig.go_side"):
        DistillConfig(go_cone=1.2)


def test_cruise_labels_by_hand():
    """Nothing within 2 m in any stacked frame, the goal 3 m away within 0.5 rad of straight
    ahead: the cruise label drives at v_max (1 m/s) with the mean's own turn. No label where a
    return is nearer than cruise_clear in any frame (the oldest too), where the goal's bearing
    or distance is out of bounds, where the mean already drives at v_max (v_gain > 1 lets it
    pass v_max: it is executed at v_max), or with cruise_clear None."""
    model = load_model(MODEL)
    laser = {"fov": math.pi, "range_max": 6.0, "laser_offset": 0.04, "dt": 0.1}
    cfg = DistillConfig(cruise_clear=2.0)
    scans = np.full((7, 3, 512), 6.0, np.float32)
    scans[1, 0, 40] = 1.9            # a return at 1.9 m in the oldest frame, far to the right
    scans[6, -1, 500] = 2.0          # exactly at cruise_clear: still clear
    means = np.array([[0.95, 0.1], [0.95, 0.1], [0.95, 0.0], [0.95, 0.0], [1.02, 0.0], [-0.1, -0.4],
                      [0.5, 0.2]])
    goal = np.array([[3.0, 0.2], [3.0, 0.2], [3.0, 0.8], [0.3, 0.0], [3.0, 0.0], [3.0, -0.5], [3.0, 0.0]])
    tgt, msk = cruise_labels(means, scans, goal, laser, model.policy, 0.12, cfg)
    assert msk.tolist() == [True, False, False, False, False, True, True]
    np.testing.assert_allclose(tgt[[0, 5, 6]], [[1.0, 0.1], [1.0, -0.4], [1.0, 0.2]])
    assert not tgt[~msk].any()
    wide = DistillConfig(cruise_clear=1.5, cruise_bearing=1.0, cruise_goal=0.2)
    assert cruise_labels(means, scans, goal, laser, model.policy, 0.12, wide)[1].tolist() == \
        [True, True, True, True, False, True, True]
    # cruise_cone 0.5 rad: only the beams ahead must be clear: the return at 1.9 m far to the
    # right (beam 40, -1.33 rad) no longer stops a label, one at 1.9 m straight ahead does
    cone = DistillConfig(cruise_clear=2.0, cruise_cone=0.5)
    ahead = scans.copy()
    ahead[0, 1, 256] = 1.9
    t_c, m_c = cruise_labels(means, ahead, goal, laser, model.policy, 0.12, cone)
    assert m_c.tolist() == [False, True, False, False, False, True, True]
    np.testing.assert_allclose(t_c[1], [1.0, 0.1])
    none_t, none_m = cruise_labels(means, scans, goal, laser, model.policy, 0.12, DistillConfig())
    assert not none_m.any() and not none_t.any()
    for bad in ({"cruise_clear": 0.0}, {"cruise_bearing": 0.0}, {"cruise_goal": -1.0}, {"cruise_cone": 0.0},
                {"cruise_cone": 2.0}):
        with pytest.raises(ValueError, match=f"DistillConfig.{next(iter(bad))}"):
            DistillConfig(**bad)


def test_distill_folds_the_labels_in_and_keeps_the_rest(states):
    demos, _ = states
    model = load_model(MODEL)
    laser = dict(demos.meta)
    means = reference_actions(model.policy, model.normalizer, demos.scans, demos.goal, demos.vel).astype(np.float64)
    whole, blocks = (shield_labels(means, demos.scans, laser, model.policy, 0.12, chunk=c) for c in (10 ** 7, 333))
    np.testing.assert_array_equal(whole[0], blocks[0])  # labelled in blocks: the same labels
    np.testing.assert_array_equal(whole[1], blocks[1])
    assert whole[1].any()
    cfg = DistillConfig(epochs=3, lr=5e-4, hold_out=0.25, seed=1)
    pol, val, norm, hist = distill(model, demos, cfg)
    first, last = hist[0], hist[-1]
    assert [h["epoch"] for h in hist] == [0, 1, 2, 3]
    assert first["labelled"] > 0.002 and first["drift_v"] == 0.0
    assert last["gap_train"] < 0.7 * first["gap_train"]  # the student moved towards the shield
    assert last["labelled_train"] < first["labelled_train"]
    assert last["drift_v"] < 0.05 and last["drift_w"] < 0.05  # and stayed where nothing is near
    assert pol.inverse and val.inverse and norm.inverse_floor == 0.1
    assert not model.policy.inverse  # the model itself is not changed
    for g in ("scan", "goal", "vel"):  # its statistics kept: the weights were trained with them
        np.testing.assert_array_equal(norm.mean(g), model.normalizer.mean(g))
    # the student's actions: as the model's where the shield would not act (within the drift)
    s, gl, v = demos.scans[:500], demos.goal[:500], demos.vel[:500]
    diff = np.abs(reference_actions(pol, norm, s, gl, v) - reference_actions(model.policy, model.normalizer, s, gl, v))
    assert np.median(diff) < 0.05
    # the same fit without the inverse channels keeps the model's input
    pol2, _, norm2, _ = distill(model, demos, DistillConfig(epochs=1, inverse_floor=None))
    assert not pol2.inverse and norm2.inverse_floor is None
    with pytest.raises(ValueError, match="floor 0.1 m, not 0.2 m"):
        distill(load_model_with(pol, val, norm, model), demos, DistillConfig(epochs=1, inverse_floor=0.2))


def test_measure_every_changes_only_the_log_and_a_bf16_fit_fits_too(states):
    """The student measured after every epoch or only after the last: the same weights bit for
    bit (the measurements use no random numbers and do not touch the network); the means of the
    normalised states are those of the raw ones in any chunking; under bf16 autocast the fit
    still moves towards the labels, with float32 weights of its own."""
    from drl_maca.rl.distill import _means, _normalized_means

    demos, _ = states
    model = load_model(MODEL)
    runs = [distill(model, demos, DistillConfig(epochs=2, hold_out=0.25, seed=3, measure_every=m)) for m in (1, 0)]
    (pol1, _, norm1, hist1), (pol0, _, _, hist0) = runs
    assert [h["epoch"] for h in hist1] == [0, 1, 2] and [h["epoch"] for h in hist0] == [0, 2]
    w1, w0 = pol1.state_dict(), pol0.state_dict()
    assert all(torch.equal(w1[k], w0[k]) for k in w1)
    assert hist1[-1]["gap_train"] == hist0[-1]["gap_train"] and hist1[-1]["drift_v"] == hist0[-1]["drift_v"]
    s, g, v = demos.scans[:700], demos.goal[:700], demos.vel[:700]
    xs, xg, xv = (torch.from_numpy(a) for a in norm1.normalize(s, g, v))
    raw = _means(pol1, norm1, s, g, v, chunk=4096)
    for chunk in (512, 100):
        np.testing.assert_allclose(_normalized_means(pol1, xs, xg, xv, chunk=chunk), raw, rtol=0, atol=1e-6)
        np.testing.assert_allclose(_means(pol1, norm1, s, g, v, chunk=chunk), raw, rtol=0, atol=1e-6)
    # the teacher without inverse channels reads the student's first channels: its own input
    xs3 = torch.from_numpy(model.normalizer.with_inverse(0.1, s).normalize(s, g, v)[0])
    assert xs3.shape[1] == 6
    np.testing.assert_array_equal(_normalized_means(model.policy, xs3[:, :3], xg, xv),
                                  _means(model.policy, model.normalizer, s, g, v))
    pol_b, _, _, hist_b = distill(model, demos, DistillConfig(epochs=2, hold_out=0.25, seed=3, measure_every=0,
                                                              bf16=True))
    assert [h["epoch"] for h in hist_b] == [0, 2] and hist_b[0] == hist0[0]  # the same teacher, measured in fp32
    assert hist_b[-1]["gap_train"] < 0.8 * hist_b[0]["gap_train"]
    assert abs(hist_b[-1]["gap_train"] - hist0[-1]["gap_train"]) < 0.3 * hist0[0]["gap_train"]
    wb = pol_b.state_dict()
    assert all(wb[k].dtype == w0[k].dtype for k in wb) and any(not torch.equal(wb[k], w0[k]) for k in wb)


def test_distill_config_measured_epochs_and_refusals():
    assert DistillConfig(epochs=5).measured_epochs() == [0, 1, 2, 3, 4, 5]
    assert DistillConfig(epochs=5, measure_every=2).measured_epochs() == [0, 2, 4, 5]
    assert DistillConfig(epochs=5, measure_every=0).measured_epochs() == [0, 5]
    assert DistillConfig(epochs=1, measure_every=3).measured_epochs() == [0, 1]
    from drl_maca.rl.distill import build_parser, config_from_args

    args = build_parser().parse_args(["--model", "m", "--states", "s.npz", "--out", "o", "--go-speed", "0.5",
                                      "--bf16", "--measure-every", "0"])
    assert config_from_args(args) == DistillConfig(go_speed=0.5, bf16=True, measure_every=0)
    for bad, name in (({"measure_every": -1}, "measure_every"), ({"measure_every": 1.5}, "measure_every"),
                      ({"measure_every": True}, "measure_every"), ({"bf16": 1}, "bf16")):
        with pytest.raises(ValueError, match=f"DistillConfig.{name}"):
            DistillConfig(**bad)


def load_model_with(pol, val, norm, model):
    """``model`` with other networks and normaliser (a LoadedModel is a plain dataclass)."""
    import dataclasses

    return dataclasses.replace(model, policy=pol, value=val, normalizer=norm)


def test_distill_command_writes_a_model_and_refuses_bad_input(states, tmp_path, capsys):
    _, path = states
    out = tmp_path / "student"
    threads = torch.get_num_threads()
    try:
        assert main(["--model", MODEL, "--states", str(path), "--out", str(out), "--epochs", "1",
                     "--threads", "1"]) == 0
    finally:
        torch.set_num_threads(threads)
    assert "wrote" in capsys.readouterr().out
    info = json.loads((out / "model.json").read_text())
    d = info["training"]["distill"]
    assert d["states_sha256"] == files_digest([str(path)]) and d["settings"]["epochs"] == 1
    assert [h["epoch"] for h in d["history"]] == [0, 1]
    rows = (out / "progress.csv").read_text().splitlines()  # the curve, one row per epoch
    assert rows[0].split(",") == list(HISTORY_COLUMNS) and [r.split(",")[0] for r in rows[1:]] == ["0", "1"]
    assert float(rows[2].split(",")[4]) == pytest.approx(d["history"][1]["gap_hold_out"], rel=1e-5)
    assert info["training"]["init_model"] == MODEL and info["normalizer"]["inverse_floor"] == 0.1
    assert info["architecture"]["inverse_channels"] is True
    from drl_maca.eval.results import _distill_text  # what the results page says of it

    text = _distill_text(info["training"])
    assert f"from `{MODEL}`" in text and f"on {d['samples']} recorded robot-steps" in text
    assert _distill_text({"stage": 2}) == "" and "go labels" not in text
    go = dict(info["training"], distill=dict(d, settings=dict(d["settings"], go_speed=0.5)))
    assert "driving on at 0.5 m/s as far as the shield lets it (go labels)" in _distill_text(go)
    pol = LearnedPolicy(out)  # the default backend (ONNX, verified against torch at load)
    act = pol.act(np.full((2, 3, 512), 2.0, np.float32), np.array([[3.0, 0.0], [3.0, 1.0]], np.float32),
                  np.zeros((2, 2), np.float32))
    assert act.shape == (2, 2) and np.isfinite(act).all()
    # with go labels: the settings recorded, the curve with the go labels' columns
    out2 = tmp_path / "student_go"
    try:
        assert main(["--model", MODEL, "--states", str(path), "--out", str(out2), "--epochs", "1",
                     "--threads", "1", "--go-speed", "0.5", "--go-side", "0.5", "--cruise-clear", "1.5",
                     "--bf16", "--measure-every", "0"]) == 0
    finally:
        torch.set_num_threads(threads)
    capsys.readouterr()
    d2 = json.loads((out2 / "model.json").read_text())["training"]["distill"]
    assert (d2["settings"]["go_speed"], d2["settings"]["go_side"]) == (0.5, 0.5) and d2["history"][0]["go_labelled"] > 0
    assert d2["settings"]["cruise_clear"] == 1.5 and d2["settings"]["cruise_bearing"] == 0.5
    assert (d2["settings"]["bf16"], d2["settings"]["measure_every"]) == (True, 0)
    assert (d["settings"]["bf16"], d["settings"]["measure_every"]) == (False, 1)  # the defaults
    rows = (out2 / "progress.csv").read_text().splitlines()
    assert rows[0].split(",") == list(HISTORY_COLUMNS + GO_COLUMNS + CRUISE_COLUMNS) and len(rows) == 3
    assert float(rows[1].split(",")[-4]) == pytest.approx(d2["history"][0]["go_labelled"], rel=1e-5)
    # the cruise labels' share: those of cruise_labels the shield and the go labels leave
    m = load_model(MODEL)
    d = states[0]
    mu = reference_actions(m.policy, m.normalizer, d.scans, d.goal, d.vel).astype(np.float64)
    cfg2 = DistillConfig(go_speed=0.5, go_side=0.5, cruise_clear=1.5)
    taken = shield_labels(mu, d.scans, d.meta, m.policy, 0.12)[1] | go_labels(mu, d.scans, d.goal, d.meta, m.policy, 0.12, cfg2)[1]
    share = (cruise_labels(mu, d.scans, d.goal, d.meta, m.policy, 0.12, cfg2)[1] & ~taken).mean()
    assert share > 0 and float(rows[1].split(",")[-2]) == pytest.approx(share, abs=3 / len(d))
    assert "cruise labels" in _distill_text(dict(info["training"], distill=d2))
    assert "1 epochs under bfloat16 autocast" in _distill_text(dict(info["training"], distill=d2))
    assert "bfloat16" not in text
    coned = dict(d2, settings=dict(d2["settings"], cruise_cone=0.5))
    assert "nothing was within 1.5 m within 0.5 rad of straight ahead" in _distill_text(dict(info["training"], distill=coned))
    assert "nothing was within 1.5 m and the goal" in _distill_text(dict(info["training"], distill=d2))
    # refusals: exit status 2 and what is wrong
    assert main(["--model", MODEL, "--states", str(path), "--out", str(out)]) == 2
    assert "already holds a model" in capsys.readouterr().err
    assert main(["--model", MODEL, "--states", str(path), "--out", str(tmp_path / "x"), "--epochs", "0"]) == 2
    assert "DistillConfig.epochs" in capsys.readouterr().err
    assert main(["--model", MODEL, "--states", str(path), "--out", str(tmp_path / "x"), "--go-speed", "-1"]) == 2
    assert "DistillConfig.go_speed" in capsys.readouterr().err
    assert main(["--model", MODEL, "--states", str(path), "--out", str(tmp_path / "x"), "--measure-every", "-2"]) == 2
    assert "DistillConfig.measure_every" in capsys.readouterr().err
    assert main(["--model", MODEL, "--states", str(tmp_path / "none.npz"), "--out", str(tmp_path / "x")]) == 2
    capsys.readouterr()
    d = states[0]
    bad = DemoSet(d.scans, d.goal, d.vel, d.action, dict(d.meta, laser_offset=0.3)).save(tmp_path / "other_laser.npz")
    assert main(["--model", MODEL, "--states", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "another laser" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_pace_labels_by_hand():
    """Another robot 1 m away at the robot's right (beams 40-42 of the newest frame), nothing
    else within 6 m, the goal 3 m ahead, the robot 5 m from every static obstacle: where the
    teacher drives faster than the executed mean by more than 0.05 m/s, the pace label takes the
    teacher's v and keeps the mean's w (the shield lets it: nothing ahead). No label where the
    teacher is not faster by the margin, where nothing is nearer than pace_near, where a static
    obstacle is within pace_clearance, where the goal is near, or with pace_near None; where
    the shield cuts the teacher's speed the label is the cut one."""
    from drl_maca.rl.distill import pace_labels

    model = load_model(MODEL)
    laser = {"fov": math.pi, "range_max": 6.0, "laser_offset": 0.04, "dt": 0.1}
    cfg = DistillConfig(pace_near=3.0)
    scans = np.full((7, 3, 512), 6.0, np.float32)
    scans[:, -1, 40:43] = 1.0
    scans[4, -1] = 6.0                   # nothing near
    scans[6, -1, 255:257] = 0.3          # a return 0.3 m straight ahead: the shield cuts the speed
    means = np.array([[0.5, 0.2], [0.9, 0.1], [1.2, -0.3], [0.5, 0.0], [0.5, 0.0], [0.5, 0.0], [0.2, 0.0]])
    teacher = np.array([[0.9, -0.6], [0.93, 0.0], [1.0, 0.0], [0.9, 0.0], [0.9, 0.0], [0.9, 0.0], [1.0, 0.0]],
                       np.float32)
    clearance = np.array([5.0, 5.0, 5.0, 1.5, 5.0, 5.0, 5.0], np.float32)
    goal = np.array([[3.0, 0.0]] * 5 + [[0.8, 0.0], [3.0, 0.0]])
    tgt, msk = pace_labels(means, scans, goal, teacher, clearance, laser, model.policy, 0.12, cfg)
    # 0 labelled; 1 teacher 0.03 faster only; 2 mean beyond v_max (executed at 1.0); 3 an obstacle
    # 1.5 m away; 4 nothing near; 5 the goal 0.8 m away; 6 labelled, the shield's cut speed
    assert msk.tolist() == [True, False, False, False, False, False, True]
    np.testing.assert_allclose(tgt[0], [0.9, 0.2], rtol=1e-6)
    cut, _ = shield_labels(np.array([[1.0, 0.0]]), scans[6:7], laser, model.policy, 0.12)
    assert cut[0, 0] < 1.0
    np.testing.assert_allclose(tgt[6], cut[0])
    assert not tgt[~msk].any()
    loose = DistillConfig(pace_near=3.0, pace_margin=0.0, pace_clearance=1.0, pace_goal=0.5)
    assert pace_labels(means, scans, goal, teacher, clearance, laser, model.policy, 0.12, loose)[1].tolist() == \
        [True, True, False, True, False, True, True]
    off_t, off_m = pace_labels(means, scans, goal, teacher, clearance, laser, model.policy, 0.12, DistillConfig())
    assert not off_m.any() and not off_t.any()
    for bad in ({"pace_near": 0.0}, {"pace_clearance": -1.0}, {"pace_goal": float("nan")}, {"pace_margin": -0.1},
                {"anchor_goal": 0.0}):
        with pytest.raises(ValueError, match=f"DistillConfig.{next(iter(bad))}"):
            DistillConfig(**bad)


def test_pace_labels_need_a_teacher_and_the_anchor_holds_the_arrival(states):
    """States without a teacher's actions are refused for pace labels (with how to record them);
    with NH-ORCA's labels recorded (real episodes) the pace and anchor labels are logged, the
    anchor covers exactly the free states with the goal nearer than anchor_goal, and the pace
    labels' gap falls in the fit."""
    demos, _ = states
    model = load_model(MODEL)
    with pytest.raises(ValueError, match="drl-maca demos --teacher nh-orca"):
        distill(model, demos, DistillConfig(epochs=1, pace_near=3.0))
    taught, _ = collect_demos(ControllerSpec(MODEL), [ScenarioSpec("train_circle", 8)], 2, seed=45000, workers=1,
                              all_steps=True, teacher="nh-orca")
    assert taught.teacher is not None and taught.meta["teacher"] == "nh-orca"
    cfg = DistillConfig(epochs=2, lr=5e-4, seed=1, pace_near=3.0, anchor_goal=1.0)
    _, _, _, hist = distill(model, taught, cfg)
    first, last = hist[0], hist[-1]
    assert first["pace_labelled"] > 0.01 and first["anchor_labelled"] > 0.01
    assert last["gap_pace"] < first["gap_pace"]
    assert first["gap_anchor"] == 0.0  # the anchor's targets are the model's own means
    means = reference_actions(model.policy, model.normalizer, taught.scans, taught.goal, taught.vel).astype(np.float64)
    laser = dict(taught.meta)
    _, shield_m = shield_labels(means, taught.scans, laser, model.policy, 0.12)
    from drl_maca.rl.distill import pace_labels
    _, pace_m = pace_labels(means, taught.scans, taught.goal, taught.teacher, taught.clearance, laser, model.policy,
                            0.12, cfg)
    anchor = (taught.goal[:, 0] < 1.0) & ~shield_m & ~pace_m
    assert first["anchor_labelled"] == pytest.approx(anchor.mean(), abs=2.0 / len(taught))


def test_arrive_labels_by_hand_and_the_page_names_the_new_labels():
    """Goal 0.2 m away 1.5 rad to the left: stand and turn left at the bearing (1.5 rad/s, within
    w_max); 2.5 rad to the right: at -w_max; no label for a goal ahead (0.5 rad), for one 0.4 m
    away, or with arrive_goal None. The results page's text names the pace and arrive labels
    and the anchor."""
    from drl_maca.eval.results import _distill_text
    from drl_maca.rl.distill import arrive_labels

    model = load_model(MODEL)
    w_max = model.policy.w_max
    goal = np.array([[0.2, 1.5], [0.2, -2.5], [0.2, 0.5], [0.4, 1.5]], np.float32)
    tgt, msk = arrive_labels(goal, model.policy, DistillConfig(arrive_goal=0.3))
    assert msk.tolist() == [True, True, False, False]
    np.testing.assert_allclose(tgt[:2], [[0.0, min(1.5, w_max)], [0.0, -w_max]], rtol=1e-6)
    assert not tgt[2:].any()
    assert not arrive_labels(goal, model.policy, DistillConfig())[1].any()
    for bad in ({"arrive_goal": -0.3}, {"arrive_bearing": 4.0}):
        with pytest.raises(ValueError, match=f"DistillConfig.{next(iter(bad))}"):
            DistillConfig(**bad)
    settings = asdict(DistillConfig(pace_near=3.0, arrive_goal=0.3, anchor_goal=1.0))
    text = _distill_text({"init_model": "m", "distill": {"settings": settings, "samples": 10}})
    assert "driving as fast as NH-ORCA would there on the ground truth" in text and "(pace labels)" in text
    assert "within 0.3 m and more than 1.0 rad off the heading (arrive labels)" in text
    assert "its own actions held within 1.0 m of the goal" in text
