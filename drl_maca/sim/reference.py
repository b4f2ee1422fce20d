"""Slow, obvious reference implementations the fast kernels are tested against.

Plain numpy and Python loops, written in the world frame with no culling and no shared code with
:mod:`drl_maca.sim.kernels`. Same conventions (see that module's docstring).
"""
from __future__ import annotations

import math

import numpy as np


def unicycle_step(x, y, theta, v, w, dt):
    """Exact unicycle motion over ``dt`` at constant (v, w); returns new (x, y, theta).

    Straight line for w == 0, otherwise an arc of radius v / w. Theta is wrapped to (-pi, pi].
    """
    x, y, theta, v, w = (np.asarray(a, dtype=np.float64) for a in (x, y, theta, v, w))
    straight = np.abs(w) < 1e-9
    w_safe = np.where(straight, 1.0, w)
    t1 = theta + w * dt
    nx = np.where(straight, x + v * dt * np.cos(theta), x + v / w_safe * (np.sin(t1) - np.sin(theta)))
    ny = np.where(straight, y + v * dt * np.sin(theta), y - v / w_safe * (np.cos(t1) - np.cos(theta)))
    nt = np.where(straight, theta, np.angle(np.exp(1j * t1)))
    return nx, ny, nt


def _ray_segment_all(o, dirs, a, b):
    """Hit distances of rays o + t*dirs (B, 2) with segment a-b; inf where missed."""
    e = b - a
    den = dirs[:, 0] * e[1] - dirs[:, 1] * e[0]
    ap = a - o
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ap[0] * e[1] - ap[1] * e[0]) / den
        s = (ap[0] * dirs[:, 1] - ap[1] * dirs[:, 0]) / den
    ok = (np.abs(den) >= 1e-12) & (t >= 0) & (s >= 0) & (s <= 1)
    return np.where(ok, t, np.inf)


def _ray_disc_all(o, dirs, c, r):
    f = o - c
    if f @ f <= r * r:
        return np.zeros(len(dirs))
    b = dirs @ f
    disc = b * b - (f @ f - r * r)
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(disc)
    return np.where((disc >= 0) & (t >= 0), t, np.inf)


def footprint_world(shape, radius, poly_local, nverts, pos, theta):
    """World vertices of robot i's polygon footprint, or None for a disc."""
    if shape == 0:
        return None
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    return pos + poly_local[:nverts] @ rot.T


def raycast_reference(sensor_xy, sensor_theta, robots, segments, circles, beam_angles, range_max):
    """Scans of every robot.

    Args:
        sensor_xy: (N, 2) laser origins; sensor_theta: (N,) laser headings.
        robots: list of (group, kind, data) per robot: kind "disc" with data (cx, cy, r), or
            "poly" with data (V, 2) world vertices.
        segments: list of (group, (x0, y0, x1, y1)); circles: list of (group, (x, y, r)).
        beam_angles: (B,) relative beam angles; range_max: max range.
    Returns: (N, B) ranges.
    """
    n = len(robots)
    out = np.full((n, len(beam_angles)), float(range_max))
    for i in range(n):
        o = np.asarray(sensor_xy[i], dtype=np.float64)
        ang = sensor_theta[i] + np.asarray(beam_angles)
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        best = np.full(len(beam_angles), np.inf)
        gi = robots[i][0]
        for j, (gj, kind, data) in enumerate(robots):
            if j == i or gj != gi:
                continue
            if kind == "disc":
                best = np.minimum(best, _ray_disc_all(o, dirs, np.array(data[:2]), data[2]))
            else:
                v = np.asarray(data)
                for k in range(len(v)):
                    best = np.minimum(best, _ray_segment_all(o, dirs, v[k], v[(k + 1) % len(v)]))
        for g, sgm in segments:
            if g == gi:
                sgm = np.asarray(sgm, dtype=np.float64)
                best = np.minimum(best, _ray_segment_all(o, dirs, sgm[:2], sgm[2:]))
        for g, cir in circles:
            if g == gi:
                best = np.minimum(best, _ray_disc_all(o, dirs, np.array(cir[:2], dtype=np.float64), cir[2]))
        out[i] = np.minimum(best, range_max)
    return out


# --------------------------------------------------------------------------- contact reference


