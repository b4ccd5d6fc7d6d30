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


# ---------------------------------------------------------------- fake device
#: the device a :class:`FakeDevice` run claims (no real meta tensor is ever made in one)
FAKE = torch.device("meta")


class DeviceMixError(RuntimeError):
    """A CPU tensor met tensors of the fake device in one operation (a GPU would refuse)."""


class OnFakeDevice(torch.Tensor):
    """A CPU tensor that reports ``device == FAKE``: its values live in ``elem`` and every
    operation on it runs on the CPU, after a check that its tensor arguments are all on
    the fake device, with CUDA's exceptions (0-d CPU tensors, CPU index tensors of
    advanced indexing, the source of a copy)."""

    @staticmethod
    def __new__(cls, elem: torch.Tensor):
        r = torch.Tensor._make_wrapper_subclass(
            cls, elem.size(), strides=elem.stride(), storage_offset=elem.storage_offset(),
            dtype=elem.dtype, layout=elem.layout, device=FAKE,
            requires_grad=elem.requires_grad)
        if elem.device.type != "cpu":
            raise DeviceMixError(f"a {elem.device} tensor cannot stand for the fake device")
        r.elem = elem.detach()  # autograd runs on the wrapper
        return r

    def __repr__(self):
        return f"OnFakeDevice({self.elem!r})"

    @classmethod
    def __torch_dispatch__(cls, func, types, args=(), kwargs=None):
        from torch.utils._pytree import tree_flatten, tree_map

        kwargs = kwargs or {}
        aten = torch.ops.aten
        name = func.overloadpacket.__name__
        if func is aten._to_copy.default and kwargs.get("device") is not None \
                and torch.device(kwargs["device"]).type == "cpu":
            return func(args[0].elem, **kwargs)  # .cpu(), .to("cpu"): a plain CPU copy
        if kwargs.get("device") is not None and torch.device(kwargs["device"]) == FAKE:
            kwargs = {**kwargs, "device": torch.device("cpu")}  # new_zeros & co. of a wrapper
        allowed: list = []
        if name in ("index", "index_put", "index_put_"):
            allowed = [t for t in tree_flatten(args[1])[0] if isinstance(t, torch.Tensor)]
        if name in ("copy_", "copy"):  # a copy may cross devices (either way)
            allowed = [args[0], args[1]]
        # a 0-d real meta tensor is a scalar that torch's C++ code (an autograd formula:
        # where(mask, grad, 0)) put on the wrapper's claimed device; its value is lost, and
        # those formulas use 0. A wrong guess cannot pass unseen: the tests compare every
        # fake-device result with the CPU run bit for bit.
        args, kwargs = tree_map(_zero_for_meta_scalar, (args, kwargs))
        for t in tree_flatten((args, kwargs))[0]:
            if not isinstance(t, torch.Tensor) or isinstance(t, OnFakeDevice):
                continue
            if t.device.type == "meta":
                raise DeviceMixError(f"{func}: a real meta tensor (a factory the fake device "
                                     "does not intercept)")
            if t.dim() == 0 or any(t is a for a in allowed):
                continue
            raise DeviceMixError(f"{func}: a {t.device} tensor of shape {tuple(t.shape)} "
                                 f"mixed with tensors on the run's device\n{_library_stack()}")

        def unwrap(x):
            return x.elem if isinstance(x, OnFakeDevice) else x

        out = func(*tree_map(unwrap, args), **tree_map(unwrap, kwargs))
        if func._schema.is_mutable or name.endswith("_"):
            return args[0] if "out" not in kwargs else kwargs["out"]
        return tree_map(lambda x: OnFakeDevice(x) if isinstance(x, torch.Tensor) else x, out)


def _zero_for_meta_scalar(x):
    if (isinstance(x, torch.Tensor) and not isinstance(x, OnFakeDevice)
            and x.device.type == "meta" and x.dim() == 0):
        return torch.zeros((), dtype=x.dtype)
    return x


def _library_stack() -> str:
    frames = []
    f = sys._getframe(1)
    while f is not None:
        if f.f_code.co_filename.startswith(PACKAGE_DIR):
            rel = Path(f.f_code.co_filename).relative_to(Path(PACKAGE_DIR).parent)
            frames.append(f"  {rel}:{f.f_lineno} in {f.f_code.co_name}")
        f = f.f_back
    return "\n".join(frames[:6])


