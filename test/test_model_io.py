"""Model directory format drl_maca.model/1: round trip and every corruption case."""
import copy
import functools
import hashlib
import json
import os
import pickle
import struct

import numpy as np
import pytest
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from drl_maca.rl.model_io import (FORMAT, JSON_FILE, WEIGHTS_FILE, LoadedModel, ModelFormatError,
                                  load_model, model_exists, save_model)
from drl_maca.rl.network import PolicyNet, ValueNet
from drl_maca.rl.normalizer import ObsNormalizer

META = {"config": {"stage": 1, "lr": 5e-5}, "robot_steps": np.int64(123456),
        "wall_time_s": 12.5, "iterations": 3, "git_commit": "abc123", "machine": {"cpu": "x"}}


def _parts(seed=0, v_max=1.0):
    """Fresh copies of (policy, value, normaliser); built once per arguments (QR init is slow)."""
    return copy.deepcopy(_build_parts(seed, v_max))


@functools.lru_cache(maxsize=None)
def _build_parts(seed, v_max):
    rng = np.random.default_rng(seed)
    policy = PolicyNet(v_max=v_max, seed=seed)
    with torch.no_grad():
        policy.log_std.copy_(torch.tensor([-0.9, -1.2]))
    value = ValueNet(seed=seed + 1)
    norm = ObsNormalizer()
    norm.update(rng.uniform(0, 4, (40, 3, 512)), rng.normal(size=(40, 2)),
                rng.normal(size=(40, 2)))
    return policy, value, norm


@pytest.fixture
def saved(tmp_path):
    policy, value, norm = _parts()
    d = tmp_path / "model"
    save_model(d, policy, value, norm, META)
    return d, policy, value, norm


def _rewrite_weights(d, tensors):
    """Replace the weights with ``tensors`` and make model.json's size/checksum match."""
    data = st_save(tensors, metadata={"format": FORMAT})
    _replace_weights_bytes(d, data)


def _replace_weights_bytes(d, data):
    (d / WEIGHTS_FILE).write_bytes(data)
    info = json.loads((d / JSON_FILE).read_text())
    info["weights"]["bytes"] = len(data)
    info["weights"]["sha256"] = hashlib.sha256(data).hexdigest()
    (d / JSON_FILE).write_text(json.dumps(info))


def _tensors(d):
    return dict(st_load((d / WEIGHTS_FILE).read_bytes()))


def test_round_trip_is_bit_exact(saved):
    d, policy, value, norm = saved
    assert sorted(os.listdir(d)) == [JSON_FILE, WEIGHTS_FILE]  # no pickle, no temp files left
    m = load_model(d)
    assert isinstance(m, LoadedModel) and m.path == d
    for a, b in ((policy, m.policy), (value, m.value)):
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        for k in sa:
            assert sa[k].dtype == sb[k].dtype and torch.equal(sa[k], sb[k]), k
    for k, v in norm.state_dict().items():
        assert np.array_equal(v, m.normalizer.state_dict()[k]), k
    assert m.normalizer.count == 40 and not m.normalizer.frozen
    assert m.policy.v_max == 1.0 and not m.policy.training
    assert m.meta["robot_steps"] == 123456 and m.meta["git_commit"] == "abc123"
    assert m.meta["config"] == {"stage": 1, "lr": 5e-5}
    x = (torch.randn(3, 3, 512), torch.randn(3, 2), torch.randn(3, 2))
    assert torch.equal(policy.eval()(*x), m.policy(*x))


def test_model_json_contents(saved):
    d, policy, value, norm = saved
    info = json.loads((d / JSON_FILE).read_text())
    assert info["format"] == "drl_maca.model/1"
    arch = info["architecture"]
    assert (arch["num_beams"], arch["frames"], arch["fc1"], arch["fc2"]) == (512, 3, 256, 128)
    assert arch["conv1"] == {"channels": 32, "kernel": 5, "stride": 2}
    assert arch["conv2"] == {"channels": 32, "kernel": 3, "stride": 2}
    assert arch["flatten"] == 4032 and arch["v_max"] == 1.0 and arch["w_max"] == 1.0
    assert arch["value_net"]["output"] == 1
    assert info["action_bounds"] == {"v": [0.0, 1.0], "w": [-1.0, 1.0]}
    laser = info["laser"]
    assert laser["beams"] == 512 and laser["range_max"] == 4.0
    from drl_maca.sim import SimConfig

    cfg = SimConfig()  # default laser description = the simulator's
    assert laser["fov_rad"] == pytest.approx(cfg.fov) and laser["offset"] == cfg.laser_offset
    assert laser["angle_min"] == pytest.approx(-cfg.fov / 2)
    assert laser["angle_increment"] == pytest.approx(cfg.fov / 511)
    assert info["normalizer"]["clip"] == 10.0
    assert info["normalizer"]["granularity"].startswith("scan:per_beam_shared_by_frames")
    raw = (d / WEIGHTS_FILE).read_bytes()
    assert info["weights"]["sha256"] == hashlib.sha256(raw).hexdigest()
    assert info["weights"]["bytes"] == len(raw)
    assert info["training"]["wall_time_s"] == 12.5
    names = set(_tensors(d))
    assert "policy.log_std" in names and "value.head.weight" in names
    assert "normalizer.scan_mean" in names and _tensors(d)["normalizer.scan_mean"].dtype == \
        torch.float64


