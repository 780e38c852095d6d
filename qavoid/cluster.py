"""Run the experiment grid on a Dask cluster: an existing ``dask.distributed`` scheduler, or a LocalCluster.

``qavoid reproduce --scheduler ADDRESS`` (or ``run_grid(..., scheduler=ADDRESS)``) sends the
grid's runs to the scheduler at ``ADDRESS`` (``tcp://head:8786``); ``--scheduler local:N``
starts a ``LocalCluster`` of ``N`` single-threaded worker processes on this machine. Dask is
imported here only, and only then: without a scheduler the grid runs in local processes.

What a worker does for one run is what a local worker process does,
:func:`qavoid.reproduce.run_one`, into a scratch directory of its own; it sends back the numbers
and the model file's bytes, and this process writes both into the cache as each run comes back.
So the cache lives where ``qavoid reproduce`` runs, the workers need no shared filesystem, and
an interrupted sweep resumes from the runs that came back. Runs already in the cache are never
submitted.

A run whose worker dies (or stops answering for the scheduler's ``worker-ttl``) is tried once
more on another worker, then reported as failed; the rest of the grid goes on. Each worker
thread holds only the run it executes (worker-saturation 1.0 for the sweep), so a worker's
death counts against that run alone. On Ctrl-C the submitted runs are cancelled.
"""
import os
import socket
import sys
import tempfile
import time

CONNECT_TIMEOUT_S = 30   # waiting longer for a scheduler that does not answer helps nobody
#: The most a first check of a scheduler's address waits (connection and greeting): a Dask
#: scheduler greets within milliseconds, even across a continent, and one started a moment
#: before listens within a second or two (its connection is tried again while refused).
PROBE_TIMEOUT_S = 8.0
_RETRY_S = 0.25  # between connection attempts refused by a scheduler still starting
ALLOWED_FAILURES = 1     # worker deaths a run survives: tried once more elsewhere, then failed
# Runs a worker holds per thread. Dask counts a worker's death against every run it holds,
# started or not, and its default (1.1) lets a one-thread worker hold a second, waiting run:
# that run could be failed by two deaths of workers it never ran on.
WORKER_SATURATION = 1.0
INSTALL_HINT = 'pip install "qavoid[cluster]"  (or: pip install "dask[distributed]")'


def parse_scheduler(scheduler):
    """``"local:N"`` -> ``("local", N)``; a scheduler address -> ``("address", address)``.

    Raises ValueError naming the argument for anything else (an empty text, ``local:0``, ...).
    """
    if not isinstance(scheduler, str) or not scheduler.strip():
        raise ValueError(f"scheduler must be a dask scheduler address such as tcp://HOST:8786 or "
                         f"local:N (N worker processes on this machine), got {scheduler!r}")
    text = scheduler.strip()
    if text.startswith("local:"):
        n = text[len("local:"):]
        if not n.isdigit() or int(n) < 1:
            raise ValueError(f"scheduler local:N needs a number of workers N >= 1, got {scheduler!r}")
        return "local", int(n)
    if text == "local":
        raise ValueError(f"scheduler 'local' needs a number of workers, e.g. local:2, got {scheduler!r}")
    scheme, sep, rest = text.rpartition("://")
    if sep and scheme != "tcp":
        raise ValueError(f"scheduler {scheduler!r}: the {scheme}:// scheme is not supported; give tcp://HOST:PORT "
                         f"(or HOST:PORT), e.g. through an SSH tunnel for a TLS scheduler, or local:N")
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"scheduler {scheduler!r} must be tcp://HOST:PORT (or HOST:PORT) with a port in "
                         f"1..65535, e.g. tcp://head:8786, or local:N")
    return "address", text


