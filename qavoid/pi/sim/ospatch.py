"""Point ``open`` and the ``os`` file functions at a simulated Pi's kernel files, for the script alone.

:func:`patch` points ``open`` (``builtins.open`` and ``io.open``), ``os.open``, ``os.stat``,
``os.lstat`` (and so ``os.path.exists``/``isfile``/``isdir`` and ``pathlib``), ``os.listdir``,
``os.scandir`` and ``os.access`` at a :class:`~qavoid.pi.sim.kernel.KernelFiles` for the paths
under :data:`~qavoid.pi.sim.kernel.PREFIXES`; every other path goes to the real functions. The
host's own files under those paths are never opened, listed or shown to the script.
:func:`restore` undoes it. ``os.open`` on these paths is a PermissionError (there is no file
descriptor to give).
"""
import builtins
import errno
import io
import os
import stat as _stat

from .kernel import PREFIXES, KernelFiles


def _path_of(path):
    """The absolute, normalised str path of ``path`` if it is one of ours, else None."""
    if isinstance(path, int):
        return None
    try:
        p = os.fspath(path)
    except TypeError:
        return None
    if isinstance(p, bytes):
        p = os.fsdecode(p)
    if not p.startswith("/"):
        p = os.path.join(_real["getcwd"](), p)
    p = os.path.normpath(p)
    if p.startswith("//"):
        p = p[1:]
    return p if any(p == x or p.startswith(x + "/") or (x == "/dev/gpiochip" and p.startswith(x))
                    for x in PREFIXES) else None


class _DirEntry:
    """What ``os.scandir`` yields, for a simulated directory."""

    def __init__(self, files, folder, name):
        self._files, self.name, self.path = files, name, os.path.join(folder, name)

    def is_dir(self, follow_symlinks=True):
        return _stat.S_ISDIR(self.stat().st_mode)

    def is_file(self, follow_symlinks=True):
        return _stat.S_ISREG(self.stat().st_mode)

    def is_symlink(self):
        return False

    def stat(self, follow_symlinks=True):
        return self._files.stat(self.path)

    def inode(self):
        return self.stat().st_ino

    def __fspath__(self):
        return self.path


class _ScandirIterator:
    def __init__(self, entries):
        self._it = iter(entries)

    def __iter__(self):
        return self

    def __next__(self):
        return next(self._it)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def close(self):
        pass


_real = {"open": builtins.open, "os.open": os.open, "stat": os.stat, "lstat": os.lstat,
         "listdir": os.listdir, "scandir": os.scandir, "access": os.access, "getcwd": os.getcwd}
_patched = None


def patch(board):
    """Serve :data:`PREFIXES` from ``board``'s :class:`KernelFiles` until :func:`restore`."""
    global _patched
    restore()
    files = KernelFiles(board)
    real = _real

    def sim_open(file, mode="r", buffering=-1, encoding=None, errors=None, newline=None,
                 closefd=True, opener=None):
        p = _path_of(file)
        if p is None:
            return real["open"](file, mode, buffering, encoding, errors, newline, closefd, opener)
        return files.open(p, mode, buffering, encoding, errors, newline)

    def sim_os_open(path, flags, mode=0o777, *, dir_fd=None):
        p = None if dir_fd is not None else _path_of(path)
        if p is None:
            return real["os.open"](path, flags, mode, dir_fd=dir_fd)
        files.stat(p)        # FileNotFoundError if absent
        raise OSError(errno.EACCES, os.strerror(errno.EACCES), p)

    def stat_of(name):
        def sim_stat(path, *, dir_fd=None, follow_symlinks=True):
            p = None if dir_fd is not None else _path_of(path)
            if p is None:
                if name == "lstat":
                    return real[name](path, dir_fd=dir_fd)
                return real[name](path, dir_fd=dir_fd, follow_symlinks=follow_symlinks)
            return files.stat(p)
        return sim_stat

    def sim_listdir(path="."):
        p = _path_of(path)
        if p is None:
            return real["listdir"](path)
        names = files.listdir(p)
        return [os.fsencode(n) for n in names] if isinstance(path, bytes) else names

    def sim_scandir(path="."):
        p = _path_of(path)
        if p is None:
            return real["scandir"](path)
        return _ScandirIterator([_DirEntry(files, os.fspath(path), n) for n in files.listdir(p)])

    def sim_access(path, mode, *, dir_fd=None, effective_ids=False, follow_symlinks=True):
        p = None if dir_fd is not None else _path_of(path)
        if p is None:
            return real["access"](path, mode, dir_fd=dir_fd, effective_ids=effective_ids,
                                  follow_symlinks=follow_symlinks)
        try:
            st = files.stat(p)
        except OSError:
            return False
        return not (mode & os.W_OK and not st.st_mode & 0o222)

    builtins.open = io.open = sim_open
    os.open, os.stat, os.lstat = sim_os_open, stat_of("stat"), stat_of("lstat")
    os.listdir, os.scandir, os.access = sim_listdir, sim_scandir, sim_access
    _patched = files
    return files


def restore():
    """Give ``open`` and the ``os`` functions back (a no-op if not patched)."""
    global _patched
    if _patched is None:
        return
    builtins.open = io.open = _real["open"]
    os.open, os.stat, os.lstat = _real["os.open"], _real["stat"], _real["lstat"]
    os.listdir, os.scandir, os.access = _real["listdir"], _real["scandir"], _real["access"]
    _patched = None
