"""The kernel files a Pi program reads, simulated for the script alone: board identity and sysfs GPIO.

A real Pi tells programs what it is through files: ``/proc/cpuinfo`` (its ``Revision`` line),
``/proc/device-tree/model`` and ``/proc/device-tree/system/linux,revision`` (four bytes, big
endian), which is how gpiozero and RPi.GPIO find the board. Older tutorials, and RPi.GPIO's own
edge detection, also use the kernel's sysfs GPIO interface:

* write ``N`` to ``/sys/class/gpio/export`` and ``gpioN/`` appears (``unexport`` removes it);
* ``gpioN/direction`` reads ``in`` or ``out``; write ``in``, ``out`` (output LOW), ``high`` or
  ``low``;
* ``gpioN/value`` reads ``0`` or ``1`` (the line's level now); writing needs an output;
* ``gpioN/edge`` (``none``, ``rising``, ``falling``, ``both``) and ``gpioN/active_low``.

``N`` is the kernel's line number: the BCM number plus the GPIO chip's base, which is 0 on
kernels before 6.6 and 512 from 6.6 on (571 on a Pi 5), so on current Pi OS writing ``17`` to
``export`` fails with ``EINVAL``, as it does on the real board.

:class:`KernelFiles` serves these files for the paths under :data:`PREFIXES`;
:func:`qavoid.pi.sim.ospatch.patch` points ``open`` and the ``os`` functions at it.

Not simulated: ``poll()``/``select()`` on a ``value`` file for edges (there is no file
descriptor; use RPi.GPIO's edge detection), ``os.open`` on these paths (PermissionError), and
``/dev/gpiomem``, ``/dev/mem`` and ``/dev/gpiochipN``, which do not exist for the script (the
simulated RPi.GPIO and lgpio need no device files).
"""
import errno
import io
import os
import stat as _stat
import struct
import time

from . import board as _board

# identity of each simulated model: revision code, device-tree model, RPi.GPIO's RPI_INFO fields
MODELS = {
    3: {"revision": "a02082", "model": "Raspberry Pi 3 Model B Rev 1.2", "type": "Pi 3 Model B",
        "processor": "BCM2837", "ram": "1G", "compatible": "raspberrypi,3-model-b\0brcm,bcm2837\0"},
    4: {"revision": "c03114", "model": "Raspberry Pi 4 Model B Rev 1.4", "type": "Pi 4 Model B",
        "processor": "BCM2711", "ram": "4G", "compatible": "raspberrypi,4-model-b\0brcm,bcm2711\0"},
    5: {"revision": "c04170", "model": "Raspberry Pi 5 Model B Rev 1.0", "type": "Pi 5 Model B",
        "processor": "BCM2712", "ram": "4G", "compatible": "raspberrypi,5-model-b\0brcm,bcm2712\0"},
}
# Pi OS releases: their kernel, and the sysfs base of the header's GPIO chip (per model)
SYSTEMS = {"bullseye": {"kernel": "6.1.21-v8+", "base": {3: 0, 4: 0, 5: None}},
           "bookworm": {"kernel": "6.6.51+rpt-rpi-v8", "base": {3: 512, 4: 512, 5: 571}}}
PREFIXES = ("/proc/cpuinfo", "/proc/device-tree", "/sys/firmware/devicetree", "/sys/class/gpio",
            "/dev/gpiomem", "/dev/mem", "/dev/gpiochip")
EDGES = ("none", "rising", "falling", "both")


def _oserror(code, path):
    return OSError(code, os.strerror(code), path)


