"""A kit robot on a floor with a line drawn on it, and the IR line sensor that looks down at it.

* :class:`Floor` is a World-like object for :class:`~qavoid.pi.sim.devices.SimCar`: a two-wheeled
  robot (``max_speed_mps`` 0.3 m/s at full duty, wheels ``wheelbase_m`` 0.15 m apart, about the
  CamJam EduKit 3 robot) moving by ``step_control(speed_fraction, turn_fraction)`` every ``dt``
  seconds, with a track drawn in black tape (``line_width_m`` 19 mm) on a white floor.
* :class:`SimLineSensor` drives one input pin from the floor under the sensor, which sits
  ``sensor_ahead_m`` in front of the wheels' axle: 0 over the black line, 1 over the white floor
  (a TCRT5000-type module reads the reflected IR: black reflects little). The CamJam worksheets
  test ``GPIO.input(25) == 0`` for "black".

Tracks (metres, the car starts on the line heading along it, counter-clockwise):

* ``"oval"``: a stadium, two 1.0 m straights joined by half circles of radius 0.4 m (4.51 m).
* ``"circle"``: a circle of radius 0.5 m (3.14 m).
"""
import math

TRACKS = {"oval": (1.0, 0.4), "circle": (0.0, 0.5)}    # (straight length, radius), metres


class Floor:
    """A kit robot on a floor with the track ``track`` (a name in :data:`TRACKS`)."""

    def __init__(self, track="oval", *, max_speed_mps=0.3, wheelbase_m=0.15, sensor_ahead_m=0.1,
                 line_width_m=0.019, dt=0.005):
        if track not in TRACKS:
            raise ValueError(f"track must be one of {sorted(TRACKS)}, got {track!r}")
        self.track, (self.straight_m, self.radius_m) = track, TRACKS[track]
        self.max_speed_mps, self.wheelbase_m = float(max_speed_mps), float(wheelbase_m)
        self.sensor_ahead_m, self.line_width_m, self.dt = float(sensor_ahead_m), float(line_width_m), float(dt)
        self.length_m = 2 * self.straight_m + 2 * math.pi * self.radius_m
        self.reset()

    def reset(self, seed=None):
        """Put the car on the bottom straight, sensor over the line, heading +x; returns ``(None, {})``."""
        self.pose = (-self.sensor_ahead_m, -self.radius_m, 0.0)
        self.travelled_m, self.max_off_m = 0.0, 0.0
        self._s = self.along_m(*self.sensor_xy())
        return None, {}

    def step_control(self, speed_fraction, turn_fraction):
        """Drive ``dt`` seconds at ``speed_fraction * max_speed_mps`` turning at ``turn_fraction`` of full.

        Full turn = ``2 * max_speed_mps / wheelbase_m`` rad/s (one wheel forwards, one backwards,
        both at full speed). Returns ``(None, 0.0, False, False, info)`` with ``info["off_line_m"]``
        the sensor's distance from the line's centre (the floor has nothing to crash into).
        """
        x, y, h = self.pose
        v = float(speed_fraction) * self.max_speed_mps
        w = float(turn_fraction) * 2.0 * self.max_speed_mps / self.wheelbase_m
        mid = h + w * self.dt / 2
        self.pose = (x + v * self.dt * math.cos(mid), y + v * self.dt * math.sin(mid), h + w * self.dt)
        sx, sy = self.sensor_xy()
        s = self.along_m(sx, sy)
        ds = (s - self._s + self.length_m / 2) % self.length_m - self.length_m / 2
        self.travelled_m += ds
        self._s = s
        off = self.off_line_m(sx, sy)
        self.max_off_m = max(self.max_off_m, off)
        return None, 0.0, False, False, {"off_line_m": off}

    def front_distance_m(self):
        """Nothing stands on the floor: ``inf`` (for a sonar on this car)."""
        return math.inf

    def sensor_xy(self):
        """Where the line sensor looks at the floor, ``(x, y)`` metres."""
        x, y, h = self.pose
        return x + self.sensor_ahead_m * math.cos(h), y + self.sensor_ahead_m * math.sin(h)

    def off_line_m(self, x, y):
        """Distance (metres, >= 0) from ``(x, y)`` to the track's centre line."""
        half = self.straight_m / 2
        if abs(x) <= half:
            return abs(abs(y) - self.radius_m)
        return abs(math.hypot(abs(x) - half, y) - self.radius_m)

    def along_m(self, x, y):
        """Arc length (metres, 0..length) of the track point nearest ``(x, y)``, counter-clockwise
        from the bottom straight's left end ``(-straight/2, -radius)``."""
        half, r, straight = self.straight_m / 2, self.radius_m, self.straight_m
        if abs(x) <= half and straight > 0:
            return x + half if y < 0 else straight + math.pi * r + (half - x)
        if x > 0:       # right half circle, centre (half, 0): angle -pi/2 (bottom) .. pi/2 (top)
            return straight + (math.atan2(y, x - half) + math.pi / 2) * r
        a = math.atan2(y, x + half) % (2 * math.pi)      # left half circle: pi/2 (top) .. 3pi/2
        return (2 * straight + math.pi * r + (a - math.pi / 2) * r) % self.length_m

    def on_line(self):
        """True when the sensor is over the black tape."""
        return self.off_line_m(*self.sensor_xy()) <= self.line_width_m / 2


class SimLineSensor:
    """An IR line sensor on ``pin`` (BCM) of ``board`` reading the floor under ``car`` (a SimCar on a Floor).

    Its level is worked out when read: the car is first brought up to that time (``car.sync``),
    then 0 over the line, 1 off it. It does not announce changes by itself, so polling
    (``GPIO.input``) sees them and edge detection does not.
    """

    def __init__(self, board, pin, car):
        self.board, self.pin, self.car = board, pin, car
        self.reads = 0
        board.drive(pin, self)
        board.attach(self)

    def level(self, t):
        """0 over the line, 1 over the floor, at board time ``t`` (seconds)."""
        self.car.sync(t)
        self.reads += 1
        return 0 if self.car.world.on_line() else 1

    def next_change(self, t):
        """Unknown in advance: ``inf`` (see the class docstring)."""
        return math.inf
