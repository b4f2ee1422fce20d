"""A scanner's errors in the simulator (SimConfig.scan_noise / scan_dropout): the noise model by
hand, its own random stream, the training config and the evaluation options."""
import json

import numpy as np
import pytest

from drl_maca.sim import MultiRobotSim, RobotSpec, Scenario, SimConfig
from drl_maca.sim.world import corrupt_scans


def wall_scene():
    """One robot facing a wall 2 m ahead (the central beams hit it, the side beams see nothing)."""
    return Scenario("wall", [RobotSpec(start=(0.0, 0.0, 0.0), goal=(1.5, 0.0))],
                    segments=np.array([[2.0, -1.5, 2.0, 1.5]]), time_limit=5.0).validate()


def test_noise_falls_on_returns_only_with_the_given_std_and_clipped_to_the_range():
    rng = np.random.default_rng(0)
    exact = np.full((400, 512), 4.0)
    exact[:, :200] = 2.0          # returns far from both clip bounds
    exact[:, 200:260] = 0.01      # returns next to 0: the noise is clipped there
    got = corrupt_scans(exact, 0.03, 0.0, 4.0, rng)
    assert np.all(exact[:, :200] == 2.0)  # the input is not changed
    err = got[:, :200] - 2.0
    assert abs(err.mean()) < 0.03 * 5 / np.sqrt(err.size)
    assert err.std() == pytest.approx(0.03, rel=0.02)
    assert np.all(got[:, 260:] == 4.0)  # no return stays no return
    near = got[:, 200:260]
    assert near.min() == 0.0 and np.all(near >= 0.0)
    assert np.mean(near == 0.0) == pytest.approx(0.37, abs=0.03)  # P(N(0.01, 0.03) < 0)
    assert np.all(corrupt_scans(np.full((2, 8), 3.99), 1.0, 0.0, 4.0, rng) <= 4.0)


def test_dropout_removes_that_share_of_the_beams_independently():
    rng = np.random.default_rng(1)
    exact = np.full((300, 512), 1.0)
    got = corrupt_scans(exact, 0.0, 0.1, 4.0, rng)
    lost = got == 4.0
    assert np.all(got[~lost] == 1.0)
    assert lost.mean() == pytest.approx(0.1, abs=0.005)
    # independent beams: the share lost of the neighbour of a lost beam is the same 0.1
    assert lost[:, 1:][lost[:, :-1]].mean() == pytest.approx(0.1, abs=0.01)


def test_the_noise_has_its_own_stream_and_never_changes_the_scenarios():
    """With noise the simulator draws the same scenarios and, for the same actions, drives the
    same trajectories; its scans differ from the exact ones by the noise only, the same seed
    gives the same noise, and reset(seed) restarts it."""
    from drl_maca.sim.scenarios import get_generator

    gen = get_generator("random_eval", 15)
    exact = MultiRobotSim([gen], seed=4, mode="train")
    noisy = MultiRobotSim([gen], seed=4, mode="train", config=SimConfig(scan_noise=0.02, scan_dropout=0.05))
    twin = MultiRobotSim([gen], seed=4, mode="train", config=SimConfig(scan_noise=0.02, scan_dropout=0.05))
    o_e, o_n, o_t = exact.reset(), noisy.reset(), twin.reset()
    act = np.tile([[0.6, 0.2]], (exact.num_robots, 1))
    for _ in range(5):
        o_e, *_ = exact.step(act)
        o_n, *_ = noisy.step(act)
        o_t, *_ = twin.step(act)
    np.testing.assert_array_equal(exact.state.pos, noisy.state.pos)
    np.testing.assert_array_equal(exact.state.goal, noisy.state.goal)
    np.testing.assert_array_equal(o_n.scans, o_t.scans)
    e, n = o_e.scans[:, -1], o_n.scans[:, -1]
    hit = (e < 4.0) & (n < 4.0)
    assert hit.sum() > 500
    assert np.abs(n - e)[hit].std() > 0.01 and np.abs(n - e)[hit].max() < 0.2
    assert np.mean(n[e < 4.0] == 4.0) == pytest.approx(0.05, abs=0.02)
    np.testing.assert_array_equal(noisy.reset(seed=9).scans, twin.reset(seed=9).scans)
    # exact scans draw nothing from the noise stream
    state = exact.noise_rng.bit_generator.state
    exact.step(act)
    assert exact.noise_rng.bit_generator.state == state