def test_laser_argument_and_value_optional(tmp_path):
    policy, _, norm = _parts(v_max=0.5)
    laser = {"beams": 512, "fov_rad": 3.0, "range_max": 6.0, "offset": 0.1}
    save_model(tmp_path, policy, None, norm, {}, laser=laser)
    m = load_model(tmp_path)
    assert m.value is None and m.laser == laser and m.policy.v_max == 0.5
    assert m.info["action_bounds"]["v"] == [0.0, 0.5]
    with pytest.raises(ValueError, match="laser beams"):
        save_model(tmp_path / "x", policy, None, norm, {}, laser={"beams": 256})


def test_save_overwrites_and_model_exists(tmp_path, saved):
    d, *_ = saved
    assert model_exists(d) and not model_exists(tmp_path / "nothing")
    policy, value, norm = _parts(seed=5)
    save_model(d, policy, value, norm, {"iterations": 9})
    m = load_model(d)
    assert m.meta == {"iterations": 9}
    assert torch.equal(m.policy.fc1.weight, policy.fc1.weight)
    assert sorted(os.listdir(d)) == [JSON_FILE, WEIGHTS_FILE]


def test_saved_files_follow_the_umask(tmp_path):
    policy, value, norm = _parts()
    old = os.umask(0o022)
    try:
        save_model(tmp_path, policy, value, norm, {})
    finally:
        os.umask(old)
    for name in (JSON_FILE, WEIGHTS_FILE):  # readable by e.g. a ROS node of another user
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644, name


def test_save_rejects_bad_inputs(tmp_path):
    policy, value, norm = _parts()
    with torch.no_grad():
        policy.fc2.bias[3] = float("nan")
    with pytest.raises(ValueError, match="policy.fc2.bias"):
        save_model(tmp_path, policy, value, norm, {})
    policy, value, _ = _parts()
    with pytest.raises(ValueError, match="normaliser"):
        save_model(tmp_path, policy, value, ObsNormalizer(num_beams=256), {})
    with pytest.raises(ValueError, match="JSON"):
        save_model(tmp_path, policy, value, _parts()[2], {"bad": object()})
    assert not model_exists(tmp_path)


# ---------------------------------------------------------------------------- corruption
def test_missing_directory_and_files(tmp_path, saved):
    d, *_ = saved
    assert issubclass(ModelFormatError, ValueError)
    with pytest.raises(ModelFormatError, match="does not exist"):
        load_model(tmp_path / "nope")
    (tmp_path / "file").write_text("x")
    with pytest.raises(ModelFormatError, match="not a directory"):
        load_model(tmp_path / "file")
    (d / WEIGHTS_FILE).rename(d / "w")
    with pytest.raises(ModelFormatError, match="model.safetensors is missing"):
        load_model(d)
    (d / "w").rename(d / WEIGHTS_FILE)
    (d / JSON_FILE).unlink()
    with pytest.raises(ModelFormatError, match="model.json is missing"):
        load_model(d)


def test_truncated_weights(saved):
    d, *_ = saved
    raw = (d / WEIGHTS_FILE).read_bytes()
    (d / WEIGHTS_FILE).write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFormatError, match="truncated"):
        load_model(d)
    (d / WEIGHTS_FILE).write_bytes(raw[:5])
    with pytest.raises(ModelFormatError, match="truncated"):
        load_model(d)
    # truncated inside the header, even with a matching checksum
    _replace_weights_bytes(d, raw[:100])
    with pytest.raises(ModelFormatError, match="truncated"):
        load_model(d)


