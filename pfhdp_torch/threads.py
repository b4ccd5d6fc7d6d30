"""How many intra-op threads torch uses for a run.

PFHDP's tensors are small (a step of ChefWorld 10 × 6 with N_b = 100 touches ~10⁶
numbers in a few hundred small kernels), and torch's intra-op parallelism then costs more
than it gains. On the 2-core development machine (shared, so the times vary), 100 steps of
ChefWorld 10 × 6, one seed, took 7–27 s with torch's default two threads against 0.6–1.5 s
with one (``benchmarks/bench_threads.py``), and at depth 2 (≈ 2 · 10⁷ numbers per step)
4 steps took 7.7–9.5 s against 2.7–2.8 s. So by default a run uses one thread unless one
step handles more than :data:`PARALLEL_ABOVE` numbers (a bound above every workload
measured; no measurement shows where more threads start to pay).

Precedence in the ``pfhdp`` commands: an explicit count (``--threads N``), then the
environment variable ``PFHDP_NUM_THREADS``, then the choice by workload
(:func:`choose_num_threads`).

The library (``import pfhdp_torch`` in a notebook or script) gets the same one thread
without the caller touching torch: the first time one of its computing modules is
imported, this module sets torch's intra-op count to one thread — once, and only when the
caller has made no thread setting of her own (:func:`caller_has_set_threads`). Whatever
the caller sets afterwards (:func:`set_threads`, ``torch.set_num_threads``) stands: the
library never changes it again. A setting applied process-wide, not around each call,
because a fit's gradients are computed by the caller's ``backward()`` outside any library
function, and on the shared 2-core machine a backward pass through the tracker ran
several times slower on torch's two threads than on one
(``python benchmarks/bench_threads.py --library``, docs/performance.md).
"""

from __future__ import annotations

import os
import sys

_TORCH_WAS_LOADED = "torch" in sys.modules  # (before the import below)

import torch  # noqa: E402

from .errors import PFHDPError  # noqa: E402

__all__ = ["CALLER_ENV_VARS", "ENV_VAR", "LIBRARY_DEFAULT", "PARALLEL_ABOVE",
           "caller_has_set_threads", "choose_num_threads", "configure_threads",
           "requested_threads", "set_threads"]

#: environment variable with the thread count
ENV_VAR = "PFHDP_NUM_THREADS"
#: numbers touched per step above which the default thread count is torch's own
PARALLEL_ABOVE = 1 << 26


class ThreadSettingError(PFHDPError, ValueError):
    """``PFHDP_NUM_THREADS`` is not a positive integer."""


def choose_num_threads(numbers_per_step: float, default: int | None = None) -> int:
    """1 for small workloads, else ``default`` (torch's count at import)."""
    default = _TORCH_DEFAULT if default is None else default
    return 1 if numbers_per_step <= PARALLEL_ABOVE else max(1, int(default))


def requested_threads(flag: int | None = None) -> int | None:
    """The explicit thread count: ``flag``, else ``PFHDP_NUM_THREADS``, else ``None``."""
    if flag is not None:
        return int(flag)
    env = os.environ.get(ENV_VAR)
    if env is None or env.strip() == "":
        return None
    try:
        v = int(env)
    except ValueError:
        v = 0
    if v < 1:
        raise ThreadSettingError(f"{ENV_VAR} must be a positive integer, got {env!r}")
    return v


def configure_threads(flag: int | None = None, *, numbers_per_step: float = 0.0) -> int:
    """Set torch's intra-op thread count for a run and return it.

    Args:
        flag: an explicit count (``--threads``), overriding everything.
        numbers_per_step: the workload's size (see :mod:`pfhdp_torch.resources`).
    """
    n = requested_threads(flag)
    if n is None:
        n = choose_num_threads(numbers_per_step)
    torch.set_num_threads(n)
    return n


def set_threads(n: int) -> None:
    """Run torch (and so every pfhdp_torch computation) on ``n`` intra-op threads.

    The documented way to choose a count for the library: the same as
    ``torch.set_num_threads(n)`` once the library is imported, with a clear error for a
    bad ``n``. The library's own default (one thread, applied once on import when the
    caller had set nothing) never overrides it.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ThreadSettingError(f"set_threads: n must be a positive integer, got {n!r}")
    torch.set_num_threads(n)


#: environment variables through which a caller chooses torch's thread count
CALLER_ENV_VARS = (ENV_VAR, "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: the library's thread count when the caller has chosen none
LIBRARY_DEFAULT = 1


def _physical_cores() -> int:
    """Physical cores among the CPUs this process may run on: torch's own default count
    (measured: ``taskset -c 0`` gives torch one thread). Linux topology files; elsewhere
    the CPU count."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1
    cores = set()
    for cpu in cpus:
        topo = f"/sys/devices/system/cpu/cpu{cpu}/topology/"
        try:
            with open(topo + "physical_package_id") as a, open(topo + "core_id") as b:
                cores.add((a.read().strip(), b.read().strip()))
        except OSError:
            return len(cpus)
    return max(1, len(cores))


def caller_has_set_threads(*, torch_was_loaded: bool = True) -> bool:
    """Whether the caller chose torch's thread count: one of :data:`CALLER_ENV_VARS` is set,
    or torch (loaded before the library, ``torch_was_loaded``) runs on a count other than
    its own default, the physical cores available to the process. A count that a caller
    set equal to that default cannot be told apart from none; choose it through
    :func:`set_threads` (after the import) or ``OMP_NUM_THREADS`` to keep it."""
    if any(os.environ.get(v, "").strip() for v in CALLER_ENV_VARS):
        return True
    return torch_was_loaded and torch.get_num_threads() != _physical_cores()


def _apply_library_default() -> None:
    """Once, on import: ``PFHDP_NUM_THREADS`` if set, else one thread unless the caller
    chose a count (:func:`caller_has_set_threads`)."""
    try:
        n = requested_threads()
    except ThreadSettingError:
        return  # the commands report it; the library leaves torch as it is
    if n is not None:
        torch.set_num_threads(n)
    elif not caller_has_set_threads(torch_was_loaded=_TORCH_WAS_LOADED):
        torch.set_num_threads(LIBRARY_DEFAULT)


#: torch's count when the library was imported, before its default was applied
_TORCH_DEFAULT = torch.get_num_threads()
_apply_library_default()