def check_scheduler(scheduler, timeout_s=None):
    """Refuse, within ``timeout_s`` (default :data:`PROBE_TIMEOUT_S`), an address where no Dask scheduler answers.

    ``local:N`` passes as it is. For an address, a TCP connection is opened and the first
    message read: a Dask scheduler greets every new connection with its handshake (a
    length-prefixed msgpack message naming its ``compression`` and ``pickle-protocol``), so a
    dead address, a closed port (refused until the deadline, in case the scheduler is still
    starting), or a port that accepts but is something else (silent, or answering with other
    bytes) is an ``OSError`` of one line naming the address and what was tried, before any
    work starts, instead of a wait of minutes inside Dask.
    """
    kind, target = parse_scheduler(scheduler)
    if kind == "local":
        return
    timeout_s = PROBE_TIMEOUT_S if timeout_s is None else timeout_s
    host, port = target.rpartition("://")[2].rsplit(":", 1)
    host = host.strip("[]")  # an IPv6 literal, [::1]
    deadline = time.monotonic() + timeout_s
    what = f"scheduler {target!r}"
    try:
        with _connect(host, int(port), deadline) as sock:
            header = _read_exactly(sock, 8, deadline)
            size = int.from_bytes(header, sys.byteorder)  # Dask frames: a native uint64 byte count first
            if not 0 < size <= 1 << 20:
                raise _NotDask(f"its first bytes {header!r} are not a Dask message")
            greeting = _read_exactly(sock, min(size, 4096), deadline)
            if b"pickle-protocol" not in greeting and b"compression" not in greeting:
                raise _NotDask("its first message is not a Dask handshake")
    except _NotDask as exc:
        raise OSError(f"{what}: the port accepts connections but it is not a Dask scheduler ({exc})") from None
    except socket.timeout:
        raise OSError(f"{what}: no Dask scheduler answered within {timeout_s:g} s (tried a TCP connection and "
                      f"waited for the scheduler's greeting; is it a Dask scheduler's port?)") from None
    except OSError as exc:
        refused = " for " + f"{timeout_s:g} s" if isinstance(exc, ConnectionRefusedError) else ""
        raise OSError(f"{what}: no Dask scheduler there ({type(exc).__name__}{refused}: {exc.strerror or exc}); "
                      f"is it running, and is the address right?") from None


def _connect(host, port, deadline):
    """A TCP connection to ``host:port``, tried again while it is refused until ``deadline``.

    A scheduler started a moment ago (``dask scheduler & qavoid reproduce --scheduler ...``)
    listens within a second or two; an address where none will come is refused until the
    deadline, then reported.
    """
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise socket.timeout()
        try:
            return socket.create_connection((host, port), timeout=remaining)
        except ConnectionRefusedError:
            if deadline - time.monotonic() <= _RETRY_S:
                raise
            time.sleep(_RETRY_S)


class _NotDask(Exception):
    """The peer answered, but not as a Dask scheduler does."""


def _read_exactly(sock, n, deadline):
    """``n`` bytes from ``sock`` before ``deadline`` (``socket.timeout`` after it, ``_NotDask`` if it hangs up)."""
    data = b""
    while len(data) < n:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise socket.timeout()
        sock.settimeout(remaining)
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise _NotDask(f"it closed the connection after {len(data)} byte(s)")
        data += chunk
    return data


def train_on_worker(spec):
    """One run on a worker: ``(result, error, model_bytes, qavoid_version)``.

    ``result`` and ``error`` are what a local worker process returns (reproduce's ``run_reporting_errors``,
    which calls :func:`run_one`); ``model_bytes`` is the content of the run's ``.npz``, or
    ``None`` for a baseline policy, which is evaluated and has no model file.
    """
    import qavoid
    from qavoid.reproduce import run_reporting_errors

    with tempfile.TemporaryDirectory(prefix="qavoid-run-") as scratch:
        result, error = run_reporting_errors((spec, scratch))
        model = None
        if result is not None and result["model"] is not None:
            with open(os.path.join(scratch, result["model"]), "rb") as f:
                model = f.read()
    return result, error, model, qavoid.__version__


def run_on_cluster(pending, runs_dir, scheduler, finished, log=print):
    """Train the :class:`RunSpec` list ``pending`` on the cluster; return the workers' thread count.

    Runs are submitted in one batch, in the order given (the scheduler starts them in the
    order of their dask keys, ``qavoid-run-<position>-<run key>``). As each comes back its
    ``<key>.json`` (and ``<key>.npz``, if it has a model) are written into ``runs_dir`` and
    ``finished(i, result, error)`` is called (``i`` counts from 1; ``error`` a message, or
    ``None``).
    """
    kind, target = parse_scheduler(scheduler)
    distributed = _import_distributed()
    with _Session(distributed, kind, target) as session:
        client = session.client
        threads = sum(w["nthreads"] for w in client.scheduler_info()["workers"].values())
        log(f"[reproduce] dask scheduler {client.scheduler.address}: {threads} worker thread(s) now"
            f"{'' if threads else ', waiting for workers to join'}{session.note}")
        # one batch, so that the scheduler sees the whole group at once and queues the runs
        # (a root-ish task group) instead of handing the first few to workers before they are free
        keys = [dask_key(i, spec) for i, spec in enumerate(pending)]
        futures = dict(zip(client.map(train_on_worker, pending, key=keys, pure=False), pending))
        waiting = set(futures)
        try:
            for i, future in enumerate(distributed.as_completed(futures), 1):
                waiting.discard(future)
                result, error = _collect(future, futures[future], runs_dir, distributed)
                future.release()  # the model's bytes need not stay in the worker's memory
                finished(i, result, error)
        except BaseException:  # Ctrl-C above all: leave no run of ours busy on the cluster
            client.cancel(list(waiting))
            raise
    return threads