def test_flipped_bytes(saved):
    d, *_ = saved
    raw = bytearray((d / WEIGHTS_FILE).read_bytes())
    raw[-1000] ^= 0xFF  # inside a weight tensor: same size, different content
    (d / WEIGHTS_FILE).write_bytes(bytes(raw))
    with pytest.raises(ModelFormatError, match="checksum mismatch"):
        load_model(d)
    # flipped inside the JSON header with a matching checksum: unparseable safetensors
    raw = bytearray(st_save({"policy.log_std": torch.zeros(2)}))
    raw[9] = ord("#")  # the first key's opening quote
    _replace_weights_bytes(d, bytes(raw))
    with pytest.raises(ModelFormatError, match="cannot be parsed as safetensors"):
        load_model(d)


def test_json_problems(saved):
    d, *_ = saved
    text = (d / JSON_FILE).read_text()
    info = json.loads(text)
    info["format"] = "drl_maca.model/2"
    (d / JSON_FILE).write_text(json.dumps(info))
    with pytest.raises(ModelFormatError, match="'drl_maca.model/2' is not supported"):
        load_model(d)
    (d / JSON_FILE).write_text(text[:-20])
    with pytest.raises(ModelFormatError, match="not valid JSON"):
        load_model(d)
    info = json.loads(text)
    info["architecture"]["num_beams"] = 256
    (d / JSON_FILE).write_text(json.dumps(info))
    with pytest.raises(ModelFormatError, match="architecture.flatten = 4032.*1984"):
        load_model(d)
    del info["architecture"]["flatten"]
    (d / JSON_FILE).write_text(json.dumps(info))
    with pytest.raises(ModelFormatError, match=r"policy.fc1.weight has shape \(256, 4032\).*"
                                               r"needs \(256, 1984\)"):
        load_model(d)
    info = json.loads(text)
    info["architecture"]["v_max"] = -1
    (d / JSON_FILE).write_text(json.dumps(info))
    with pytest.raises(ModelFormatError, match="v_max"):
        load_model(d)


def test_missing_unexpected_wrong_shape_wrong_dtype_nan(saved):
    d, *_ = saved
    good = _tensors(d)
    t = dict(good)
    del t["policy.fc1.weight"]
    _rewrite_weights(d, t)
    with pytest.raises(ModelFormatError, match=r"missing tensors \['policy.fc1.weight'\]"):
        load_model(d)
    t = dict(good)
    del t["normalizer.scan_var"]
    _rewrite_weights(d, t)
    with pytest.raises(ModelFormatError, match="scan_var"):
        load_model(d)
    t = dict(good)
    t["policy.fc1.bias"] = torch.zeros(255)
    _rewrite_weights(d, t)
    with pytest.raises(ModelFormatError, match=r"policy.fc1.bias has shape \(255,\)"):
        load_model(d)
    t = dict(good)
    t["policy.head.bias"] = t["policy.head.bias"].double()
    _rewrite_weights(d, t)
    with pytest.raises(ModelFormatError, match="dtype"):
        load_model(d)
    t = dict(good)
    w = t["value.fc2.weight"].clone()
    w[0, 0] = float("nan")
    t["value.fc2.weight"] = w
    _rewrite_weights(d, t)
    with pytest.raises(ModelFormatError, match="value.fc2.weight contains NaN"):
        load_model(d)
    t = dict(good)
    m = t["normalizer.goal_mean"].clone()
    m[1] = float("inf")
    t["normalizer.goal_mean"] = m
    _rewrite_weights(d, t)
    with pytest.raises(ModelFormatError, match="goal_mean"):
        load_model(d)
    t = dict(good)
    t["policy.extra"] = torch.zeros(1)
    _rewrite_weights(d, t)
    with pytest.raises(ModelFormatError, match="unexpected tensors"):
        load_model(d)
    _rewrite_weights(d, good)
    assert load_model(d).normalizer.count == 40  # the helper itself produces loadable files


