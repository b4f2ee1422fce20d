"""Checkpoints and --resume: atomic pickle-free files, the simulator snapshot, a resumed run
equal to an uninterrupted one, and a real ``drl-maca train`` process killed with SIGKILL."""
import csv
import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from drl_maca.rl import checkpoint as ckpt
from drl_maca.rl.config import PPOConfig
from drl_maca.rl.trainer import Trainer
from drl_maca.sim import MultiRobotSim
from drl_maca.sim.scenarios import stage2_generators

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_trainer import SMALL_FAST, open_area  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TIMING = ("wall_time_s", "robot_steps_per_s", "rollout_steps_per_s", "collect_s", "batch_s",
          "update_s")


def _random_actions(rng, n):
    return rng.uniform([0.0, -1.0], [1.0, 1.0], (n, 2))


def test_simulator_snapshot_continues_bit_identically(tmp_path):
    sim = MultiRobotSim(stage2_generators(), seed=3, mode="train")
    sim.reset()
    rng = np.random.default_rng(0)
    for _ in range(120):  # mid-episode, after some group resets
        sim.step(_random_actions(rng, sim.num_robots))
    state = ckpt.sim_state(sim)
    assert state is not None, "the simulator could not be snapshotted"
    ckpt.save_checkpoint(tmp_path / "s.pt", {"sim": state})
    other = MultiRobotSim(stage2_generators(), seed=999, mode="train")  # different draws
    ckpt.restore_sim_state(other, ckpt.load_checkpoint(tmp_path / "s.pt")["sim"])
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    resets = 0
    for k in range(200):
        o1, w1, t1, u1, i1 = sim.step(_random_actions(r1, sim.num_robots))
        o2, w2, t2, u2, i2 = other.step(_random_actions(r2, other.num_robots))
        for a, b in ((o1.scans, o2.scans), (o1.goal, o2.goal), (o1.vel, o2.vel), (w1, w2),
                     (t1, t2), (u1, u2), (i1["outcome"], i2["outcome"]),
                     (i1["reset_groups"], i2["reset_groups"])):
            assert np.array_equal(a, b), f"diverged at step {k}"
        resets += len(i1["reset_groups"])
    assert resets > 0  # groups were re-drawn from the restored rng, identically


def test_checkpoint_files_are_atomic_and_pickle_free(tmp_path):
    path = tmp_path / "checkpoint.pt"
    rng = np.random.default_rng(7)
    rng.standard_normal(3)
    ckpt.save_checkpoint(path, {"x": torch.arange(3), "rng": ckpt.rng_state(rng),
                                "nested": ckpt.encode({"a": np.eye(2), "t": (1, 2.5, "s")})})
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]  # no temporary left
    data = ckpt.load_checkpoint(path)
    assert torch.equal(data["x"], torch.arange(3))
    back = ckpt.new_rng_from_state(data["rng"])
    assert np.array_equal(back.standard_normal(4), rng.standard_normal(4))
    dec = ckpt.decode(data["nested"])
    assert np.array_equal(dec["a"], np.eye(2)) and dec["t"] == (1, 2.5, "s")
    # truncated file
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ckpt.CheckpointError, match="cannot read"):
        ckpt.load_checkpoint(path)
    # a pickle that would run code is refused (weights_only)
    evil = tmp_path / "evil.pt"
    with open(evil, "wb") as f:
        pickle.dump({"format": ckpt.FORMAT, "x": _Evil()}, f, protocol=2)
    with pytest.raises(ckpt.CheckpointError):
        ckpt.load_checkpoint(evil)
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint"):
        ckpt.load_checkpoint(tmp_path / "missing.pt")


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def _small_cfg(**kw):
    return PPOConfig(**{**SMALL_FAST, "t_max": 300, "epochs_policy": 2, "epochs_value": 2,
                        "lr_policy": 3e-4, **kw})


