"""Saving and loading models as ``.npz`` files: atomic writes, no pickles, clear errors.

A qavoid model file is an ordinary numpy ``.npz`` archive. Beside the model's arrays it
holds three metadata entries, each a 0-d unicode array so that nothing needs unpickling:

=================  =========================================================
``__kind__``       what the file holds, e.g. ``"qtable"`` or ``"mlpq"``
``__version__``    the file-format version of that kind (an integer, as text)
``__config__``     the hyperparameters, as a JSON object
=================  =========================================================

Files are written atomically (:func:`qavoid.atomic.atomic_write`): a crash mid-save leaves
either the old file or the new one, never half of one. Loading
refuses archives that would expand to more than :data:`MAX_LOAD_BYTES` (so a "zip bomb"
fails at once, before anything is decompressed). Files are read back with
``allow_pickle=False``; every way a file can be wrong (not an archive, cut short, a
pickle, written by something else, another kind of model, an unknown version, arrays of
the wrong shape) raises a :class:`ValueError` that names the file and the problem.
"""
import json
import math
import os
import zipfile
import zlib

import numpy as np

# the safe writers, importable from here as well (they write the model files)
from qavoid.atomic import (atomic_directory, atomic_path, atomic_write, check_writable,  # noqa: F401
                           exclusive, write_text)

KIND_KEY = "__kind__"
VERSION_KEY = "__version__"
CONFIG_KEY = "__config__"
_META_KEYS = (KIND_KEY, VERSION_KEY, CONFIG_KEY)

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a zip with members / an empty zip
_PICKLE_MAGIC = b"\x80"  # pickle protocols 2 and above start with the PROTO opcode

#: The most bytes a load decompresses: a 50,000-transition checkpoint is a few MB, so 1 GiB
#: leaves a wide margin and still stops a crafted archive before it fills the memory.
MAX_LOAD_BYTES = 1 << 30


def split_state(state):
    """Split a flat ``state_dict`` into ``(arrays, meta)``: numpy arrays, and everything else.

    ``arrays`` go into the archive as arrays, ``meta`` (numbers and strings, such as a
    generator's flat ``rng.*`` entries, whose 128-bit integers are decimal strings: see
    :mod:`qavoid.generator_state`) into its JSON config. Merging the two back,
    ``{**meta, **arrays}``, gives the state again.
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