def dask_key(position, spec):
    """The dask key of the run ``spec`` submitted at ``position`` (0 first): ``qavoid-run-0000-<run key>``."""
    return f"qavoid-run-{position:04d}-{spec.key()}"


def _collect(future, spec, runs_dir, distributed):
    """``(result, error)`` of one finished future; a result is written into the cache first."""
    from qavoid import __version__
    from qavoid.io import atomic_write
    from qavoid.reproduce import write_json

    try:
        result, error, model, version = future.result()
    except distributed.KilledWorker:
        return None, (f"{spec.label()}: the worker running it died {ALLOWED_FAILURES + 1} times "
                      f"(a crash, running out of memory, or no heartbeat within the scheduler's worker-ttl)")
    except Exception as exc:  # noqa: BLE001 (any other loss of the run: report it, go on)
        return None, f"{spec.label()}: {type(exc).__name__}: {exc}"
    if error is not None:
        return None, error
    if version != __version__ or result["key"] != spec.key():
        # a worker with other code would give other numbers under the same cache key
        return None, (f"{spec.label()}: the worker runs qavoid {version} (run key {result['key']}), this "
                      f"machine qavoid {__version__} (key {spec.key()}): install the same qavoid everywhere")
    if result["model"] is not None:  # None: a baseline policy, as run_one records it
        atomic_write(os.path.join(runs_dir, result["model"]), lambda f: f.write(model))
    write_json(os.path.join(runs_dir, f"{result['key']}.json"), result)  # last: only now is it cached
    return result, None


def _import_distributed():
    try:
        import distributed
    except ImportError as exc:
        raise ImportError(f"--scheduler needs dask.distributed, which is not installed ({exc}); "
                          f"install it with: {INSTALL_HINT}") from None
    return distributed


class _Session:
    """``.client`` on the scheduler (or a new LocalCluster), allowed-failures and worker-saturation set.

    A scheduler that is someone else's gets its own values back on exit; the client (and the
    LocalCluster) are closed.
    """

    def __init__(self, distributed, kind, target):
        import dask

        self.cluster, self.restore = None, None
        self.note = ""  # for the first log line, when the scheduler keeps its own retry count
        if kind == "local":
            # the workers' statistical profiler (a stack sample every 10 ms) made runs take
            # 1.3-1.6x the CPU time: nobody reads its profiles here
            with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
                                  "distributed.scheduler.worker-saturation": WORKER_SATURATION,
                                  "distributed.worker.profile.enabled": False}):
                # single-threaded workers, as the local processes; the scheduler listens on
                # loopback only and serves no dashboard: nothing of it is reachable from outside
                self.cluster = distributed.LocalCluster(n_workers=target, threads_per_worker=1, processes=True,
                                                        host="127.0.0.1", dashboard_address=None)
            self.client = distributed.Client(self.cluster)
            return
        try:
            self.client = distributed.Client(target, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise OSError(f"scheduler: no dask scheduler answered at {target!r} within {CONNECT_TIMEOUT_S} s "
                          f"({type(exc).__name__}: {exc})") from None

        def set_limits(dask_scheduler, allowed_failures, saturation):
            # nested, so it travels by value: the scheduler need not have qavoid installed
            old = dask_scheduler.allowed_failures, dask_scheduler.WORKER_SATURATION
            dask_scheduler.allowed_failures = allowed_failures
            if old[1] != float("inf"):  # inf: no queueing at all, and switching it on live is unsafe
                dask_scheduler.WORKER_SATURATION = saturation
            return old

        self.set_limits = set_limits
        try:
            self.restore = self.client.run_on_scheduler(set_limits, allowed_failures=ALLOWED_FAILURES,
                                                        saturation=WORKER_SATURATION)
        except Exception as exc:  # noqa: BLE001 (e.g. a scheduler that runs no code sent to it)
            self.note = (f"; its allowed-failures could not be set ({type(exc).__name__}), so a run whose "
                         f"worker dies is retried as often as that scheduler allows")

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        try:
            if self.restore is not None:  # the scheduler is someone else's: leave it as it was
                failures, saturation = self.restore  # by keyword: dask passes the scheduler as dask_scheduler=
                self.client.run_on_scheduler(self.set_limits, allowed_failures=failures, saturation=saturation)
        finally:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()
