"""Saving and loading models as ``.npz`` files: atomic writes, no pickles, clear errors.

A qavoid model file is an ordinary numpy ``.npz`` archive. Beside the model's arrays it
holds three metadata entries, each a 0-d unicode array so that nothing needs unpickling:

=================  =========================================================
``__kind__``       what the file holds, e.g. ``"qtable"`` or ``"mlpq"``
``__version__``    the file-format version of that kind (an integer, as text)
``__config__``     the hyperparameters, as a JSON object
=================  =========================================================

Files are written atomically: to a temporary file in the same directory, flushed to disk
(``fsync``), then renamed over the target with :func:`os.replace`, so a crash mid-save
leaves either the old file or the new one, never half of one. An interrupted save removes
its temporary file; one left by a killed process (``SIGKILL`` cannot be caught) is removed by
the next save of the same path. Overwriting a file keeps its permission bits. Loading
refuses archives that would expand to more than :data:`MAX_LOAD_BYTES` (so a "zip bomb"
fails at once, before anything is decompressed). Files are read back with
``allow_pickle=False``; every way a file can be wrong (not an archive, cut short, a
pickle, written by something else, another kind of model, an unknown version, arrays of
the wrong shape) raises a :class:`ValueError` that names the file and the problem.
"""
import contextlib
import json
import math
import os
import shutil
import stat
import tempfile
import zipfile
import zlib

import numpy as np

KIND_KEY = "__kind__"
VERSION_KEY = "__version__"
CONFIG_KEY = "__config__"
_META_KEYS = (KIND_KEY, VERSION_KEY, CONFIG_KEY)

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a zip with members / an empty zip
_PICKLE_MAGIC = b"\x80"  # pickle protocols 2 and above start with the PROTO opcode

#: The most bytes a load decompresses: a 50,000-transition checkpoint is a few MB, so 1 GiB
#: leaves a wide margin and still stops a crafted archive before it fills the memory.
MAX_LOAD_BYTES = 1 << 30
_TMP_SUFFIX = ".tmp"
_SWAP_ATTEMPTS = 20  # atomic_directory: tries of its swap while other writers swap theirs in


def split_state(state):
    """Split a flat ``state_dict`` into ``(arrays, meta)``: numpy arrays, and everything else.

    ``arrays`` go into the archive as arrays, ``meta`` (numbers, strings, dicts of them such as
    a generator's state, whose 128-bit integers fit no array) into its JSON config. Merging
    the two back, ``{**meta, **arrays}``, gives the state again.
    """
    arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
    meta = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in state.items() if k not in arrays}
    return arrays, meta


def save_npz(path, kind, version, arrays, config):
    """Write ``arrays`` and the metadata ``kind``, ``version``, ``config`` to ``path`` atomically.

    Args:
        path: file name (``str`` or path-like); used exactly as given (no suffix added).
        kind: short name of what the file holds, e.g. ``"qtable"``.
        version: integer file-format version of that kind.
        arrays: ``{name: np.ndarray}`` of numeric or boolean arrays (names may not start
            with ``"__"``, which is kept for metadata).
        config: JSON-serialisable dict of hyperparameters.
    """
    path = os.fspath(path)
    payload = {}
    for name, value in arrays.items():
        if name.startswith("__"):
            raise ValueError(f"array name {name!r} is reserved: names starting with '__' hold metadata")
        value = np.asarray(value)
        if value.dtype.hasobject:
            raise ValueError(
                f"array {name!r} has dtype object; model files hold numeric arrays only "
                "(they are read with allow_pickle=False)")
        payload[name] = value
    payload[KIND_KEY] = np.array(str(kind))
    payload[VERSION_KEY] = np.array(str(int(version)))
    payload[CONFIG_KEY] = np.array(json.dumps(config, sort_keys=True))

    atomic_write(path, lambda f: np.savez(f, **payload))