class _Boom:
    """Unpickling this creates a marker file: proof that nothing was unpickled."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_pickle_named_safetensors_is_rejected_without_unpickling(saved, tmp_path, monkeypatch):
    d, policy, *_ = saved
    marker = tmp_path / "unpickled"
    payload = pickle.dumps({"policy.fc1.weight": _Boom(str(marker))}, protocol=4)
    _replace_weights_bytes(d, payload)  # checksum even matches
    with pytest.raises(ModelFormatError, match="pickle.*never loads pickled"):
        load_model(d)
    assert not marker.exists()
    torch.save(policy.state_dict(), d / WEIGHTS_FILE)  # torch.save zip archive
    _replace_weights_bytes(d, (d / WEIGHTS_FILE).read_bytes())
    with pytest.raises(ModelFormatError, match="zip"):
        load_model(d)
    payload0 = pickle.dumps([1, 2, 3], protocol=0)  # text protocol: no \x80 magic
    _replace_weights_bytes(d, payload0)
    with pytest.raises(ModelFormatError, match="not a safetensors file"):
        load_model(d)


def test_loading_never_calls_pickle_or_torch_load(saved, monkeypatch):
    d, *_ = saved

    def forbidden(*a, **k):
        raise AssertionError("load_model must not unpickle")

    monkeypatch.setattr(torch, "load", forbidden)
    monkeypatch.setattr(pickle, "load", forbidden)
    monkeypatch.setattr(pickle, "loads", forbidden)
    monkeypatch.setattr(pickle, "Unpickler", forbidden)
    m = load_model(d)
    assert m.policy.fc1.weight.shape == (256, 4032)
    raw = (d / WEIGHTS_FILE).read_bytes()
    (hlen,) = struct.unpack("<Q", raw[:8])
    assert raw[8:9] == b"{" and 8 + hlen < len(raw)  # a safetensors file


def test_ship_model_keeps_policy_normaliser_meta_and_curve(tmp_path):
    from drl_maca.rl import ship
    from drl_maca.rl.model_io import load_model, save_model
    from drl_maca.rl.network import PolicyNet, ValueNet
    from drl_maca.rl.normalizer import ObsNormalizer

    run = tmp_path / "run"
    pol, norm = PolicyNet(512, 3, seed=3), ObsNormalizer(512, 3)
    norm.update(np.full((5, 3, 512), 2.0, np.float32), np.ones((5, 2), np.float32),
                np.zeros((5, 2), np.float32))
    save_model(run / "model", pol, ValueNet(512, 3, seed=4), norm, {"iterations": 7, "robot_steps": 70})
    (run / "progress.csv").write_text("iteration,success\n1,0.5\n")
    assert ship.main([str(run), str(tmp_path / "out")]) == 0
    m = load_model(tmp_path / "out")
    assert m.value is None and m.meta["iterations"] == 7 and m.meta["shipped_from"] == str(run)
    for k, t in pol.state_dict().items():
        assert torch.equal(m.policy.state_dict()[k], t), k
    np.testing.assert_array_equal(m.normalizer.mean("scan"), norm.mean("scan"))
    assert (tmp_path / "out" / "progress.csv").read_text().startswith("iteration,success")
    assert ship.main([str(tmp_path / "missing"), str(tmp_path / "o2")]) == 2


def test_ship_model_records_the_init_lineage(tmp_path):
    """ship-model follows init_model back to the from-scratch run: lineage newest first and
    lineage_total the sums (hand-computed); a missing ancestor leaves the total unknown."""
    from drl_maca.rl import ship
    from drl_maca.rl.model_io import load_model, save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer

    def run(name, stage, steps, wall, init=None):
        meta = {"stage": stage, "iterations": steps // 10, "robot_steps": steps,
                "wall_time_s": wall}
        if init:
            meta["init_model"] = str(tmp_path / init / "model")
        save_model(tmp_path / name / "model", PolicyNet(512, 3, seed=0), None,
                   ObsNormalizer(512, 3), meta)

    run("s1", 1, 1000, 10.0)
    run("s2", 2, 4000, 30.5, init="s1")
    run("s2b", 2, 2000, 20.25, init="s2")
    for name in ("s1", "s2", "s2b"):
        (tmp_path / name / "progress.csv").write_text(f"iteration\n{name}\n")
    assert ship.main([str(tmp_path / "s2b"), str(tmp_path / "out")]) == 0
    out = tmp_path / "out"
    assert [(out / f).read_text().split()[1] for f in
            ("progress.csv", "progress_s2.csv", "progress_s1.csv")] == ["s2b", "s2", "s1"]
    meta = load_model(tmp_path / "out").meta
    assert [x["robot_steps"] for x in meta["lineage"]] == [2000, 4000, 1000]
    assert [x["stage"] for x in meta["lineage"]] == [2, 2, 1]
    assert meta["lineage"][1]["model"] == str(tmp_path / "s2" / "model")
    assert meta["lineage_total"] == {"robot_steps": 7000, "wall_time_s": 60.75, "runs": 3}
    # the stage-1 run is gone: the chain is listed up to it, the total is unknown
    import shutil

    shutil.rmtree(tmp_path / "s1")
    assert ship.main([str(tmp_path / "s2b"), str(tmp_path / "out2")]) == 0
    meta = load_model(tmp_path / "out2").meta
    assert meta["lineage"][-1] == {"model": str(tmp_path / "s1" / "model"), "missing": True}
    assert meta["lineage_total"] is None


def test_ship_model_from_a_shipped_init_takes_its_recorded_lineage(tmp_path):
    """A run started with --init from a shipped model (models/stage2, whose own ancestors' run
    directories are on another machine) gets that model's recorded chain and total, plus its
    curves, after its own entry (hand-computed sums)."""
    from drl_maca.rl import ship
    from drl_maca.rl.model_io import load_model, save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer

    def run(name, steps, wall, init=None):
        meta = {"stage": 2 if init else 1, "iterations": steps // 10, "robot_steps": steps,
                "wall_time_s": wall}
        if init:
            meta["init_model"] = str(tmp_path / init / "model")
        save_model(tmp_path / name / "model", PolicyNet(512, 3, seed=0), None,
                   ObsNormalizer(512, 3), meta)
        (tmp_path / name / "progress.csv").write_text(f"iteration\n{name}\n")

    run("s1", 1000, 10.0)
    run("s2", 4000, 30.5, init="s1")
    assert ship.main([str(tmp_path / "s2"), str(tmp_path / "shipped")]) == 0
    import shutil

    shutil.rmtree(tmp_path / "s1")   # the shipped model's ancestors are not on this machine
    shutil.rmtree(tmp_path / "s2")
    meta = {"stage": 2, "iterations": 50, "robot_steps": 500, "wall_time_s": 5.0,
            "init_model": str(tmp_path / "shipped")}
    save_model(tmp_path / "s3" / "model", PolicyNet(512, 3, seed=0), None,
               ObsNormalizer(512, 3), meta)
    (tmp_path / "s3" / "progress.csv").write_text("iteration\ns3\n")
    assert ship.main([str(tmp_path / "s3"), str(tmp_path / "out")]) == 0
    meta = load_model(tmp_path / "out").meta
    assert [x["robot_steps"] for x in meta["lineage"]] == [500, 4000, 1000]
    assert meta["lineage"][1]["model"] == str(tmp_path / "shipped")
    assert meta["lineage"][1]["shipped_from"] == str(tmp_path / "s2")
    assert meta["lineage_total"] == {"robot_steps": 5500, "wall_time_s": 45.5, "runs": 3}
    out = tmp_path / "out"
    assert [(out / f).read_text().split()[1] for f in
            ("progress.csv", "progress_s2.csv", "progress_s1.csv")] == ["s3", "s2", "s1"]


def test_ship_model_through_distilled_directories_keeps_every_ancestors_curve(tmp_path):
    """drl-maca distill writes its model and progress.csv into one directory: a model distilled
    from such a directory (not shipped) and shipped gets that directory's curve and, past it,
    the curves of the shipped model under it (its own and those it carries)."""
    from drl_maca.rl import ship
    from drl_maca.rl.model_io import load_model, save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer

    def model(path, steps, init=None, curve=None):
        meta = {"stage": 2, "iterations": 0 if init else 3, "robot_steps": steps, "wall_time_s": 1.0}
        if init:
            meta["init_model"] = str(init)
        save_model(path, PolicyNet(512, 3, seed=0), None, ObsNormalizer(512, 3), meta)
        if curve:
            (curve / "progress.csv").write_text(f"iteration\n{curve.name}\n")

    model(tmp_path / "s1" / "model", 100, curve=tmp_path / "s1")
    assert ship.main([str(tmp_path / "s1"), str(tmp_path / "shipped")]) == 0
    (tmp_path / "shipped" / "progress_s0.csv").write_text("iteration\ns0\n")  # an older ancestor's
    model(tmp_path / "d1", 20, init=tmp_path / "shipped", curve=tmp_path / "d1")  # distill's layout
    model(tmp_path / "d2", 30, init=tmp_path / "d1", curve=tmp_path / "d2")
    assert ship.main([str(tmp_path / "d2"), str(tmp_path / "out")]) == 0
    out = tmp_path / "out"
    assert [x["robot_steps"] for x in load_model(out).meta["lineage"]] == [30, 20, 100]
    assert {f.name: f.read_text().split()[1] for f in out.glob("progress*.csv")} == {
        "progress.csv": "d2", "progress_d1.csv": "d1", "progress_s1.csv": "s1", "progress_s0.csv": "s0"}
    # shipped again into the same directory from another chain: none of the old chain's curves
    # is left beside the new one's (session 44: a recipe re-shipped over an older model)
    model(tmp_path / "e1", 40, init=tmp_path / "shipped", curve=tmp_path / "e1")
    assert ship.main([str(tmp_path / "e1"), str(out)]) == 0
    assert [x["robot_steps"] for x in load_model(out).meta["lineage"]] == [40, 100]
    assert {f.name: f.read_text().split()[1] for f in out.glob("progress*.csv")} == {
        "progress.csv": "e1", "progress_s1.csv": "s1", "progress_s0.csv": "s0"}


def test_a_shipped_snapshot_names_its_curve_after_its_run(tmp_path):
    """models/stage2 shipped from RUN/snapshots/itN and continued: the next ship-model names
    that ancestor's curve progress_RUN.csv (not progress_itN.csv), cut at iteration N."""
    from drl_maca.rl import ship
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer

    def model(path, iterations, init=None):
        meta = {"stage": 2, "iterations": iterations, "robot_steps": 10 * iterations, "wall_time_s": 1.0}
        if init:
            meta["init_model"] = str(init)
        save_model(path, PolicyNet(512, 3, seed=0), None, ObsNormalizer(512, 3), meta)

    model(tmp_path / "s2e" / "snapshots" / "it000002", 2)
    (tmp_path / "s2e" / "progress.csv").write_text("iteration\n1\n2\n3\n")
    assert ship.main([str(tmp_path / "s2e" / "snapshots" / "it000002"), str(tmp_path / "shipped")]) == 0
    model(tmp_path / "s2m" / "model", 5, init=tmp_path / "shipped")
    (tmp_path / "s2m" / "progress.csv").write_text("iteration\n1\n")
    assert ship.main([str(tmp_path / "s2m"), str(tmp_path / "out")]) == 0
    curves = sorted(p.name for p in (tmp_path / "out").glob("progress*.csv"))
    assert curves == ["progress.csv", "progress_s2e.csv"]
    assert (tmp_path / "out" / "progress_s2e.csv").read_text() == "iteration\n1\n2\n"


