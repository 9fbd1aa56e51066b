"""The study engine: runs many independent jobs on a dask.distributed cluster.

``Engine(workers=N)`` starts a ``LocalCluster`` of N worker *processes* with one
thread each (default N = the cores): a pythonfmu FMU runs Python inside the
worker's interpreter, so processes, not threads, give parallelism, and one
thread per process keeps every FMU instance on one thread.
``Engine(scheduler="tcp://HOST:PORT")`` uses an existing cluster instead
(``dask scheduler`` + ``dask worker`` started by the user, dask-jobqueue,
dask-kubernetes, ...).

How workers get the FMUs: they build them from their own installed headneck
(``orchestrator.build``, into that installation's ``fmus/``; skipped when up to
date, serialised by a file lock when several workers share one installation).
Before any job runs, every worker is asked (``check_workers``) for its headneck
version and the build digest of each FMU's sources (script + bundled modules +
pythonfmu version, as ``build`` computes it); a worker whose digests differ from
the client's, or that cannot import headneck at all, stops the study with an
:class:`EngineError` naming the worker and what to install.  Nothing but the
job's arguments and its small result (metrics, status, a few arrays) travels.

Batches: :meth:`Engine.as_completed` sends runs in tasks of several runs
(:class:`Batcher`: single runs until one has been timed, then ~0.5 s of runs
per task), so the engine's cost per task (scheduling, transfer: a few ms) stays
a small share of runs of 20 ms; at most two tasks per worker are in flight, and
results come back per run (a batch's runs when the batch returns).

Failures: a job function is expected to catch its own errors and return them
as data (the study's ``failed``/``limit`` rows).  An exception that escapes it
is retried once (on the same worker, :func:`run_batch`) and then yielded as the
exception.  A worker that dies (segfault, out of memory, SIGKILL) is replaced
by its nanny; its task is rescheduled once (scheduler setting
``distributed.scheduler.allowed-failures = 1``, set here for a LocalCluster;
set it in the scheduler's configuration for your own cluster); a batch that
died twice is rerun one run per task, and a single run that died twice is
yielded as ``KilledWorker``.  A worker that a signal reached removes its FMU
folders, makes no new one and takes no new task (``_remove_fmus_on_signals``: it
retires from the cluster); the runs it had not finished come back as
:class:`HandedBack` and run again on another worker, or on the fresh one its
nanny starts (at most :data:`MAX_HANDED_BACK` times each).  The local cluster's
workers also run without dask's statistical profiler (its hour of call-tree
history grew a worker by ~15 KiB per short run); for your own workers set
``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False``.

Exit path: workers end as any Python process does; one that loaded FMU libraries
(``--mode fmi``) exits cleanly because the FMUs disarm pythonfmu 0.7.0's exit-time
use-after-free themselves (``plant_src.fmi_interface.guard_library_exit``).  The
:class:`FmuCleanup` worker plugin removes a worker's extracted FMUs when it is terminated.
"""
import contextlib
import hashlib
import itertools
import math
import os
import statistics
import sys
import types

from orchestrator import build
from orchestrator.errors import HeadneckError


class EngineError(HeadneckError):
    """The cluster cannot run headneck jobs; the message says which worker and why."""


def headneck_version():
    """headneck's version: the installed distribution's, else pyproject's; with the
    git commit when run from a checkout ("0.1.0+g82fab83", "+dirty" if modified)."""
    version = None
    try:
        from importlib.metadata import version as _v
        version = _v("headneck")
    except Exception:                  # noqa: BLE001 -- not installed: read the checkout
        pass
    if version is None:
        try:
            for line in (build.ROOT / "pyproject.toml").read_text().splitlines():
                if line.startswith("version"):
                    version = line.split("=", 1)[1].strip().strip('"')
                    break
        except OSError:
            version = "unknown"
    if (build.ROOT / ".git").exists():
        import subprocess
        try:
            rev = subprocess.run(["git", "-C", str(build.ROOT), "rev-parse", "--short", "HEAD"],
                                 capture_output=True, text=True, timeout=5).stdout.strip()
            dirty = subprocess.run(["git", "-C", str(build.ROOT), "status", "--porcelain",
                                    "--untracked-files=no"], capture_output=True, text=True,
                                   timeout=5).stdout.strip()
            if rev:
                version += f"+g{rev}" + (".dirty" if dirty else "")
        except (OSError, subprocess.SubprocessError):
            pass
    return version


