"""Writing outputs without losing anything.

- :func:`atomic_write`: one file, written to a temporary file beside it and renamed into
  place (readers never see a half-written file; an interrupted write leaves the old file).
- :func:`write_outputs`: a set of files (the files of an output folder and files elsewhere,
  e.g. ``pfhdp simulate --traces FILE``) written together: every writer fills a file in a
  staging folder on its destination's file system (inside the destination folder, or the
  nearest existing folder above it), and only when all of them succeeded are they renamed
  into place — renames within one file system, which cannot run out of space half-way. A
  failed or interrupted run therefore writes none of them; files of the previous run of
  the same kinds that the new run does not write (``replaces``) are removed with the
  renames, so a folder never holds a mix of two runs.
- :func:`check_output_dir`, :func:`check_output_file`, :func:`refuse_clobber`: checks run
  *before* a long computation, so that an unusable output path fails at once, naming its
  flag, instead of after the work is done.

Files are created with mode ``0666 & ~umask`` (0644 under the usual umask), like any file
``open()`` creates; ``tempfile`` alone would leave them 0600.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from .errors import OutputPathError

__all__ = [
    "STAGE_PREFIX",
    "atomic_write",
    "json_bytes",
    "write_json",
    "check_output_dir",
    "check_output_file",
    "file_mode",
    "refuse_clobber",
    "remove_stale_staging",
    "stale_outputs",
    "write_outputs",
]

#: name prefix of the staging folders of :func:`write_outputs`
STAGE_PREFIX = ".pfhdp-staging-"


def file_mode() -> int:
    """``0666 & ~umask``: the mode ``open()`` gives a new file."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write_with(path: str | Path, write) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path`` (mode as other outputs), then
    rename it into place; on any failure the temporary file is removed, ``path`` untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        os.chmod(tmp, file_mode())  # mkstemp creates 0600
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write(path: str | Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path`` and rename it into place."""

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())

    atomic_write_with(path, write)


def _strict(obj):
    """``obj`` with every non-finite float (NaN, ±inf) replaced by ``None``."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    return obj


def json_bytes(obj) -> bytes:
    """``obj`` as indented UTF-8 JSON with a final newline: strict JSON, every NaN or
    infinite number written as ``null`` (Python's ``json`` would write ``NaN``, which no
    strict reader accepts)."""
    import json

    return (json.dumps(_strict(obj), indent=2, ensure_ascii=False, allow_nan=False)
            + "\n").encode()


def write_json(path: Path, obj) -> None:
    """Write :func:`json_bytes` of ``obj`` to ``path`` (a writer for :func:`write_outputs`,
    which makes the write atomic)."""
    Path(path).write_bytes(json_bytes(obj))


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe(folder: Path, flag: str, shown: Path) -> None:
    """Create and delete a file in ``folder`` (``os.access`` says yes to root everywhere)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".pfhdp-probe.", dir=folder)
    except OSError as exc:
        raise OutputPathError(
            f"{flag} {str(shown)!r}: cannot write into {str(folder)!r}: "
            f"{exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(tmp)


def check_output_dir(out: str | Path, flag: str = "--out") -> Path:
    """Check that ``out`` can be an output folder (it is one, or it can be created).

    Raises:
        OutputPathError: naming ``flag`` and the problem.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputPathError(f"{flag} {str(out)!r} exists and is not a folder")
    # the folder itself when it exists, else the nearest folder above it that exists
    base = _nearest_existing(out if out.exists() else out.parent)
    if not base.is_dir():
        raise OutputPathError(f"{flag} {str(out)!r}: {str(base)!r} is not a folder")
    _probe(base, flag, out)
    return out


def check_output_file(path: str | Path, flag: str) -> Path:
    """Check that the file ``path`` can be written (created or replaced).

    Raises:
        OutputPathError: naming ``flag`` and the problem.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{flag} {str(path)!r} is a folder; give a file name")
    base = _nearest_existing(path.parent)
    if not base.is_dir():
        raise OutputPathError(f"{flag} {str(path)!r}: {str(base)!r} is not a folder")
    _probe(base, flag, path)
    return path


def refuse_clobber(path: str | Path, flag: str, protected: Mapping[str, str | Path | None]
                   ) -> None:
    """Refuse an output ``path`` that is one of the ``protected`` files.

    Args:
        path: the output file of ``flag``.
        protected: ``{description: path}`` of the run's other outputs and its inputs
            (``None`` entries are skipped).
    Raises:
        OutputPathError: naming ``flag`` and the file it would overwrite.
    """
    mine = Path(path).resolve()
    for what, other in protected.items():
        if other is not None and Path(other).resolve() == mine:
            raise OutputPathError(f"{flag} {str(path)!r} would overwrite {what}; "
                                  "choose another file")


def _move(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.replace(src, dst)
    except OSError as exc:
        if exc.errno != errno.EXDEV:
            raise
        # another file system after all (e.g. a bind mount): copy beside the target, then
        # rename there
        fd, tmp = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent)
        os.close(fd)
        try:
            shutil.copyfile(src, tmp)
            os.chmod(tmp, file_mode())
            os.replace(tmp, dst)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def _cannot_write(dst: Path, exc: OSError) -> OutputPathError:
    """An error naming the output file (a full disk or a too-large file otherwise names
    only the staging file, or nothing)."""
    return OutputPathError(f"cannot write {str(dst)!r}: {exc.strerror or exc}")


def _staging_base(folder: Path) -> Path:
    """Where files bound for ``folder`` are staged: ``folder`` itself when it exists, else
    the nearest existing folder above it (``folder`` will be created there, on its file
    system)."""
    return folder if folder.is_dir() else _nearest_existing(folder)


def stale_outputs(out: str | Path | None, patterns: Sequence[str]) -> list[Path]:
    """The files in ``out`` matching any of the glob ``patterns`` (sorted): what a new run
    with ``replaces=patterns`` would remove or replace."""
    if out is None or not Path(out).is_dir():
        return []
    return sorted({p for pat in patterns for p in Path(out).glob(pat)
                   if p.is_file() or p.is_symlink()})


def remove_stale_staging(folder: str | Path) -> None:
    """Remove the staging folders that a killed run of :func:`write_outputs` left in
    ``folder`` (one run per folder at a time)."""
    folder = Path(folder)
    if folder.is_dir():
        for stage in folder.glob(f"{STAGE_PREFIX}*"):
            if stage.is_dir():
                shutil.rmtree(stage, ignore_errors=True)


def write_outputs(out: str | Path | None, files: Mapping[str, Callable[[Path], None]], *,
                  extra: Mapping[str | Path, Callable[[Path], None]] | None = None,
                  replaces: Sequence[str] = ()) -> dict[str, Path]:
    """Write a set of output files all or nothing.

    Every writer ``writer(path)`` fills its file in a staging folder on its destination's
    file system (:func:`_staging_base` of the destination's folder); only when every
    writer has succeeded are the files renamed into place: first those of ``out``, then
    the ``extra`` ones, then the files of ``out`` matching ``replaces`` that this run did
    not write are removed. An exception (or Ctrl-C) before that leaves nothing.

    Args:
        out: the output folder (created if missing), or ``None`` when there are only
            ``extra`` files.
        files: ``{file name in out: writer}``.
        extra: ``{path anywhere: writer}``.
        replaces: glob patterns of the files in ``out`` that make up one run's set (e.g.
            ``"fitted-model-*.toml"``): a previous run's files of those kinds are replaced
            or removed, never left beside the new ones.
    Returns:
        ``{file name or str(extra path): final path}``.
    Raises:
        OutputPathError: a writer failed with an ``OSError`` (disk full, file too large),
            naming the output file.
    """
    targets = [(Path(out) / name, name, w) for name, w in files.items()]
    targets += [(Path(p), str(p), w) for p, w in (extra or {}).items()]
    stages: dict[Path, Path] = {}
    try:
        staged: list[tuple[Path, Path, str]] = []
        for i, (dst, key, writer) in enumerate(targets):
            base = _staging_base(dst.parent)
            if base not in stages:
                stages[base] = Path(tempfile.mkdtemp(prefix=STAGE_PREFIX, dir=base))
            tmp = stages[base] / f"{i}-{dst.name}"
            try:
                writer(tmp)
            except OSError as exc:
                raise _cannot_write(dst, exc) from exc
            staged.append((tmp, dst, key))
        mode = file_mode()
        for tmp, _, _ in staged:
            os.chmod(tmp, mode)
        written = {dst.resolve() for _, dst, _ in staged}
        stale = [p for p in stale_outputs(out, replaces) if p.resolve() not in written]
        final = {}
        with _signals_deferred():  # Ctrl-C during the renames takes effect after them
            for tmp, dst, key in staged:
                try:
                    _move(tmp, dst)
                except OSError as exc:
                    raise _cannot_write(dst, exc) from exc
                final[key] = dst
            for p in stale:
                p.unlink(missing_ok=True)
        return final
    finally:
        for stage in stages.values():
            shutil.rmtree(stage, ignore_errors=True)


@contextlib.contextmanager
def _signals_deferred():
    """Block SIGINT and SIGTERM inside the block (main thread, POSIX); a signal that
    arrives meanwhile is delivered when the block ends."""
    sigs = {getattr(signal, n) for n in ("SIGINT", "SIGTERM") if hasattr(signal, n)}
    block = getattr(signal, "pthread_sigmask", None)
    if block is None or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = block(signal.SIG_BLOCK, sigs)
    try:
        yield
    finally:
        block(signal.SIG_SETMASK, old)
