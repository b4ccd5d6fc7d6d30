"""argparse value types shared by the ``pfhdp`` subcommands (one-line errors, exit code 2)."""

from __future__ import annotations

import argparse
import math
import os
import sys

__all__ = ["add_device_option", "add_run_options", "bounded_float", "cpu_count", "cpus_arg",
           "device_arg", "finite_float", "positive_float", "positive_int", "rationality",
           "seed_int"]

#: seeds are 64-bit signed integers (torch generators, CSV and JSON readers all take them)
SEED_MIN, SEED_MAX = -(1 << 63), (1 << 63) - 1


def positive_int(text: str) -> int:
    """An integer ≥ 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def cpu_count() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def cpus_arg(flag: str):
    """A type for a count of threads or workers (``flag`` names it): a positive integer,
    capped at :func:`cpu_count` with a one-line warning on stderr (more threads than CPUs
    only contend: ``--threads 1000`` ran 10× slower, ``--workers 1000`` took 7 GB more)."""
    def parse(text: str) -> int:
        v = positive_int(text)
        cap = cpu_count()
        if v > cap:
            print(f"pfhdp: warning: {flag} {v} is more than the {cap} CPUs of this machine; "
                  f"using {cap}", file=sys.stderr)
            return cap
        return v

    return parse


def seed_int(text: str) -> int:
    """An integer in the 64-bit signed range."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed, got {text!r}") from None
    if not SEED_MIN <= v <= SEED_MAX:
        raise argparse.ArgumentTypeError(
            f"seeds must lie in [-2**63, 2**63 - 1], got {text!r}")
    return v


def positive_float(text: str) -> float:
    """A finite number > 0."""
    v = finite_float(text, what="a positive number")
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def finite_float(text: str, what: str = "a finite number") -> float:
    """A finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return v


def bounded_float(lo: float, hi: float, *, open_lo: bool = False, why: str = ""):
    """A type for a number in [lo, hi] (``(lo, hi]`` with ``open_lo``)."""
    def parse(text: str) -> float:
        v = finite_float(text)
        if v > hi or v < lo or (open_lo and v == lo):
            left = "(" if open_lo else "["
            raise argparse.ArgumentTypeError(
                f"expected a number in {left}{lo:g}, {hi:g}]{why}, got {text!r}")
        return v

    return parse


def rationality(text: str) -> float:
    """A rationality β: a number in (0, MAX_RATIONALITY]."""
    from ._numerics import MAX_RATIONALITY  # (torch: imported when a β is parsed)

    v = positive_float(text)
    if v > MAX_RATIONALITY:
        raise argparse.ArgumentTypeError(
            f"β = {text} is too large: above {MAX_RATIONALITY:g} the human is already "
            f"deterministic and β · Q overflows; give β ≤ {MAX_RATIONALITY:g}")
    return v


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """``--threads N`` and ``--force``, shared by the subcommands that compute."""
    parser.add_argument("--threads", type=cpus_arg("--threads"), default=None,
                        help="torch intra-op threads (default: the environment variable "
                             "PFHDP_NUM_THREADS, else 1 for small workloads)")
    parser.add_argument("--force", action="store_true",
                        help="run even when the estimated memory or time is above the limit")


def device_arg(text: str):
    """A torch device available on this machine (``cpu``, ``cuda``, ``cuda:N``, ``mps``),
    checked when the arguments are parsed, before any computation."""
    from .devices import canonical_device, device_problem

    problem = device_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(f"{text}: {problem}")
    return canonical_device(text)


def add_device_option(parser: argparse.ArgumentParser) -> None:
    """``--device``, for the subcommands that compute."""
    parser.add_argument("--device", type=device_arg, default=None,
                        help="where to compute: cpu (default), cuda, cuda:N or mps; the "
                             "same seeds give the same random draws on every device")
