"""The car's motion: exact arcs at constant speed and yaw rate, cut into crash-tested pieces.

numpy only; every function works on (N,) arrays (a batch of cars) or on numbers.
"""
import numpy as np

# A step is cut into equal pieces, each tested for a crash, so that the car cannot pass
# through a wall (a segment has no thickness) between two tests: a piece moves the car at
# most half its length (two bodies half a length apart overlap, so together they cover
# every point the body swept between them, up to the corners' turn) and turns it at most
# MAX_PIECE_TURN radians (then a corner's arc strays < 2 cm outside the two bodies). At the
# default speed and dt (1 m and 0.15 rad a step) a step is one piece.
MAX_PIECE_TURN = 0.25


def pieces_of(v, w, dt, car_length):
    """How many pieces a step of ``dt`` s at speed ``v`` (m/s), yaw rate ``w`` (rad/s) is cut into."""
    travel = np.maximum(np.abs(v) * dt / (car_length / 2), np.abs(w) * dt / MAX_PIECE_TURN)
    return np.maximum(np.ceil(travel), 1).astype(np.int64)


def arc_constants(v, w, dt):
    """Chord length, half turn and whole turn of one arc of speed ``v``, yaw rate ``w``, ``dt``.

    Motion is exact for constant speed and yaw rate over one step: an arc whose chord has
    length ``v dt sinc(w dt / 2)`` and points along ``heading + w dt / 2``.
    """
    return v * dt * np.sinc(w * dt / (2 * np.pi)), w * dt / 2, w * dt


def arc(x, y, heading, chord, half_turn, turn):
    """The pose after one arc (see :func:`arc_constants`), heading wrapped to [-pi, pi)."""
    mid = heading + half_turn
    heading = (heading + turn + np.pi) % (2 * np.pi) - np.pi
    return x + chord * np.cos(mid), y + chord * np.sin(mid), heading


def front(x, y, heading, car_length):
    """The middle of the front bumper, where the sensors sit."""
    half = car_length / 2
    return x + half * np.cos(heading), y + half * np.sin(heading)
