"""Fast numba kernels of the simulator: laser raycast and footprint contact tests.

Every kernel here has a slow, obvious counterpart in :mod:`drl_maca.sim.reference` that the
tests compare it with. Conventions shared by both:

* Robots are the leading axis. Footprints are discs (``shape == 0``, ``radius``) or convex
  polygons (``shape == 1``) whose world-frame vertices are ``polyw[i, :nverts[i]]``; ``radius``
  of a polygon robot is its bounding radius (used only to cull).
* Robots are stored group by group: robots of group ``g`` are ``grp_start[g]:grp_start[g+1]``;
  obstacles likewise (``seg_start``, ``circ_start``). Groups never see or touch each other.
* A beam reads the distance from the laser origin to the nearest hit on any other robot's
  footprint or any obstacle, ``range_max`` when nothing is hit within range. A laser origin inside
  another footprint or an obstacle disc reads 0 on every beam. The own footprint is never seen.
* Contact: two shapes touch when their distance is <= 0 (discs: centre distance <= r_i + r_j), so
  "exactly at the combined radius" is a contact.

Culling makes the raycast fast without approximating it: for each candidate, only the beams
inside the angular span it subtends (plus one beam of margin) are intersected, and candidates
farther than the range are skipped.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

_TWO_PI = 2.0 * math.pi


@nb.njit(cache=True, inline="always")
def _wrap(a):
    # into [-pi, pi]
    return math.atan2(math.sin(a), math.cos(a))


@nb.njit(cache=True, inline="always")
def _beam_range(lo, hi, a0, inc, nb_):
    """Beam indices k (inclusive range) whose angle a0 + k*inc may lie in [lo, hi]."""
    k0 = int(math.floor((lo - a0) / inc))
    k1 = int(math.ceil((hi - a0) / inc))
    if k0 < 0:
        k0 = 0
    if k1 > nb_ - 1:
        k1 = nb_ - 1
    return k0, k1


@nb.njit(cache=True, inline="always")
def _ray_segment(cx, cy, px, py, qx, qy):
    """Distance along unit ray (cx, cy) from the origin to segment p-q, or inf."""
    ex = qx - px
    ey = qy - py
    den = cx * ey - cy * ex
    if abs(den) < 1e-12:
        return math.inf
    tn = px * ey - py * ex  # t * den
    sn = px * cy - py * cx  # s * den
    if den < 0.0:
        den = -den
        tn = -tn
        sn = -sn
    # hit iff t >= 0 and 0 <= s <= 1 (one division, only for hits)
    if tn >= 0.0 and sn >= 0.0 and sn <= den:
        return tn / den
    return math.inf


@nb.njit(cache=True, inline="always")
def _ray_disc(cx, cy, ox, oy, r):
    """Distance along unit ray (cx, cy) from the origin to the disc (ox, oy, r); origin outside."""
    b = -(cx * ox + cy * oy)
    c = ox * ox + oy * oy - r * r
    disc = b * b - c
    if disc < 0.0:
        return math.inf
    t = -b - math.sqrt(disc)
    if t < 0.0:
        return math.inf
    return t


@nb.njit(cache=True, inline="always")
def _cast_disc(row, ox, oy, r, cosb, sinb, a0, inc, rmax):
    """Cast all beams of one scan row (sensor frame) against the disc at (ox, oy)."""
    nbeams = row.shape[0]
    d = math.sqrt(ox * ox + oy * oy)
    if d - r > rmax:
        return
    if d <= r:
        for k in range(nbeams):
            row[k] = 0.0
        return
    dmin = d - r
    half = math.asin(r / d)
    phi = math.atan2(oy, ox)
    start = phi - half
    width = 2.0 * half
    for rep in range(2):
        lo = start - rep * _TWO_PI
        hi = lo + width
        if hi < a0 - inc or lo > -a0 + inc:
            continue
        k0, k1 = _beam_range(lo, hi, a0, inc, nbeams)
        for k in range(k0, k1 + 1):
            if row[k] <= dmin:  # already occluded by something nearer than the whole disc
                continue
            t = _ray_disc(cosb[k], sinb[k], ox, oy, r)
            if t < row[k]:
                row[k] = t


@nb.njit(cache=True, inline="always")
def _cast_segment(row, px, py, qx, qy, cosb, sinb, a0, inc, rmax):
    """Cast all beams of one scan row (sensor frame) against segment p-q."""
    nbeams = row.shape[0]
    # distance from the origin to the segment
    ex = qx - px
    ey = qy - py
    l2 = ex * ex + ey * ey
    u = 0.0
    if l2 > 0.0:
        u = -(px * ex + py * ey) / l2
        if u < 0.0:
            u = 0.0
        elif u > 1.0:
            u = 1.0
    mx = px + u * ex
    my = py + u * ey
    dmin2 = mx * mx + my * my
    if dmin2 > rmax * rmax:
        return
    dmin = math.sqrt(dmin2)
    a1 = math.atan2(py, px)
    a2 = math.atan2(qy, qx)
    diff = _wrap(a2 - a1)
    if diff >= 0.0:
        start = a1
        width = diff
    else:
        start = a2
        width = -diff
    for rep in range(2):
        lo = start - rep * _TWO_PI
        hi = lo + width
        if hi < a0 - inc or lo > -a0 + inc:
            continue
        k0, k1 = _beam_range(lo, hi, a0, inc, nbeams)
        for k in range(k0, k1 + 1):
            if row[k] <= dmin:  # already occluded by something nearer than the whole segment
                continue
            t = _ray_segment(cosb[k], sinb[k], px, py, qx, qy)
            if t < row[k]:
                row[k] = t


@nb.njit(cache=True, parallel=True)
def raycast(offset, theta, mask, pos, shape, radius, polyw, nverts, group, grp_start,
            seg, seg_start, circ, circ_start, a0, inc, rmax, out):
    """Fill ``out[i]`` (num_beams,) with the scan of robot i for every i with ``mask[i]``.

    The laser of robot i sits ``offset`` [m] ahead of ``pos[i]`` along heading ``theta[i]``;
    beam k points at ``theta[i] + a0 + k * inc``.
    """
    n = pos.shape[0]
    nbeams = out.shape[1]
    cosb = np.empty(nbeams)
    sinb = np.empty(nbeams)
    for k in range(nbeams):
        cosb[k] = math.cos(a0 + k * inc)
        sinb[k] = math.sin(a0 + k * inc)
    for i in nb.prange(n):
        if not mask[i]:
            continue
        row = out[i]
        for k in range(nbeams):
            row[k] = rmax
        g = group[i]
        c = math.cos(theta[i])
        s = math.sin(theta[i])
        ox = pos[i, 0] + offset * c
        oy = pos[i, 1] + offset * s
        # other robots of the group
        for j in range(grp_start[g], grp_start[g + 1]):
            if j == i:
                continue
            dx = pos[j, 0] - ox
            dy = pos[j, 1] - oy
            lx = c * dx + s * dy
            ly = -s * dx + c * dy
            if shape[j] == 0:
                _cast_disc(row, lx, ly, radius[j], cosb, sinb, a0, inc, rmax)
            else:
                if math.sqrt(lx * lx + ly * ly) - radius[j] > rmax:
                    continue
                m = nverts[j]
                for v in range(m):
                    w = v + 1 if v + 1 < m else 0
                    ax = polyw[j, v, 0] - ox
                    ay = polyw[j, v, 1] - oy
                    bx = polyw[j, w, 0] - ox
                    by = polyw[j, w, 1] - oy
                    _cast_segment(row, c * ax + s * ay, -s * ax + c * ay,
                                  c * bx + s * by, -s * bx + c * by, cosb, sinb, a0, inc, rmax)
        for k in range(seg_start[g], seg_start[g + 1]):
            ax = seg[k, 0] - ox
            ay = seg[k, 1] - oy
            bx = seg[k, 2] - ox
            by = seg[k, 3] - oy
            _cast_segment(row, c * ax + s * ay, -s * ax + c * ay,
                          c * bx + s * by, -s * bx + c * by, cosb, sinb, a0, inc, rmax)
        for k in range(circ_start[g], circ_start[g + 1]):
            dx = circ[k, 0] - ox
            dy = circ[k, 1] - oy
            _cast_disc(row, c * dx + s * dy, -s * dx + c * dy, circ[k, 2], cosb, sinb, a0, inc, rmax)


# ----------------------------------------------------------------------------- contact tests


@nb.njit(cache=True, inline="always")
def _point_seg_dist2(px, py, ax, ay, bx, by):
    ex = bx - ax
    ey = by - ay
    l2 = ex * ex + ey * ey
    u = 0.0
    if l2 > 0.0:
        u = ((px - ax) * ex + (py - ay) * ey) / l2
        if u < 0.0:
            u = 0.0
        elif u > 1.0:
            u = 1.0
    dx = ax + u * ex - px
    dy = ay + u * ey - py
    return dx * dx + dy * dy


@nb.njit(cache=True, inline="always")
def _orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@nb.njit(cache=True, inline="always")
def _segments_touch(ax, ay, bx, by, cx, cy, dx, dy):
    """True if closed segments a-b and c-d share at least one point."""
    o1 = _orient(ax, ay, bx, by, cx, cy)
    o2 = _orient(ax, ay, bx, by, dx, dy)
    o3 = _orient(cx, cy, dx, dy, ax, ay)
    o4 = _orient(cx, cy, dx, dy, bx, by)
    if ((o1 > 0 and o2 < 0) or (o1 < 0 and o2 > 0)) and ((o3 > 0 and o4 < 0) or (o3 < 0 and o4 > 0)):
        return True
    if o1 == 0.0 and _point_seg_dist2(cx, cy, ax, ay, bx, by) == 0.0:
        return True
    if o2 == 0.0 and _point_seg_dist2(dx, dy, ax, ay, bx, by) == 0.0:
        return True
    if o3 == 0.0 and _point_seg_dist2(ax, ay, cx, cy, dx, dy) == 0.0:
        return True
    if o4 == 0.0 and _point_seg_dist2(bx, by, cx, cy, dx, dy) == 0.0:
        return True
    return False


@nb.njit(cache=True, inline="always")
def _inside_convex(px, py, poly, m):
    """True if point p is inside or on the convex counter-clockwise polygon poly[:m]."""
    for v in range(m):
        w = v + 1 if v + 1 < m else 0
        if _orient(poly[v, 0], poly[v, 1], poly[w, 0], poly[w, 1], px, py) < 0.0:
            return False
    return True


@nb.njit(cache=True, inline="always")
def _poly_disc_touch(poly, m, cx, cy, r):
    if _inside_convex(cx, cy, poly, m):
        return True
    r2 = r * r
    for v in range(m):
        w = v + 1 if v + 1 < m else 0
        if _point_seg_dist2(cx, cy, poly[v, 0], poly[v, 1], poly[w, 0], poly[w, 1]) <= r2:
            return True
    return False


@nb.njit(cache=True, inline="always")
def _poly_seg_touch(poly, m, ax, ay, bx, by):
    if _inside_convex(ax, ay, poly, m):
        return True
    for v in range(m):
        w = v + 1 if v + 1 < m else 0
        if _segments_touch(poly[v, 0], poly[v, 1], poly[w, 0], poly[w, 1], ax, ay, bx, by):
            return True
    return False


@nb.njit(cache=True, inline="always")
def _poly_poly_touch(pa, ma, pb, mb):
    if _inside_convex(pa[0, 0], pa[0, 1], pb, mb) or _inside_convex(pb[0, 0], pb[0, 1], pa, ma):
        return True
    for v in range(ma):
        w = v + 1 if v + 1 < ma else 0
        for u in range(mb):
            z = u + 1 if u + 1 < mb else 0
            if _segments_touch(pa[v, 0], pa[v, 1], pa[w, 0], pa[w, 1], pb[u, 0], pb[u, 1], pb[z, 0], pb[z, 1]):
                return True
    return False


@nb.njit(cache=True, inline="always")
def _robots_touch(i, j, pos, shape, radius, polyw, nverts):
    dx = pos[i, 0] - pos[j, 0]
    dy = pos[i, 1] - pos[j, 1]
    rr = radius[i] + radius[j]
    if dx * dx + dy * dy > rr * rr:
        return False
    if shape[i] == 0 and shape[j] == 0:
        return True
    if shape[i] == 0:
        return _poly_disc_touch(polyw[j], nverts[j], pos[i, 0], pos[i, 1], radius[i])
    if shape[j] == 0:
        return _poly_disc_touch(polyw[i], nverts[i], pos[j, 0], pos[j, 1], radius[j])
    return _poly_poly_touch(polyw[i], nverts[i], polyw[j], nverts[j])


@nb.njit(cache=True, parallel=True)
def contacts(mask, pos, shape, radius, polyw, nverts, group, grp_start, seg, seg_start, circ,
             circ_start, hit_robot, hit_obstacle):
    """For every robot i with ``mask[i]``: does its footprint touch another robot / an obstacle?"""
    n = pos.shape[0]
    for i in nb.prange(n):
        hit_robot[i] = False
        hit_obstacle[i] = False
        if not mask[i]:
            continue
        g = group[i]
        for j in range(grp_start[g], grp_start[g + 1]):
            if j != i and _robots_touch(i, j, pos, shape, radius, polyw, nverts):
                hit_robot[i] = True
                break
        px = pos[i, 0]
        py = pos[i, 1]
        r = radius[i]
        for k in range(seg_start[g], seg_start[g + 1]):
            if _point_seg_dist2(px, py, seg[k, 0], seg[k, 1], seg[k, 2], seg[k, 3]) > r * r:
                continue
            if shape[i] == 0 or _poly_seg_touch(polyw[i], nverts[i], seg[k, 0], seg[k, 1], seg[k, 2], seg[k, 3]):
                hit_obstacle[i] = True
                break
        if hit_obstacle[i]:
            continue
        for k in range(circ_start[g], circ_start[g + 1]):
            dx = px - circ[k, 0]
            dy = py - circ[k, 1]
            rr = r + circ[k, 2]
            if dx * dx + dy * dy > rr * rr:
                continue
            if shape[i] == 0 or _poly_disc_touch(polyw[i], nverts[i], circ[k, 0], circ[k, 1], circ[k, 2]):
                hit_obstacle[i] = True
                break


# ----------------------------------------------------------------------------- kinematics


@nb.njit(cache=True)
def unicycle_step_kernel(x, y, th, v, w, dt):
    """In-place exact unicycle integration over dt (arcs for w != 0)."""
    for i in range(x.shape[0]):
        if abs(w[i]) < 1e-9:
            x[i] += v[i] * dt * math.cos(th[i])
            y[i] += v[i] * dt * math.sin(th[i])
        else:
            t1 = th[i] + w[i] * dt
            x[i] += v[i] / w[i] * (math.sin(t1) - math.sin(th[i]))
            y[i] += -v[i] / w[i] * (math.cos(t1) - math.cos(th[i]))
            th[i] = _wrap(t1)


@nb.njit(cache=True)
def transform_polygons(pos, th, shape, poly_local, nverts, polyw):
    """World-frame vertices of every polygon footprint."""
    for i in range(pos.shape[0]):
        if shape[i] == 0:
            continue
        c = math.cos(th[i])
        s = math.sin(th[i])
        for v in range(nverts[i]):
            lx = poly_local[i, v, 0]
            ly = poly_local[i, v, 1]
            polyw[i, v, 0] = pos[i, 0] + c * lx - s * ly
            polyw[i, v, 1] = pos[i, 1] + s * lx + c * ly


# ----------------------------------------------------------------------------- step phases


@nb.njit(cache=True)
def dynamics_phase(actions, acting, controlled, noncoop_speed, v_max, w_max, dt, pos, theta,
                   vel_cmd, path_length, steps, cmd):
    """Phases 1-2: clip actions into commands (``cmd``) and integrate the unicycle model."""
    n = pos.shape[0]
    for i in range(n):
        if not acting[i]:
            cmd[i, 0] = 0.0
            cmd[i, 1] = 0.0
        elif not controlled[i]:
            cmd[i, 0] = noncoop_speed[i]
            cmd[i, 1] = 0.0
        else:
            v = actions[i, 0]
            w = actions[i, 1]
            cmd[i, 0] = 0.0 if v < 0.0 else (v_max if v > v_max else v)
            cmd[i, 1] = -w_max if w < -w_max else (w_max if w > w_max else w)
        v = cmd[i, 0]
        w = cmd[i, 1]
        x0 = pos[i, 0]
        y0 = pos[i, 1]
        if abs(w) < 1e-9:
            pos[i, 0] = x0 + v * dt * math.cos(theta[i])
            pos[i, 1] = y0 + v * dt * math.sin(theta[i])
        else:
            t1 = theta[i] + w * dt
            pos[i, 0] = x0 + v / w * (math.sin(t1) - math.sin(theta[i]))
            pos[i, 1] = y0 - v / w * (math.cos(t1) - math.cos(theta[i]))
            theta[i] = _wrap(t1)
        vel_cmd[i, 0] = v
        vel_cmd[i, 1] = w
        dx = pos[i, 0] - x0
        dy = pos[i, 1] - y0
        path_length[i] += math.sqrt(dx * dx + dy * dy)
        if acting[i]:
            steps[i] += 1


@nb.njit(cache=True)
def reward_phase(acting, controlled, pos, goal, prev_dist, cmd, hit_robot_raw, hit_obst_raw,
                 time_up, arrival_radius, r_arrival, w_g, r_collision, w_w, w_threshold,
                 r_arr, r_prog, r_col, r_rot, reward, terminated, truncated, outcome, path_dist):
    """Phases 3-5: goals, the paper's reward terms, termination / truncation and outcome codes.

    ``path_dist`` (N,): the distance the progress term measures for each robot [m] (the
    geodesic one, ``SimConfig.progress``), NaN = the straight line (the paper); ``prev_dist``
    holds its value of the last step.

    Outcome codes: 0 none, 1 arrived, 2 robot collision, 3 obstacle collision, 4 timeout.
    """
    n = pos.shape[0]
    for i in range(n):
        r_arr[i] = 0.0
        r_prog[i] = 0.0
        r_col[i] = 0.0
        r_rot[i] = 0.0
        terminated[i] = False
        truncated[i] = False
        outcome[i] = 0
        if not acting[i]:
            reward[i] = 0.0
            continue
        dx = goal[i, 0] - pos[i, 0]
        dy = goal[i, 1] - pos[i, 1]
        dist = math.sqrt(dx * dx + dy * dy)
        arrived = dist < arrival_radius
        pd = dist if math.isnan(path_dist[i]) else path_dist[i]
        if controlled[i]:
            hit_r = hit_robot_raw[i]
            hit_o = hit_obst_raw[i] and not hit_r
            if arrived:
                r_arr[i] = r_arrival
            else:
                r_prog[i] = w_g * (prev_dist[i] - pd)
            if hit_r or hit_o:
                r_col[i] = r_collision
            aw = abs(cmd[i, 1])
            if aw > w_threshold:
                r_rot[i] = w_w * aw
            if hit_r:
                outcome[i] = 2
                terminated[i] = True
            elif hit_o:
                outcome[i] = 3
                terminated[i] = True
            elif arrived:
                outcome[i] = 1
                terminated[i] = True
        elif arrived:  # a non-cooperative robot stops at its goal; it ignores contacts
            outcome[i] = 1
            terminated[i] = True
        if not terminated[i] and time_up[i]:
            truncated[i] = True
            outcome[i] = 4
        reward[i] = r_arr[i] + r_prog[i] + r_col[i] + r_rot[i]
        prev_dist[i] = pd


@nb.njit(cache=True)
def proximity_phase(rows, scan, radius, offset, beam_cos, beam_sin, margin, weight, r_prox, reward):
    """Phase 6b: proximity penalty ``weight * max(0, margin - clearance)`` of each ``rows`` robot
    from its newest scan, added to ``reward``. Clearance = min over beams of the range minus the
    beam's path from the laser (``offset`` ahead of the centre) to the edge of the robot's own
    disc of ``radius`` (the bounding disc of a polygon robot)."""
    n, nbeams = scan.shape
    for i in range(n):
        r_prox[i] = 0.0
        if not rows[i]:
            continue
        r = radius[i]
        reach = r + abs(offset)  # the longest own path: from the laser through the centre
        clear = margin  # only a clearance below the margin matters
        for b in range(nbeams):
            if scan[i, b] - reach >= clear:  # this beam cannot lower it
                continue
            s = offset * beam_sin[b]
            own = math.sqrt(max(r * r - s * s, 0.0)) - offset * beam_cos[b]
            c = scan[i, b] - max(own, 0.0)
            if c < clear:
                clear = c
        if clear < margin:
            r_prox[i] = weight * (margin - clear)
            reward[i] += r_prox[i]


@nb.njit(cache=True)
def observe_phase(rows, fresh, new_scan, old_scans, scans, pos, theta, goal, vel_cmd, goal_obs, vel_obs):
    """Phase 6: push the new scan into each updated row's stack (``fresh`` rows restart it with
    the scan repeated), goal in polar coordinates, velocity. ``scans`` is a new output array."""
    n, frames, nbeams = old_scans.shape
    for i in range(n):
        if not rows[i]:
            for f in range(frames):
                for k in range(nbeams):
                    scans[i, f, k] = old_scans[i, f, k]
            continue
        if fresh[i]:
            for f in range(frames):
                for k in range(nbeams):
                    scans[i, f, k] = new_scan[i, k]
        else:
            for f in range(frames - 1):
                for k in range(nbeams):
                    scans[i, f, k] = old_scans[i, f + 1, k]
            for k in range(nbeams):
                scans[i, frames - 1, k] = new_scan[i, k]
        dx = goal[i, 0] - pos[i, 0]
        dy = goal[i, 1] - pos[i, 1]
        goal_obs[i, 0] = math.sqrt(dx * dx + dy * dy)
        goal_obs[i, 1] = _wrap(math.atan2(dy, dx) - theta[i])
    for i in range(n):
        vel_obs[i, 0] = vel_cmd[i, 0]
        vel_obs[i, 1] = vel_cmd[i, 1]