def _assert_same_run(a: Trainer, b: Trainer):
    for x, y in ((a.policy.state_dict(), b.policy.state_dict()),
                 (a.value.state_dict(), b.value.state_dict())):
        for name in x:
            assert torch.equal(x[name], y[name]), name
    assert a.learner.beta == b.learner.beta
    assert a.robot_steps == b.robot_steps and a.iteration == b.iteration
    np.testing.assert_array_equal(a.normalizer.mean("scan"), b.normalizer.mean("scan"))


@pytest.mark.parametrize("errors", [{}, {"scan_noise": 0.02, "scan_dropout": 0.05}, {"anchor_kl": 0.5},
                                    {"teacher_imitation": 5.0}],
                         ids=["exact_scans", "scan_noise", "anchor", "teacher"])
def test_resumed_run_equals_uninterrupted_run(tmp_path, errors):
    """Also with a noisy scanner, whose random stream is part of the simulator snapshot, with
    an anchor (PPOConfig.anchor_kl: the --init policy, kept in the checkpoint; the resumed run
    is not given --init again), and with a teacher (PPOConfig.teacher_imitation: reloaded from
    the saved config's teacher_model on resume)."""
    gens = [open_area(2), open_area(3)]
    init = None
    if "anchor_kl" in errors or "teacher_imitation" in errors:
        Trainer(_small_cfg(), 1, tmp_path / "init", generators=gens, tensorboard=False,
                stream=None).train(1)
        if "anchor_kl" in errors:
            init = tmp_path / "init" / "model"
        else:
            errors = dict(errors, teacher_model=str(tmp_path / "init" / "model"))
    full = Trainer(_small_cfg(**errors), 1, tmp_path / "full", generators=gens, tensorboard=False,
                   stream=None, init_model=init)
    full.train(4)
    part = Trainer(_small_cfg(**errors), 1, tmp_path / "part", generators=gens, tensorboard=False,
                   stream=None, init_model=init)
    part.train(2)
    del part
    resumed = Trainer(_small_cfg(**errors), 1, tmp_path / "part", generators=gens, resume=True,
                      tensorboard=False, stream=None)
    assert resumed.iteration == 2 and resumed.resumed_exactly
    resumed.train(4)
    _assert_same_run(full, resumed)
    assert (resumed.anchor is None) == ("anchor_kl" not in errors)
    assert len(resumed.teachers) == ("teacher_imitation" in errors)
    if resumed.teachers:
        assert all(r["teacher_labelled"] == 1.0 and r["teacher_imitation"] > 0
                   for r in resumed.history)
    if resumed.anchor is not None:
        for name, w in full.anchor.state_dict().items():
            assert torch.equal(resumed.anchor.state_dict()[name], w), name
    for r_full, r_res in zip(full.history[2:], resumed.history):
        for k in r_full:
            if k not in TIMING:
                assert r_full[k] == r_res[k] or (np.isnan(r_full[k]) and np.isnan(r_res[k])), k
    with open(tmp_path / "part" / "progress.csv", newline="") as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == [1, 2, 3, 4]


def _ckpt_iteration(path: Path) -> int:
    try:
        return int(json.loads(ckpt.load_checkpoint(path)["meta_json"])["iteration"])
    except (ckpt.CheckpointError, FileNotFoundError):
        return 0


def _csv_iterations(path: Path) -> list:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [int(r["iteration"]) for r in csv.DictReader(f)]


