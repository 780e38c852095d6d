"""L298N dual H-bridge driver: direction on IN1/IN2, speed as 50 Hz PWM on EN (jumpers removed).

Truth table (datasheet): EN HIGH with IN1 != IN2 drives (IN1 HIGH = forward), EN HIGH with
IN1 == IN2 brakes, EN LOW lets the motor coast. Every output is set up LOW before the PWM starts,
so the bridge comes up disabled. ``stop()`` is the safe state: EN duty 0 and IN1 = IN2 = LOW.
"""
import threading

PWM_HZ = 50.0          # the paper's PWM frequency


class HBridge:
    """One bridge of the L298N: ``en`` (PWM), ``in1``, ``in2`` are channels in the current mode."""

    def __init__(self, gpio, en, in1, in2, frequency_hz=PWM_HZ):
        self.gpio, self.en, self.in1, self.in2 = gpio, en, in1, in2
        for ch in (in1, in2, en):
            gpio.setup(ch, gpio.OUT, initial=gpio.LOW)
        self.pwm = gpio.PWM(en, frequency_hz)
        self.pwm.start(0)
        self.speed, self._duty = 0.0, 0.0
        self._closed = False
        # the watchdog may stop us from its thread, or (virtual clock) from inside our own write
        self._lock = threading.RLock()

    def drive(self, speed):
        """``speed`` in -1..1: the sign picks forward/reverse, the size the PWM duty."""
        speed = float(speed)
        if not -1.0 <= speed <= 1.0:
            raise ValueError(f"speed must be in [-1, 1], got {speed!r}")
        with self._lock:
            if self._closed:
                return
            g = self.gpio
            levels = [g.LOW, g.LOW] if speed == 0.0 else [g.HIGH, g.LOW] if speed > 0 else [g.LOW, g.HIGH]
            # order the two writes so that the old duty never drives in the new direction:
            # from a disabled bridge set the direction first, otherwise the duty first
            if self._duty == 0.0:
                g.output([self.in1, self.in2], levels)
                self._set_duty(abs(speed) * 100.0)
            else:
                self._set_duty(abs(speed) * 100.0)
                g.output([self.in1, self.in2], levels)
            self.speed = speed

    def _set_duty(self, duty):
        self.pwm.ChangeDutyCycle(duty)
        self._duty = duty

    def brake(self):
        """Short the motor (EN HIGH, IN1 = IN2 = HIGH): the fast stop."""
        with self._lock:
            if not self._closed:
                self.gpio.output([self.in1, self.in2], self.gpio.HIGH)
                self._set_duty(100.0)
                self.speed = 0.0

    def stop(self):
        """The safe state: EN duty 0, IN1 = IN2 = LOW (the motor coasts to a stop)."""
        self.drive(0.0)

    def close(self):
        """Stop the motor, then stop the PWM. Does not call GPIO.cleanup()."""
        self.stop()
        with self._lock:
            if not self._closed:
                self.pwm.stop()
                self._closed = True


class L298N:
    """An L298N with bridge A (``ena``, ``in1``, ``in2``) and optional bridge B (``enb``, ``in3``, ``in4``).

    On the car, A is the left motor and B the right one: ``drive(left, right)``. ``gpio`` is the
    RPi.GPIO module (real or simulated); its numbering mode must already be set.
    """

    def __init__(self, gpio, ena, in1, in2, enb=None, in3=None, in4=None, frequency_hz=PWM_HZ):
        self.gpio = gpio
        pins = [ch for ch in (in1, in2, ena, in3, in4, enb) if ch is not None]
        gpio.setup(pins, gpio.OUT, initial=gpio.LOW)     # the whole module disabled before any PWM
        self.a = HBridge(gpio, ena, in1, in2, frequency_hz)
        self.b = None if enb is None else HBridge(gpio, enb, in3, in4, frequency_hz)
        self.bridges = [b for b in (self.a, self.b) if b is not None]

    def drive(self, left, right=None):
        """Set bridge A to ``left`` and bridge B to ``right`` (defaults to ``left``), each in -1..1."""
        self.a.drive(left)
        if self.b is not None:
            self.b.drive(left if right is None else right)

    def brake(self):
        """Brake every bridge (EN HIGH, IN1 = IN2 = HIGH): the fast stop. Closed bridges are left alone."""
        for b in self.bridges:
            b.brake()

    def stop(self):
        """Put every bridge in the safe state: EN duty 0, IN1 = IN2 = LOW (the motors coast)."""
        for b in self.bridges:
            b.stop()

    def close(self):
        """Stop every motor, then its PWM; later drive/brake/stop calls do nothing. Safe to call twice.

        (``drive`` still raises ValueError for a speed outside [-1, 1].) Does not call GPIO.cleanup().
        """
        for b in self.bridges:
            b.close()
