"""qavoid.io: atomic .npz model files and the errors for every kind of bad file."""
import os
import pickle

import numpy as np
import pytest

from qavoid.io import load_npz, require_array, save_npz


def write_model(path):
    arrays = {"q": np.arange(12, dtype=np.float64).reshape(3, 4), "flag": np.array([True, False])}
    save_npz(path, "qtable", 1, arrays, {"alpha": 0.1, "bins": [2.0, 5.0]})
    return arrays


def test_round_trip_returns_the_same_arrays_and_config(tmp_path):
    path = tmp_path / "m.npz"
    arrays = write_model(path)
    loaded, config = load_npz(path, "qtable", 1)
    assert set(loaded) == {"q", "flag"}
    np.testing.assert_array_equal(loaded["q"], arrays["q"])
    assert loaded["q"].dtype == np.float64
    np.testing.assert_array_equal(loaded["flag"], arrays["flag"])
    assert config == {"alpha": 0.1, "bins": [2.0, 5.0]}


def test_file_is_a_plain_npz_readable_without_pickle(tmp_path):
    path = tmp_path / "m.npz"
    write_model(path)
    with np.load(path, allow_pickle=False) as npz:
        assert str(npz["__kind__"][()]) == "qtable"
        assert npz["__config__"].shape == ()


def test_save_leaves_no_temporary_files_and_overwrites(tmp_path):
    path = tmp_path / "m.npz"
    write_model(path)
    save_npz(path, "qtable", 1, {"q": np.zeros((1, 1))}, {})
    assert os.listdir(tmp_path) == ["m.npz"]
    assert load_npz(path, "qtable")[0]["q"].shape == (1, 1)


def test_failed_save_keeps_the_old_file_and_cleans_up(tmp_path):
    path = tmp_path / "m.npz"
    write_model(path)
    with pytest.raises(TypeError):
        save_npz(path, "qtable", 1, {"q": np.zeros(2)}, {"bad": object()})  # not JSON
    assert os.listdir(tmp_path) == ["m.npz"]
    assert load_npz(path, "qtable")[0]["q"].shape == (3, 4)


def test_object_arrays_are_refused_on_save(tmp_path):
    with pytest.raises(ValueError, match="dtype object"):
        save_npz(tmp_path / "m.npz", "qtable", 1, {"q": np.array([{}], dtype=object)}, {})


def test_missing_file_raises_file_not_found_naming_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_npz(tmp_path / "nope.npz", "qtable")


def test_corrupt_bytes_raise_value_error_naming_the_file(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_bytes(b"this is not a zip archive at all")
    with pytest.raises(ValueError, match=r"junk\.npz.*not an \.npz"):
        load_npz(path, "qtable")


def test_empty_file_raises_value_error(tmp_path):
    path = tmp_path / "empty.npz"
    path.write_bytes(b"")
    with pytest.raises(ValueError, match="empty.npz"):
        load_npz(path, "qtable")


def test_truncated_file_raises_value_error(tmp_path):
    path = tmp_path / "cut.npz"
    write_model(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"cut\.npz.*corrupt or truncated"):
        load_npz(path, "qtable")


def test_flipped_bytes_inside_an_array_raise_value_error(tmp_path):
    path = tmp_path / "flip.npz"
    write_model(path)
    data = bytearray(path.read_bytes())
    start = data.index(b"\x93NUMPY") + 200  # inside the first member's payload
    data[start:start + 8] = b"\xff" * 8
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="flip.npz"):
        load_npz(path, "qtable")


def test_a_pickle_file_is_refused(tmp_path):
    path = tmp_path / "model.pkl"
    path.write_bytes(pickle.dumps({"q": np.zeros(3)}))
    with pytest.raises(ValueError, match="pickle"):
        load_npz(path, "qtable")


def test_an_npz_with_a_pickled_object_array_is_refused(tmp_path):
    path = tmp_path / "evil.npz"
    np.savez(path, q=np.array([{"a": 1}], dtype=object), __kind__=np.array("qtable"),
             __version__=np.array("1"), __config__=np.array("{}"))
    with pytest.raises(ValueError, match=r"evil\.npz.*pickled"):
        load_npz(path, "qtable")


def test_an_npz_without_metadata_is_refused(tmp_path):
    path = tmp_path / "plain.npz"
    np.savez(path, q=np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"plain\.npz.*no qavoid metadata"):
        load_npz(path, "qtable")


def test_wrong_kind_names_both_kinds(tmp_path):
    path = tmp_path / "m.npz"
    write_model(path)
    with pytest.raises(ValueError, match=r"m\.npz' holds a 'qtable', expected 'mlpq'"):
        load_npz(path, "mlpq")


