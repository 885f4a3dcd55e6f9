"""Where cases run: a Dask ``LocalCluster`` on this machine, or any Dask scheduler by address.

:class:`DaskPool` is a context manager around a ``distributed.Client``:

* default: a ``LocalCluster`` of worker *processes* (``--workers N``, default one per CPU),
  one thread each, bound to 127.0.0.1, no dashboard;
* ``--scheduler tcp://HOST:PORT``: a client of an existing cluster; nothing else changes.
  A scheduler that does not answer within ``connect_timeout_s`` (or has no worker) is a
  usage error raised before the results directory is touched.

Worker loss (a worker process killed, crashed or out of memory while running a case) is
Dask's business: the scheduler re-runs a task whose worker died and gives up with
``KilledWorker`` once ``distributed.scheduler.allowed-failures`` workers have died running
it. The local cluster sets it to 1 (a lost case is retried once, then reported failed) and
``worker-saturation`` to 1.0 (a worker holds only the case it runs, so a dying worker takes
only that case with it). For a cluster you start yourself, give its scheduler the same two
settings (``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=1``,
``DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION=1.0``); the campaign reports the values
the scheduler actually has. Finished cases are fetched as they finish, so losing a worker
never loses a finished case.
"""

from __future__ import annotations

import logging
import os
import re
import time
from dataclasses import dataclass
from typing import Callable, Iterator

from rtctl.errors import ConfigError

LOCAL_SETTINGS = {
    "distributed.scheduler.allowed-failures": 1,
    "distributed.scheduler.worker-saturation": 1.0,
}

_ADDRESS = re.compile(r"^(?:(?P<proto>tcp|tls|inproc|ucx|ws|wss)://)?(?P<host>\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):(?P<port>\d{1,5})$")


def normalise_address(address: str) -> str:
    """``HOST:PORT`` or ``tcp://HOST:PORT`` -> ``tcp://HOST:PORT``; ConfigError otherwise."""
    m = _ADDRESS.match(address.strip())
    if not m or not 0 < int(m.group("port")) < 65536:
        raise ConfigError(f"scheduler address '{address}' must look like tcp://HOST:PORT (e.g. tcp://127.0.0.1:8786)")
    return f"{m.group('proto') or 'tcp'}://{m.group('host')}:{m.group('port')}"


@dataclass(frozen=True)
class PoolInfo:
    kind: str  # "local" | "scheduler"
    address: str
    workers: int
    allowed_failures: int | None
    worker_saturation: float | None

    def describe(self) -> str:
        where = f"LocalCluster at {self.address}" if self.kind == "local" else f"Dask scheduler {self.address}"
        retry = ("?" if self.allowed_failures is None else
                 f"a case whose worker dies is run at most {self.allowed_failures + 1} time(s)")
        return f"{where}, {self.workers} worker(s); {retry}"


@dataclass
class Outcome:
    """What became of one submitted case."""

    case_id: str
    result: object | None  # CaseResult when the case ran
    error: str  # set when Dask could not run it (worker deaths, unpicklable, ...)
    attempts: int


def _state_fn():
    """A function for ``run_on_scheduler``; nested so that cloudpickle sends it by value
    (a scheduler need not have rtctl installed)."""

    def state(dask_scheduler, keys=None):
        out = {
            "allowed_failures": getattr(dask_scheduler, "allowed_failures", None),
            "worker_saturation": getattr(dask_scheduler, "WORKER_SATURATION", None),
            "suspicious": {},
        }
        for k in keys or ():
            ts = dask_scheduler.tasks.get(k)
            if ts is not None:
                out["suspicious"][k] = ts.suspicious
        return out

    return state