def test_ship_model_from_a_snapshot_cuts_the_curve_at_its_iteration(tmp_path):
    """ship-model RUN/snapshots/it000002 ships that snapshot (not RUN/model) with the run's
    curve up to iteration 2."""
    from drl_maca.rl import ship
    from drl_maca.rl.model_io import load_model, save_model
    from drl_maca.rl.network import PolicyNet, ValueNet
    from drl_maca.rl.normalizer import ObsNormalizer

    run = tmp_path / "run"
    for where, it, seed in ((run / "model", 3, 1), (run / "snapshots" / "it000002", 2, 2)):
        save_model(where, PolicyNet(512, 3, seed=seed), ValueNet(512, 3, seed=0),
                   ObsNormalizer(512, 3), {"iterations": it, "robot_steps": 10 * it})
    (run / "progress.csv").write_text("iteration,success\n1,0.1\n2,0.2\n3,0.3\n")
    assert ship.main([str(run / "snapshots" / "it000002"), str(tmp_path / "out")]) == 0
    m = load_model(tmp_path / "out")
    assert m.value is None and m.meta["iterations"] == 2
    assert m.meta["shipped_from"] == str(run / "snapshots" / "it000002")
    want = PolicyNet(512, 3, seed=2).state_dict()
    for k, t in m.policy.state_dict().items():
        assert torch.equal(t, want[k]), k
    assert (tmp_path / "out" / "progress.csv").read_text() == "iteration,success\n1,0.1\n2,0.2\n"
    # a run continued (--init) from that snapshot: the lineage counts the snapshot's part of
    # its run (2 iterations, 20 robot-steps) and its curve is cut there too
    save_model(tmp_path / "next" / "model", PolicyNet(512, 3, seed=3), None, ObsNormalizer(512, 3),
               {"iterations": 5, "robot_steps": 50, "wall_time_s": 1.0,
                "init_model": str(run / "snapshots" / "it000002")})
    (tmp_path / "next" / "progress.csv").write_text("iteration,success\n1,0.5\n")
    assert ship.main([str(tmp_path / "next"), str(tmp_path / "out2")]) == 0
    meta = load_model(tmp_path / "out2").meta
    assert [x["robot_steps"] for x in meta["lineage"]] == [50, 20]
    assert (tmp_path / "out2" / "progress.csv").read_text() == "iteration,success\n1,0.5\n"
    assert (tmp_path / "out2" / "progress_run.csv").read_text() == "iteration,success\n1,0.1\n2,0.2\n"
    # --keep-value: the critic travels with the shipped copy; not with --average, nor without one
    assert ship.main([str(run / "snapshots" / "it000002"), str(tmp_path / "out3"), "--keep-value"]) == 0
    m3 = load_model(tmp_path / "out3")
    assert m3.value is not None and m3.meta["value_net_dropped"] is False
    for k, t in ValueNet(512, 3, seed=0).state_dict().items():
        assert torch.equal(m3.value.state_dict()[k], t), k
    assert ship.main([str(tmp_path / "next"), str(tmp_path / "out4"), "--keep-value"]) == 2
    assert ship.main([str(run), str(tmp_path / "out5"), "--keep-value", "--average",
                      str(run / "snapshots" / "it000002")]) == 2
    assert not (tmp_path / "out4").exists() and not (tmp_path / "out5").exists()


