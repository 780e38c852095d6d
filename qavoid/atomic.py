"""Writing files safely: atomic replacement of a file or a folder, a lock, a check before any work.

A file is written to a temporary file in the same directory, flushed to disk (``fsync``), then
renamed over the target with :func:`os.replace`, so a crash mid-write leaves either the old
file or the new one, never half of one. An interrupted write removes its temporary file; one
left by a killed process (``SIGKILL`` cannot be caught) is removed by the next write of the
same path. Overwriting a file keeps its permission bits. The model files of :mod:`qavoid.io`,
the experiment cache's records, the reports, figures and GIFs are all written this way.
"""
import contextlib
import errno
import os
import shutil
import stat
import tempfile

_TMP_SUFFIX = ".tmp"
_SWAP_ATTEMPTS = 20  # atomic_directory: tries of its swap while other writers swap theirs in


def atomic_write(path, write):
    """Write a file atomically: ``write(f)`` fills a temporary binary file, which then replaces ``path``.

    The temporary file lives beside ``path`` (``.<name>.<pid>.<random>.tmp``), gets the old
    file's permission bits (or a new file's), is flushed to disk and renamed over ``path``, so
    readers see the old file or the whole new one. An exception or Ctrl-C removes it; one left
    by a killed process is removed by the next write of the same path. :func:`qavoid.io.save_npz` and the
    experiment cache's JSON records are written this way.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    prefix = f".{os.path.basename(path)}."
    _remove_stale_temps(directory, prefix)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f"{prefix}{os.getpid()}.", suffix=_TMP_SUFFIX)
    try:
        os.chmod(tmp, _mode_for(path))
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())  # the bytes are on disk before the rename makes them visible
        os.replace(tmp, path)  # atomic on POSIX and Windows
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    _fsync_directory(directory)


def write_text(path, text):
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_write`): the old file or the whole new one."""
    data = text.encode("utf-8")
    atomic_write(path, lambda f: f.write(data))
    return path


@contextlib.contextmanager
def atomic_path(path):
    """A temporary file name beside ``path`` to write to; on success it replaces ``path`` atomically.

    For writers that take a file name rather than a file (pygame's PNG writer, Pillow's GIF
    writer, matplotlib's ``savefig``): the temporary name ends with ``path``'s own extension,
    so they pick the same format. Readers see the old file or the whole new one, never a
    half-written one; an exception or Ctrl-C inside the block removes the temporary file and
    leaves ``path`` as it was::

        with atomic_path("fig4.png") as tmp:
            fig.savefig(tmp)
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    prefix = f".{os.path.basename(path)}."
    _remove_stale_temps(directory, prefix)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f"{prefix}{os.getpid()}.",
                               suffix=_TMP_SUFFIX + os.path.splitext(path)[1])
    os.close(fd)
    try:
        os.chmod(tmp, _mode_for(path))
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())  # the bytes are on disk before the rename makes them visible
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    _fsync_directory(directory)


@contextlib.contextmanager
def atomic_directory(path):
    """A private temporary folder beside ``path`` to fill; on success it takes ``path``'s place whole.

    Several processes writing the same ``path`` at once each fill their own folder, then swap
    it in: the old folder is renamed away, the new one renamed to ``path``, the old one removed.
    When another process's folder arrived in between, the swap is tried again (its own folder
    then replaces that one), so ``path`` always holds the whole output of one writer, never a
    mix, and no writer fails. An exception inside the block removes the temporary folder and
    leaves ``path`` as it was.
    """
    path = os.fspath(path)
    parent = os.path.dirname(os.path.abspath(path))
    prefix = f".{os.path.basename(path)}."
    _remove_stale_temps(parent, prefix)
    tmp = tempfile.mkdtemp(dir=parent, prefix=f"{prefix}{os.getpid()}.", suffix=_TMP_SUFFIX)
    try:
        yield tmp
        for attempt in range(_SWAP_ATTEMPTS):
            old = f"{tmp}-old"
            try:
                os.rename(path, old)
            except FileNotFoundError:
                old = None  # nothing there yet (or another writer is between its two renames)
            try:
                os.rename(tmp, path)
                break
            except OSError as exc:
                # another writer's folder is at path (ENOTEMPTY, EEXIST), or was a moment ago and
                # is being swapped out again (path missing now): try again; anything else is real
                if attempt == _SWAP_ATTEMPTS - 1 or exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
            finally:
                if old is not None:
                    shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_directory(parent)


@contextlib.contextmanager
def exclusive(path):
    """Hold an exclusive lock on the file ``path`` (made if missing) for the block; others wait.

    POSIX ``flock``: released by the kernel when the process ends, even by ``SIGKILL``, so a
    killed holder never leaves it locked. Where ``fcntl`` does not exist (Windows) the block
    runs unlocked (each file is still written atomically).
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def check_writable(name, path):
    """Refuse (``ValueError``), before any work, a file path that cannot be written.

    A directory, a folder that does not exist or is not writable: the message names ``name``,
    the path and what to do, so that a long run does not fail only at its end.
    """
    try:
        path = os.fspath(path)
    except TypeError:
        raise TypeError(f"{name} must be a file path (str or path-like), got {type(path).__name__} {path!r}") from None
    if not path or os.path.isdir(path):
        raise ValueError(f"{name} {path!r} is a directory; give a file name such as "
                         f"{os.path.join(path or '.', 'checkpoint.npz')!r}")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ValueError(f"{name} {path!r}: the directory {folder!r} does not exist (create it first)")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"{name} {path!r}: the directory {folder!r} is not writable")
    return path


def _mode_for(path):
    """Permission bits of the file a save writes: the old file's, or those a new file would get."""
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except FileNotFoundError:
        umask = os.umask(0)  # the only way to read the umask is to set it; put it back at once
        os.umask(umask)
        return 0o666 & ~umask


def _remove_stale_temps(directory, prefix):
    """Delete temporary files of earlier saves of this path whose writing process is gone.

    Temporary names are ``.<name>.<pid>.<random>.tmp``; one whose process still runs may be
    another save in progress and is left alone.
    """
    try:
        names = os.listdir(directory)
    except OSError:
        return
    for name in names:
        rest = name[len(prefix):]
        # ".<name>.<pid>.<random>.tmp", with the target's extension after it (atomic_path), or
        # "-old" after it (a folder atomic_directory swapped out)
        if not (name.startswith(prefix) and _TMP_SUFFIX in rest):
            continue
        pid = rest.split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and _process_alive(int(pid)):
            continue
        full = os.path.join(directory, name)
        try:
            if os.path.isdir(full) and not os.path.islink(full):
                shutil.rmtree(full)
            else:
                os.remove(full)
        except OSError:
            pass  # removed by someone else meanwhile, or not ours to remove


def _process_alive(pid):
    try:
        os.kill(pid, 0)  # signal 0: only asks whether the process exists
    except ProcessLookupError:
        return False
    except OSError:
        return True  # exists, owned by someone else
    return True


def _fsync_directory(directory):
    """Make the rename itself durable (POSIX only; a no-op where directories cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on directories; the rename is still atomic
    finally:
        os.close(fd)
