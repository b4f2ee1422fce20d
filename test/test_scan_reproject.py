"""Re-projecting a scan to the model's laser origin: against the loop-by-loop reference, against
scans the simulator renders at the model's mount, and hand-made cases."""
import math

import numpy as np
import pytest

from drl_maca.sim import MultiRobotSim, RobotSpec, Scenario, SimConfig
from drl_maca.sim import reference
from drl_maca.sim.scan_reproject import JOIN_FACTOR, JOIN_GAP, ScannerMount, ScanReprojector, reproject_scans

MODEL = SimConfig()  # the model's laser: 512 beams over 180 deg, 4 m, 0.04 m ahead


def model_reprojector(mount, **kw):
    return ScanReprojector(MODEL.num_beams, MODEL.fov, MODEL.range_max, MODEL.laser_offset, mount, **kw)


def render(others, ego=(0.0, 0.0, 0.0), segments=(), circles=(), **laser):
    """The newest scan of a robot at ``ego`` among ``others`` (it never sees itself)."""
    robots = [RobotSpec(start=ego, goal=(ego[0] + 5.0, ego[1]))] + list(others)
    sc = Scenario("t", robots, segments=np.array(segments, dtype=float).reshape(-1, 4),
                  circles=np.array(circles, dtype=float).reshape(-1, 3), time_limit=30.0)
    sim = MultiRobotSim([sc], seed=0, mode="eval", config=SimConfig(**laser))
    return sim.reset().scans[0, -1].astype(np.float64)


def random_world(rng, n=7, reach=3.2):
    """Robots, a wall and a post, all within ``reach`` of the origin (so that every scanner
    near the origin sees them within its 4 m range), none closer than 0.45 m."""
    others = []
    while len(others) < n:
        x, y = rng.uniform(-reach, reach, size=2) * [0.6, 1.0] + [0.9, 0.0]
        if math.hypot(x, y) < 0.45 or math.hypot(x, y) > reach or \
                any(math.hypot(x - o.start[0], y - o.start[1]) < 0.3 for o in others):
            continue
        others.append(RobotSpec(start=(x, y, rng.uniform(-3, 3)), goal=(x + 1, y)))
    segments = [[2.9, -1.5, 2.6, 1.2]]
    circles = [[1.2, -1.4, 0.15]]
    return others, segments, circles


def test_kernel_matches_the_reference_loops():
    """Random readings (NaN, no returns, smooth runs that join, depth jumps that do not) from
    random mounts, a 270 deg source onto a 64-beam model, against the reference."""
    rng = np.random.default_rng(3)
    k = 240
    src = np.linspace(-0.75 * math.pi, 0.75 * math.pi, k)
    model_angles = np.linspace(-0.5 * math.pi, 0.5 * math.pi, 64)
    for trial in range(12):
        base = rng.uniform(0.4, 3.0)
        r = base + np.cumsum(rng.normal(0.0, 0.02, k))  # a wandering surface: mostly joined
        jumps = rng.random(k) < 0.05
        r[jumps] += rng.uniform(-1.0, 1.5, jumps.sum())  # depth jumps: not joined
        r[rng.random(k) < 0.1] = 4.0  # no return
        start = rng.integers(40, 160)
        r[start:start + 40] = 4.0  # an open sector
        r[rng.random(k) < 0.05] = np.nan  # invalid
        r = np.clip(r, 0.05, 4.0)
        r[np.isnan(r)] = np.nan
        mount = (rng.uniform(-0.1, 0.2), rng.uniform(-0.1, 0.1), rng.uniform(-0.5, 0.5))
        want = reference.reproject_scan_reference(r, src, mount, 0.04, model_angles, 4.0, JOIN_GAP, JOIN_FACTOR)
        got = reproject_scans(r[None], src[0], src[1] - src[0], *mount, 0.04, model_angles[0],
                              model_angles[1] - model_angles[0], 64, 4.0, JOIN_GAP, JOIN_FACTOR)[0]
        np.testing.assert_allclose(got, want, atol=1e-9, err_msg=f"trial {trial}")
        assert np.any(got < 4.0) and np.any(got == 4.0)