def test_ship_model_average_is_the_mean_of_the_policies(tmp_path):
    """--average: the shipped policy is the elementwise mean of the given models' policies
    (hand-checked on every tensor), with RUN_DIR's normaliser, iterations and curve; a later
    model than RUN_DIR or another architecture is a clear error (exit 2)."""
    from drl_maca.rl import ship
    from drl_maca.rl.model_io import load_model, save_model
    from drl_maca.rl.network import PolicyNet, ValueNet
    from drl_maca.rl.normalizer import ObsNormalizer

    run = tmp_path / "run"
    pols = {it: PolicyNet(512, 3, seed=it) for it in (1, 2, 4)}
    norms = {}
    for it, pol in pols.items():
        norms[it] = ObsNormalizer(512, 3)
        norms[it].update(np.full((3, 3, 512), float(it), np.float32), np.ones((3, 2), np.float32),
                         np.zeros((3, 2), np.float32))
        save_model(run / "snapshots" / f"it{it:06d}", pol, ValueNet(512, 3, seed=0), norms[it],
                   {"iterations": it, "robot_steps": 10 * it})
    (run / "progress.csv").write_text("iteration\n1\n2\n3\n4\n5\n")
    snap = lambda it: str(run / "snapshots" / f"it{it:06d}")  # noqa: E731
    assert ship.main([snap(4), str(tmp_path / "out"), "--average", snap(1), snap(2)]) == 0
    m = load_model(tmp_path / "out")
    sds = [pols[it].state_dict() for it in (1, 2, 4)]
    for k, t in m.policy.state_dict().items():
        torch.testing.assert_close(t, (sds[0][k] + sds[1][k] + sds[2][k]) / 3, rtol=0, atol=1e-6)
    assert not torch.equal(m.policy.state_dict()["fc1.weight"], sds[2]["fc1.weight"])
    np.testing.assert_array_equal(m.normalizer.mean("scan"), norms[4].mean("scan"))
    assert m.value is None and m.meta["iterations"] == 4 and m.meta["robot_steps"] == 40
    assert m.meta["averaged_with"] == [snap(1), snap(2)]
    assert (tmp_path / "out" / "progress.csv").read_text() == "iteration\n1\n2\n3\n4\n"
    # the latest model must be RUN_DIR
    assert ship.main([snap(2), str(tmp_path / "o2"), "--average", snap(4)]) == 2
    assert not (tmp_path / "o2").exists()
    with pytest.raises(ValueError, match="after RUN_DIR's 2; give the latest model as RUN_DIR"):
        ship.ship(snap(2), tmp_path / "o2", average=[snap(4)])
    with pytest.raises(ValueError, match="another architecture"):
        ship.average_policies(PolicyNet(512, 3, seed=0), [PolicyNet(256, 3, seed=0)])


