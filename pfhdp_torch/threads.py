"""How many intra-op threads torch uses for a run.

PFHDP's tensors are small (a step of ChefWorld 10 × 6 with N_b = 100 touches ~10⁶
numbers in a few hundred small kernels), and torch's intra-op parallelism then costs more
than it gains. On the 2-core development machine (shared, so the times vary), 100 steps of
ChefWorld 10 × 6, one seed, took 7–27 s with torch's default two threads against 0.6–1.5 s
with one (``benchmarks/bench_threads.py``), and at depth 2 (≈ 2 · 10⁷ numbers per step)
4 steps took 7.7–9.5 s against 2.7–2.8 s. So by default a run uses one thread unless one
step handles more than :data:`PARALLEL_ABOVE` numbers (a bound above every workload
measured; no measurement shows where more threads start to pay).

Precedence: an explicit count (``--threads N``), then the environment variable
``PFHDP_NUM_THREADS``, then the choice by workload (:func:`choose_num_threads`).
"""

from __future__ import annotations

import os

import torch

from .errors import PFHDPError

__all__ = ["ENV_VAR", "PARALLEL_ABOVE", "choose_num_threads", "configure_threads",
           "requested_threads"]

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


_TORCH_DEFAULT = torch.get_num_threads()