def atomic_write(path, write):
    """Write a file atomically: ``write(f)`` fills a temporary binary file, which then replaces ``path``.

    The temporary file lives beside ``path`` (``.<name>.<pid>.<random>.tmp``), gets the old
    file's permission bits (or a new file's), is flushed to disk and renamed over ``path``, so
    readers see the old file or the whole new one. An exception or Ctrl-C removes it; one left
    by a killed process is removed by the next write of the same path. :func:`save_npz` and the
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
            except OSError:
                if attempt == _SWAP_ATTEMPTS - 1 or not os.path.exists(path):
                    raise  # not a folder that another writer put in: a real error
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


def load_npz(path, kind, version=None, max_bytes=None):
    """Read a file written by :func:`save_npz`, checking that it holds ``kind``.

    Args:
        path: file name.
        kind: the kind expected, e.g. ``"mlpq"``.
        version: an int or a collection of ints: the format versions the caller can read
            (``None`` accepts any).
        max_bytes: the most bytes the archive may expand to (default :data:`MAX_LOAD_BYTES`).

    Returns:
        ``(arrays, config)``: ``{name: np.ndarray}`` without the metadata, and the config dict.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not a readable qavoid model of this kind and version.
    """
    path = _check_archive(path, max_bytes)
    try:
        with np.load(path, allow_pickle=False) as npz:
            raw = {name: npz[name] for name in npz.files}  # read everything now, inside the try
    except ValueError as exc:
        if "pickle" in str(exc).lower() or "object arrays" in str(exc).lower():
            raise ValueError(f"file {path!r} contains a pickled (object) array; qavoid model files "
                             "hold numeric arrays only and are read with allow_pickle=False") from exc
        raise ValueError(f"file {path!r} is corrupt or truncated: {exc}") from exc
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, KeyError) as exc:
        raise ValueError(f"file {path!r} is corrupt or truncated: {exc}") from exc

    missing = [key for key in _META_KEYS if key not in raw]
    if missing:
        raise ValueError(f"file {path!r} has no qavoid metadata (missing {', '.join(missing)}); "
                         "it was not written by a qavoid save()")
    try:
        file_kind = str(raw.pop(KIND_KEY)[()])
        file_version = int(str(raw.pop(VERSION_KEY)[()]))
        config = json.loads(str(raw.pop(CONFIG_KEY)[()]))
    except (ValueError, TypeError, IndexError) as exc:
        raise ValueError(f"file {path!r} has unreadable qavoid metadata: {exc}") from exc
    if not isinstance(config, dict):
        raise ValueError(f"file {path!r} has a config that is not a JSON object")
    if file_kind != kind:
        raise ValueError(f"file {path!r} holds a {file_kind!r}, expected {kind!r}")
    if version is not None:
        accepted = {int(version)} if np.ndim(version) == 0 else {int(v) for v in version}
        if file_version not in accepted:
            raise ValueError(f"file {path!r} has {kind} format version {file_version}; this qavoid "
                             f"reads version(s) {sorted(accepted)}")
    return raw, config


def _check_archive(path, max_bytes):
    """``path`` as a string, after checking it exists, is a zip (not a pickle) of bounded size."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"model file {path!r} does not exist")
    with open(path, "rb") as f:
        head = f.read(4)
    if not head.startswith(_ZIP_MAGIC):
        if head.startswith(_PICKLE_MAGIC):
            raise ValueError(f"file {path!r} is a Python pickle, not an .npz model; "
                             "qavoid never unpickles files (allow_pickle=False)")
        raise ValueError(f"file {path!r} is not an .npz archive (corrupt, empty, or not a qavoid model)")
    _check_expanded_size(path, MAX_LOAD_BYTES if max_bytes is None else max_bytes)
    return path


def _check_expanded_size(path, max_bytes):
    """Refuse an archive whose members expand to more than ``max_bytes`` (read from its index).

    Reading a member stops at the size its index declares, so the sum of declared sizes
    bounds the memory a load can take.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            infos = archive.infolist()
            total = sum(info.file_size for info in infos)
            if total > max_bytes:
                raise ValueError(f"file {path!r} would expand to {total:,} bytes, more than the {max_bytes:,} "
                                 "a qavoid load accepts (max_bytes); it is not a model qavoid wrote")
            for info in infos:
                _check_array_header(path, archive, info)
    except (zipfile.BadZipFile, OSError, EOFError, zlib.error) as exc:
        raise ValueError(f"file {path!r} is corrupt or truncated: {exc}") from exc


def _check_array_header(path, archive, info):
    """Refuse a member whose ``.npy`` header declares more array bytes than the member holds.

    numpy allocates the array its header declares before reading the data, so a 200-byte
    member claiming shape ``(10**12,)`` would ask for 7 TiB: the header is checked first.
    """
    if not info.filename.endswith(".npy"):
        return
    with archive.open(info) as f:
        try:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(f)
            else:
                shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        except ValueError as exc:
            raise ValueError(f"file {path!r}: member {info.filename!r} is not a readable array: {exc}") from exc
        header = f.tell()
    if dtype.hasobject:
        return  # a pickled array: the load refuses it, saying so
    declared = math.prod(shape) * dtype.itemsize
    if declared > info.file_size - header:
        raise ValueError(f"file {path!r} is corrupt: array {info.filename[:-4]!r} declares shape {shape} "
                         f"({declared:,} bytes) but holds {info.file_size - header:,} bytes")


def require_array(arrays, name, shape, path, dtype=None):
    """Return ``arrays[name]`` after checking that it exists and has ``shape``.

    Used by the agents' ``load`` so that weights of the wrong shape give an error naming
    the array, its shape and the expected one. ``dtype``, if given, is the dtype cast to.
    """
    if name not in arrays:
        raise ValueError(f"file {os.fspath(path)!r} has no array {name!r}")
    value = arrays[name]
    if value.shape != tuple(shape):
        raise ValueError(f"file {os.fspath(path)!r}: array {name!r} has shape {value.shape}, "
                         f"expected {tuple(shape)}")
    if value.dtype.kind not in "biuf":
        raise ValueError(f"file {os.fspath(path)!r}: array {name!r} has dtype {value.dtype}, expected a number type")
    return value if dtype is None else value.astype(dtype, copy=False)


def read_kind(path, max_bytes=None):
    """What a qavoid file holds (its ``__kind__``, e.g. ``"mlpq"``), reading nothing else.

    Raises ``FileNotFoundError`` or ``ValueError`` as :func:`load_npz` does.
    """
    path = _check_archive(path, max_bytes)
    try:
        with np.load(path, allow_pickle=False) as npz:
            if KIND_KEY not in npz.files:
                raise ValueError(f"file {path!r} has no qavoid metadata (missing {KIND_KEY}); "
                                 "it was not written by a qavoid save()")
            return str(npz[KIND_KEY][()])
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, KeyError) as exc:
        raise ValueError(f"file {path!r} is corrupt or truncated: {exc}") from exc
