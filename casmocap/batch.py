"""Whole sessions: many trials from one manifest, in parallel, resumable.

A session manifest (TOML; paths relative to it)::

    [defaults]                 # anything a trial may say, for every trial
    model = "subject01.osim"
    [[trial]]
    markers = "walk1.trc"      # output name: the marker file's stem unless `name` is given
    [[trial]]
    setup = "run_Setup_IK.xml" # an OpenSim IK setup as a trial
    [[trial]]
    markers = "static.trc"
    model = "subject02.osim"
    name = "s02_static"

Trial keys: ``name``, ``markers``, ``model``, ``setup``, ``hierarchy``, ``start``, ``end``,
``units``, ``axes``, ``relabel``, ``single_level``, ``pelvis_feet``, ``method``, ``environment``,
``proxies``, ``self_collision``. Shortcuts: a folder of OpenSim IK setups (``*Setup_IK*.xml``) or a
glob of marker files with one model.

:func:`run_batch` solves every trial in a local process pool (or, given a ``dask.distributed``
client, on its cluster: ``casmocap batch --scheduler tcp://HOST:PORT``) exactly as ``casmocap ik`` would
(:func:`casmocap.session.run_ik`: the same files for the same inputs) and writes
``OUT/manifest.json`` atomically after every trial: per trial its inputs with their sha256, the
effective settings and their hash, the versions of casmocap and its dependencies, its status
(``done``, ``failed`` with the error's type and message, ``running``), wall time, success rate,
frames flagged and the outputs' sha256. A failed trial never stops the others. A rerun redoes only
the trials that are not ``done``, or whose inputs, settings or outputs changed. A lock file keeps two
runs out of one output folder; the lock of a process that no longer runs is taken over (said).
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import glob as globlib
import hashlib
import json
import multiprocessing
import os
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from casmocap.errors import CasmocapError, FileFormatError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: keys a trial (or [defaults]) may have, and what they are
PATH_KEYS = ("markers", "model", "setup", "hierarchy", "environment", "proxies")
VALUE_KEYS = {"name": str, "start": float, "end": float, "units": str, "axes": str, "relabel": bool,
              "reject_outliers": bool,
              "single_level": bool, "pelvis_feet": bool, "method": str, "self_collision": bool}
LOCK_NAME = ".casmocap-batch.lock"
MANIFEST_NAME = "manifest.json"
#: the running trials' frame counts are kept in this folder of the output while a batch runs
PROGRESS_FOLDER = ".casmocap-progress"
#: how often a batch reports the frames of its running trials [s]
PROGRESS_S = 0.5


class BatchError(CasmocapError):
    """A session that cannot be run as given (manifest, output folder, lock)."""


@dataclass(frozen=True)
class Trial:
    """One trial of a session: its output name and what ``casmocap ik`` is given."""

    name: str
    settings: dict[str, Any] = field(default_factory=dict)

    def inputs(self) -> dict[str, str]:
        """The input files (absolute paths) by role; the model may be 'human[:HEIGHT]'."""
        return {k: str(v) for k, v in self.settings.items() if k in PATH_KEYS and v is not None
                and not (k == "model" and str(v).startswith("human"))}

    def settings_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.settings, sort_keys=True, default=str).encode()).hexdigest()


def _check_keys(where: str, table: dict[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(table) - set(PATH_KEYS) - set(VALUE_KEYS))
    if unknown:
        raise BatchError(f"{where}: unknown keys {unknown} (a trial takes {', '.join(PATH_KEYS + tuple(VALUE_KEYS))})")
    for key, kind in VALUE_KEYS.items():
        if key in table:
            value = table[key]
            ok = isinstance(value, kind) and not isinstance(value, bool) if kind is not bool else isinstance(value, bool)
            if kind is float:
                ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not ok:
                raise BatchError(f"{where}: '{key}' must be {kind.__name__}, got {value!r}")
    for key in PATH_KEYS:
        if key in table and not isinstance(table[key], str):
            raise BatchError(f"{where}: '{key}' must be a path (a string), got {table[key]!r}")
    return table


def read_manifest(path: str | Path) -> list[Trial]:
    """The trials of a session manifest (see the module docstring).

    Raises:
        FileFormatError: not TOML (line and column named).
        BatchError: unknown keys, values of the wrong type, a file that does not exist, a trial
            with neither markers nor a setup, two trials with one output name.
    """
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(p, f"not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(p, f"cannot read the manifest: {exc}") from None
    unknown = sorted(set(doc) - {"defaults", "trial"})
    if unknown:
        raise BatchError(f"{p}: unknown top-level keys {unknown} (expected [defaults] and [[trial]])")
    defaults = _check_keys(f"{p}: [defaults]", dict(doc.get("defaults", {})))
    raw = doc.get("trial", [])
    if not isinstance(raw, list) or not raw:
        raise BatchError(f"{p}: no [[trial]] tables")
    trials = []
    for i, table in enumerate(raw, start=1):
        where = f"{p}: trial {i}"
        settings = {**defaults, **_check_keys(where, dict(table))}
        trials.append(_trial(settings, p.parent, where))
    return _unique(trials, str(p))


def _trial(settings: dict[str, Any], base: Path, where: str) -> Trial:
    for key in PATH_KEYS:
        value = settings.get(key)
        if value is None or (key == "model" and str(value).startswith("human")):
            continue
        resolved = (base / value).resolve()
        if not resolved.exists():
            raise BatchError(f"{where}: {key} '{value}' does not exist ({resolved})")
        settings[key] = str(resolved)
    if "markers" not in settings and "setup" not in settings:
        raise BatchError(f"{where}: give 'markers' or an OpenSim 'setup'")
    if "model" not in settings and "setup" not in settings:
        raise BatchError(f"{where}: give a 'model' (here or in [defaults]) or an OpenSim 'setup'")
    name = settings.pop("name", None) or Path(settings.get("markers") or settings["setup"]).stem
    return Trial(str(name), settings)


def _unique(trials: list[Trial], where: str) -> list[Trial]:
    seen: dict[str, int] = {}
    for i, t in enumerate(trials, start=1):
        if t.name in seen:
            raise BatchError(f"{where}: trials {seen[t.name]} and {i} both write '{t.name}': give one a 'name'")
        seen[t.name] = i
    return trials


def session_from_folder(folder: str | Path) -> list[Trial]:
    """A trial per OpenSim IK setup (``*Setup_IK*.xml``) in a folder (not recursive)."""
    setups = sorted(Path(folder).glob("*[Ss]etup_[Ii][Kk]*.xml"))
    if not setups:
        raise BatchError(f"{folder}: no OpenSim IK setup (*Setup_IK*.xml) in this folder")
    return _unique([Trial(s.stem, {"setup": str(s.resolve())}) for s in setups], str(folder))


def session_from_glob(pattern: str, model: str, **settings: Any) -> list[Trial]:
    """A trial per marker file matching ``pattern`` (``**`` allowed), all on ``model``."""
    files = sorted(Path(f).resolve() for f in globlib.glob(pattern, recursive=True))
    if not files:
        raise BatchError(f"no marker file matches '{pattern}'")
    model_value = model if model.startswith("human") else str(Path(model).resolve())
    # names: the file's stem, with as many parent folders as it takes to tell the files apart
    depth = 0
    while True:
        names = ["_".join([*f.parent.parts[len(f.parent.parts) - depth:], f.stem]) if depth else f.stem for f in files]
        if len(set(names)) == len(names) or depth > max(len(f.parts) for f in files):
            break
        depth += 1
    return _unique([Trial(n, {"markers": str(f), "model": model_value, **settings}) for n, f in zip(names, files)],
                   pattern)


def sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def versions() -> dict[str, str]:
    """casmocap's version and those of the dependencies that decide the numbers."""
    from importlib import metadata

    import casmocap

    out = {"casmocap": casmocap.__version__, "python": sys.version.split()[0]}
    for dist in ("casadi", "numpy", "scipy", "ezc3d"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "absent"
    return out


def _frames_writer(path: Path) -> Callable[[int, int], None]:
    """A per-frame progress function that keeps ``done total`` in ``path`` (replaced atomically,
    at most every :data:`PROGRESS_S` / 2 and at the last frame)."""
    from casmocap.io.atomic import write_text_atomic

    last = [float("-inf")]

    def frames(done: int, total: int) -> None:
        now = time.monotonic()
        if done < total and now - last[0] < PROGRESS_S / 2:
            return
        last[0] = now
        try:
            write_text_atomic(path, f"{done} {total}\n")
        except OSError:  # progress is for show: a folder removed under it does not fail the trial
            pass

    return frames


def read_frames(folder: Path, names: Sequence[str]) -> dict[str, tuple[int, int]]:
    """(frames done, frames in all) of the named running trials, from their progress files in
    ``folder`` (a trial that has not reported yet is absent)."""
    out = {}
    for name in names:
        try:
            done, total = (int(x) for x in (folder / name).read_text().split())
        except (OSError, ValueError):
            continue
        out[name] = (done, total)
    return out


def _solve(settings: dict[str, Any], output: str, progress_file: str | None = None) -> dict[str, Any]:
    """Solve one trial (in a worker process) as ``casmocap ik`` does; return its figures. With
    ``progress_file``, the frames done are kept there as the trial goes (see :func:`read_frames`)."""
    from casmocap.session import IKRun, run_ik

    t0 = time.perf_counter()
    run = IKRun(output=output, **{k: v for k, v in settings.items() if k in IKRun.__dataclass_fields__})
    summary = run_ik(run, progress=_frames_writer(Path(progress_file)) if progress_file else False)
    records = summary.reconstruction.records
    return {
        "wall_s": time.perf_counter() - t0, "frames": len(records),
        "success_rate": sum(r.success for r in records) / max(len(records), 1),
        "frames_flagged": sum(bool(r.flags) for r in records),
        "outputs": {str(summary.output): sha256(summary.output), str(summary.records_file): sha256(summary.records_file)},
    }


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _take_lock(folder: Path, say: Callable[[str], None]) -> Path:
    lock = folder / LOCK_NAME
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        try:
            pid = int(lock.read_text().split()[0])
        except (OSError, ValueError, IndexError):
            pid = -1
        if pid > 0 and _pid_alive(pid):
            raise BatchError(f"{folder}: another batch (process {pid}) is writing here; wait for it or choose "
                             f"another -o (its lock: {lock})") from None
        say(f"taking over the lock of process {pid}, which no longer runs")
        lock.unlink(missing_ok=True)
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    os.write(fd, f"{os.getpid()}\n".encode())
    os.close(fd)
    return lock


def _entry(trial: Trial, output: Path) -> dict[str, Any]:
    return {"name": trial.name, "inputs": {k: {"path": v, "sha256": sha256(v)} for k, v in trial.inputs().items()},
            "settings": trial.settings, "settings_sha256": trial.settings_hash(), "versions": versions(),
            "output": str(output / f"{trial.name}.mot")}


def _up_to_date(old: dict[str, Any] | None, new: dict[str, Any]) -> bool:
    if not old or old.get("status") != "done":
        return False
    if old.get("settings_sha256") != new["settings_sha256"] or old.get("inputs") != new["inputs"]:
        return False
    outputs = old.get("outputs", {})
    return bool(outputs) and all(Path(p).is_file() and sha256(p) == h for p, h in outputs.items())


@dataclass(frozen=True)
class BatchResult:
    """What a batch did: the manifest's entries, and which trials were solved or skipped."""

    entries: dict[str, dict[str, Any]]
    solved: tuple[str, ...]
    skipped: tuple[str, ...]
    failed: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.failed


def connect(scheduler: str, timeout_s: float = 10.0) -> Any:
    """A Dask distributed client of the scheduler at ``scheduler`` (``tcp://HOST:PORT``).

    Raises:
        BatchError: dask.distributed is not installed (``pip install -e ".[dask]"``), or the
            scheduler does not answer within ``timeout_s``.
    """
    try:
        from dask.distributed import Client
    except ImportError:
        raise BatchError("--scheduler needs Dask: pip install -e \".[dask]\" (dask[distributed])") from None
    try:
        return Client(scheduler, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError) as exc:
        raise BatchError(f"the Dask scheduler at {scheduler} does not answer ({exc}): is it running?") from None


def run_batch(
    trials: Sequence[Trial] | str | Path, output: str | Path, *, workers: int | None = None, retry_failed: bool = True,
    progress: Callable[[str], None] | None = None, client: Any = None,
    frames: Callable[[dict[str, tuple[int, int]]], None] | None = None,
) -> BatchResult:
    """Solve a session's trials in a local process pool, or on a Dask cluster (see the module
    docstring).

    Args:
        trials: the trials, or a session manifest (TOML) or a folder of OpenSim IK setups.
        workers: processes of the local pool (default: one per core).
        retry_failed: redo trials a previous run left ``failed`` (else they are kept as failed).
        progress: called with a line per event (None: silent).
        client: a ``dask.distributed.Client``: the trials go to its cluster (whose workers must
            import this casmocap and read the session's files) instead of a local pool.
        frames: called about every :data:`PROGRESS_S` with the running trials' (frames done,
            frames in all), by name, and once more as each trial ends, with its last count (the
            workers keep the counts in a folder of the output, removed at the end; a cluster's
            workers write there as they write the outputs).

    Raises:
        BatchError: the output folder cannot be created or written, or another run holds it.
    """
    from casmocap.io.atomic import write_text_atomic

    if isinstance(trials, (str, Path)):
        trials = session_from_folder(trials) if Path(trials).is_dir() else read_manifest(trials)
    say = progress or (lambda _line: None)
    out = Path(output)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BatchError(f"{out}: cannot create the output folder ({exc.strerror or exc})") from None
    if not os.access(out, os.W_OK):
        raise BatchError(f"{out}: the output folder is not writable")
    lock = _take_lock(out, say)
    try:
        manifest_path = out / MANIFEST_NAME
        old: dict[str, Any] = {}
        if manifest_path.is_file():
            try:
                old = {e["name"]: e for e in json.loads(manifest_path.read_text()).get("trials", [])}
            except (OSError, ValueError, KeyError, TypeError):
                say(f"{manifest_path}: unreadable; every trial is redone")
        entries: dict[str, dict[str, Any]] = {}
        todo, skipped = [], []
        for t in trials:
            entry = _entry(t, out)
            previous = old.get(t.name)
            if _up_to_date(previous, entry):
                entries[t.name] = previous  # type: ignore[assignment]
                skipped.append(t.name)
            elif previous and previous.get("status") == "failed" and not retry_failed \
                    and previous.get("settings_sha256") == entry["settings_sha256"]:
                entries[t.name] = previous  # type: ignore[assignment]
                skipped.append(t.name)
            else:
                entries[t.name] = {**entry, "status": "pending"}
                todo.append(t)

        def save() -> None:
            write_text_atomic(manifest_path, json.dumps({"trials": [entries[t.name] for t in trials]}, indent=1,
                                                         default=str) + "\n")

        save()
        progress_dir = out / PROGRESS_FOLDER
        if frames is not None:
            progress_dir.mkdir(exist_ok=True)

        def progress_file(t: Trial) -> str | None:
            return None if frames is None else str(progress_dir / t.name)

        def tick(running: list[str]) -> None:
            if frames is not None:
                frames(read_frames(progress_dir, running))

        for name in skipped:
            say(f"{name}: up to date ({entries[name].get('status')})")
        n_workers = max(1, workers or os.cpu_count() or 1)
        solved: list[str] = []
        failed: list[str] = []
        pending = list(todo)

        def finish(t: Trial, figures: dict[str, Any] | None, exc: BaseException | None) -> None:
            if frames is not None:
                (progress_dir / t.name).unlink(missing_ok=True)
            if exc is not None:  # a failed trial never stops the others
                entries[t.name].update(status="failed", error={"type": type(exc).__name__, "message": str(exc)})
                failed.append(t.name)
                say(f"{t.name}: failed: {type(exc).__name__}: {exc}")
            else:
                assert figures is not None
                entries[t.name].update(status="done", **figures)
                entries[t.name].pop("error", None)
                solved.append(t.name)
                say(f"{t.name}: done in {figures['wall_s']:.1f} s, {figures['frames']} frames, "
                    f"{figures['success_rate']:.1%} solved, {figures['frames_flagged']} flagged")
            save()

        if client is not None:  # a Dask cluster: the same solve, its scheduler's workers
            from dask.distributed import wait as dask_wait

            futures = {}
            for t in pending:
                entries[t.name]["status"] = "running"
                futures[client.submit(_solve, t.settings, str(out / f"{t.name}.mot"), progress_file(t), pure=False,
                                      key=f"casmocap-{t.name}-{os.getpid()}-{time.time_ns()}")] = t
            save()
            remaining = set(futures)
            while remaining:
                try:
                    dask_wait(list(remaining), timeout=PROGRESS_S, return_when="FIRST_COMPLETED")
                except (TimeoutError, asyncio.TimeoutError):
                    pass
                finished = [f for f in remaining if f.done()]
                tick([futures[f].name for f in remaining])  # a finished trial: its last count
                for fut in finished:
                    remaining.discard(fut)
                    t = futures[fut]
                    try:
                        figures = fut.result()
                    except Exception as exc:  # the trial's error, or the cluster's (a worker killed)
                        finish(t, None, exc)
                    else:
                        finish(t, figures, None)
            pending = []
        one_by_one = False  # after a worker died: each trial in its own pool, to find the one that kills it
        context = multiprocessing.get_context("spawn")
        pool_futures: dict[cf.Future, Trial] = {}

        def settle(fut: cf.Future) -> None:
            t = pool_futures[fut]
            try:
                figures = fut.result()
            except cf.process.BrokenProcessPool:
                if one_by_one:  # this trial's own worker died: it is the one
                    entries[t.name].update(status="failed", error={
                        "type": "WorkerDied", "message": "the worker process died while solving this trial"})
                    failed.append(t.name)
                    say(f"{t.name}: failed: its worker process died")
                else:
                    entries[t.name]["status"] = "pending"
                    pending.append(t)
                save()
            except Exception as exc:
                finish(t, None, exc)
            else:
                finish(t, figures, None)

        while pending:
            batch, pending = (pending[:1], pending[1:]) if one_by_one else (pending, [])
            with cf.ProcessPoolExecutor(max_workers=min(n_workers, len(batch)), mp_context=context) as pool:
                pool_futures = {}
                for t in batch:
                    entries[t.name]["status"] = "running"
                    pool_futures[pool.submit(_solve, t.settings, str(out / f"{t.name}.mot"), progress_file(t))] = t
                save()
                waiting = set(pool_futures)
                while waiting:
                    done, waiting = cf.wait(waiting, timeout=PROGRESS_S, return_when=cf.FIRST_COMPLETED)
                    tick([pool_futures[f].name for f in (*done, *waiting)])  # a finished trial: its last count
                    for fut in done:
                        settle(fut)
            if pending and not one_by_one:
                one_by_one = True
                say(f"a worker process died: the {len(pending)} unfinished trials are solved one by one")
        return BatchResult(entries, tuple(solved), tuple(skipped), tuple(failed))
    finally:
        shutil.rmtree(out / PROGRESS_FOLDER, ignore_errors=True)
        lock.unlink(missing_ok=True)
