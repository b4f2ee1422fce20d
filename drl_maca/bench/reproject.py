"""``drl-maca bench reproject``: cost of moving a scan to the model's laser origin.

Times, per scanner geometry (180 deg / 512 beams, 270 deg / 768, 360 deg / 1440), the two ways a
scan reaches the policy: the angular-cell resampling of a scanner at the model's mount
(:class:`drl_maca.ros.msgs.ScanResampler`) and the re-projection of a scanner mounted elsewhere
(:mod:`drl_maca.sim.scan_reproject`), for one scan (``policy_node``: one per control step) and
for a batch (``drl-maca eval --scanner-offset``: every robot's newest frame per step). The scans
are rendered by the simulator among ``--robots`` other robots, a wall and a post, so that they
hold the returns, joins and gaps of a real scene. Also times the gap filter of missing returns
(:mod:`drl_maca.sim.scan_gaps`, ``policy_node`` ``fill_gaps`` 3) on the model's 180 deg / 512
beam scans of those scenes with 5 % of their returns missing.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from typing import Optional

GEOMETRIES = ((math.pi, 512), (1.5 * math.pi, 768), (2 * math.pi * 1439 / 1440, 1440))


def _scans(fov: float, beams: int, batch: int, robots: int, seed: int):
    import numpy as np

    from drl_maca.sim import MultiRobotSim, RobotSpec, Scenario, SimConfig

    rng = np.random.default_rng(seed)
    out = []
    while len(out) < batch:
        specs = [RobotSpec(start=(0.0, 0.0, 0.0), goal=(5.0, 0.0))]
        while len(specs) < robots + 1:
            x, y = rng.uniform(-3.0, 3.0, 2)
            if math.hypot(x, y) > 0.45 and all(math.hypot(x - s.start[0], y - s.start[1]) > 0.3 for s in specs):
                specs.append(RobotSpec(start=(x, y, rng.uniform(-3, 3)), goal=(x + 1.0, y)))
        sc = Scenario("bench", specs, segments=np.array([[2.9, -1.5, 2.6, 1.2]]),
                      circles=np.array([[1.2, -1.4, 0.15]]), time_limit=30.0)
        cfg = SimConfig(laser_offset=0.08, fov=fov, num_beams=beams)
        out.append(MultiRobotSim([sc], seed=seed, mode="eval", config=cfg).reset().scans[0, -1])
    return np.stack(out).astype(np.float64), cfg


def _median_us(fn, repeats: int) -> float:
    import numpy as np

    fn()  # compile / warm caches
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return float(np.median(t)) * 1e6


def main(argv: Optional[list] = None) -> int:
    parser = argparse.ArgumentParser(prog="drl-maca bench reproject", description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=8, help="other robots in each scene (default 8)")
    parser.add_argument("--batch", type=int, default=100, help="scans per batch (default 100)")
    parser.add_argument("--repeats", type=int, default=300, help="timed calls per case (default 300)")
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    args = parser.parse_args(argv)
    if min(args.robots, args.batch, args.repeats) < 1:
        parser.error("--robots, --batch and --repeats must be >= 1")

    from drl_maca.bench import machine_info
    from drl_maca.ros.msgs import LaserSpec, ScanResampler
    from drl_maca.sim.scan_reproject import ScannerMount

    spec = LaserSpec()
    rows = []
    for fov, beams in GEOMETRIES:
        scans, cfg = _scans(fov, beams, args.batch, args.robots, seed=beams)
        a0, inc = -0.5 * cfg.fov, cfg.angle_increment
        plain = ScanResampler(spec)
        moved = ScanResampler(spec, mount=ScannerMount(x=cfg.laser_offset))
        one = scans[0]
        rows.append({
            "fov_deg": round(math.degrees(fov), 2), "beams": beams,
            "resample_us_per_scan": _median_us(lambda: plain.resample(one, a0, inc), args.repeats),
            "reproject_us_per_scan": _median_us(lambda: moved.resample(one, a0, inc), args.repeats),
            "reproject_batch_us_per_scan": _median_us(lambda: moved.reprojector(scans, a0, inc),
                                                      max(1, args.repeats // 10)) / args.batch,
        })
    import numpy as np

    from drl_maca.sim.scan_gaps import fill_scan_gaps
    from drl_maca.sim.world import corrupt_scans

    scans, cfg = _scans(math.pi, 512, args.batch, args.robots, seed=512)
    lossy = corrupt_scans(scans, 0.0, 0.05, cfg.range_max, np.random.default_rng(0)).astype(np.float32)
    a0, inc = -0.5 * cfg.fov, cfg.angle_increment
    fill = {"max_gap": 3, "dropout": 0.05,
            "us_per_scan": _median_us(lambda: fill_scan_gaps(lossy[0], a0, inc, cfg.range_max, 3),
                                      args.repeats),
            "batch_us_per_scan": _median_us(lambda: fill_scan_gaps(lossy, a0, inc, cfg.range_max, 3),
                                            max(1, args.repeats // 10)) / args.batch}
    result = {"benchmark": "reproject", "batch": args.batch, "robots_per_scene": args.robots,
              "rows": rows, "fill_gaps": fill, "machine": machine_info()}
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    m = result["machine"]
    print(f"machine: {m['cpu_model']}, {m['cpus_usable']} usable CPUs, numba {m['numba']}")
    print(f"{'scanner':>16} {'resample':>12} {'re-project':>12} {'re-project, batch':>20}  [us per scan]")
    for r in rows:
        print(f"{r['fov_deg']:>8.0f} deg {r['beams']:>4} {r['resample_us_per_scan']:>12.1f} "
              f"{r['reproject_us_per_scan']:>12.1f} {r['reproject_batch_us_per_scan']:>20.1f}")
    print(f"gap filter (fill_gaps {fill['max_gap']}, 180 deg x 512, {fill['dropout']:.0%} of the "
          f"returns missing): {fill['us_per_scan']:.1f} us per scan, "
          f"{fill['batch_us_per_scan']:.1f} us per scan in batches of {args.batch}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