class DaskPool:
    def __init__(self, *, workers: int | None = None, scheduler: str | None = None, connect_timeout_s: float = 10.0):
        if workers is not None and scheduler is not None:
            raise ConfigError("--workers sizes the local cluster; a cluster given by --scheduler has its own workers")
        if workers is not None and workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {workers}")
        self.n_workers = workers
        self.address = normalise_address(scheduler) if scheduler is not None else None
        self.connect_timeout_s = connect_timeout_s
        self.cluster = None
        self.client = None

    # -- lifecycle ---------------------------------------------------------------------
    def __enter__(self) -> "DaskPool":
        import dask
        from distributed import Client, LocalCluster

        if self.address is not None:
            try:
                self.client = Client(self.address, timeout=self.connect_timeout_s, set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise ConfigError(f"the Dask scheduler at {self.address} does not answer "
                                  f"(waited {self.connect_timeout_s:g} s: {type(exc).__name__}: {exc})") from None
            try:
                self.client.wait_for_workers(1, timeout=self.connect_timeout_s)
            except (OSError, TimeoutError):
                self.close()
                raise ConfigError(f"the Dask scheduler at {self.address} has no workers "
                                  f"(waited {self.connect_timeout_s:g} s)") from None
        else:
            n = self.n_workers or max(len(os.sched_getaffinity(0)), 1)
            with dask.config.set(LOCAL_SETTINGS):
                self.cluster = LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                    dashboard_address=None, silence_logs=logging.CRITICAL,
                )
            self.client = Client(self.cluster, set_as_default=False)
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the client and the local cluster (safe to call twice)."""
        client, cluster = self.client, self.cluster
        self.client = self.cluster = None
        for obj in (client, cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # shutting down after Ctrl-C or a lost worker: nothing left to save
                    pass

    # -- queries -----------------------------------------------------------------------
    def info(self) -> PoolInfo:
        state = self.client.run_on_scheduler(_state_fn())
        n = len(self.client.scheduler_info(n_workers=-1).get("workers", {}))
        return PoolInfo(
            "local" if self.cluster is not None else "scheduler",
            self.client.scheduler.address,
            n,
            state.get("allowed_failures"),
            state.get("worker_saturation"),
        )

    def worker_versions(self, fn: Callable[[], str]) -> dict[str, str]:
        """``fn()`` on every worker (e.g. the code version): {worker address: result}."""
        try:
            return self.client.run(fn)
        except Exception as exc:
            raise ConfigError(f"cannot run rtctl on the workers ({type(exc).__name__}: {exc}); "
                              "install rtctl on every worker") from None

    # -- running -----------------------------------------------------------------------
    def run(self, fn: Callable, requests: list, *, key: Callable[[object], str],
            stop: Callable[[], str | None], tick: Callable[[], None], poll_s: float = 0.1) -> Iterator[Outcome]:
        """Submit ``fn(request)`` for every request and yield an :class:`Outcome` per case as
        it finishes. ``stop()`` is asked between results; a non-empty reason cancels what has
        not finished. ``tick()`` is called while waiting (progress display)."""
        from distributed import as_completed

        futures = dict(zip((key(r) for r in requests), self._submit_queued(fn, requests, key)))
        ac = as_completed(list(futures.values()), loop=self.client.loop)
        try:
            while not ac.is_empty():
                if stop():
                    break
                if not ac.has_ready():
                    tick()
                    time.sleep(poll_s)
                    continue
                batch = ac.next_batch(block=False)
                suspicious = self._suspicious([f.key for f in batch])
                for f in batch:
                    out = self._outcome(f, suspicious.get(f.key, 0))
                    if out is None:  # its result was lost with a worker before we fetched it:
                        ac.add(f)  # Dask computes it again (the future is still held)
                        continue
                    yield out
                    futures.pop(f.key, None)
                    f.release()
        finally:
            left = [f for f in futures.values() if not f.done()]
            if left:
                try:
                    self.client.cancel(left, force=True)
                except Exception:
                    pass
            futures.clear()

    def _submit_queued(self, fn: Callable, requests: list, key: Callable[[object], str]) -> list:
        """Submit every case so that the scheduler queues it until a worker thread is free.

        Dask queues only "root-ish" tasks on the scheduler (``worker-saturation``); a group
        of few tasks (a small campaign, or the tail of a large one) would otherwise be sent to
        workers at once, where a worker holds several cases and its death would count against
        all of them. Marking the tasks as data producers makes them root-ish whatever their
        number (``dask._task_spec.Task(..., _data_producer=True)``, given to ``Client.get``).
        Without that API (another dask version) cases are submitted plainly.
        """
        if not requests:
            return []
        try:
            from dask._task_spec import Task

            graph = {key(r): Task(key(r), fn, r, _data_producer=True) for r in requests}
        except (ImportError, TypeError):
            return [self.client.submit(fn, r, key=key(r), pure=False) for r in requests]
        return self.client.get(graph, list(graph), sync=False)

    def _suspicious(self, keys: list[str]) -> dict[str, int]:
        try:
            return self.client.run_on_scheduler(_state_fn(), keys=keys)["suspicious"]
        except Exception:  # the attempt count is informative; never lose a result over it
            return {}

    @staticmethod
    def _outcome(f, suspicious: int) -> Outcome | None:
        """The outcome of a done future, or None if it is being computed again."""
        attempts = 1 + int(suspicious)
        if f.status in ("pending", "lost"):
            return None
        if f.status == "finished":
            return Outcome(f.key, f.result(), "", attempts)  # waits if the data is lost meanwhile
        if f.status == "cancelled":
            return Outcome(f.key, None, "cancelled", attempts)
        exc = f.exception()
        name = type(exc).__name__
        if name == "KilledWorker":  # every attempt died with its worker
            n = max(int(suspicious), getattr(exc, "allowed_failures", 0) + 1)
            return Outcome(f.key, None, f"lost: the worker running this case died {n} time(s) "
                                        f"(last worker {getattr(getattr(exc, 'last_worker', None), 'address', '?')}); "
                                        "Dask gave up on it (KilledWorker)", n)
        return Outcome(f.key, None, f"{name}: {exc}", attempts)
