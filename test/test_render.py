"""Scenario / trajectory drawing and `drl-maca show` (drl_maca.sim.render)."""
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from drl_maca.sim import render
from drl_maca.sim.scenarios import get_generator

ROOT = Path(__file__).resolve().parent.parent


def check_png(path: Path, min_colors: int = 3):
    assert path.is_file() and path.stat().st_size > 1000
    with Image.open(path) as im:
        assert im.format == "PNG"
        w, h = im.size
        assert w > 100 and h > 100
        small = im.convert("RGB").resize((min(w, 400), min(h, 400)))
        colors = small.getcolors(maxcolors=1 << 20)
    assert colors is not None and len(colors) >= min_colors  # not a single-colour image
    return w, h, colors


def has_color(colors, target, tol=40):
    return any(all(abs(c[k] - target[k]) <= tol for k in range(3)) for _, c in colors)


@pytest.mark.parametrize("argv", [["circle"], ["stage2"], ["heterogeneous"]])
def test_show_writes_a_real_png(tmp_path, capsys, argv):
    out = tmp_path / f"{argv[0]}.png"
    assert render.main(argv + ["--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    _, _, colors = check_png(out, min_colors=10)
    assert has_color(colors, (0, 0, 0), tol=30)  # obstacles / walls / text in black
    assert has_color(colors, (31, 119, 180))  # first robot colour (tab10 / tab20 blue)


def test_show_stage2_is_a_grid_bigger_than_one_panel(tmp_path):
    one, grid = tmp_path / "one.png", tmp_path / "grid.png"
    assert render.main(["train_crossing", "--out", str(one)]) == 0
    assert render.main(["stage2", "--seed", "3", "--out", str(grid)]) == 0
    w1, _, _ = check_png(one)
    w2, h2, _ = check_png(grid)
    assert w2 > 2 * w1 and h2 > 400  # 4 panels per row, 2 rows


def test_show_other_sources(tmp_path, capsys):
    for argv in (["stage1"], ["random_eval", "--index", "3", "--seed", "2"], ["circle", "--robots", "8", "--jitter", "0"],
                 [str(ROOT / "config/scenarios/corridor.yaml")]):
        out = tmp_path / f"x{len(argv)}.png"
        assert render.main(argv + ["--out", str(out)]) == 0, argv
        check_png(out)
    capsys.readouterr()
    assert render.main(["no_such_scenario", "--out", str(tmp_path / "n.png")]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario" in err and "circle" in err
    assert not (tmp_path / "n.png").exists()
    assert render.main(["stage2", "--robots", "5", "--out", str(tmp_path / "s.png")]) == 2


def test_draw_scenario_draws_every_footprint_and_obstacle():
    from matplotlib.patches import Circle, Polygon

    sc = get_generator("corridor", jitter=0)(np.random.default_rng(0))
    ax = render.draw_scenario(sc)
    polys = [p for p in ax.patches if isinstance(p, Polygon)]
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    assert len(polys) == 2  # the two corridor blocks (black)
    assert all(p.get_facecolor()[:3] == (0.0, 0.0, 0.0) for p in polys)
    assert len(circles) == 2 * sc.num_robots  # footprint + goal ring per robot
    assert sorted(round(c.get_radius(), 6) for c in circles) == [0.12] * 12
    assert len(ax.collections) == 1 and len(ax.collections[0].get_segments()) == 4  # the corridor walls
    assert ax.get_aspect() == 1.0
    # footprints sit at the starts
    centres = sorted(tuple(np.round(c.center, 6)) for c in circles if c.get_fill())
    assert centres == sorted((r.start[0], r.start[1]) for r in sc.robots)


def test_draw_scenario_rotates_non_disc_footprints():
    from matplotlib.patches import Polygon

    sc = get_generator("heterogeneous", jitter=0)(np.random.default_rng(0))
    ax = render.draw_scenario(sc)
    polys = [p for p in ax.patches if isinstance(p, Polygon)]
    rects = [r for r in sc.robots if r.shape == "rect"]
    assert len(polys) == len(rects) == 4
    for patch, r in zip(polys, rects):
        xy = patch.get_xy()[:4]
        # body-frame vertices (+l/2, +w/2), (-l/2, +w/2), (-l/2, -w/2), (+l/2, -w/2): the first
        # edge runs backwards along the length, the second across the width
        assert np.linalg.norm(xy[1] - xy[0]) == pytest.approx(r.size[0])
        assert np.linalg.norm(xy[2] - xy[1]) == pytest.approx(r.size[1])
        heading_dir = xy[0] - xy[1]
        assert math.atan2(heading_dir[1], heading_dir[0]) == pytest.approx(
            math.atan2(math.sin(r.start[2]), math.cos(r.start[2])), abs=1e-6)
        assert np.mean(xy, axis=0) == pytest.approx(r.start[:2])


def test_draw_trajectories_marks_collisions(tmp_path):
    sc = get_generator("circle", num_robots=6, jitter=0)(np.random.default_rng(0))
    T = 30
    s = np.array([r.start for r in sc.robots])
    g = np.array([(*r.goal, r.start[2]) for r in sc.robots])
    t = np.linspace(0, 1, T)[:, None, None]
    traj = (1 - t) * s[None] + t * g[None]
    traj[20:, 4] = np.nan  # robot 4 ended at step 19 (NaN afterwards)
    outcome = np.array([1, 1, 2, 1, 3, 4])
    ax = render.draw_trajectories(sc, traj, outcome=outcome)
    stars = [l for l in ax.lines if l.get_marker() == "*"]
    assert len(stars) == 2  # robot collision + obstacle collision
    star_xy = sorted(tuple(np.round(l.get_xydata()[0], 6)) for l in stars)
    assert star_xy == sorted([tuple(np.round(traj[-1, 2, :2], 6)), tuple(np.round(traj[19, 4, :2], 6))])
    paths = [l for l in ax.lines if len(l.get_xdata()) > 2]
    assert len(paths) == 6 and len(paths[4].get_xdata()) == 20
    assert "2 collided" in ax.get_title() and "3/6 arrived" in ax.get_title()
    out = tmp_path / "traj.png"
    ax.figure.savefig(out)
    _, _, colors = check_png(out)
    assert has_color(colors, (255, 0, 0), tol=60)
    with pytest.raises(ValueError, match=r"\(T, 6, 3\)"):
        render.draw_trajectories(sc, traj[:, :5])
    with pytest.raises(ValueError, match="outcome"):
        render.draw_trajectories(sc, traj, outcome=[1, 2])


def test_draw_on_given_axes_and_grid():
    from matplotlib.figure import Figure

    fig = Figure()
    ax = fig.add_subplot(1, 1, 1)
    sc = get_generator("train_wall_gap")(np.random.default_rng(0))
    assert render.draw_scenario(sc, ax=ax, title="hello") is ax
    assert ax.get_title() == "hello"
    grid = render.draw_grid([sc, sc, sc], cols=2)
    visible = [a for a in grid.axes if a.axison]
    assert len(grid.axes) == 4 and len(visible) == 3