def _seg_point_dist(p, a, b):
    ab = b - a
    den = ab @ ab
    u = 0.0 if den == 0 else min(1.0, max(0.0, ((p - a) @ ab) / den))
    return float(np.linalg.norm(a + u * ab - p))


def _seg_seg_dist(a, b, c, d):
    def cross(u, v):
        return u[0] * v[1] - u[1] * v[0]

    r, s = b - a, d - c
    den = cross(r, s)
    if den != 0:
        t = cross(c - a, s) / den
        u = cross(c - a, r) / den
        if 0 <= t <= 1 and 0 <= u <= 1:
            return 0.0
    return min(_seg_point_dist(a, c, d), _seg_point_dist(b, c, d), _seg_point_dist(c, a, b), _seg_point_dist(d, a, b))


def _inside(p, poly):
    n = len(poly)
    for k in range(n):
        a, b = poly[k], poly[(k + 1) % n]
        if (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) < 0:
            return False
    return True


def shape_distance(kind_a, data_a, kind_b, data_b):
    """Distance between two shapes (0 when they touch or overlap).

    kinds: "disc" with (cx, cy, r); "poly" with (V, 2) vertices (convex, ccw); "seg" with (x0, y0, x1, y1).
    """
    def edges(kind, data):
        if kind == "poly":
            v = np.asarray(data, dtype=np.float64)
            return [(v[k], v[(k + 1) % len(v)]) for k in range(len(v))]
        d = np.asarray(data, dtype=np.float64)
        return [(d[:2], d[2:])]

    if kind_a == "disc" and kind_b == "disc":
        return max(0.0, float(np.hypot(data_a[0] - data_b[0], data_a[1] - data_b[1])) - data_a[2] - data_b[2])
    if kind_b == "disc":
        kind_a, data_a, kind_b, data_b = kind_b, data_b, kind_a, data_a
    if kind_a == "disc":
        c = np.asarray(data_a[:2], dtype=np.float64)
        if kind_b == "poly" and _inside(c, np.asarray(data_b, dtype=np.float64)):
            return 0.0
        d = min(_seg_point_dist(c, a, b) for a, b in edges(kind_b, data_b))
        return max(0.0, d - data_a[2])
    # polygon / segment pairs
    for kind, data, other in ((kind_a, data_a, data_b), (kind_b, data_b, data_a)):
        if kind == "poly":
            pts = np.asarray(other, dtype=np.float64).reshape(-1, 2)
            if any(_inside(p, np.asarray(data, dtype=np.float64)) for p in pts):
                return 0.0
    return min(_seg_seg_dist(a, b, c, d) for a, b in edges(kind_a, data_a) for c, d in edges(kind_b, data_b))


def contacts_reference(robots, segments, circles):
    """(hit_robot, hit_obstacle) boolean arrays; robots/segments/circles as in raycast_reference."""
    n = len(robots)
    hit_r = np.zeros(n, dtype=bool)
    hit_o = np.zeros(n, dtype=bool)
    for i, (gi, ki, di) in enumerate(robots):
        for j, (gj, kj, dj) in enumerate(robots):
            if j != i and gj == gi and shape_distance(ki, di, kj, dj) <= 0.0:
                hit_r[i] = True
        for g, sgm in segments:
            if g == gi and shape_distance(ki, di, "seg", sgm) <= 0.0:
                hit_o[i] = True
        for g, cir in circles:
            if g == gi and shape_distance(ki, di, "disc", cir) <= 0.0:
                hit_o[i] = True
    return hit_r, hit_o


def clearance_reference(scan, radius, offset, beam_angles):
    """Clearance a robot's scan sees [m]: for each beam, its range minus the distance from the
    laser (``offset`` ahead of the centre) to the edge of the robot's own disc of ``radius`` along
    the beam, found by bisection on the beam; the smallest over beams."""
    best = math.inf
    for rng, a in zip(scan, beam_angles):
        own = 0.0  # a laser outside its own disc has no path inside it
        if abs(offset) < radius:
            lo, hi = 0.0, 2.0 * radius
            for _ in range(80):
                mid = 0.5 * (lo + hi)
                if math.hypot(offset + mid * math.cos(a), mid * math.sin(a)) < radius:
                    lo = mid
                else:
                    hi = mid
            own = 0.5 * (lo + hi)
        best = min(best, float(rng) - own)
    return best