def source_digests():
    """{FMU name: build digest of its sources}, as ``orchestrator.build`` stamps them."""
    return {src.name: build._digest(build.bundle_of(src)) for src in build.FMUS}


CODE_PACKAGES = ("orchestrator", "plant_src", "controller_src")


def code_digest():
    """sha256 of headneck's Python sources (every .py of its packages): workers must
    run the client's code, not merely FMUs built from the same sources."""
    h = hashlib.sha256()
    for pkg in CODE_PACKAGES:
        for f in sorted((build.ROOT / pkg).rglob("*.py")):
            h.update(str(f.relative_to(build.ROOT)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def fmu_hashes(fmu_dir=None):
    """{FMU name: {"sha256": of the .fmu file or None, "source_digest": ...}}."""
    fmu_dir = fmu_dir or build.FMU_DIR
    out = {}
    for name, digest in source_digests().items():
        path = fmu_dir / f"{name}.fmu"
        sha = hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else None
        out[name] = {"sha256": sha, "source_digest": digest}
    return out


def ensure_fmus(log=lambda *a: None):
    """Build this installation's FMUs where missing or stale (under a file lock, so
    workers sharing one installation build once).  Returns their paths."""
    import fcntl
    build.FMU_DIR.mkdir(parents=True, exist_ok=True)
    with open(build.FMU_DIR / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            return build.build_all(log=log)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def worker_report(expected):
    """Run on a worker: its headneck version, FMU digests and a problem, if any.

    ``expected``: {"code": the client's :func:`code_digest`, "fmus": its
    :func:`source_digests`}.  FMUs are built here when the worker's sources match
    but the FMUs are missing.
    """
    import socket
    report = {"host": socket.gethostname(), "pid": os.getpid(), "python": sys.executable,
              "version": headneck_version(), "root": str(build.ROOT), "error": ""}
    if code_digest() != expected["code"]:
        report["error"] = (f"its headneck code ({build.ROOT}, {report['version']}) differs from "
                           "the client's; install the client's headneck version on the worker")
        return report
    expected, mine = expected["fmus"], source_digests()
    differ = [f"{n} (worker {mine.get(n, 'missing')[:8]}, client {d[:8]})"
              for n, d in expected.items() if mine.get(n) != d]
    if differ:
        report["error"] = ("its headneck sources differ from the client's: " + ", ".join(differ)
                           + f"; install the same headneck version on the worker ({build.ROOT})")
        return report
    try:
        ensure_fmus()
    except Exception as err:           # noqa: BLE001 -- reported to the client as text
        report["error"] = f"cannot build the FMUs in {build.FMU_DIR}: {err}"
    return report


# Sent by value (not by reference to this module), so that it runs on a worker
# that cannot import headneck and reports that instead of failing to unpickle.
_PROBE_SOURCE = '''
def probe(expected):
    import os, socket, sys
    try:
        from orchestrator.studies import engine
    except Exception as err:
        return {"host": socket.gethostname(), "pid": os.getpid(), "python": sys.executable,
                "version": None, "error": "cannot import headneck (package orchestrator): "
                f"{type(err).__name__}: {err}; install headneck in that worker's environment "
                "(pip install headneck, or pip install -e CHECKOUT)"}
    return engine.worker_report(expected)
'''


def _probe_function():
    namespace = {"__name__": "headneck_worker_probe"}
    exec(compile(_PROBE_SOURCE, "<headneck worker probe>", "exec"), namespace)
    fn = namespace["probe"]
    assert isinstance(fn, types.FunctionType)
    return fn


def _remove_fmus_on_signals(worker=None):
    """In a worker process: on SIGTERM (the nanny's kill of a worker still busy with a run,
    a batch system's kill of the process group) and on SIGINT (Ctrl-C in the terminal
    reaches the whole process group, workers included) remove the FMU folders (extracted
    FMUs, in-process resource copies) and make no new one (a run still under way in another
    thread fails with "this process is closing"), then go
    on as before (the earlier handler, e.g. dask's graceful close of a worker without
    nanny; or the default: the process ends), except for SIGINT in a nanny's worker
    process: there the nanny and the client, which got the Ctrl-C too, close it (and the
    worker's complaints about the scheduler that went first are silenced: headneck's one
    line says what happened).  A nanny kills (SIGKILL) a worker still busy after its close
    timeout, so atexit cannot be relied on.  The handler runs in the main thread (the
    worker's event loop), never inside an FMU's code (runs use other threads).  ``worker``
    (the dask Worker of this process): it retires from the cluster (:func:`_retire`), so
    that no new task starts here and the runs handed back (:class:`HandedBack`) go to the
    other workers or to the fresh one its nanny starts."""
    import multiprocessing
    import signal
    for signum in (signal.SIGTERM, signal.SIGINT):
        earlier = signal.getsignal(signum)
        if getattr(earlier, "headneck", False):
            continue            # already installed (a second Engine on this cluster)

        def handler(signum, frame, earlier=earlier):
            import logging
            from orchestrator.cosim import interrupts
            interrupts.remove_fmu_folders()
            if worker is not None:
                worker.loop.add_callback(_retire, worker)   # signal-safe (the loop's pipe)
            # the worker is ending: a run still under way that now fails to extract its
            # FMUs (interrupts.temp_folder), and the scheduler that went first, would only
            # print the worker's complaints beside headneck's one line
            logging.getLogger("distributed").setLevel(logging.CRITICAL)
            if signum == signal.SIGINT and multiprocessing.parent_process() is not None:
                # Ctrl-C reached a nanny's worker process: its nanny and client got it too
                # and close it (SIGTERM); asyncio's KeyboardInterrupt here would only print
                # the traceback of the worker's event loop
                _end_unless_closed(CLOSING_GRACE_S)
                return None
            if callable(earlier):
                return earlier(signum, frame)
            if earlier != signal.SIG_IGN:
                signal.signal(signum, signal.SIG_DFL)
                os.kill(os.getpid(), signum)

        handler.headneck = True
        try:
            signal.signal(signum, handler)
        except ValueError:      # not the main thread (no worker process of ours)
            return


CLOSING_GRACE_S = 3.0       # s a nanny's worker that got SIGINT waits to be closed


async def _retire(worker):
    """On the worker's event loop: leave the cluster as dask's graceful close does (the
    scheduler assigns it no new task and moves the ones queued here), and let its nanny
    start a fresh worker (``restart=True``).  Pausing is not enough: the worker's memory
    monitor resumes a paused worker within 0.1 s.  Errors are dropped: when the whole
    cluster is closing (Ctrl-C in the terminal), the scheduler may already be gone."""
    with contextlib.suppress(Exception):
        await worker.close_gracefully(restart=True, reason="headneck: a signal reached it")


def _end_unless_closed(seconds):
    """End this worker process (SIGTERM to itself: the handler above, then the process
    ends) ``seconds`` from now, if it still runs then.  A SIGINT that reached a nanny's
    worker alone (``kill -INT PID``; Ctrl-C reaches its nanny and client too, which close
    it within that time) retires it (:func:`_retire`); this is the fallback for a worker
    whose close still waits for a run under way: ended, its nanny starts a fresh one and
    the scheduler moves its tasks.  An interval timer (SIGALRM), not a thread:
    starting a thread inside a signal handler can wait on a lock the interrupted code holds."""
    import signal
    signal.signal(signal.SIGALRM, lambda signum, frame: os.kill(os.getpid(), signal.SIGTERM))
    signal.setitimer(signal.ITIMER_REAL, seconds)


def _worker_plugin_class():
    from distributed.diagnostics.plugin import WorkerPlugin

    class FmuCleanup(WorkerPlugin):
        """Removes a worker's extracted FMUs when it is terminated (SIGTERM), interrupted
        (SIGINT) or closed (its nanny's close, e.g. after Ctrl-C or SIGTERM reached the
        client alone: the nanny may SIGKILL it before it exits)."""

        name = "headneck-fmu-cleanup"

        def setup(self, worker):
            _remove_fmus_on_signals(worker)

        def teardown(self, worker):
            # also called when the plugin is registered again (a second Engine on the same
            # cluster): only a closing worker's folders go, never those of a live one
            from distributed.core import Status
            if worker.status in (Status.closing, Status.closing_gracefully, Status.closed):
                import logging
                from orchestrator.cosim import interrupts
                # the cluster is closing: a heartbeat that finds the scheduler gone while
                # this runs would print a traceback after headneck's own last line
                logging.getLogger("distributed").setLevel(logging.CRITICAL)
                interrupts.remove_fmu_folders()

    return FmuCleanup


TARGET_TASK_S = 0.5          # s of runs per task: the engine's cost per task is a few ms
MAX_BATCH = 1000


class Batcher:
    """Runs per task from the measured run times: one run per task until a run has been
    timed, then about ``target_s`` seconds of runs per task (median of the last 64 runs,
    robust to a worker's slow first run), at most a quarter of each worker's share of the
    runs left (so the last tasks stay short and no worker idles at the end), at least one.
    ``fixed``: always that many."""

    def __init__(self, workers, target_s=TARGET_TASK_S, fixed=None):
        import collections
        self.workers, self.target_s, self.fixed = max(1, workers), target_s, fixed
        self.times = collections.deque(maxlen=64)

    def record(self, seconds):
        self.times.extend(s for s in seconds if math.isfinite(s) and s >= 0)

    def size(self, left):
        if self.fixed is not None:
            return max(1, self.fixed)
        if not self.times:
            return 1
        per_run = statistics.median(self.times)
        want = MAX_BATCH if per_run <= 0 else int(self.target_s / per_run)
        return max(1, min(want, MAX_BATCH, left // (4 * self.workers)))


class HandedBack:
    """What :func:`run_batch` gives instead of a run's result when its worker process began
    closing (a signal removed its FMU folders, ``interrupts.remove_fmu_folders``) before or
    while the run ran: the result cannot be trusted, so the client runs it again, on
    another worker if there is one.  ``worker``: the closing worker's address (None outside
    a dask worker)."""

    def __init__(self, worker=None):
        self.worker = worker

    def __repr__(self):
        return f"HandedBack({self.worker!r})"


def _handed_back():
    try:
        from distributed import get_worker
        return HandedBack(get_worker().address)
    except (ImportError, ValueError):       # not in a dask worker
        return HandedBack()


MAX_HANDED_BACK = 3         # times a run is handed back before it is reported as an error


def run_batch(fn, batch):
    """On a worker: [(index, fn(item) or its exception, seconds)] for the (index, item) pairs
    of ``batch``, in order.  An exception is retried once (as ``retries=1`` does for a
    task); one that cannot travel back is replaced by a RuntimeError with its text.  A run
    that started or ran while the process was closing gives :class:`HandedBack`."""
    import pickle
    import time
    from orchestrator.cosim import interrupts
    out = []
    for i, item in batch:
        if interrupts.closing:
            out.append((i, _handed_back(), math.nan))
            continue
        t0 = time.perf_counter()
        try:
            value = fn(item)
        except Exception:                   # noqa: BLE001 -- once more, then report it
            try:
                value = fn(item)
            except Exception as err:        # noqa: BLE001
                value = err
                try:
                    pickle.loads(pickle.dumps(err))
                except Exception:           # noqa: BLE001
                    value = RuntimeError(f"{type(err).__name__}: {err}")
        if interrupts.closing:          # its FMU folders went while it ran: not timed
            out.append((i, _handed_back(), math.nan))
            continue
        out.append((i, value, time.perf_counter() - t0))
    return out


CONNECT_TIMEOUT = 20.0      # s to reach a --scheduler (--connect-timeout)
WORKER_TIMEOUT = 60.0       # s for a first worker to join (--worker-timeout)
START_HINT = "start one with `dask scheduler` and workers with `dask worker ADDRESS`"


def _host_port(address):
    """(host, port) of a tcp address ("tcp://HOST:PORT" or "HOST:PORT"), else None (other
    protocols, scheduler files: left to dask)."""
    scheme, sep, rest = address.rpartition("://")
    if sep and scheme != "tcp":
        return None
    host, colon, port = rest.rpartition(":")
    if not colon or not host or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def connect(address, timeout=CONNECT_TIMEOUT):
    """A dask Client on the scheduler at ``address``, within ``timeout`` seconds.

    A plain TCP connection is tried first: a refused one fails at once ("connection
    refused", naming the address) instead of after dask's retries until the timeout;
    a host that does not answer, or a listener that is not a dask scheduler, fails after
    ``timeout`` s.  Raises :class:`EngineError` (bad input, exit 1)."""
    import socket
    from distributed import Client
    timeout = float(timeout)
    where = _host_port(address)
    if where is not None:
        try:
            socket.create_connection(where, timeout=timeout).close()
        except ConnectionRefusedError:
            raise EngineError(f"--scheduler {address}: connection refused at {where[0]}:"
                              f"{where[1]} (no scheduler listens there); {START_HINT}") from None
        except socket.timeout:
            raise EngineError(f"--scheduler {address}: no answer from {where[0]}:{where[1]} "
                              f"within {timeout:g} s (--connect-timeout); {START_HINT}") from None
        except OSError as err:          # unknown host, unreachable network
            raise EngineError(f"--scheduler {address}: cannot connect to {where[0]}:{where[1]} "
                              f"({err.strerror or err}); {START_HINT}") from None
    try:
        return Client(address, timeout=f"{timeout}s")
    except (OSError, TimeoutError) as err:
        raise EngineError(f"--scheduler {address}: no dask scheduler answered within "
                          f"{timeout:g} s (--connect-timeout) ({one_line(err)}); "
                          f"{START_HINT}") from None


def one_line(err):
    return " ".join(str(err).split())[:300]


def wait_for_a_worker(client, address, timeout=WORKER_TIMEOUT):
    """Return once the scheduler has a worker; EngineError ("no workers joined") after
    ``timeout`` seconds."""
    if client.scheduler_info(n_workers=-1)["workers"]:
        return
    try:
        client.wait_for_workers(1, timeout=float(timeout))
    except (TimeoutError, OSError):
        raise EngineError(f"--scheduler {address}: no workers joined within {float(timeout):g} s "
                          f"(--worker-timeout); start workers with `dask worker {address}`") \
            from None


class Engine:
    """A dask client on a local or existing cluster, ready for headneck jobs.

    ``workers``: processes of the LocalCluster (default: ``os.cpu_count()``);
    ``scheduler``: address of an existing scheduler (``workers`` is then ignored);
    ``connect_timeout``: seconds to reach it (:func:`connect`); ``worker_timeout``:
    seconds for a first worker to join (:func:`wait_for_a_worker`).
    Use as a context manager; :meth:`as_completed` and :meth:`map` run jobs.
    """

    def __init__(self, workers=None, scheduler=None, *, check=True, log=lambda *a: None,
                 connect_timeout=CONNECT_TIMEOUT, worker_timeout=WORKER_TIMEOUT):
        import logging
        import dask
        from distributed import LocalCluster
        self.cluster = None
        self.worker_timeout = float(worker_timeout)
        # the workers' statistical profiler keeps a call tree per second for an hour
        # (~15 KiB per short run here: RSS grew for the whole first hour); headneck's jobs
        # do not need it, and it samples the running thread every 10 ms
        dask.config.set({"distributed.scheduler.allowed-failures": 1,
                         "distributed.worker.profile.enabled": False})
        if scheduler:
            self.client = connect(scheduler, connect_timeout)
            self.address = scheduler
        else:
            from distributed import Client
            n = int(workers or os.cpu_count() or 1)
            if n < 1:
                raise EngineError(f"--workers {workers}: expected a positive number of processes")
            # no dashboard; the scheduler's plain HTTP routes on a free port, not on 8787
            # (which another cluster on the machine may hold: a warning otherwise)
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.ERROR,
                                        scheduler_kwargs={"dashboard_address": ":0"})
            self.client = Client(self.cluster)
            self.address = self.cluster.scheduler_address
        try:
            self.workers = self.check_workers(log) if check else []
            self.client.register_plugin(_worker_plugin_class()())
        except BaseException:
            self.close()
            raise

    @property
    def n_workers(self):
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def check_workers(self, log=lambda *a: None):
        """Every worker's :func:`worker_report`; EngineError when a worker cannot run jobs."""
        wait_for_a_worker(self.client, self.address, self.worker_timeout)
        reports = self.client.run(_probe_function(),
                                  {"code": code_digest(), "fmus": source_digests()})
        bad = [f"worker {addr} ({r['host']}, {r['python']}): {r['error']}"
               for addr, r in reports.items() if r.get("error")]
        if bad:
            raise EngineError("the cluster cannot run headneck:\n  " + "\n  ".join(bad))
        for addr, r in reports.items():
            log(f"worker {addr}: headneck {r['version']} in {r['root']}")
        return list(reports.values())

    def as_completed(self, fn, items, *, key="headneck", batch="auto", target_s=TARGET_TASK_S,
                     in_flight=None):
        """Run ``fn(item)`` for each item on the cluster; yield (index, result) per item as
        runs finish (a batch's runs when the batch returns).  A job whose exception escaped
        ``fn`` (twice: it is retried once) or whose worker died twice yields (index,
        exception).  A run handed back by a closing worker (:class:`HandedBack`) is run
        again first, at most :data:`MAX_HANDED_BACK` times, then yielded as an
        :class:`EngineError`.

        ``batch``: runs per task, or "auto" (see :class:`Batcher`: single runs first, then
        batches of about ``target_s`` seconds); ``in_flight``: tasks submitted and not yet
        returned, at most (default 2 per worker), so a million-run study holds a few
        futures, not a million.  A batch whose worker died twice is rerun one run per task,
        one task at a time, so only the run that kills its worker is reported as
        ``KilledWorker``."""
        from distributed import KilledWorker, as_completed
        import collections
        import uuid
        items = items if isinstance(items, collections.abc.Sequence) else list(items)
        tag = uuid.uuid4().hex[:8]
        workers = max(1, self.n_workers)
        sizer = Batcher(workers, target_s=target_s, fixed=None if batch == "auto" else int(batch))
        limit = int(in_flight or 2 * workers)
        todo = collections.deque(range(len(items)))
        singly = collections.deque()            # runs of a batch whose worker died
        futures = {}
        done = as_completed()
        seq = itertools.count()
        handed_back = collections.Counter()
        again = collections.deque()             # runs handed back by closing workers
        self.stats = {"runs": len(items), "tasks": 0, "largest_batch": 0, "most_in_flight": 0,
                      "handed_back": 0}

        def submit(indices):
            fut = self.client.submit(run_batch, fn, [(i, items[i]) for i in indices], retries=1,
                                     pure=False, key=f"{key}-{tag}-{next(seq)}")
            futures[fut.key] = (indices, fut)
            done.add(fut)
            self.stats["tasks"] += 1
            self.stats["largest_batch"] = max(self.stats["largest_batch"], len(indices))
            self.stats["most_in_flight"] = max(self.stats["most_in_flight"], len(futures))

        def top_up():
            while len(futures) < limit and (singly or again or todo):
                if singly:
                    # one at a time, alone: a run that kills its worker must not take a
                    # finished, not yet gathered result of another task down with it
                    if not futures:
                        submit([singly.popleft()])
                    return
                queue = again or todo           # runs handed back first
                n = min(sizer.size(len(queue)), len(queue))
                submit([queue.popleft() for _ in range(n)])

        top_up()
        try:
            for fut in done:
                indices, _ = futures.pop(fut.key)
                try:
                    out = fut.result()
                except KilledWorker as err:
                    if len(indices) > 1:
                        singly.extend(indices)
                        out = []
                    else:
                        out = [(indices[0], err, math.nan)]
                except Exception as err:          # noqa: BLE001 -- the caller records it
                    out = [(i, err, math.nan) for i in indices]
                # gathered: a result still referenced here is one the scheduler recomputes
                # when its worker dies while this generator waits for the caller
                fut.release()
                rows = []
                for i, value, _ in out:
                    if isinstance(value, HandedBack):
                        handed_back[i] += 1
                        self.stats["handed_back"] += 1
                        if handed_back[i] <= MAX_HANDED_BACK:
                            again.append(i)
                            continue
                        value = EngineError(
                            f"run {i} was handed back {handed_back[i]} times by workers that "
                            f"were closing (a signal reached them; the last {value.worker}); "
                            "not run again")
                    rows.append((i, value))
                sizer.record([s for _, _, s in out])
                top_up()                         # the workers' next tasks before our rows
                yield from rows
        finally:
            for _, fut in futures.values():     # left when the caller stops early
                fut.cancel()

    def map(self, fn, items):
        """[fn(item) for item in items] on the cluster, in order (exceptions re-raised)."""
        items = list(items)
        out = [None] * len(items)
        for i, value in self.as_completed(fn, items):
            if isinstance(value, BaseException):
                raise value
            out[i] = value
        return out

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@contextlib.contextmanager
def using_engine(engine=None, workers=None, scheduler=None, connect_timeout=None,
                 worker_timeout=None):
    """``engine`` itself (left open), or a new :class:`Engine` closed afterwards (the
    timeouts: see :class:`Engine`; None: the defaults)."""
    if engine is not None:
        yield engine
        return
    with Engine(workers=workers, scheduler=scheduler,
                connect_timeout=CONNECT_TIMEOUT if connect_timeout is None else connect_timeout,
                worker_timeout=WORKER_TIMEOUT if worker_timeout is None else worker_timeout) as eng:
        yield eng
