"""Checks that a run follows its device, usable on a machine without a GPU.

Two tools:

- :class:`FactoryAudit`, a ``TorchFunctionMode`` that sees every tensor factory call
  (``torch.zeros``, ``torch.arange``, ``torch.tensor``, …) made from the library's own
  code while it is active and records those without an explicit ``device=``. Such a call
  makes a CPU tensor whatever device the run asked for, so on a GPU it either fails with
  a device mismatch or silently computes on the CPU; on a CPU-only machine it is
  invisible except through this audit.
- :func:`tensors_of`, a walk over an object's attributes (dataclasses, named tuples,
  dicts, lists, ``nn.Module`` buffers) yielding every tensor with its attribute path, to
  assert that a built and run model holds its tensors on the requested device.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import torch
from torch import nn
from torch.overrides import TorchFunctionMode

import pfhdp_torch

PACKAGE_DIR = str(Path(pfhdp_torch.__file__).resolve().parent)

#: factories whose result is on the default device (the CPU) unless ``device=`` is given
FACTORIES = {
    torch.zeros, torch.ones, torch.full, torch.empty, torch.arange, torch.eye,
    torch.linspace, torch.logspace, torch.rand, torch.randn, torch.randint,
    torch.randperm, torch.empty_strided, torch.scalar_tensor,
}
#: factories that copy their data's device when the data is already a tensor
DATA_FACTORIES = {torch.tensor, torch.as_tensor}


class FactoryAudit(TorchFunctionMode):
    """Record the library's tensor factory calls without ``device=`` (see module doc).

    Attributes:
        missing: ``["file:line name", …]`` of the calls without a device, in call order.
        calls: how many factory calls of the library were seen.
    """

    def __init__(self):
        super().__init__()
        self.missing: list[str] = []
        self.calls = 0

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in FACTORIES or func in DATA_FACTORIES:
            frame = sys._getframe(1)
            where = frame.f_code.co_filename
            if where.startswith(PACKAGE_DIR):
                self.calls += 1
                from_tensor = (func in DATA_FACTORIES and args
                               and isinstance(args[0], torch.Tensor))
                if kwargs.get("device") is None and not from_tensor:
                    rel = Path(where).relative_to(Path(PACKAGE_DIR).parent)
                    self.missing.append(f"{rel}:{frame.f_lineno} {func.__name__}")
        return func(*args, **kwargs)

    @property
    def report(self) -> str:
        """The distinct call sites without a device, one per line."""
        return "\n".join(dict.fromkeys(self.missing))


_WALKED = ("pfhdp_torch", "pyro", "torch.distributions", "device_audit")


def tensors_of(obj, path: str = "", seen: set | None = None, depth: int = 8):
    """Yield ``(attribute path, tensor)`` for every tensor reachable from ``obj``."""
    seen = set() if seen is None else seen
    if id(obj) in seen or depth < 0:
        return
    seen.add(id(obj))
    if isinstance(obj, torch.Tensor):
        yield path, obj
        return
    if isinstance(obj, (str, bytes, int, float, bool, type(None), torch.Generator,
                        torch.dtype, torch.device, Path)) or callable(obj) and not hasattr(
                            obj, "__dict__"):
        return
    if isinstance(obj, nn.Module):
        for name, t in [*obj.named_buffers(recurse=False),
                        *obj.named_parameters(recurse=False)]:
            yield f"{path}.{name}", t
    items = []
    if isinstance(obj, dict):
        items += [(f"{path}[{k!r}]", v) for k, v in obj.items()]
    elif isinstance(obj, (list, tuple)):
        items += [(f"{path}[{i}]", v) for i, v in enumerate(obj)]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        items += [(f"{path}.{f.name}", getattr(obj, f.name)) for f in dataclasses.fields(obj)]
    elif hasattr(obj, "__dict__") and type(obj).__module__.startswith(_WALKED):
        items += [(f"{path}.{k}", v) for k, v in vars(obj).items()]
    for p, v in items:
        yield from tensors_of(v, p, seen, depth - 1)
