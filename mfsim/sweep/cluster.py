"""Dask clusters for mfsim: a ``LocalCluster`` sized to the machine, or a running scheduler.

:class:`DaskPool` is the one way mfsim (``mfsim sweep``, ``mfsim extract --workers``,
``scripts/validate.py --workers``) hands work to Dask. Every task it submits runs with a fixed
numba thread count, so that worker processes times threads never exceeds the cores:

* ``DaskPool(workers=N, threads_per_worker=T)`` starts a ``LocalCluster`` of N worker
  *processes* (numba's kernels run their own threads; a Dask worker runs one task at a time),
  each task on T numba threads. Left out, N and T fill the machine's cores, with no more
  workers than there are tasks.
* ``DaskPool(scheduler="tcp://host:8786")`` connects to a running scheduler (``dask
  scheduler`` and ``dask worker``, dask-jobqueue, dask-kubernetes). Its workers should run one
  task each (``dask worker --nthreads 1``); a task's numba threads are
  ``threads_per_worker`` if given, else its host's cores shared among the Dask threads on that
  host, as counted when the pool connected.

Ctrl-C: :meth:`DaskPool.request_stop` tells every worker to stop its tasks; a task polls
:func:`stop_requested` (``mfsim sweep``'s runs do after every step, then write a checkpoint).
Workers of a local cluster also catch the terminal's SIGINT themselves and do the same, instead
of dying mid-step.
"""

from __future__ import annotations

import itertools
import logging
import os
import signal
import threading
import uuid
from typing import Any, Callable, Iterable

from mfsim.errors import InputError

INSTALL_HINT = "pip install 'mfsim[dask]'"


def require_dask():
    """Import ``distributed``, or raise :class:`InputError` saying how to install it."""
    try:
        import dask  # noqa: F401
        import distributed
    except ImportError:
        raise InputError(
            f"this needs Dask (the dask and distributed packages), which is not "
            f"installed; install it with: {INSTALL_HINT}"
        ) from None
    return distributed


