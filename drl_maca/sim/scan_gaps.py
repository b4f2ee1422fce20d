"""Fill the short gaps a real scanner leaves in a surface (missing returns), pure numpy.

A real scanner misses returns on dark, glossy or grazing surfaces (``SimConfig.scan_dropout``
simulates it): such a beam reads "no return", exactly what a beam into free space reads. The
shipped policy reacts to those holes (README, "Session 13": 2 % of the returns missing slow it
down, 5 % more so), although a hole a beam or two wide in a wall is no opening. This filter
closes them:

* a *gap* is a run of at most ``max_gap`` consecutive beams without a return (reading
  ``range_max`` or more) with a return on both sides;
* it is filled only when those two returns lie on one surface: the distance between their
  points is at most ``max(join_gap, join_factor * r * (g + 1) * |increment|)`` for a gap of
  ``g`` beams, ``r`` the larger of the two ranges (the rule with which the re-projection of
  :mod:`drl_maca.sim.scan_reproject` joins neighbouring returns into surfaces, over the gap);
* each filled beam reads where its ray crosses the segment between the two points.

So a gap is filled only where an object would have to be narrower than ~10 cm (or than the
beams it spans) to pass through it: nothing the robot could drive into, and nothing that had a
return is changed. Gaps at the ends of the scan, longer runs (real free space) and depth jumps
are left as they are. ``max_gap = 0`` turns the filter off. The loop-by-loop reference is
:func:`drl_maca.sim.reference.fill_scan_gaps_reference`.
"""
from __future__ import annotations

import numpy as np

#: Default smallest gap [m] below which neighbouring returns are joined into a surface.
JOIN_GAP = 0.1
#: Default multiple of the beam spacing at the larger range that is still joined.
JOIN_FACTOR = 3.0


def fill_scan_gaps(ranges: np.ndarray, angle_min: float, angle_increment: float, range_max: float,
                   max_gap: int, join_gap: float = JOIN_GAP,
                   join_factor: float = JOIN_FACTOR) -> np.ndarray:
    """Scans ``(..., K)`` [m] with their gaps of at most ``max_gap`` beams filled (module doc).

    Beam ``k`` points at ``angle_min + k * angle_increment``; a beam reads no return when its
    range is ``>= range_max``. Returns a new float32 array; ``ranges`` is not changed."""
    if isinstance(max_gap, bool) or not isinstance(max_gap, (int, np.integer)) or max_gap < 0:
        raise ValueError(f"max_gap must be an integer >= 0 beams (0 = off), got {max_gap!r}")
    if not (np.isfinite(range_max) and range_max > 0):
        raise ValueError(f"range_max must be a positive range [m], got {range_max!r}")
    r = np.array(ranges, dtype=np.float32)
    if max_gap == 0 or r.shape[-1] < 3:
        return r
    k = r.shape[-1]
    flat = r.reshape(-1, k)
    m = flat.shape[0]
    free = flat >= np.float32(range_max) * np.float32(1.0 - 1e-6)
    # every run of free beams, row by row: padded with a return on both sides, a run starts
    # where the padded row steps from return to free and ends where it steps back
    padded = np.zeros((m, k + 2), dtype=np.int8)
    padded[:, 1:-1] = free
    edge = padded[:, 1:] - padded[:, :-1]
    rows, first = np.nonzero(edge == 1)    # first free beam of each run
    last = np.nonzero(edge == -1)[1] - 1   # its last free beam (same row-major order)
    size = last - first + 1
    keep = (first > 0) & (last < k - 1) & (size <= max_gap)  # inside the scan, short enough
    rows, first, last, size = rows[keep], first[keep], last[keep], size[keep]
    if not len(rows):
        return r
    left, right = first - 1, last + 1
    a_l = angle_min + angle_increment * left
    a_r = angle_min + angle_increment * right
    rl = flat[rows, left].astype(np.float64)
    rr = flat[rows, right].astype(np.float64)
    plx, ply = rl * np.cos(a_l), rl * np.sin(a_l)
    dx, dy = rr * np.cos(a_r) - plx, rr * np.sin(a_r) - ply
    limit = np.maximum(join_gap, join_factor * np.maximum(rl, rr) * (size + 1) * abs(angle_increment))
    join = np.hypot(dx, dy) <= limit
    if not join.any():
        return r
    rows, first, size = rows[join], first[join], size[join]
    plx, ply, dx, dy = plx[join], ply[join], dx[join], dy[join]
    lo = np.minimum(rl[join], rr[join])
    # every beam of the joined runs: run index and beam index
    run = np.repeat(np.arange(len(rows)), size)
    beam = first[run] + np.arange(len(run)) - np.repeat(np.cumsum(size) - size, size)
    a = angle_min + angle_increment * beam
    # the ray t * (cos a, sin a) meets the segment pl + u * d at t = cross(pl, d) / cross(dir, d)
    den = np.cos(a) * dy[run] - np.sin(a) * dx[run]
    num = plx[run] * dy[run] - ply[run] * dx[run]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den
    t = np.where(np.isfinite(t) & (t > 0), t, lo[run])
    flat[rows[run], beam] = np.minimum(t, range_max * (1.0 - 1e-6)).astype(np.float32)
    return flat.reshape(r.shape)