class KernelFiles:
    """The simulated files of ``board`` (a :class:`~qavoid.pi.sim.board.Board`)."""

    def __init__(self, board):
        self.board = board

    # -- the tree ------------------------------------------------------------------------------
    def _identity(self):
        m = MODELS[self.board.pi]
        rev = self.board.revision
        cpuinfo = "".join(
            f"processor\t: {i}\nBogoMIPS\t: 108.00\nFeatures\t: fp asimd evtstrm crc32 cpuid\n"
            f"CPU implementer\t: 0x41\nCPU part\t: 0xd0{'3' if self.board.pi == 3 else '8'}\n\n"
            for i in range(4))
        cpuinfo += (f"Hardware\t: BCM2835\nRevision\t: {rev}\nSerial\t\t: 00000000c0ffee42\n"
                    f"Model\t\t: {m['model']}\n")
        dt = {"model": (m["model"] + "\0").encode(), "compatible": m["compatible"].encode(),
              "serial-number": b"00000000c0ffee42\0",
              "system/linux,revision": struct.pack(">L", int(rev, 16)),
              "system/linux,serial": bytes(8)}
        return cpuinfo, dt

    def _entry(self, p):
        """``("file", reader, writer)`` / ``("dir", names)`` for path ``p``, or None if absent."""
        cpuinfo, dt = self._identity()
        if p == "/proc/cpuinfo":
            return ("file", lambda: cpuinfo.encode(), None)
        for root in ("/proc/device-tree", "/sys/firmware/devicetree/base"):
            if p == root or p.startswith(root + "/"):
                rel = p[len(root) + 1:]
                if rel in dt:
                    return ("file", lambda: dt[rel], None)
                names = sorted({k[len(rel) + 1:].split("/")[0] if rel else k.split("/")[0]
                                for k in dt if not rel or k.startswith(rel + "/")})
                return ("dir", names) if names else None
        if p in ("/sys/firmware", "/sys/firmware/devicetree"):
            return ("dir", ["devicetree"] if p == "/sys/firmware" else ["base"])
        if p == "/proc":
            return None
        if p.startswith("/dev/"):
            return None         # no /dev/mem, /dev/gpiomem or gpiochip: RPi.GPIO's mmap is simulated
        return self._sysfs(p)

    def _sysfs(self, p):
        b = self.board
        base = b.gpio_base
        chip = f"gpiochip{base}" if base is not None else None
        if p == "/sys/class/gpio":
            names = ["export", "unexport"] + ([chip] if chip else [])
            return ("dir", names + [f"gpio{base + n}" for n in sorted(b.exported)])
        if p == "/sys/class/gpio/export":
            return ("file", None, self._export)
        if p == "/sys/class/gpio/unexport":
            return ("file", None, self._unexport)
        rel = p[len("/sys/class/gpio/"):].split("/")
        if chip and rel[0] == chip:
            files = {"base": str(base), "ngpio": str(_board.N_GPIO),
                     "label": "pinctrl-rp1" if b.pi == 5 else "pinctrl-bcm2711" if b.pi == 4
                     else "pinctrl-bcm2835"}
            if len(rel) == 1:
                return ("dir", sorted(files))
            if len(rel) == 2 and rel[1] in files:
                return ("file", lambda: (files[rel[1]] + "\n").encode(), None)
            return None
        if not rel[0].startswith("gpio") or not rel[0][4:].isdigit() or base is None:
            return None
        bcm = int(rel[0][4:]) - base
        if bcm not in b.exported:
            return None
        attrs = {"direction": (lambda: self._direction(bcm), lambda data: self._set_direction(bcm, data)),
                 "value": (lambda: self._value(bcm), lambda data: self._set_value(bcm, data)),
                 "edge": (lambda: (b.exported[bcm]["edge"] + "\n").encode(),
                          lambda data: self._set_edge(bcm, data)),
                 "active_low": (lambda: f"{b.exported[bcm]['active_low']}\n".encode(),
                                lambda data: self._set_active_low(bcm, data))}
        if len(rel) == 1:
            return ("dir", sorted(attrs))
        if len(rel) == 2 and rel[1] in attrs:
            return ("file",) + attrs[rel[1]]
        return None

    # -- sysfs stores (each a write() on the file) -----------------------------------------------
    def _line(self, data, path):
        try:
            n = int(data.decode().strip())
        except ValueError:
            raise _oserror(errno.EINVAL, path) from None
        base = self.board.gpio_base
        if base is None or not base <= n < base + _board.N_GPIO:
            raise _oserror(errno.EINVAL, path)
        return n - base

    def _export(self, data):
        bcm = self._line(data, "/sys/class/gpio/export")
        if not self.board.export(bcm):
            raise _oserror(errno.EBUSY, "/sys/class/gpio/export")

    def _unexport(self, data):
        bcm = self._line(data, "/sys/class/gpio/unexport")
        if not self.board.unexport(bcm):
            raise _oserror(errno.EINVAL, "/sys/class/gpio/unexport")

    def _direction(self, bcm):
        return b"out\n" if self.board.pins[bcm].function == _board.OUT else b"in\n"

    def _set_direction(self, bcm, data):
        word = data.decode().strip()
        if word == "in":
            self.board.set_function(bcm, _board.IN)
        elif word in ("out", "low", "high"):
            self.board.write(bcm, word == "high")
            self.board.set_function(bcm, _board.OUT)
        else:
            raise _oserror(errno.EINVAL, f"/sys/class/gpio/gpio{bcm}/direction")

    def _value(self, bcm):
        level = self.board.level(bcm) ^ self.board.exported[bcm]["active_low"]
        return f"{level}\n".encode()

    def _set_value(self, bcm, data):
        if self.board.pins[bcm].function != _board.OUT:
            raise _oserror(errno.EPERM, f"/sys/class/gpio/gpio{bcm}/value")
        try:
            v = int(data.decode().strip())
        except ValueError:
            raise _oserror(errno.EINVAL, f"/sys/class/gpio/gpio{bcm}/value") from None
        self.board.write(bcm, bool(v) ^ bool(self.board.exported[bcm]["active_low"]))

    def _set_edge(self, bcm, data):
        word = data.decode().strip()
        if word not in EDGES:
            raise _oserror(errno.EINVAL, f"/sys/class/gpio/gpio{bcm}/edge")
        self.board.exported[bcm]["edge"] = word
        self.board.state_changed()

    def _set_active_low(self, bcm, data):
        try:
            self.board.exported[bcm]["active_low"] = 1 if int(data.decode().strip()) else 0
        except ValueError:
            raise _oserror(errno.EINVAL, f"/sys/class/gpio/gpio{bcm}/active_low") from None
        self.board.state_changed()

    # -- the file-system calls ---------------------------------------------------------------------
    def open(self, p, mode="r", buffering=-1, encoding=None, errors=None, newline=None):
        e = self._entry(p)
        creating = any(c in mode for c in "wax")
        if e is None:
            raise _oserror(errno.EACCES if creating and not p.startswith("/dev/") else errno.ENOENT, p)
        if e[0] == "dir":
            raise _oserror(errno.EISDIR, p)
        _, read, write = e
        if "x" in mode:
            raise _oserror(errno.EEXIST, p)
        wants_write = creating or "+" in mode
        if wants_write and write is None:
            raise _oserror(errno.EACCES, p)
        if "r" in mode and "+" not in mode and read is None:
            raise _oserror(errno.EACCES, p)
        raw = _SysfsFile(p, read if ("r" in mode or "+" in mode) else None,
                         write if wants_write else None)
        if "b" in mode:
            if buffering == 0:
                return raw
            return io.BufferedRandom(raw) if raw.readable() and raw.writable() else \
                io.BufferedWriter(raw) if raw.writable() else io.BufferedReader(raw)
        buffered = io.BufferedRandom(raw) if raw.readable() and raw.writable() else \
            io.BufferedWriter(raw) if raw.writable() else io.BufferedReader(raw)
        return io.TextIOWrapper(buffered, encoding=encoding or "utf-8", errors=errors,
                                newline=newline, line_buffering=buffering == 1)

    def stat(self, p):
        e = self._entry(p)
        if e is None:
            raise _oserror(errno.ENOENT, p)
        now = time.time()
        if e[0] == "dir":
            mode = _stat.S_IFDIR | 0o755
        else:
            mode = _stat.S_IFREG | (0o444 if e[2] is None else 0o200 if e[1] is None else 0o644)
        return os.stat_result((mode, hash(p) & 0xFFFFFF, 0x16, 1, 0, 997, 4096 if e[0] == "file" else 0,
                               int(now), int(now), int(now)))

    def listdir(self, p):
        e = self._entry(p)
        if e is None:
            raise _oserror(errno.ENOENT, p)
        if e[0] != "dir":
            raise _oserror(errno.ENOTDIR, p)
        return list(e[1])