def machine_cores() -> int:
    """Cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def local_shape(
    cores: int, tasks: int | None, workers: int | None, threads: int | None
) -> tuple[int, int]:
    """(worker processes, numba threads per task) for a local cluster on ``cores`` cores.

    Given values are kept (InputError if workers x threads exceeds the cores); a missing one
    fills the cores, with no more workers than ``tasks``.
    """
    for name, v in (("--workers", workers), ("--threads-per-worker", threads)):
        if v is not None and v < 1:
            raise InputError(f"{name} {v}: must be at least 1")
    if workers is None and threads is None:
        workers = max(1, min(cores, tasks if tasks else cores))
    if workers is None:
        workers = max(1, min(cores // threads, tasks if tasks else cores))
    if threads is None:
        threads = max(1, cores // workers)
    if workers * threads > cores:
        what = (
            f"--workers {workers} x --threads-per-worker {threads} = {workers * threads} threads"
            if threads > 1
            else f"--workers {workers}"
        )
        raise InputError(f"{what}: more than the {cores} cores of this machine")
    return workers, threads


# --------------------------------------------------------------------- worker side
# These run inside the worker processes (module globals there, not in the client).
_STOP: dict = {"all": None, "tokens": {}}
_CURRENT = threading.local()


def stop_requested() -> int | None:
    """Inside a task: the signal number (SIGINT) if its pool asked it to stop, else None."""
    sig = _STOP["all"]
    if sig is not None:
        return sig
    return _STOP["tokens"].get(getattr(_CURRENT, "token", None))


def _request_stop(token: str, signum: int) -> None:
    _STOP["tokens"][token] = int(signum)


def _install_sigint() -> bool:
    """In a local worker's main thread: SIGINT (the terminal's Ctrl-C reaches every process of
    the group) asks the running task to stop after its step; a second one interrupts."""
    if threading.current_thread() is not threading.main_thread():
        return False
    previous = signal.getsignal(signal.SIGINT)

    def handler(signum, frame):
        if _STOP["all"] is not None and callable(previous):
            previous(signum, frame)
        _STOP["all"] = signum

    signal.signal(signal.SIGINT, handler)
    return True


def _host_threads(threads) -> int:
    """Numba threads for a task on this worker: an int, or a {host: threads} dict (hosts that
    joined later: their cores over this worker's Dask threads)."""
    if isinstance(threads, int):
        return threads
    try:
        from distributed import get_worker
        from distributed.comm import get_address_host

        w = get_worker()
        host = get_address_host(w.address)
        if host in threads:
            return threads[host]
        return max(1, machine_cores() // max(1, w.state.nthreads))
    except (ImportError, ValueError, AttributeError):
        return 1


def _call(threads, token: str, fn: Callable, args: tuple, kwargs: dict):
    """Run ``fn(*args, **kwargs)`` in a task with its numba thread count set."""
    import os

    import numba

    # numba re-reads NUMBA_NUM_THREADS at every compile and refuses a value other than the
    # pool's: keep the variable at the count this worker's pool was started with
    os.environ["NUMBA_NUM_THREADS"] = str(numba.config.NUMBA_NUM_THREADS)
    n = max(1, min(_host_threads(threads), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)  # per calling thread, so it is set in the task's own thread
    _CURRENT.token = token
    try:
        return fn(*args, **kwargs)
    finally:
        _CURRENT.token = None


def _worker_cores() -> int:
    return machine_cores()


# --------------------------------------------------------------------- client side
class DaskPool:
    """A Dask client whose tasks run with a fixed numba thread count (see the module doc).

    Use as a context manager; ``close()`` shuts down a cluster it started (not a scheduler it
    connected to). ``tasks``: how many tasks will be submitted (sizes a local cluster).
    ``log``: a callable for one-line status messages.
    """

    def __init__(
        self,
        scheduler: str | None = None,
        workers: int | None = None,
        threads_per_worker: int | None = None,
        tasks: int | None = None,
        log: Callable[[str], None] | None = None,
        connect_timeout: float = 30.0,
    ):
        distributed = require_dask()
        say = log or (lambda msg: None)
        if scheduler is not None and workers is not None:
            raise InputError(
                "--scheduler and --workers: give one of them (--workers sizes a "
                "local cluster; a scheduler has its own workers)"
            )
        if threads_per_worker is not None and threads_per_worker < 1:
            raise InputError(f"--threads-per-worker {threads_per_worker}: must be at least 1")
        self.token = uuid.uuid4().hex
        self._keys = itertools.count()
        self.cluster = None
        self.local = scheduler is None
        if self.local:
            cores = machine_cores()
            n, t = local_shape(cores, tasks, workers, threads_per_worker)
            self.cluster = distributed.LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
                env={"NUMBA_NUM_THREADS": str(t)},
            )
            self.client = distributed.Client(self.cluster)
            self.client.run(_install_sigint)
            self.threads: Any = t
            self.n_workers = n
            say(f"local Dask cluster: {n} worker process(es) x {t} thread(s) on {cores} cores")
        else:
            try:
                self.client = distributed.Client(scheduler, timeout=connect_timeout)
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
            info = self.client.scheduler_info(n_workers=-1)["workers"]
            self.n_workers = len(info)
            if threads_per_worker is not None:
                self.threads = threads_per_worker
            else:
                self.threads = self._host_shares(info)
            busy = [a for a, w in info.items() if w.get("nthreads", 1) > 1]
            if busy:
                say(
                    f"warning: {len(busy)} worker(s) run several tasks at once; start them with "
                    "--nthreads 1 (numba kernels run their own threads)"
                )
            say(f"Dask scheduler {scheduler}: {self.n_workers} worker(s)")

    def _host_shares(self, info: dict) -> dict:
        """{host: its cores // the Dask threads on it}, from the workers connected now."""
        from distributed.comm import get_address_host

        cores = self.client.run(_worker_cores) if info else {}
        threads: dict[str, int] = {}
        host_cores: dict[str, int] = {}
        for addr, w in info.items():
            host = get_address_host(addr)
            threads[host] = threads.get(host, 0) + int(w.get("nthreads", 1))
            host_cores[host] = max(host_cores.get(host, 1), int(cores.get(addr, 1)))
        return {host: max(1, host_cores[host] // threads[host]) for host in threads}

    # ---- submitting
    def submit(self, fn: Callable, *args, key: str | None = None, **kwargs):
        """Submit ``fn(*args, **kwargs)`` as one task; returns its Dask future."""
        name = key or getattr(fn, "__name__", "task")
        return self.client.submit(
            _call,
            self.threads,
            self.token,
            fn,
            args,
            kwargs,
            key=f"mfsim-{name}-{next(self._keys)}-{self.token[:8]}",
            pure=False,
        )

    def map(
        self, fn: Callable, items: Iterable, *, progress: bool = False, desc: str = "tasks"
    ) -> list:
        """``[fn(*item) for item in items]`` across the workers (an item that is not a tuple is
        one argument); results in order. The first failure is raised once every task has
        ended."""
        calls = [(fn, it if isinstance(it, tuple) else (it,), {}) for it in items]
        return self.run_calls(calls, progress=progress, desc=desc)

    def run_calls(
        self,
        calls: list[tuple[Callable, tuple, dict]],
        *,
        progress: bool = False,
        desc: str = "tasks",
    ) -> list:
        """Each ``(fn, args, kwargs)`` as one task; results in order (see :meth:`map`)."""
        from distributed import as_completed
        from tqdm import tqdm

        futures = [self.submit(fn, *a, **kw) for fn, a, kw in calls]
        index = {f.key: i for i, f in enumerate(futures)}
        out: list = [None] * len(futures)
        first_error = None
        with tqdm(
            total=len(futures),
            unit="task",
            desc=desc,
            disable=not progress,
            dynamic_ncols=True,
            leave=False,
        ) as bar:
            try:
                for fut in as_completed(futures):
                    try:
                        out[index[fut.key]] = fut.result()
                    except Exception as exc:  # noqa: BLE001 - reported after the others end
                        first_error = first_error or exc
                    bar.update(1)
            except KeyboardInterrupt:
                self.client.cancel(futures)
                raise
        if first_error is not None:
            raise first_error
        return out

    def request_stop(self, signum: int = signal.SIGINT) -> None:
        """Ask the tasks submitted so far to stop (they poll :func:`stop_requested`; those not
        started yet return at once); tasks submitted later run normally."""
        token, self.token = self.token, uuid.uuid4().hex
        try:
            self.client.run(_request_stop, token, int(signum))
        except Exception:  # noqa: BLE001 - a worker gone already has nothing to stop
            pass

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()

    def __enter__(self) -> "DaskPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