def test_kill_minus_nine_then_resume_matches_uninterrupted(tmp_path):
    """A real ``drl-maca train`` (stage 1, 20 robots) is SIGKILLed after a checkpoint; --resume
    continues from the checkpointed iteration, finishes, and ends in exactly the state of an
    uninterrupted run (weights, normaliser, counters)."""
    cfg_file = tmp_path / "small.yaml"
    cfg_file.write_text("mode: fast\nt_max: 300\nepochs_policy: 2\nepochs_value: 1\n"
                        "minibatch_size: 128\nlr_policy: 3.0e-4\nbf16: true\nvalue_target: gae\n"
                        "threads: 2\ncheckpoint_every: 2\n")
    total = 7
    env = dict(os.environ, PYTHONUNBUFFERED="1")

    def cmd(out, *extra):
        return [sys.executable, "-m", "drl_maca.cli", "train", "--stage", "1", "--out", str(out),
                "--config", str(cfg_file), "--iterations", str(total), "--no-tensorboard", *extra]

    run = tmp_path / "killed"
    proc = subprocess.Popen(cmd(run), cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    deadline = time.time() + 300
    try:
        while _ckpt_iteration(run / "checkpoint.pt") < 3:
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.time() < deadline, "no checkpoint within 300 s"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    k = _ckpt_iteration(run / "checkpoint.pt")
    logged = _csv_iterations(run / "progress.csv")
    assert 3 <= k < total, "the run finished before it could be killed"
    assert max(logged) - 1 <= k <= max(logged)  # at most the iteration in progress is lost
    res = subprocess.run(cmd(run, "--resume"), cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"resumed at iteration {k}" in res.stdout
    assert f"it {k + 1:4d}" in res.stdout and f"it {k:4d} " not in res.stdout
    assert _csv_iterations(run / "progress.csv") == list(range(1, total + 1))
    ref = tmp_path / "reference"
    res2 = subprocess.run(cmd(ref), cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert res2.returncode == 0, res2.stdout + res2.stderr
    a = ckpt.load_checkpoint(run / "checkpoint.pt")
    b = ckpt.load_checkpoint(ref / "checkpoint.pt")
    ma, mb = json.loads(a["meta_json"]), json.loads(b["meta_json"])
    assert ma["iteration"] == mb["iteration"] == total
    assert ma["robot_steps"] == mb["robot_steps"]
    assert ma["action_rng"] == mb["action_rng"] and ma["sim_rng"] == mb["sim_rng"]
    for part in ("policy", "value"):
        for name in a[part]:
            assert torch.equal(a[part][name], b[part][name]), f"{part}.{name}"
    for name in a["normalizer"]:
        assert torch.equal(a["normalizer"][name], b["normalizer"][name]), name
    from drl_maca.rl.model_io import load_model

    assert load_model(run / "model").meta["iterations"] == total


def test_sigterm_stops_at_an_iteration_boundary_with_everything_saved(tmp_path):
    """SIGTERM (kill, systemd, docker stop) to a real ``drl-maca train``: it finishes the
    iteration in progress and exits 143 with checkpoint, CSV and model all at that same
    iteration; --resume continues from the next one. (A background job of a non-interactive
    shell ignores SIGINT, so SIGTERM is the signal such a run can be stopped with.)"""
    cfg_file = tmp_path / "small.yaml"
    cfg_file.write_text("mode: fast\nt_max: 300\nepochs_policy: 2\nepochs_value: 1\n"
                        "minibatch_size: 128\nbf16: true\nthreads: 2\ncheckpoint_every: 100\n")
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "drl_maca.cli", "train", "--stage", "1", "--out", str(run),
           "--config", str(cfg_file), "--iterations", "50", "--no-tensorboard"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    deadline = time.time() + 300
    try:
        while _ckpt_iteration(run / "checkpoint.pt") < 2:
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.time() < deadline, "no checkpoint within 300 s"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    out = out.decode()
    assert proc.returncode == 143, out
    k = _ckpt_iteration(run / "checkpoint.pt")
    assert 2 <= k < 50 and f"stopped at iteration {k}: model saved" in out
    assert _csv_iterations(run / "progress.csv") == list(range(1, k + 1))
    from drl_maca.rl.model_io import load_model

    assert load_model(run / "model").meta["iterations"] == k  # by the stop (not checkpoint_every)
    res = subprocess.run([*cmd[:-2], str(k + 1), "--no-tensorboard", "--resume"], cwd=ROOT,
                         env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"resumed at iteration {k}" in res.stdout
    assert _csv_iterations(run / "progress.csv") == list(range(1, k + 2))
