"""``drl-maca distill`` (drl_maca.rl.distill): the shield's label by hand, a real fit on the shipped
model's recorded states (the labelled gap falls, the rest stays), the command's model file and
its refusals."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from drl_maca.eval.demos import collect_demos
from drl_maca.eval.runner import ControllerSpec, ScenarioSpec
from drl_maca.rl.demos import DemoSet, files_digest
from drl_maca.rl.distill import HISTORY_COLUMNS, DistillConfig, distill, main, shield_labels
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
    assert _distill_text({"stage": 2}) == ""
    pol = LearnedPolicy(out)  # the default backend (ONNX, verified against torch at load)
    act = pol.act(np.full((2, 3, 512), 2.0, np.float32), np.array([[3.0, 0.0], [3.0, 1.0]], np.float32),
                  np.zeros((2, 2), np.float32))
    assert act.shape == (2, 2) and np.isfinite(act).all()
    # refusals: exit status 2 and what is wrong
    assert main(["--model", MODEL, "--states", str(path), "--out", str(out)]) == 2
    assert "already holds a model" in capsys.readouterr().err
    assert main(["--model", MODEL, "--states", str(path), "--out", str(tmp_path / "x"), "--epochs", "0"]) == 2
    assert "DistillConfig.epochs" in capsys.readouterr().err
    assert main(["--model", MODEL, "--states", str(tmp_path / "none.npz"), "--out", str(tmp_path / "x")]) == 2
    capsys.readouterr()
    d = states[0]
    bad = DemoSet(d.scans, d.goal, d.vel, d.action, dict(d.meta, laser_offset=0.3)).save(tmp_path / "other_laser.npz")
    assert main(["--model", MODEL, "--states", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "another laser" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
