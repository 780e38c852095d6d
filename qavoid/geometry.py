"""Vectorised ray casting and box collision tests against line segments and circles.

The World's sensors are rays and its car is an oriented rectangle. This module holds the
maths and the clear, all-pairs ray cast; :class:`qavoid.scene.Scene` indexes a static
scene for the World's fast repeated queries (its grid is in :mod:`qavoid.grid`, its
many-origin cast in :mod:`qavoid.aimed`, its box collisions in :mod:`qavoid.boxes`; the
argument checks all of them share in :mod:`qavoid.castchecks`). numpy only.

Ray against segment. A ray starts at ``p`` with unit direction ``d = (cos a, sin a)``;
a segment runs from ``A`` with edge ``e = B - A``. With ``w = A - p`` and the 2-D cross
product ``u x v = ux vy - uy vx``, solving ``p + t d = A + u e`` gives::

    denom = d x e,    t = (w x e) / denom,    u = (w x d) / denom

and the ray hits the segment at distance ``t`` when ``t >= 0`` and ``0 <= u <= 1``.
``denom == 0`` means parallel: a parallel segment off the ray's line is missed; a
*collinear* one (``w x e == 0`` too) is hit at the nearest of its points ahead of
``p`` (0 if ``p`` lies on it), and missed if it lies wholly behind.

Ray against circle (centre ``c``, radius ``r``). With ``f = c - p``, ``b = f . d``
and ``g = |f|^2 - r^2``, the ray meets the circle where ``t^2 - 2 b t + g = 0``, i.e.
``t = b -+ sqrt(b^2 - g)``. It hits when the discriminant is ``>= 0`` and the far
root ``b + sqrt(b^2 - g)`` is ``>= 0``; the reading is ``max(b - sqrt(b^2 - g), 0)``,
which is 0 for a ray that starts inside the circle or on its boundary (``g <= 0``).

Readings never exceed ``max_range``: a ray that meets nothing within range reads
``max_range``. Angles may be any real number (they only enter through cos and sin).
Non-finite angles read ``max_range``; non-finite origins or shapes are rejected.

Two implementations give the same answers (to rounding: ~1e-12 relative, tested to 1e-9):

* :func:`cast_rays_allpairs`, the clear version: every ray against every shape.
  :func:`cast_rays` uses it (building a :class:`~qavoid.scene.Scene` index only pays
  off when the same scene is queried many times).
* :class:`qavoid.scene.Scene`, a static scene indexed once on a uniform grid, for the
  World's hot path; see its docstring for the culling, the matmul trick for one car and
  the aimed rays for many. ``Scene.cast_fan`` takes each car's heading and one set of
  ray offsets (the car's sensors) instead of every ray's angle.
"""

import numpy as np

from qavoid.castchecks import check_max_range, rays_arrays, result_dtype, shapes_array

__all__ = ["cast_rays", "cast_rays_allpairs", "segment_distances", "circle_distances",
           "collinear_distance", "point_in_polygon"]