def reproject_scan_reference(ranges, src_angles, mount_xy_yaw, model_offset, model_angles, range_max,
                             join_gap, join_factor):
    """One scan moved from a scanner at ``mount_xy_yaw`` = (x, y, yaw) to a forward laser
    ``model_offset`` ahead of the centre (:mod:`drl_maca.sim.scan_reproject`), beam by beam:
    every model beam is intersected with every joined pair of neighbouring returns (solving
    the 2 x 2 system for the ray and the segment's parameters) and compared with every point
    whose angle lies in its cell. ``src_angles``: the angle of every source beam (scanner
    frame, in sweep order); ``model_angles``: evenly spaced model beam angles."""
    sx, sy, syaw = (float(v) for v in mount_xy_yaw)
    pts = []
    for r, a in zip(ranges, src_angles):
        if not (float(r) < range_max):
            pts.append(None)
            continue
        pts.append((sx + r * math.cos(a + syaw) - model_offset, sy + r * math.sin(a + syaw), float(r)))
    inc = float(src_angles[1] - src_angles[0])
    pairs = list(zip(range(len(pts) - 1), range(1, len(pts))))
    if abs(abs(inc) * len(pts) - 2 * math.pi) < 0.5 * abs(inc):
        pairs.append((len(pts) - 1, 0))
    segs = []
    for i, k in pairs:
        p, q = pts[i], pts[k]
        if p is None or q is None:
            continue
        if math.hypot(q[0] - p[0], q[1] - p[1]) <= max(join_gap, join_factor * max(p[2], q[2]) * abs(inc)):
            segs.append((p, q))
    half = 0.5 * float(model_angles[1] - model_angles[0])
    out = np.full(len(model_angles), float(range_max))
    for j, th in enumerate(model_angles):
        u = (math.cos(th), math.sin(th))
        best = float(range_max)
        for p in pts:
            if p is None:
                continue
            dang = math.atan2(p[1], p[0]) - th
            if -half <= dang < half:
                best = min(best, math.hypot(p[0], p[1]))
        for p, q in segs:
            # u * t = p + s (q - p)  ->  [u, p - q] [t, s]^T = p
            a11, a12, a21, a22 = u[0], p[0] - q[0], u[1], p[1] - q[1]
            det = a11 * a22 - a12 * a21
            if abs(det) < 1e-12:
                continue
            t = (p[0] * a22 - a12 * p[1]) / det
            s = (a11 * p[1] - a21 * p[0]) / det
            if t >= 0.0 and 0.0 <= s <= 1.0:
                best = min(best, t)
        out[j] = best
    return out


def fill_scan_gaps_reference(scan, angle_min, angle_increment, range_max, max_gap,
                             join_gap=0.1, join_factor=3.0):
    """One scan (K,), beam by beam: every run of at most ``max_gap`` beams without a return
    between two returns whose points are within max(join_gap, join_factor * larger range *
    (run + 1) * |increment|) reads where each beam's ray crosses the segment between them
    (reference of :func:`drl_maca.sim.scan_gaps.fill_scan_gaps`)."""
    out = [float(x) for x in scan]
    k = len(out)
    free = [x >= range_max * (1.0 - 1e-6) for x in out]
    i = 1
    while i < k:
        if not free[i] or free[i - 1]:
            i += 1
            continue
        j = i
        while j < k and free[j]:
            j += 1
        run, left, right = j - i, i - 1, j
        if j < k and run <= max_gap:
            a_l = angle_min + left * angle_increment
            a_r = angle_min + right * angle_increment
            p = (out[left] * math.cos(a_l), out[left] * math.sin(a_l))
            q = (out[right] * math.cos(a_r), out[right] * math.sin(a_r))
            far = max(out[left], out[right])
            if math.dist(p, q) <= max(join_gap, join_factor * far * (run + 1) * abs(angle_increment)):
                for m in range(i, j):
                    a = angle_min + m * angle_increment
                    ux, uy = math.cos(a), math.sin(a)
                    dx, dy = q[0] - p[0], q[1] - p[1]
                    t = (p[0] * dy - p[1] * dx) / (ux * dy - uy * dx)
                    out[m] = min(t, range_max * (1.0 - 1e-6))
        i = j
    return np.array(out, dtype=np.float32)