class _SysfsFile(io.RawIOBase):
    """One open simulated file: reads its content (fresh after a seek to 0), each write is a store."""

    def __init__(self, path, read, write):
        super().__init__()
        self.name, self._read, self._write = path, read, write
        self._data, self._pos = None, 0

    def readable(self):
        return self._read is not None

    def writable(self):
        return self._write is not None

    def seekable(self):
        return True

    def seek(self, offset, whence=0):
        self._pos = offset if whence == 0 else self._pos + offset if whence == 1 else \
            len(self._content()) + offset
        if self._pos == 0:
            self._data = None
        return self._pos

    def tell(self):
        return self._pos

    def _content(self):
        if self._data is None:
            self._data = self._read() if self._read is not None else b""
        return self._data

    def readinto(self, buf):
        if self._read is None:
            raise io.UnsupportedOperation("not readable")
        chunk = self._content()[self._pos:self._pos + len(buf)]
        buf[:len(chunk)] = chunk
        self._pos += len(chunk)
        return len(chunk)

    def write(self, data):
        if self._write is None:
            raise io.UnsupportedOperation("not writable")
        data = bytes(data)
        self._write(data)
        self._pos += len(data)
        return len(data)

    def fileno(self):
        raise io.UnsupportedOperation(f"{self.name} is simulated by qavoid.pi.sim: it has no file "
                                      "descriptor (use RPi.GPIO's edge detection, not poll())")
