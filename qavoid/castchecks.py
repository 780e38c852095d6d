"""Argument checks of the ray casts and box queries, shared by :mod:`qavoid.geometry` and the Scene.

Each turns what a caller passed into arrays of the documented shapes, or raises a ValueError
naming the argument, the shape or value given and what is accepted. numpy only.
"""

import math

import numpy as np

__all__ = ["shapes_array", "check_max_range", "rays_arrays", "poses_arrays", "result_dtype"]


def shapes_array(name, value, width):
    """``value`` as a float64 (M, width) array of finite numbers (an empty input gives (0, width))."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.size == 0 and (arr.ndim == 1 or (arr.ndim == 2 and arr.shape[0] == 0)):
        return np.zeros((0, width))
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must have shape (M, {width}), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got non-finite values")
    return arr


def check_max_range(max_range):
    """``max_range`` as a positive finite float (metres)."""
    value = float(max_range)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"max_range must be a positive finite number, got {max_range!r}")
    return value


def rays_arrays(origins, angles):
    """``origins`` (N, 2) and ``angles`` (N, R) as arrays of those shapes (dtypes kept)."""
    o = np.asarray(origins)
    a = np.asarray(angles)
    if o.ndim != 2 or o.shape[1] != 2:
        raise ValueError(f"origins must have shape (N, 2), got shape {o.shape}")
    if a.ndim != 2 or a.shape[0] != o.shape[0]:
        raise ValueError(f"angles must have shape (N, R) = ({o.shape[0]}, R) to match "
                         f"origins, got shape {a.shape}")
    return o, a


def poses_arrays(name, points, headings):
    """``points`` (N, 2) (the argument called ``name``) and ``headings`` (N,) as arrays (dtypes kept)."""
    p = np.asarray(points)
    h = np.asarray(headings)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got shape {p.shape}")
    if h.shape != (p.shape[0],):
        raise ValueError(f"headings must have shape (N,) = ({p.shape[0]},) to match "
                         f"{name}, got shape {h.shape}")
    return p, h


def result_dtype(*dtypes):
    """The dtype of a query's result: the inputs' result type, at least float32."""
    return np.result_type(np.float32, *dtypes)