def test_ship_model_moves_the_laser_and_reships_a_shipped_model_with_its_lineage(tmp_path):
    """``--laser-offset 0`` changes only laser.offset (what evaluation and fleet simulate) and
    records the training mount in laser_moved; a shipped model given as RUN_DIR (models/stage2)
    keeps its recorded lineage, totals and curves, also when shipped in place."""
    from drl_maca.rl import ship
    from drl_maca.rl.model_io import load_model, save_model
    from drl_maca.rl.network import PolicyNet, ValueNet
    from drl_maca.rl.normalizer import ObsNormalizer

    laser = {"beams": 512, "fov_rad": np.pi, "range_max": 4.0, "offset": 0.08}
    save_model(tmp_path / "s1" / "model", PolicyNet(512, 3, seed=5), ValueNet(512, 3, seed=6),
               ObsNormalizer(512, 3), {"stage": 1, "iterations": 10, "robot_steps": 100,
                                       "wall_time_s": 1.5, "laser": laser}, laser=laser)
    (tmp_path / "s1" / "progress.csv").write_text("iteration\ns1\n")
    shipped = tmp_path / "shipped"
    assert ship.main([str(tmp_path / "s1"), str(shipped), "--keep-value"]) == 0
    before = load_model(shipped)
    assert before.laser["offset"] == 0.08 and "laser_moved" not in before.meta
    moved = tmp_path / "moved"
    assert ship.main([str(shipped), str(moved), "--keep-value", "--laser-offset", "0"]) == 0
    m = load_model(moved)
    assert m.laser["offset"] == 0.0 and m.laser["beams"] == 512
    assert m.meta["laser_moved"] == {"trained_offset": 0.08, "offset": 0.0}
    assert m.meta["laser"]["offset"] == 0.08  # the training record is untouched
    assert m.meta["lineage"] == before.meta["lineage"] and m.meta["lineage_total"] == \
        {"robot_steps": 100, "wall_time_s": 1.5, "runs": 1}
    assert m.meta["shipped_from"] == str(tmp_path / "s1") and m.meta["reshipped_from"] == str(shipped)
    for k, t in before.policy.state_dict().items():
        assert torch.equal(m.policy.state_dict()[k], t), k
    for k, t in before.value.state_dict().items():
        assert torch.equal(m.value.state_dict()[k], t), k
    assert (moved / "progress.csv").read_text() == "iteration\ns1\n"
    # in place, and moved again: the training mount stays the first one
    assert ship.main([str(moved), str(moved), "--keep-value", "--laser-offset", "0.02"]) == 0
    again = load_model(moved)
    assert again.laser["offset"] == 0.02
    assert again.meta["laser_moved"] == {"trained_offset": 0.08, "offset": 0.02}
    assert (moved / "progress.csv").is_file()
    assert ship.main([str(shipped), str(tmp_path / "bad"), "--laser-offset", "-0.1"]) == 2


