"""Saved files under faults: interrupted and killed saves, permissions, oversized archives, plain state.

Files written and read back, and resuming into another set-up: one test each.
"""
import os
import stat
import tracemalloc
import zipfile

import numpy as np
import pytest

from qavoid import io
from qavoid.mlpq import MLPQ
from qavoid.optim import Adam
from qavoid.qtable import QTable
from qavoid.replay import ReplayBuffer
from qavoid.training import train
from qavoid.world import World


def tmp_files(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_an_interrupted_save_removes_its_temp_file_and_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "m.npz"
    QTable(3, 2).save(path)
    before = path.read_bytes()

    def killed(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(np, "savez", killed)
    with pytest.raises(KeyboardInterrupt):
        QTable(5, 2).save(path)
    assert tmp_files(tmp_path) == [] and path.read_bytes() == before


def test_the_next_save_removes_temp_files_a_killed_save_left_behind(tmp_path):
    path = tmp_path / "m.npz"
    dead_pid = 2 ** 22 + 12345  # above Linux's pid_max default: no such process
    stale = [tmp_path / f".m.npz.{dead_pid}.abc123.tmp", tmp_path / ".m.npz.old-style.tmp"]
    other = tmp_path / f".other.npz.{dead_pid}.x.tmp"  # another file's: not ours to touch
    alive = tmp_path / f".m.npz.{os.getppid()}.live.tmp"  # a save in progress in a live process
    for p in stale + [other, alive]:
        p.write_bytes(b"x" * 1000)
    QTable(3, 2).save(path)
    assert tmp_files(tmp_path) == sorted([other.name, alive.name])
    QTable.load(path)


def test_overwriting_a_model_keeps_its_permission_bits_and_a_new_file_follows_the_umask(tmp_path):
    path = tmp_path / "m.npz"
    QTable(3, 2).save(path)
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    path.chmod(0o644)
    QTable(3, 2).save(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    path.chmod(0o600)
    MLPQ(3, 4, hidden=(4,)).save(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


def _bomb(path, declared):
    """A valid little .npz whose index claims its member expands to ``declared`` bytes."""
    np.savez(path, a=np.zeros(10))
    data = bytearray(path.read_bytes())
    central = data.rindex(b"PK\x01\x02")               # the member's central-directory entry
    data[central + 24:central + 28] = (declared & 0xFFFFFFFF).to_bytes(4, "little")
    path.write_bytes(bytes(data))


def test_a_zip_bomb_fails_at_once_with_little_memory_and_says_why(tmp_path):
    path = tmp_path / "bomb.npz"
    _bomb(path, 4_000_000_000)
    assert zipfile.ZipFile(path).infolist()[0].file_size == 4_000_000_000
    tracemalloc.start()
    with pytest.raises(ValueError, match=r"would expand to 4,000,000,000 bytes, more than the 1,073,741,824"):
        MLPQ.load(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 5_000_000, peak


def test_the_load_size_bound_can_be_set_per_call(tmp_path):
    path = tmp_path / "m.npz"
    QTable(100, 4).save(path)
    with pytest.raises(ValueError, match="more than the 1,000 a qavoid load accepts"):
        io.load_npz(path, "qtable", max_bytes=1000)
    io.load_npz(path, "qtable")


def test_state_dicts_are_plain_and_restore_exactly():
    rng = np.random.default_rng(0)
    agent = MLPQ(3, 4, hidden=(8,), batch_size=4, buffer_size=30, learning_starts=4, seed=0)
    for _ in range(40):
        agent.observe(rng.random(3), int(rng.integers(4)), float(rng.random()), rng.random(3), False)
    state = agent.state_dict()
    plain = (np.ndarray, int, float, str, dict)
    assert all(isinstance(v, plain) for v in state.values()), {k: type(v) for k, v in state.items()}
    twin = MLPQ(3, 4, hidden=(8,), batch_size=4, buffer_size=30, learning_starts=4, seed=99)
    twin.load_state_dict(state)
    obs = rng.random(3)
    for a in (agent, twin):
        a.observe(obs, 1, 0.5, obs, True)
    np.testing.assert_array_equal(agent.online.params[0], twin.online.params[0])
    assert agent.act(obs) == twin.act(obs) and len(twin.replay) == 30

    buf = ReplayBuffer(5, 2, seed=0)
    for i in range(7):
        buf.add(np.full(2, i), i % 2, float(i), np.full(2, i), False)
    other = ReplayBuffer(5, 2, seed=1)
    other.load_state_dict(buf.state_dict())
    assert other.ptr == 2 and len(other) == 5
    np.testing.assert_array_equal(buf.sample(6).obs, other.sample(6).obs)
    with pytest.raises(ValueError, match="state\\['size'\\] must be an integer in 0..4"):
        ReplayBuffer(4, 2).load_state_dict(buf.state_dict())

    opt = Adam([np.ones(2)])
    assert isinstance(opt.state_dict()["t"], int)


def test_a_checkpoint_writes_one_file_and_no_temp_files(tmp_path):
    world = World(sensors=3, seed=0, max_steps=50)
    train(QTable.for_world(world, seed=0), world, 300, seed=0, progress=False, checkpoint_every=100,
          checkpoint_path=tmp_path / "ckpt.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.npz"]


@pytest.mark.parametrize("changed, message", [
    (dict(layout="test"), "layout: saved 'train', given 'test'"),
    (dict(sensors=7), "sensor_angles: saved"),
    (dict(max_steps=80), "options: saved .*'max_steps': 50"),
])
def test_resume_refuses_a_world_of_another_layout_sensors_or_options(tmp_path, changed, message):
    ckpt = tmp_path / "ckpt.npz"
    settings = dict(layout="train", sensors=3, seed=0, max_steps=50)
    world = World(**settings)
    train(QTable.for_world(world, seed=0), world, 200, seed=0, progress=False, checkpoint_path=ckpt)
    other = World(**{**settings, **changed})
    agent = QTable.for_world(other, seed=0)
    with pytest.raises(ValueError, match=f"belongs to another World: .*{message}"):
        train(agent, other, 400, progress=False, resume=ckpt)
    assert agent.steps == 0  # nothing was restored


# A child process that is SIGKILLed in the middle of a save: it has written the temporary
# file and waits inside fsync (patched to block), so the kill lands mid-save every time.
_KILLED_SAVE = """
import os, sys, time
import qavoid.io
from qavoid.qtable import QTable
from qavoid.training import train
from qavoid.world import World

def blocked(fd):
    print("saving", flush=True)
    time.sleep(60)

what, path = sys.argv[1], sys.argv[2]
if what == "model":
    os.fsync = blocked
    QTable(50_000, 4).save(path)
else:  # a checkpoint: the first one goes through, the second is killed mid-save
    real, calls = os.fsync, []
    def second(fd):
        calls.append(fd)
        return real(fd) if len(calls) <= 2 else blocked(fd)  # 2 calls per save: file, folder
    os.fsync = second
    world = World(sensors=3, seed=0, max_steps=50)
    train(QTable.for_world(world, seed=0), world, 300, seed=0, progress=False, checkpoint_every=100,
          checkpoint_path=path)
"""


def _kill_mid_save(what, path):
    import signal
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", _KILLED_SAVE, what, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline() == "saving\n"
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL


def test_saves_killed_with_sigkill_leave_one_temp_file_at_most_and_the_next_save_removes_it(tmp_path):
    path = tmp_path / "m.npz"
    QTable(3, 2).save(path)
    for _ in range(3):
        _kill_mid_save("model", path)
        left = tmp_files(tmp_path)  # each save removes the dead saves' temp files: at most one is left
        assert len(left) == 1 and (tmp_path / left[0]).stat().st_size > 1_000_000
    assert QTable.load(path).n_states == 3  # the old file, whole
    QTable(4, 2).save(path)
    assert tmp_files(tmp_path) == [] and QTable.load(path).n_states == 4


def test_a_checkpoint_killed_mid_save_leaves_the_last_one_and_the_next_run_cleans_up(tmp_path):
    ckpt = tmp_path / "ckpt.npz"
    _kill_mid_save("checkpoint", ckpt)
    assert len(tmp_files(tmp_path)) == 1
    world = World(sensors=3, seed=0, max_steps=50)
    agent = QTable.for_world(world, seed=0)
    train(agent, world, 300, progress=False, resume=ckpt, checkpoint_every=100, checkpoint_path=ckpt)
    assert agent.steps == 300 and sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.npz"]


def test_an_array_header_declaring_more_than_its_member_holds_is_refused_before_allocating(tmp_path):
    import io as bytes_io

    path = tmp_path / "lie.npz"
    QTable(3, 2).save(path)
    with zipfile.ZipFile(path) as archive:
        members = {info.filename: archive.read(info) for info in archive.infolist()}
    header = bytes_io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (10 ** 12,)})
    members["q.npy"] = header.getvalue() + members["q.npy"][-48:]  # 8 TB declared, 48 bytes held
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    with pytest.raises(ValueError, match=r"array 'q' declares shape \(1000000000000,\) \(8,000,000,000,000 bytes\) "
                                         r"but holds 48 bytes"):
        QTable.load(path)


def test_an_interrupted_cache_record_write_removes_its_temp_file(tmp_path, monkeypatch):
    import json

    from qavoid import reproduce

    record = tmp_path / "run.json"
    reproduce.write_json(record, {"a": 1})

    def killed(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(os, "replace", killed)  # Ctrl-C with the new record written, not yet renamed
    with pytest.raises(KeyboardInterrupt):
        reproduce.write_json(record, {"a": 2})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"] and json.loads(record.read_text()) == {"a": 1}
