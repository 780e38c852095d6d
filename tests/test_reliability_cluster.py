"""A scheduler address that does not answer as Dask fails in one line, in seconds, before any work.

Loopback only: a port nobody listens on, a socket that accepts and says nothing, one that
answers with other bytes, one that hangs up; schemes qavoid does not speak. Each must fail
within 10 s, before ``run_grid`` reads or creates the cache. A real Dask scheduler (a
LocalCluster on 127.0.0.1 with no workers) passes the same check.
"""
import socket
import sys
import threading
import time

import pytest

from qavoid import cluster
from qavoid import reproduce as rp

CONFIG = rp.ReproduceConfig(iterations=200, seeds=1, sensors=(3,), batch_sizes=(40,), buffer_sizes=(10_000,),
                            table2_batch_size=40, table2_buffer_size=10_000, eval_steps=50, gif_steps=5,
                            drive_study=False, curve_points=0)
LIMIT_S = 10.0


class Server:
    """A loopback TCP server whose every connection gets ``answer(conn)``; closed (and joined) on exit."""

    def __init__(self, answer, port=0):
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)  # how often the accept loop looks at stop: how long exit waits
        self.address = f"tcp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.answer, self.stop, self.conns = answer, threading.Event(), []
        self.thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self):
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except OSError:
                continue
            self.conns.append(conn)
            self.answer(conn)

    def __enter__(self):
        self.sock.listen(8)  # only now are connections accepted (before: refused)
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=5)
        for conn in self.conns:
            conn.close()
        self.sock.close()


def silent(conn):
    pass  # accepts, says nothing, keeps the connection open


def http(conn):
    conn.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n")


def hangs_up(conn):
    conn.close()


def quiet(line):
    pass


def refused_quickly(tmp_path, scheduler, error=OSError):
    """run_grid with ``scheduler``: the error, its one line, and proof that it came in time and before the cache."""
    t0 = time.monotonic()
    with pytest.raises(error) as info:
        rp.run_grid(CONFIG, str(tmp_path), scheduler=scheduler, log=quiet)
    elapsed = time.monotonic() - t0
    message = str(info.value)
    assert elapsed < LIMIT_S, f"{elapsed:.1f} s"
    assert "\n" not in message and scheduler.strip() in message
    assert not (tmp_path / "runs").exists()  # before any work: the cache was not even created
    return message


@pytest.mark.parametrize("answer,says", [(silent, "no Dask scheduler answered within 1 s"),
                                         (http, "it is not a Dask scheduler"),
                                         (hangs_up, "it is not a Dask scheduler")])
def test_a_port_that_accepts_but_is_not_dask_fails_in_seconds_naming_what_was_tried(tmp_path, answer, says,
                                                                                   monkeypatch):
    monkeypatch.setattr(cluster, "PROBE_TIMEOUT_S", 1.0)  # a shorter wait than the real bound: see the CLI test
    with Server(answer) as server:
        message = refused_quickly(tmp_path, server.address)
    assert says in message


def test_a_dead_address_fails_within_seconds_naming_it(tmp_path, monkeypatch):
    monkeypatch.setattr(cluster, "PROBE_TIMEOUT_S", 1.0)
    with socket.socket() as s:  # bound and never listening: connections are refused
        s.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{s.getsockname()[1]}"
        message = refused_quickly(tmp_path, address)
    assert "no Dask scheduler there (ConnectionRefusedError for 1 s" in message


def greets_like_dask(conn):
    """The first message a Dask scheduler sends: a native uint64 byte count, then msgpack naming its options."""
    payload = b"\x83\xabcompression\xc0\xafpickle-protocol\x05\xa6python\x93\x03\x0b\x00"
    conn.sendall(len(payload).to_bytes(8, sys.byteorder) + payload)


def test_a_scheduler_that_starts_listening_a_moment_after_the_check_is_found():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    late = Server(greets_like_dask, port=port)
    timer = threading.Timer(0.5, late.__enter__)  # listens 0.5 s after the check began (refused until then)
    timer.start()
    try:
        t0 = time.monotonic()
        cluster.check_scheduler(f"127.0.0.1:{port}")
        assert 0.4 < time.monotonic() - t0 < LIMIT_S
    finally:
        timer.join()
        late.__exit__()


@pytest.mark.parametrize("address", ["tls://127.0.0.1:8786", "ucx://127.0.0.1:8786", "inproc://127.0.0.1/1/2",
                                     "ws://127.0.0.1:8786"])
def test_schemes_qavoid_does_not_speak_are_refused_in_one_line(tmp_path, address):
    message = refused_quickly(tmp_path, address, ValueError)
    assert "scheme is not supported; give tcp://HOST:PORT" in message


@pytest.mark.parametrize("address", ["tcp://127.0.0.1", "tcp://:8786", "127.0.0.1:99999", "head:port"])
def test_an_address_without_a_valid_port_is_refused_in_one_line(tmp_path, address):
    message = refused_quickly(tmp_path, address, ValueError)
    assert "must be tcp://HOST:PORT (or HOST:PORT) with a port in 1..65535" in message


def test_the_cli_reports_a_silent_scheduler_in_one_line_within_seconds(tmp_path, capsys, monkeypatch):
    from qavoid.cli import main

    # the real bound (8 s) leaves time to spare under LIMIT_S; the CLI's wait is the probe's
    # bound, which the message names: 1 s here
    assert cluster.PROBE_TIMEOUT_S + 1.0 < LIMIT_S
    monkeypatch.setattr(cluster, "PROBE_TIMEOUT_S", 1.0)
    with Server(silent) as server:
        t0 = time.monotonic()
        status = main(["reproduce", "--quick", "--scheduler", server.address, "--out", str(tmp_path)])
        elapsed = time.monotonic() - t0
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 1 and 0.9 < elapsed < LIMIT_S         # it waited (about) the 1 s bound
    assert len(err) == 1 and err[0].startswith(f"qavoid reproduce: error: scheduler {server.address!r}: "), err
    assert "no Dask scheduler answered within 1 s" in err[0], err


def test_a_real_dask_scheduler_passes_the_check():
    distributed = pytest.importorskip("distributed")
    # the scheduler serves HTTP even without a dashboard: on a free port (":0"), not 8787
    with distributed.LocalCluster(n_workers=0, processes=True, host="127.0.0.1", dashboard_address=None,
                                  scheduler_kwargs={"dashboard_address": ":0"}) as local:
        t0 = time.monotonic()
        cluster.check_scheduler(local.scheduler_address)
        cluster.check_scheduler(local.scheduler_address.removeprefix("tcp://"))  # HOST:PORT is tcp too
        assert time.monotonic() - t0 < 2.0
