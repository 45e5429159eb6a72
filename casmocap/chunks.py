"""Frames of one trial in parallel: chunks over processes, each warm-started by an overlap.

A trial of ``n`` frames is cut into consecutive chunks ``[start_j, end_j)``. Chunk ``j > 0`` is
solved from frame ``warm_j < start_j``: the frames ``[warm_j, start_j)`` (the overlap) bring the
solver from its cold start (a root fit) to the posture the sequential solve has there, and are
then dropped. The result equals the sequential solve when every frame's optimum does not depend on
where the solver started it — true for the marker levels, which determine what they observe, but
not for a hold-posture level, which keeps a coordinate the markers leave free where it was on the
previous frame. So an overlap starts only at a frame that sees every marker the trial ever sees
(there, nothing is held from the past that the sequential solve could hold differently); a
boundary with no such frame within ``search`` frames before it is not cut.

After the chunks are solved, each overlap is checked: chunk ``j``'s postures on the overlap must
equal those of chunk ``j - 1`` (which solved those frames in sequence) within ``check_tol``; a
chunk that fails (a root fit that found another IK branch) is solved again in sequence from the
end of chunk ``j - 1``. The outcome is reported in the notes of the reconstruction.

Processes are started with ``fork`` (the solver, already built, is inherited: no rebuild, no
pickling of hierarchies that hold Python callables); where ``fork`` is unavailable the frames are
solved in sequence and the notes say so.
"""

from __future__ import annotations

import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import SolverError


@dataclass(frozen=True)
class Chunk:
    """Frames ``[start, end)`` kept; solved from ``warm`` (``warm == start``: a cold start)."""

    warm: int
    start: int
    end: int


def plan_chunks(
    visible: NDArray[np.bool_], jobs: int, *, min_frames: int = 50, overlap: int = 5, search: int = 200
) -> list[Chunk]:
    """Cut ``visible`` (n_frames, n_markers) frames into at most ``jobs`` chunks.

    Args:
        visible: which used markers each frame sees.
        jobs: number of chunks wanted.
        min_frames: no chunk shorter than this.
        overlap: frames solved before a chunk's first kept frame, at least.
        search: how far before a boundary an overlap start may be looked for [frames].
    """
    n = visible.shape[0]
    jobs = max(1, min(jobs, n // max(min_frames, 1)))
    if jobs == 1:
        return [Chunk(0, 0, n)]
    ever = visible.any(axis=0)
    complete = np.all(visible[:, ever], axis=1)  # frames that see every marker ever seen
    spans: list[Chunk] = []
    warm, start = 0, 0
    for j in range(1, jobs):
        boundary = round(j * n / jobs)
        lo, hi = max(start, boundary - overlap - search), boundary - overlap
        if boundary - start < min_frames or hi < lo:
            continue
        candidates = np.flatnonzero(complete[lo: hi + 1])
        if not candidates.size:
            continue  # no safe overlap start: this boundary is not cut
        spans.append(Chunk(warm, start, boundary))
        warm, start = lo + int(candidates[-1]), boundary
    spans.append(Chunk(warm, start, n))
    return spans


SpanSolver = Callable[[int, int], tuple[NDArray[np.float64], list[Any]]]


def _child(solve: SpanSolver, chunk: Chunk, conn: Any) -> None:
    try:
        conn.send(("ok", solve(chunk.warm, chunk.end)))
    except BaseException as exc:  # reported to the parent, which re-raises
        conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
    finally:
        conn.close()


def run_chunks(chunks: list[Chunk], solve: SpanSolver) -> list[tuple[NDArray[np.float64], list[Any]]]:
    """Solve every chunk, the first in this process and the others in forked children.

    ``solve(first, end)`` solves frames ``[first, end)`` from a cold start and returns their
    postures (end - first, n_q) and records. Returns, per chunk, those of ``[warm, end)``.

    Raises:
        SolverError: a child failed (its error and traceback are in the message), naming the
            chunk's first frame.
    """
    import multiprocessing  # here: a sequential solve does not pay for importing it

    context = multiprocessing.get_context("fork")
    children = []
    for chunk in chunks[1:]:
        parent_end, child_end = context.Pipe(duplex=False)
        process = context.Process(target=_child, args=(solve, chunk, child_end), daemon=True)
        process.start()
        child_end.close()
        children.append((process, parent_end))
    results = [solve(chunks[0].warm, chunks[0].end)]
    for chunk, (process, conn) in zip(chunks[1:], children):
        try:
            status, payload = conn.recv()
        except EOFError:
            status, payload = "error", f"the worker process died (exit code {process.exitcode})"
        process.join()
        if status != "ok":
            raise SolverError(
                f"the chunk of frames {chunk.start}-{chunk.end - 1} failed in its worker process: {payload}; "
                "run with jobs=1 (--jobs 1) to solve in one process", frame=chunk.start,
            )
        results.append(payload)
    return results


def fork_available() -> bool:
    import multiprocessing

    return "fork" in multiprocessing.get_all_start_methods()