def test_the_scanner_errors_are_validated_with_their_field():
    for kw in ({"scan_noise": -0.01}, {"scan_noise": float("nan")}, {"scan_noise": 4.0},
               {"scan_dropout": 1.0}, {"scan_dropout": -0.1}):
        with pytest.raises(ValueError, match=f"SimConfig.{next(iter(kw))}"):
            SimConfig(**kw)


def test_training_config_passes_the_errors_to_its_simulator():
    from drl_maca.rl.config import ConfigError, PPOConfig

    cfg = PPOConfig(scan_noise=0.02, scan_dropout=0.03).validate()
    sc = cfg.sim_config()
    assert (sc.scan_noise, sc.scan_dropout) == (0.02, 0.03)
    assert PPOConfig.from_dict(cfg.to_dict()).scan_noise == 0.02
    with pytest.raises(ConfigError, match="scan_dropout"):
        PPOConfig(scan_dropout=1.5).validate()


def test_eval_measures_a_model_under_scan_noise(tmp_path, capsys):
    """--scan-noise / --scan-dropout reach the learned policy's simulator (not the baselines'),
    change its episodes and are recorded in results.json; bad values are a clear error."""
    from drl_maca.eval.cli import main
    from drl_maca.eval.policies import LearnedController
    from drl_maca.eval.runner import ControllerSpec, run_episode
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer

    model = tmp_path / "m"
    save_model(model, PolicyNet(512, 3, 1.0, 1.0, seed=0), None, ObsNormalizer(512, 3), {"note": "t"},
               laser={"beams": 512, "fov_rad": np.pi, "range_max": 4.0, "offset": 0.04})

    class Spy(LearnedController):
        def reset(self, sim, seed=0):
            self.cfg = sim.config
            super().reset(sim, seed)

    sc = wall_scene()
    exact, noisy = Spy(str(model)), Spy(str(model), scan_noise=0.05, scan_dropout=0.1)
    a, b = run_episode(exact, sc, seed=2), run_episode(noisy, sc, seed=2)
    assert (noisy.cfg.scan_noise, noisy.cfg.scan_dropout, noisy.cfg.laser_offset) == (0.05, 0.1, 0.04)
    assert (exact.cfg.scan_noise, exact.cfg.scan_dropout) == (0.0, 0.0)
    assert not np.array_equal(a.traj, b.traj)  # the policy acted on other scans
    np.testing.assert_array_equal(b.traj, run_episode(noisy, sc, seed=2).traj)
    assert noisy.settings()["scan_noise"] == 0.05
    with pytest.raises(ValueError, match="scan_dropout"):
        LearnedController(str(model), scan_dropout=2.0)
    assert ControllerSpec("nh-orca", scan_noise=0.05)().name == "nh-orca"

    out = tmp_path / "o"
    assert main(["--policy", str(model), "--policy", "straight", "--suite", "circle", "--robots", "4",
                 "--repeats", "1", "--workers", "1", "--no-plots", "--scan-noise", "0.02",
                 "--scan-dropout", "0.05", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["settings"]["methods"]["m"]["scan_noise"] == 0.02
    assert res["settings"]["methods"]["m"]["scan_dropout"] == 0.05
    capsys.readouterr()
    assert main(["--policy", "straight", "--suite", "circle", "--robots", "4", "--scan-noise", "-1",
                 "--out", str(tmp_path / "o2")]) == 2
    assert "--scan-noise" in capsys.readouterr().err


def test_bench_sim_times_the_simulator_with_scan_errors(capsys):
    from drl_maca.bench import sim as bench_sim

    res = bench_sim.run(robots=6, steps=5, seed=0, reference_steps=1, scan_noise=0.02,
                        scan_dropout=0.05)
    assert (res["scan_noise"], res["scan_dropout"]) == (0.02, 0.05)
    assert res["robot_steps_per_s"] > 0 and "cpu" in json.dumps(res["machine"]).lower()
    with pytest.raises(SystemExit) as exc:
        bench_sim.main(["--robots", "6", "--steps", "2", "--scan-dropout", "1.0"])
    assert exc.value.code == 2 and "scan_dropout" in capsys.readouterr().err
