"""Running a benchmark script of ``benchmarks/`` in this process (its smoke mode) for the
tests: loaded by path, with torch's thread count restored afterwards."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def run_benchmark(name: str, *args: str) -> int:
    """``benchmarks/<name>.py``'s ``main(list(args))``; returns its exit code."""
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    threads = torch.get_num_threads()
    try:
        return mod.main(list(args))
    finally:
        torch.set_num_threads(threads)