def test_ship_model_v_gain_sets_the_architecture_and_records_the_trained_gain(tmp_path):
    """``--v-gain`` changes only PolicyNet.v_gain (weights byte for byte), records the gain it
    was trained with in v_gain_changed (kept when shipped again); a model.json written before
    v_gain existed loads with gain 1; a bad gain is a clear error (exit 2)."""
    from drl_maca.rl import ship

    policy, value, norm = _parts()
    save_model(tmp_path / "run" / "model", policy, value, norm,
               {"stage": 1, "iterations": 10, "robot_steps": 100, "wall_time_s": 1.5})
    jpath = tmp_path / "run" / "model" / JSON_FILE
    info = json.loads(jpath.read_text())
    assert info["architecture"]["v_gain"] == 1.0
    del info["architecture"]["v_gain"]  # as saved by drl_maca before v_gain
    jpath.write_text(json.dumps(info))
    assert load_model(tmp_path / "run" / "model").policy.v_gain == 1.0
    out = tmp_path / "g"
    assert ship.main([str(tmp_path / "run"), str(out), "--v-gain", "1.05"]) == 0
    m = load_model(out)
    assert m.policy.v_gain == 1.05 and m.info["architecture"]["v_gain"] == 1.05
    assert m.meta["v_gain_changed"] == {"trained_v_gain": 1.0, "v_gain": 1.05}
    for k, t in policy.state_dict().items():
        assert torch.equal(m.policy.state_dict()[k], t), k
    assert ship.main([str(out), str(out), "--v-gain", "1.1"]) == 0  # in place, again
    again = load_model(out)
    assert again.policy.v_gain == 1.1
    assert again.meta["v_gain_changed"] == {"trained_v_gain": 1.0, "v_gain": 1.1}
    assert ship.main([str(out), str(tmp_path / "bad"), "--v-gain", "3"]) == 2
    assert not (tmp_path / "bad").exists()
    info = json.loads((out / JSON_FILE).read_text())
    info["architecture"]["v_gain"] = -1
    (out / JSON_FILE).write_text(json.dumps(info))
    with pytest.raises(ModelFormatError, match="v_gain"):
        load_model(out)