def test_the_models_own_mount_maps_each_beam_onto_itself():
    rng = np.random.default_rng(0)
    others, segs, circles = random_world(rng)
    scan = render(others, segments=segs, circles=circles)
    out = model_reprojector(ScannerMount(x=MODEL.laser_offset))(scan, -0.5 * MODEL.fov, MODEL.angle_increment)
    np.testing.assert_allclose(out, scan, atol=1e-5)


@pytest.mark.parametrize("mount, laser", [
    ((0.0, 0.0, 0.0), {"laser_offset": 0.0}),                                   # 180 deg, behind
    ((0.08, 0.0, 0.0), {"laser_offset": 0.08, "fov": 1.5 * math.pi, "num_beams": 768}),  # 270 deg, ahead
    ((-0.05, 0.04, 0.7), {"laser_offset": 0.0, "fov": 2 * math.pi * 1439 / 1440, "num_beams": 1440}),  # 360, turned
])
def test_a_scanner_that_sees_the_models_view_reproduces_the_models_scan(mount, laser):
    """The simulator renders the scanner (at ``mount``: the robot is placed so that its centre
    is the scanner when the mount is off the heading) and the model's laser; after
    re-projection 98.9-99.3 % of the beams agree to 2 cm (measured). The rest are the
    silhouettes of objects, where the model's beams graze a side the scanner could not see
    (0.3-0.6 % read farther), and joins across gaps narrower than the join tolerance, which
    read nearer."""
    rng = np.random.default_rng(11)
    x, y, yaw = mount
    errs = []
    for _ in range(10):
        others, segs, circles = random_world(rng)
        truth = render(others, segments=segs, circles=circles)
        if y or yaw:  # a scanner off the heading: put a centre-laser robot where it sits
            raw = render(others, ego=(x, y, yaw), segments=segs, circles=circles, **laser)
        else:
            raw = render(others, segments=segs, circles=circles, **laser)
        src = SimConfig(**laser)
        out = model_reprojector(ScannerMount(x, y, yaw))(raw, -0.5 * src.fov, src.angle_increment)
        assert out.shape == (512,) and out.dtype == np.float32
        errs.append(out - truth)
    e = np.concatenate(errs)
    assert np.mean(np.abs(e) < 0.02) >= 0.98
    assert np.mean(e > 0.02) <= 0.01  # reads farther than the truth: silhouettes


def test_a_side_neighbour_is_moved_onto_the_models_beams_only_where_the_scanner_saw_it():
    """A neighbour 0.3 m to the left (the model's laser, 0.04 m ahead, sees it on 45 beams:
    test_sim_core). A 270 deg scanner 0.08 m ahead saw all of it: 46 beams after re-projection
    (one beam more at the silhouette). A 180 deg scanner 0.08 m ahead saw only the part
    ahead of itself: 15 beams, where its raw scan would put 23 at the wrong angles. The
    re-projection moves what was seen; it does not invent what was not."""
    nb = [RobotSpec(start=(0, 0.3, 0), goal=(5, 0.3))]
    truth = render(nb)
    assert int(np.sum(truth < 4.0)) == 45
    counts = {}
    for fov, beams in ((1.5 * math.pi, 768), (math.pi, 512)):
        src = SimConfig(laser_offset=0.08, fov=fov, num_beams=beams)
        raw = render(nb, laser_offset=0.08, fov=fov, num_beams=beams)
        out = model_reprojector(ScannerMount(x=0.08))(raw, -0.5 * fov, src.angle_increment)
        counts[beams] = int(np.sum(out < 4.0))
        seen = out < 4.0
        assert np.all(truth[seen] < 4.0 + 1e-6)
        np.testing.assert_allclose(out[seen & (truth < 4.0)], truth[seen & (truth < 4.0)], atol=0.02)
    assert counts == {768: 46, 512: 15}
    assert int(np.sum(render(nb, laser_offset=0.08) < 4.0)) == 23


