"""Run an unmodified RPi.GPIO script against the simulated board.

    python -m qavoid.pi.sim [--hcsr04 trig=23,echo=24,distance_cm=50 ...]
                            [--l298n ena=18,in1=23,in2=24[,enb=..,in3=..,in4=..] ...]
                            [--wire 17=27 ...] [--virtual-clock] [--report] SCRIPT.py [args ...]

Pins are BCM numbers. ``--hcsr04`` also takes ``fault=no_echo|stuck_high``, ``noise_cm=`` and
``seed=``. The script runs as ``__main__`` with ``sys.argv = [SCRIPT.py, args...]``; stdin and
stdout are the terminal's, Ctrl-C raises KeyboardInterrupt in it as usual, and its exit code is
this command's exit code. ``--report`` prints the devices' final state to stderr afterwards.
"""
import argparse
import os
import runpy
import sys

from . import Board, SimHCSR04, SimL298N, VirtualClock, install

_HCSR04_KEYS = {"trig": int, "echo": int, "distance_cm": float, "fault": str, "noise_cm": float,
                "seed": int}
_L298N_KEYS = {"ena": int, "in1": int, "in2": int, "enb": int, "in3": int, "in4": int}


def parse_spec(text, keys, what):
    """``"trig=23,echo=24"`` -> ``{"trig": 23, "echo": 24}``, checked against ``keys``."""
    out = {}
    for item in filter(None, text.split(",")):
        name, sep, value = item.partition("=")
        if not sep or name not in keys:
            raise argparse.ArgumentTypeError(
                f"{what}: bad item {item!r}; expected key=value with key in {sorted(keys)}")
        try:
            out[name] = keys[name](value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what}: {name}={value!r} is not a {keys[name].__name__}")
    return out


def build_parser():
    p = argparse.ArgumentParser(prog="python -m qavoid.pi.sim", description=__doc__.split("\n")[0])
    p.add_argument("--hcsr04", action="append", default=[], metavar="SPEC",
                   type=lambda s: parse_spec(s, _HCSR04_KEYS, "--hcsr04"),
                   help="trig=BCM,echo=BCM,distance_cm=CM[,fault=no_echo|stuck_high,noise_cm=,seed=]")
    p.add_argument("--l298n", action="append", default=[], metavar="SPEC",
                   type=lambda s: parse_spec(s, _L298N_KEYS, "--l298n"),
                   help="ena=BCM,in1=BCM,in2=BCM[,enb=BCM,in3=BCM,in4=BCM]")
    p.add_argument("--wire", action="append", default=[], metavar="A=B",
                   help="connect BCM pins A and B with a wire")
    p.add_argument("--virtual-clock", action="store_true",
                   help="run the script on a virtual clock (time.sleep returns at once)")
    p.add_argument("--report", action="store_true", help="print the devices' state to stderr at the end")
    p.add_argument("script")
    p.add_argument("args", nargs=argparse.REMAINDER)
    return p


def main(argv=None):
    opts = build_parser().parse_args(argv)
    board = Board(clock=VirtualClock() if opts.virtual_clock else None)
    sonars, bridges = [], []
    for spec in opts.hcsr04:
        missing = {"trig", "echo"} - set(spec)
        if missing:
            raise SystemExit(f"--hcsr04 needs {sorted(missing)}")
        sonars.append(SimHCSR04(board, spec["trig"], spec["echo"],
                                distance=spec.get("distance_cm", 100.0) / 100.0,
                                fault=spec.get("fault"), noise_m=spec.get("noise_cm", 0.0) / 100.0,
                                seed=spec.get("seed")))
    for spec in opts.l298n:
        if not {"ena", "in1", "in2"} <= set(spec):
            raise SystemExit("--l298n needs ena, in1 and in2")
        bridges.append(SimL298N(board, **spec))
    for w in opts.wire:
        a, _, b = w.partition("=")
        board.connect(int(a), int(b))
    install(board)
    sys.argv = [opts.script] + opts.args
    sys.path.insert(0, os.path.dirname(os.path.abspath(opts.script)))
    try:
        runpy.run_path(opts.script, run_name="__main__")
    finally:
        if opts.report:
            for s in sonars:
                print(f"hcsr04 trig={s.trig} echo={s.echo}: {len(s.pings)} pings", file=sys.stderr)
            for b in bridges:
                for m in (b.a, b.b):
                    if m is not None:
                        print(f"motor en={m.en}: {m.mode()} speed={m.speed():+.2f}", file=sys.stderr)


if __name__ == "__main__":
    main()