def test_unsupported_version_is_refused(tmp_path):
    path = tmp_path / "m.npz"
    save_npz(path, "qtable", 7, {"q": np.zeros(1)}, {})
    with pytest.raises(ValueError, match="version 7"):
        load_npz(path, "qtable", 1)
    assert load_npz(path, "qtable", (1, 7))[0]["q"].shape == (1,)


def test_require_array_names_the_array_and_both_shapes(tmp_path):
    arrays = {"W1": np.zeros((7, 128))}
    with pytest.raises(ValueError, match=r"'W1' has shape \(7, 128\), expected \(7, 256\)"):
        require_array(arrays, "W1", (7, 256), tmp_path / "m.npz")
    with pytest.raises(ValueError, match="no array 'b1'"):
        require_array(arrays, "b1", (256,), tmp_path / "m.npz")
    assert require_array(arrays, "W1", (7, 128), "m.npz", dtype=np.float32).dtype == np.float32


# ---- atomic outputs beside the model files ------------------------------------------------
def test_write_text_replaces_a_file_whole_and_keeps_its_permissions(tmp_path):
    from qavoid.io import write_text

    path = tmp_path / "report.md"
    path.write_text("old")
    os.chmod(path, 0o640)
    write_text(path, "new ✓\n")
    assert path.read_text(encoding="utf-8") == "new ✓\n" and os.stat(path).st_mode & 0o777 == 0o640
    assert os.listdir(tmp_path) == ["report.md"]


def test_an_atomic_directory_that_fails_leaves_the_old_folder_untouched(tmp_path):
    from qavoid.io import atomic_directory

    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "frame_0000.png").write_bytes(b"old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_directory(frames) as tmp:
            open(os.path.join(tmp, "frame_0000.png"), "wb").write(b"half")
            raise KeyboardInterrupt
    assert os.listdir(tmp_path) == ["frames"] and (frames / "frame_0000.png").read_bytes() == b"old"
    with atomic_directory(frames) as tmp:
        open(os.path.join(tmp, "frame_0001.png"), "wb").write(b"new")
    assert os.listdir(frames) == ["frame_0001.png"] and os.listdir(tmp_path) == ["frames"]


def test_an_atomic_directory_swaps_again_when_another_writers_folder_comes_and_goes_between_its_renames(
        tmp_path, monkeypatch):
    from qavoid import atomic
    from qavoid.io import atomic_directory

    frames = tmp_path / "frames"
    real_rename, moves = os.rename, []

    def rename(src, dst):
        # the first time this writer moves its folder in: another writer's folder lands at
        # frames just before (so the rename finds a full folder there), and that writer swaps it
        # out again just after (so frames is missing when this one looks)
        if os.fspath(dst) == os.fspath(frames) and not moves:
            moves.append(src)
            frames.mkdir()
            (frames / "frame_0000.png").write_bytes(b"theirs")
            try:
                return real_rename(src, dst)
            finally:
                real_rename(frames, tmp_path / "theirs")
        return real_rename(src, dst)

    monkeypatch.setattr(atomic.os, "rename", rename)
    with atomic_directory(frames) as tmp:
        open(os.path.join(tmp, "frame_0000.png"), "wb").write(b"ours")
    assert moves, "the interleaving was not played"
    assert os.listdir(frames) == ["frame_0000.png"] and (frames / "frame_0000.png").read_bytes() == b"ours"
    assert sorted(os.listdir(tmp_path)) == ["frames", "theirs"]     # no temporary folder left


@pytest.mark.parametrize("path,says", [("missing/ck.npz", "does not exist (create it first)"),
                                       (".", "is a directory"), ("", "is a directory")])
def test_check_writable_refuses_paths_a_long_run_could_not_write_at_its_end(tmp_path, monkeypatch, path, says):
    from qavoid.io import check_writable

    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=r"checkpoint_path '") as info:
        check_writable("checkpoint_path", path)
    assert says in str(info.value)
    with pytest.raises(TypeError, match=r"checkpoint_path must be a file path"):
        check_writable("checkpoint_path", 3)
    assert check_writable("checkpoint_path", "ck.npz") == "ck.npz"


def test_exclusive_makes_a_second_holder_wait_for_the_first(tmp_path):
    import subprocess
    import sys
    import time

    from qavoid.io import exclusive

    lock = tmp_path / "out.lock"
    code = ("import sys, time\nfrom qavoid.io import exclusive\n"
            "with exclusive(sys.argv[1]):\n    print(time.monotonic(), flush=True)\n")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with exclusive(lock):
        child = subprocess.Popen([sys.executable, "-c", code, str(lock)], stdout=subprocess.PIPE, text=True,
                                 env={**os.environ, "PYTHONPATH": root})
        time.sleep(1.0)
        released = time.monotonic()
    got = float(child.communicate(timeout=60)[0])
    assert got >= released  # it held the lock only after this process let go
