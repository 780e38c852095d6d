"""The L298N motor driver and its DC motors, on a simulated Board.

* :class:`SimMotor` is one bridge of an L298N with its DC motor: EN (or tied high) and IN1/IN2
  give forward, reverse, brake or coast (the datasheet's truth table) at every instant, and the
  shaft speed filters that through the motor's time constant, so PWM on any pin settles at the
  duty.
* :class:`SimL298N` holds the module's two bridges.
"""
import math


class SimMotor:
    """One L298N bridge with its DC motor; speed in -1..1 of full speed, whichever pins carry PWM.

    ``en``, ``in1``, ``in2`` are BCM pins; ``en=None`` means the enable is tied high (the jumper
    on an L298N module, or a two-pin motor board with no enable pin at all). At every instant the
    bridge applies, by the datasheet's truth table: forward (EN high, IN1 high, IN2 low) = +1,
    reverse = -1, brake (EN high, IN1 == IN2, the winding shorted) = 0, coast (EN low) = 0.

    The shaft speed ``w`` follows that drive ``u(t)`` through the motor's mechanical time constant:
    ``dw/dt = (u - w) / tau``, with ``tau = tau_s`` while driving or braking and ``coast_tau_s``
    while coasting, solved exactly between the pins' level changes (a software-PWM wave on any of
    the three pins is followed edge by edge; with one PWM pin the whole periods are jumped in
    closed form). So PWM at ``D`` % on IN1 with EN tied high, or on EN with IN1/IN2 fixed, settles
    at ``D / 100`` of full speed, with a ripple of about ``D (1 - D) / (f tau)`` peak to peak.

    ``tau_s = 0.05`` s: small DC gear motors have mechanical time constants of 10-50 ms (the
    project's Pi reference notes, ``shared/reference/pi-facts.md``, "Small DC gear motors behind an
    L298N"); we take the slow end, since the motor turns a wheel. ``brake_tau_s`` defaults to the
    same value: a shorted winding is the same electrical damping as a driven one, which is what
    the mechanical time constant measures. ``coast_tau_s`` (EN low: no electrical damping, only
    friction) defaults to it too, since a geared hobby motor's gearbox friction stops it about as
    fast; give it a larger value to model a free-running motor. ``deadband`` (0..1, default 0) maps
    the shaft speed to the reported speed as ``sign(w) * max(|w| - deadband, 0) / (1 - deadband)``,
    standing in for static friction.
    """

    def __init__(self, board, en, in1, in2, *, deadband=0.0, tau_s=0.05, brake_tau_s=None,
                 coast_tau_s=None):
        for name, v in (("tau_s", tau_s), ("brake_tau_s", brake_tau_s), ("coast_tau_s", coast_tau_s)):
            if v is not None and not v > 0:
                raise ValueError(f"{name} must be > 0 seconds, got {v!r}")
        if not 0.0 <= deadband < 1.0:
            raise ValueError(f"deadband must be in [0, 1), got {deadband!r}")
        self.board, self.en, self.in1, self.in2 = board, en, in1, in2
        self.deadband, self.tau_s = float(deadband), float(tau_s)
        self.brake_tau_s = self.tau_s if brake_tau_s is None else float(brake_tau_s)
        self.coast_tau_s = self.tau_s if coast_tau_s is None else float(coast_tau_s)
        self._w, self._t = 0.0, board.clock.peek()
        self.trace = []                       # (t_s, mode, settled speed) at every command change
        board.before_change.append(self._catch_up)
        board.after_change.append(self._record)
        board.attach(self)

    def _pins(self):
        return (self.in1, self.in2) if self.en is None else (self.en, self.in1, self.in2)

    def _drive(self, t):
        """``(u, tau)`` the bridge applies at time ``t`` (levels as the pins show them then)."""
        lv = self.board.level
        if self.en is not None and not lv(self.en, t):
            return 0.0, self.coast_tau_s
        a, b = lv(self.in1, t), lv(self.in2, t)
        if a == b:
            return 0.0, self.brake_tau_s
        return (1.0 if a else -1.0), self.tau_s

    def _segment(self, t, t_end):
        """The end of the constant-drive stretch starting at ``t`` (capped at ``t_end``) and its drive."""
        t_next = min([self.board.next_change(p, t) for p in self._pins()] + [t_end])
        # the level at the middle of the stretch: at its ends a PWM wave sits on a rounding edge
        return t_next, self._drive((t + t_next) / 2 if t_next < math.inf else t + 1.0)

    def _wave(self):
        """``(t_start, period)`` if exactly one of the pins carries a PWM wave with 0 < duty < 100, else None."""
        waves = [self.board.wave(p) for p in self._pins()]
        waves = [w for w in waves if w is not None and 0.0 < w[2] < 100.0]
        return (waves[0][0], 1.0 / waves[0][1]) if len(waves) == 1 else None

    def _evolve(self, w, t, t_end):
        """Shaft speed at ``t_end`` starting from ``w`` at ``t``: exact, stretch by stretch."""
        wave = self._wave()
        if wave is not None:
            t_start, period = wave
            boundary = t_start + math.ceil((t - t_start) / period) * period
            n = math.floor((t_end - boundary) / period) if t_end > boundary else 0
            if n >= 2:                         # jump whole periods: w -> A w + B per period
                w = self._evolve_steps(w, t, boundary)
                a, b = self._period_map(boundary, period)
                w_fix = b / (1.0 - a)
                w = w_fix + a ** n * (w - w_fix)
                t = boundary + n * period
        return self._evolve_steps(w, t, t_end)

    def _evolve_steps(self, w, t, t_end):
        while t < t_end:
            t_next, (u, tau) = self._segment(t, t_end)
            w = u + (w - u) * math.exp(-(t_next - t) / tau)
            t = t_next
        return w

    def _period_map(self, t0, period):
        """``(A, B)`` with ``w(t0 + period) = A w(t0) + B`` for the PWM period starting at ``t0``."""
        b = self._evolve_steps(0.0, t0, t0 + period)
        return self._evolve_steps(1.0, t0, t0 + period) - b, b

    def _out(self, w):
        if self.deadband == 0.0:
            return w
        return math.copysign(max(abs(w) - self.deadband, 0.0) / (1.0 - self.deadband), w)

    def speed(self, t=None):
        """Speed in -1..1 at board time ``t`` (default now), including the PWM ripple.

        Times before the last pin change or the last call give the speed then (no going back).
        """
        t = self.board.clock.peek() if t is None else t
        if t > self._t:       # between pin changes the levels are known, so the state can move on
            self._w, self._t = self._evolve(self._w, self._t, t), t
        return self._out(self._w)

    def settled_speed(self, t=None):
        """The mean speed (-1..1) the motor settles at under the pins' present command (PWM averaged).

        With a PWM wave: the mean over one period of the periodic steady state, exactly; else the
        constant drive's speed.
        """
        t = self.board.clock.peek() if t is None else t
        wave = self._wave()
        if wave is None:
            return self._out(self._drive(t)[0])
        t_start, period = wave
        t0 = t_start + math.ceil((t - t_start) / period) * period
        a, b = self._period_map(t0, period)
        w, s, total = b / (1.0 - a), t0, 0.0
        while s < t0 + period:                 # integral of u + (w - u) e^{-x / tau} per stretch
            s_next, (u, tau) = self._segment(s, t0 + period)
            dt = s_next - s
            total += u * dt + (w - u) * tau * (1.0 - math.exp(-dt / tau))
            w = u + (w - u) * math.exp(-dt / tau)
            s = s_next
        return self._out(total / period)

    def command(self, t=None):
        """``(mode, settled_speed)``: mode from the pins' mean levels (PWM duty), by the truth table.

        ``"coast"`` (EN at duty 0), ``"brake"`` (IN1 and IN2 at the same duty), else
        ``"forward"`` (IN1's duty above IN2's) or ``"reverse"``.
        """
        duty = self.board.duty
        if self.en is not None and duty(self.en, t) <= 0.0:
            mode = "coast"
        else:
            a, b = duty(self.in1, t), duty(self.in2, t)
            mode = "brake" if a == b else "forward" if a > b else "reverse"
        return mode, self.settled_speed(t)

    def mode(self):
        """The bridge's mode now: ``"forward"``, ``"reverse"``, ``"brake"`` or ``"coast"`` (see :meth:`command`)."""
        return self.command()[0]

    def describe(self):
        """One line for ``--report``: pins, mode, speed now and settled speed."""
        mode, settled = self.command()
        en = "high" if self.en is None else self.en
        return (f"motor en={en}: {mode} speed={self.speed():+.2f} settled={settled:+.2f} "
                f"(in1={self.in1} in2={self.in2})")

    def _catch_up(self, t):
        self.speed(t)

    def _record(self, t):
        mode, settled = self.command(t)
        if not self.trace or self.trace[-1][1:] != (mode, settled):
            self.trace.append((t, mode, settled))


class SimL298N:
    """An L298N module: bridge ``a`` (ena, in1, in2) and, if ``in3``/``in4`` are given, bridge ``b``.

    ``ena``/``enb`` = None (the default) or ``"high"`` mean the enable is tied high (jumper on,
    or a two-pin board). ``motor_options`` go to both :class:`SimMotor` objects.
    """

    def __init__(self, board, ena=None, in1=None, in2=None, enb=None, in3=None, in4=None,
                 **motor_options):
        if in1 is None or in2 is None:
            raise ValueError(f"in1 and in2 are required BCM pins, got in1={in1!r}, in2={in2!r}")
        if (in3 is None) != (in4 is None) or (enb is not None and in3 is None):
            raise ValueError(f"bridge b needs both in3 and in4 (and enb only with them), "
                             f"got enb={enb!r}, in3={in3!r}, in4={in4!r}")
        ena, enb = (None if e == "high" else e for e in (ena, enb))
        self.a = SimMotor(board, ena, in1, in2, **motor_options)
        self.b = None if in3 is None else SimMotor(board, enb, in3, in4, **motor_options)
