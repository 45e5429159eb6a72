"""Atomic file output: a file is either absent, or its previous version, or complete.

A writer produces its output in a temporary file in the destination's own folder (so that the final
rename never crosses file systems) and moves it over the destination with :func:`os.replace`, which
is atomic on POSIX and Windows. An interrupted batch therefore never leaves a half-written trial.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success move it over ``path``.

    The temporary file keeps the destination's suffix (some writers pick the format from it). If
    the body raises, the temporary file is removed and ``path`` is left untouched.

    Args:
        path: the destination file.

    Yields:
        The temporary path to write to.
    """
    destination = Path(path)
    folder = destination.parent if str(destination.parent) else Path(".")
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{destination.name}.", suffix=f".tmp{destination.suffix}", dir=folder
    )
    os.close(fd)
    tmp_path = Path(tmp_name)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as handle:
            os.fsync(handle.fileno())
        # mkstemp creates the file private (0600): give it the mode a plain open() would have
        os.chmod(tmp_path, 0o666 & ~_current_umask())
        os.replace(tmp_path, destination)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_outputs(paths: list[str | Path]) -> Iterator[list[Path]]:
    """Temporary paths for several files written as a unit (e.g. a .mot and its per-frame
    record): every file is written completely before any destination is replaced, and if the
    body raises none is. (The replacements themselves follow one another: a crash in the
    microseconds between two renames is the one window this cannot close.)"""
    stack = []
    try:
        managers = [atomic_output(p) for p in paths]
        temps = [m.__enter__() for m in managers]
        stack = list(zip(managers, temps))
        yield temps
    except BaseException as exc:
        for m, _ in reversed(stack):
            try:
                m.__exit__(type(exc), exc, exc.__traceback__)
            except BaseException:  # the original error is the one to report
                pass
        raise
    else:
        for m, _ in stack:
            m.__exit__(None, None, None)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8, ``\\n`` line endings) to ``path`` atomically."""
    with atomic_output(path) as tmp_path, open(tmp_path, "w", encoding="utf-8", newline="\n") as f:
        f.write(text)


def _current_umask() -> int:
    """The process umask, read without changing it (Linux /proc); 0o022 where unavailable."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    return 0o022