def point_in_polygon(x, y, outline):
    """Whether the point ``(x, y)`` lies inside the closed polygon ``outline`` (K, 2).

    The even-odd rule: a ray from the point towards +x crosses the polygon's edges (the
    last vertex joins the first) an odd number of times iff the point is inside. An edge
    counts when it straddles the ray's line, ``y`` in ``[y_a, y_b)`` either way, and the
    crossing ``x`` lies beyond the point; points on the boundary may go either way.
    """
    ax, ay = outline[:, 0], outline[:, 1]
    bx, by = np.roll(ax, -1), np.roll(ay, -1)
    straddles = (ay > y) != (by > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross_x = ax + (y - ay) * (bx - ax) / (by - ay)
    return bool(np.count_nonzero(straddles & (cross_x > x)) % 2)


# ----------------------------------------------------------------------------------
# the clear, all-pairs version
# ----------------------------------------------------------------------------------

def collinear_distance(px, py, dx, dy, ax, ay, bx, by):
    """Distance along rays to segments lying on the rays' own lines (inf if behind); broadcasts.

    Arguments as :func:`segment_distances` (origins, unit directions, segment ends).
    ``ta``, ``tb`` are the endpoints' positions along the ray (``(A - p) . d``); the
    nearest point ahead is ``min(ta, tb)``, or 0 if the ray starts between them.
    """
    ta = (ax - px) * dx + (ay - py) * dy
    tb = (bx - px) * dx + (by - py) * dy
    near, far = np.minimum(ta, tb), np.maximum(ta, tb)
    return np.where(far < 0, np.inf, np.maximum(near, 0.0))


def segment_distances(px, py, dx, dy, ax, ay, bx, by):
    """Distance along rays to segments, inf where missed: the ray-segment formula, once.

    Every argument broadcasts against the others: origins ``px, py``, ray directions
    ``dx, dy`` and segment ends ``A = (ax, ay)``, ``B = (bx, by)``. The all-pairs cast
    passes origins (N, 1, 1), rays (N, R, 1) and segments (S,) for an (N, R, S) result;
    the Scene passes one segment per row, (K, 1) against rays (K, R). Solves
    ``p + t d = A + u e`` as the module docstring says, the collinear case included.
    """
    ex, ey = bx - ax, by - ay
    wx, wy = ax - px, ay - py                      # w = A - p
    denom = dx * ey - dy * ex                      # d x e
    num_t = wx * ey - wy * ex                      # w x e
    num_u = wx * dy - wy * dx                      # w x d
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = num_t / denom                          # nan/inf where parallel: no hit below
        u = num_u / denom
    dist = np.where((t >= 0) & (u >= 0) & (u <= 1), t, np.inf)
    collinear = (denom == 0) & (num_t == 0) & (num_u == 0)
    if collinear.any():
        near = collinear_distance(px, py, dx, dy, ax, ay, bx, by)
        dist[collinear] = np.broadcast_to(near, dist.shape)[collinear]
    return dist


def circle_distances(px, py, dx, dy, circles):
    """Distance from each ray to each circle, inf where missed: (N, R, C).

    Origins ``px, py`` (N, 1, 1), unit directions ``dx, dy`` (N, R, 1), ``circles`` (C, 3)
    rows ``cx, cy, r`` (any shapes that broadcast so, as the Scene's (K, 1) rows do).
    """
    cx, cy, r = circles.T
    fx, fy = cx - px, cy - py                      # f = c - p, (N, 1, C)
    b = fx * dx + fy * dy                          # f . d
    g = fx * fx + fy * fy - r * r                  # |f|^2 - r^2  (<= 0: p inside)
    disc = b * b - g
    root = np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0) & (b + root >= 0)            # a root exists and the far one is ahead
    return np.where(hit, np.maximum(b - root, 0.0), np.inf)


def cast_rays_allpairs(origins, angles, segments, circles, max_range):
    """Cast every ray against every shape (the clear reference formula).

    Args:
        origins: (N, 2) ray start points, metres.
        angles: (N, R) ray directions in the world frame, radians (any real value).
        segments: (S, 4) rows ``x1, y1, x2, y2``; S may be 0.
        circles: (C, 3) rows ``cx, cy, r``; C may be 0.
        max_range: the sensor range, metres.

    Returns:
        (N, R) distance to the first shape along each ray, ``max_range`` if none within
        range; dtype = the inputs' result type, at least float32 (computed in float64).

    Cost is O(N R (S + C)) time and memory; see :class:`qavoid.scene.Scene` for large scenes.
    """
    o, a = rays_arrays(origins, angles)
    dtype = result_dtype(o.dtype, a.dtype, np.asarray(segments).dtype, np.asarray(circles).dtype)
    segs = shapes_array("segments", segments, 4)
    circs = shapes_array("circles", circles, 3)
    max_range = check_max_range(max_range)
    o = o.astype(np.float64)
    if not np.isfinite(o).all():
        raise ValueError("origins must be finite, got non-finite values")
    a = a.astype(np.float64)
    dist = np.full(a.shape, max_range)
    step = max(1, 4_000_000 // (a.shape[1] * (len(segs) + len(circs)) + 1))
    for start in range(0, len(o), step):        # chunks of rays bound the memory
        rows = slice(start, start + step)
        px, py = o[rows, 0, None, None], o[rows, 1, None, None]
        dx, dy = np.cos(a[rows])[..., None], np.sin(a[rows])[..., None]
        if len(segs):
            dist[rows] = np.minimum(dist[rows], segment_distances(px, py, dx, dy, *segs.T).min(axis=-1))
        if len(circs):
            dist[rows] = np.minimum(dist[rows], circle_distances(px, py, dx, dy, circs).min(axis=-1))
    return dist.astype(dtype, copy=False)


def cast_rays(origins, angles, segments, circles, max_range):
    """Distance along each ray to the first segment or circle it meets.

    Same arguments and result as :func:`cast_rays_allpairs`, which it calls: for a
    one-off query, indexing the scene costs more than it saves. To query one scene
    many times (the World does, every step), build a :class:`qavoid.scene.Scene` once
    and call its ``cast``.

    Example:
        >>> cast_rays([[0, 0]], [[0.0]], [[5, -1, 5, 1]], np.zeros((0, 3)), 30.0)
        array([[5.]])
    """
    return cast_rays_allpairs(origins, angles, segments, circles, max_range)