def _target(args, kwargs):
    """(device, rest) of a ``Tensor.to`` call: the device asked for (or None)."""
    device = kwargs.get("device")
    for a in args:
        if isinstance(a, (str, torch.device)):
            device = a
        elif isinstance(a, torch.Tensor):
            device = a.device
    return None if device is None else torch.device(device)


class FakeDevice(TorchFunctionMode):
    """Run the library on a fake device (``FAKE``) that computes on the CPU: tensors
    made with ``device=FAKE`` or moved there with ``.to(FAKE)`` are
    :class:`OnFakeDevice` tensors, and an operation that mixes one with a CPU tensor
    (other than CUDA's exceptions) raises :class:`DeviceMixError` naming the library's
    lines — what a GPU run would do, on a machine without one."""

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = dict(kwargs or {})
        if func in FACTORIES or func in DATA_FACTORIES or func in _MORE_FACTORIES:
            dev = kwargs.get("device")
            if dev is not None and torch.device(dev) == FAKE:
                kwargs["device"] = "cpu"
                data = args[0] if args and func in DATA_FACTORIES else None
                if isinstance(data, torch.Tensor):  # as data.to(device, dtype): differentiable
                    kw = {k: v for k, v in kwargs.items() if k == "dtype"}
                    if isinstance(data, OnFakeDevice):
                        return data.to(**kw) if kw else data
                    return _ToFake.apply(data.to(**kw))
                return OnFakeDevice(func(*args, **kwargs))
        if func in (torch.Tensor.to, torch.Tensor.cpu):
            self_, rest = args[0], args[1:]
            dev = torch.device("cpu") if func is torch.Tensor.cpu else _target(rest, kwargs)
            kw = {k: v for k, v in kwargs.items() if k != "device"}
            rest = tuple(a for a in rest if not isinstance(a, (str, torch.device)))
            if dev == FAKE and not isinstance(self_, OnFakeDevice):
                return _ToFake.apply(self_.to(*rest, **kw))  # a move, differentiable
            if dev is not None and dev.type == "cpu" and isinstance(self_, OnFakeDevice):
                return _FromFake.apply(self_).to(*rest, **kw)
            if dev == FAKE:  # already there: at most a cast
                return self_.to(*rest, **kw) if rest or kw else self_
        if func in (torch.Tensor.tolist, torch.Tensor.numpy) and isinstance(args[0],
                                                                           OnFakeDevice):
            return func(args[0].elem, *args[1:], **kwargs)
        if func in _ON_ELEMENTS and isinstance(args[0], OnFakeDevice):
            # composites whose C++ code makes tensors on the claimed device: run on the CPU
            return OnFakeDevice(func(args[0].elem, *args[1:], **kwargs))
        # Python numbers that torch turns into a tensor on the other argument's device
        # before dispatch (whose value a meta tensor would lose): as 0-d CPU tensors,
        # which a GPU accepts beside its own tensors
        if func is torch.Tensor.__setitem__ and isinstance(args[0], OnFakeDevice) \
                and isinstance(args[2], (int, float, bool)):
            args = (*args[:2], torch.tensor(args[2], dtype=args[0].dtype))
        if func is torch.where and len(args) == 3:
            ref = next((a for a in args[1:] if isinstance(a, torch.Tensor)), None)
            if ref is not None:
                args = (args[0], *(torch.tensor(a, dtype=ref.dtype)
                                   if isinstance(a, (int, float, bool)) else a
                                   for a in args[1:]))
        return func(*args, **kwargs)


class _ToFake(torch.autograd.Function):
    """CPU → fake device, with the gradient going back to the CPU (as ``.to`` on a GPU)."""

    @staticmethod
    def forward(ctx, x):
        return OnFakeDevice(x.detach().clone())

    @staticmethod
    def backward(ctx, grad):
        return grad.elem if isinstance(grad, OnFakeDevice) else grad


class _FromFake(torch.autograd.Function):
    """Fake device → CPU (``.cpu()``), with the gradient going back to the fake device."""

    @staticmethod
    def forward(ctx, x):
        return x.elem.clone()

    @staticmethod
    def backward(ctx, grad):
        return OnFakeDevice(grad)


_ON_ELEMENTS = {torch.nn.functional.one_hot}
_MORE_FACTORIES = {torch.zeros_like, torch.ones_like, torch.full_like, torch.empty_like,
                   torch.rand_like, torch.randn_like}
