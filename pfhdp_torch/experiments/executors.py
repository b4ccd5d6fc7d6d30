"""Where the units of ``pfhdp reproduce`` and ``pfhdp sweep`` run: in this process, one
after another (:class:`~.runner.LocalExecutor`, the default), or as Ray tasks on a local
Ray runtime or a cluster (:class:`RayExecutor`, the optional extra ``pfhdp-torch[ray]``).

An executor only computes: every task returns its unit's CSV as bytes
(:func:`~.runner.compute_unit`), and the caller (:func:`~.runner.run_units`) writes every
file and decides what to reuse. Workers therefore need no shared file system,
and a unit's bytes do not depend on where it ran: each task sets torch to one thread
(:func:`pfhdp_torch.threads.configure_threads`) and every episode draws only from its own
seeded generator.

A unit that raises is reported with its exception and the other units go on; Ctrl-C (or
any exception in the caller) cancels the units still queued or running.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence

from ..config import ModelConfig
from ..errors import PFHDPError
from .figures import Unit
from .runner import GameCache, LocalExecutor, UnitJob, UnitResult, compute_unit

__all__ = [
    "EXECUTORS",
    "ExecutorError",
    "RayExecutor",
    "make_executor",
]

#: the names of ``--executor``
EXECUTORS = ("local", "ray")
#: seconds to wait for a TCP connection to a cluster's address before giving up
CONNECT_TIMEOUT_S = 10.0
#: task resources understood by :class:`RayExecutor` (``[resources]`` of a sweep spec)
TASK_RESOURCES = ("num_cpus", "num_gpus", "memory")


class ExecutorError(PFHDPError, RuntimeError):
    """An executor cannot be used: Ray is not installed, or its runtime did not start or
    cannot be reached; the message names the flag or setting to change."""


# ------------------------------------------------------------------ Ray
_WORKER_CACHE = None


def _ray_task(unit: Unit, cfg: ModelConfig, seeds: list[int]) -> UnitResult:
    """The body of a Ray task: one unit, with a cache of games per worker process."""
    global _WORKER_CACHE
    if _WORKER_CACHE is None:
        _WORKER_CACHE = GameCache(max_games=4)
    return compute_unit(unit, cfg, seeds, cache=_WORKER_CACHE)


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise ExecutorError(
            "--executor ray needs Ray, which is not installed: pip install "
            f"'pfhdp-torch[ray]' (or run with --executor local) ({exc})") from None
    return ray


def _check_reachable(address: str) -> None:
    """Fail fast (instead of Ray's long retries) when ``host:port`` takes no connection."""
    if address in ("auto", "local"):
        return
    hostport = address.split("://", 1)[-1].rstrip("/")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ExecutorError(f"--address {address!r}: expected HOST:PORT (e.g. 10.0.0.5:6379, "
                            "ray://HOST:10001) or 'auto'")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise ExecutorError(f"--address {address!r}: cannot reach a Ray cluster there "
                            f"({exc.strerror or exc}); is `ray start --head` running and "
                            "the port open?") from None


class RayExecutor:
    """Run every unit as a Ray task (all submitted at once; Ray runs as many together as
    the cluster has resources for).

    Args:
        address: a cluster's address (``HOST:PORT``, ``ray://HOST:PORT`` or ``"auto"``);
            ``None`` starts a local Ray runtime with ``workers`` CPUs. When Ray is already
            initialised in this process it is used as it is (and left running).
        workers: CPUs of the local runtime (default: the cores this process may use).
        resources: per task, ``num_cpus`` (default 1), ``num_gpus``, ``memory`` (bytes).
    """

    name = "ray"

    def __init__(self, *, address: str | None = None, workers: int | None = None,
                 resources: Mapping[str, float] | None = None):
        self.address = address
        self.workers = workers
        self.resources = {"num_cpus": 1, **(resources or {})}
        unknown = set(self.resources) - set(TASK_RESOURCES)
        if unknown:
            raise ExecutorError(f"unknown task resources {sorted(unknown)}; "
                                f"expected {', '.join(TASK_RESOURCES)}")
        self._ray = None
        self._started = False

    def __enter__(self) -> RayExecutor:
        ray = self._ray = _import_ray()
        if self.address is not None:
            _check_reachable(self.address)
        if not ray.is_initialized():
            self._start(ray)
        try:
            self._check_feasible(ray)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _start(self, ray) -> None:
        kw = {"include_dashboard": False, "logging_level": logging.WARNING,
              "log_to_driver": False}
        if self.address is None:
            n = self.workers or len(os.sched_getaffinity(0))
            kw.update(address="local", num_cpus=n)
        else:
            kw.update(address=self.address)
        # Ray's runtime installs its own handlers of SIGTERM and SIGINT in this process (a
        # C++ one that prints a stack dump and kills the process): the caller's handlers
        # are put back, so SIGTERM stays one line and exit 143 (cli.main), and the
        # executor's own exit shuts Ray down
        main = threading.current_thread() is threading.main_thread()
        handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)} \
            if main else {}
        try:
            ray.init(**kw)
        except Exception as exc:  # noqa: BLE001 — Ray raises many kinds here
            where = f"the cluster at --address {self.address}" if self.address else \
                "a local Ray runtime"
            raise ExecutorError(f"could not start or join {where}: "
                                f"{type(exc).__name__}: {exc}") from exc
        finally:
            for sig, handler in handlers.items():
                if handler is not None:  # (None: a handler not set from Python)
                    signal.signal(sig, handler)
        self._started = True

    def _check_feasible(self, ray) -> None:
        """A task that no node can hold would wait forever: refuse it now."""
        names = {"num_cpus": "CPU", "num_gpus": "GPU", "memory": "memory"}
        nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
        for key, want in self.resources.items():
            have = max((n.get(names[key], 0) for n in nodes), default=0)
            if want > have:
                unit = " bytes" if key == "memory" else ""
                raise ExecutorError(
                    f"each unit asks for {key} = {want:g}{unit} ([resources] of the sweep "
                    f"spec or --task-cpus), but no node of the Ray cluster has more than "
                    f"{have:g}{unit}; it would never start (--workers sizes a local runtime)")

    def __exit__(self, *exc) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False

    def describe(self) -> dict:
        ray = self._ray
        cpus = ray.cluster_resources().get("CPU") if ray and ray.is_initialized() else None
        return {"executor": "ray", "address": self.address, "cluster_cpus": cpus,
                "task_resources": self.resources}

    def map_units(self, jobs: Sequence[UnitJob], seeds: Sequence[int], *,
                  progress: Callable[[int], None] | None = None
                  ) -> Iterator[tuple[UnitJob, UnitResult | Exception]]:
        """``(job, result or exception)`` in the order the tasks finish; ``progress(n)``
        is called with a unit's steps when it finishes."""
        ray = self._ray
        if ray is None:
            raise RuntimeError("use RayExecutor as a context manager (with …:)")
        task = ray.remote(_ray_task).options(**self.resources)
        seeds = [int(s) for s in seeds]
        refs = {task.remote(job.unit, job.cfg, seeds): job for job in jobs}
        pending = list(refs)
        try:
            while pending:
                # a short timeout keeps Ctrl-C responsive while waiting
                done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
                for ref in done:
                    job = refs[ref]
                    try:
                        res = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:  # the unit raised
                        yield job, exc.cause if isinstance(exc.cause, Exception) else exc
                        continue
                    except ray.exceptions.RayError as exc:  # its worker died, …
                        yield job, exc
                        continue
                    if progress is not None:
                        progress(job.unit.steps)
                    yield job, res
        finally:  # Ctrl-C, or the caller stopped: nothing keeps running behind our back
            for ref in pending:  # queued tasks are dropped, running ones interrupted
                ray.cancel(ref)


def make_executor(name: str = "local", *, address: str | None = None,
                  workers: int | None = None,
                  resources: Mapping[str, float] | None = None):
    """The executor of ``--executor name`` (use it as a context manager).

    Raises:
        ExecutorError: an unknown name, or Ray settings given to the local executor.
    """
    if name == "local":
        if address is not None:
            raise ExecutorError("--address needs --executor ray")
        if workers not in (None, 1):
            raise ExecutorError("--workers needs --executor ray (the local executor runs "
                                "one unit at a time)")
        return LocalExecutor()
    if name == "ray":
        if address is not None and workers is not None:
            raise ExecutorError("--workers sizes a local Ray runtime; with --address the "
                                "cluster has its own workers (size tasks with [resources] "
                                "or --task-cpus)")
        return RayExecutor(address=address, workers=workers, resources=resources)
    raise ExecutorError(f"unknown executor {name!r}; choose one of {', '.join(EXECUTORS)}")