def test_a_lone_return_is_kept_and_a_depth_jump_is_not_bridged():
    rp = model_reprojector(ScannerMount(x=0.1))
    inc = MODEL.angle_increment
    r = np.full(512, 4.0)
    r[300] = 2.0  # a thin post, no neighbour
    out = rp(r, -0.5 * MODEL.fov, inc)
    a = -0.5 * MODEL.fov + 300 * inc
    px, py = 0.1 + 2.0 * math.cos(a) - 0.04, 2.0 * math.sin(a)
    j = int(math.floor((math.atan2(py, px) + 0.5 * MODEL.fov) / inc + 0.5))
    assert np.flatnonzero(out < 4.0).tolist() == [j]
    assert out[j] == pytest.approx(math.hypot(px, py), abs=1e-6)
    # neighbouring returns 1 m and 3 m away: two surfaces, nothing in between
    r = np.full(512, 4.0)
    r[200:256] = 1.0
    r[256:300] = 3.0
    out = rp(r, -0.5 * MODEL.fov, inc)
    assert np.all((out < 1.2) | (out > 2.8))
    # a gap of 5 cm at 2 m between two joined runs is one surface
    r = np.full(512, 4.0)
    r[100:200] = 2.0
    out = rp(r, -0.5 * MODEL.fov, inc)
    seen = np.flatnonzero(out < 4.0)
    assert np.all(np.diff(seen) == 1) and np.all(np.abs(out[seen] - 2.0) < 0.08)


def test_invalid_readings_are_gaps_and_all_no_returns_are_free_space():
    rp = model_reprojector(ScannerMount(x=0.0, y=0.02))
    np.testing.assert_array_equal(rp(np.full(512, 4.0), -0.5 * math.pi, math.pi / 511), 4.0)
    np.testing.assert_array_equal(rp(np.full(512, np.nan), -0.5 * math.pi, math.pi / 511), 4.0)
    batch = rp(np.stack([np.full(512, 1.0), np.full(512, 4.0)]), -0.5 * math.pi, math.pi / 511)
    assert batch.shape == (2, 512) and batch[0].max() < 1.1 and np.all(batch[1] == 4.0)


def test_mount_and_reprojector_validation():
    for bad in (dict(x=float("nan")), dict(y=float("inf")), dict(yaw=float("nan")), dict(x=20.0), dict(x=True)):
        with pytest.raises(ValueError, match="ScannerMount"):
            ScannerMount(**bad)
    assert ScannerMount(x=0.04).is_at(0.04) and ScannerMount(x=0.04, yaw=2 * math.pi).is_at(0.04)
    assert not ScannerMount(x=0.04, y=0.01).is_at(0.04) and not ScannerMount(x=0.08).is_at(0.04)
    with pytest.raises(ValueError, match="join_gap"):
        model_reprojector(ScannerMount(), join_gap=-1.0)
    with pytest.raises(TypeError, match="ScannerMount"):
        model_reprojector((0.1, 0.0, 0.0))
    rp = model_reprojector(ScannerMount(yaw=math.pi / 2))
    view = rp.in_view(360, -math.pi, 2 * math.pi / 360)  # a 360 deg scanner turned left
    a = -math.pi + 2 * math.pi / 360 * np.arange(360) + math.pi / 2
    a = (a + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_array_equal(view, np.abs(a) <= 0.5 * math.pi + 0.5 * MODEL.angle_increment)


def test_bench_reproject_reports_every_geometry(capsys):
    """drl-maca bench reproject --json: a per-scan time for each scanner and both paths, with the
    machine (the numbers themselves are the benchmark's to report, not asserted)."""
    import json

    from drl_maca.bench import BENCHMARKS
    from drl_maca.bench.reproject import main

    assert "reproject" in BENCHMARKS
    assert main(["--json", "--repeats", "3", "--batch", "4", "--robots", "3"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert [(r["fov_deg"], r["beams"]) for r in res["rows"]] == [(180.0, 512), (270.0, 768), (359.75, 1440)]
    for r in res["rows"]:
        for key in ("resample_us_per_scan", "reproject_us_per_scan", "reproject_batch_us_per_scan"):
            assert math.isfinite(r[key]) and r[key] > 0
    assert res["machine"]["cpu_model"] and res["batch"] == 4
    fill = res["fill_gaps"]  # the gap filter of missing returns, on the model's scans
    assert (fill["max_gap"], fill["dropout"]) == (3, 0.05)
    assert math.isfinite(fill["us_per_scan"]) and fill["us_per_scan"] > 0 and fill["batch_us_per_scan"] > 0
    with pytest.raises(SystemExit):
        main(["--batch", "0"])
