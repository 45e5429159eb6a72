"""Sessions of trials: manifest, parallel solve identical to single runs, resume, lock, bad input."""

from __future__ import annotations

import json
import os

import pytest

from casmocap.batch import BatchError, read_manifest, run_batch, session_from_glob
from casmocap.cli import main
from casmocap.errors import FileFormatError


def _session(tmp_path, data_dir, end=3.5):
    base = data_dir / "nimble-arnold2013-synthetic"
    text = f"""[defaults]
end = {end}
[[trial]]
markers = "{base / 'subject01' / 'trials' / 'walk2' / 'markers.trc'}"
model = "{base / 'subject01' / 'subject01.osim'}"
name = "s01"
[[trial]]
markers = "{base / 'subject02' / 'trials' / 'walk2' / 'markers.trc'}"
model = "{base / 'subject02' / 'subject02.osim'}"
name = "s02"
[[trial]]
setup = "{data_dir / 'osim-gait2392-walk' / 'subject01_Setup_IK.xml'}"
name = "gait2392"
end = 0.7
"""
    path = tmp_path / "session.toml"
    path.write_text(text)
    return path


def _records_without_times(path):
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    drop = {i for i, h in enumerate(header) if h in ("wall_ms",)}
    return [[v for i, v in enumerate(line.split(",")) if i not in drop] for line in lines]


def test_batch_equals_single_runs_and_resumes(tmp_path, data_dir):
    """Three trials on 2 workers: every .mot is byte for byte the one `casmocap ik` writes (the
    records too, but for their times); the manifest has the inputs' hashes and statuses; a rerun
    redoes nothing, a changed setting redoes that trial only, a trial left 'running' by a killed
    run is redone."""
    session = _session(tmp_path, data_dir)
    out = tmp_path / "out"
    assert main(["batch", str(session), "-o", str(out), "--workers", "2", "--quiet"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    entries = {e["name"]: e for e in manifest["trials"]}
    assert {e["status"] for e in entries.values()} == {"done"}
    assert entries["s01"]["inputs"]["markers"]["sha256"] and entries["s01"]["versions"]["casmocap"]
    for trial in read_manifest(session):
        single = tmp_path / f"single_{trial.name}.mot"
        args = ["ik", "-o", str(single), "--quiet"]
        s = trial.settings
        args += [s["markers"]] if "markers" in s else []
        args += ["--model", s["model"]] if "model" in s else []
        args += ["--setup", s["setup"]] if "setup" in s else []
        args += ["--end", str(s["end"])]
        assert main(args) == 0
        assert (out / f"{trial.name}.mot").read_bytes() == single.read_bytes()
        assert _records_without_times(out / f"{trial.name}.frames.csv") == _records_without_times(
            single.with_name(single.stem + ".frames.csv"))
    result = run_batch(read_manifest(session), out, workers=2)
    assert result.solved == () and set(result.skipped) == {"s01", "s02", "gait2392"}
    text = session.read_text().replace('name = "s02"', 'name = "s02"\nend = 3.45')
    session.write_text(text)
    result = run_batch(read_manifest(session), out, workers=2)
    assert result.solved == ("s02",)
    manifest = json.loads((out / "manifest.json").read_text())
    for e in manifest["trials"]:
        if e["name"] == "s01":
            e["status"] = "running"  # as a run killed while solving it leaves it
    (out / "manifest.json").write_text(json.dumps(manifest))
    (out / "s01.mot").unlink()
    result = run_batch(read_manifest(session), out, workers=1)
    assert result.solved == ("s01",) and (out / "s01.mot").is_file()


def test_batch_failures_do_not_stop_the_others(tmp_path, data_dir, capsys):
    base = data_dir / "nimble-arnold2013-synthetic"
    session = tmp_path / "s.toml"
    session.write_text(f"""[[trial]]
markers = "{data_dir / 'osim-gait2354-walk' / 'subject01_walk1.trc'}"
model = "{base / 'subject01' / 'subject01.osim'}"
name = "mismatch"
[[trial]]
markers = "{base / 'subject01' / 'trials' / 'walk2' / 'markers.trc'}"
model = "{base / 'subject01' / 'subject01.osim'}"
end = 3.45
""")
    assert main(["batch", str(session), "-o", str(tmp_path / "out"), "--workers", "2"]) == 1
    out = capsys.readouterr().out
    assert "failed: mismatch: MarkerError" in out and "1 solved" in out
    entries = {e["name"]: e for e in json.loads((tmp_path / "out" / "manifest.json").read_text())["trials"]}
    assert entries["mismatch"]["status"] == "failed" and entries["mismatch"]["error"]["type"] == "MarkerError"
    assert entries["markers"]["status"] == "done"


def test_batch_lock(tmp_path, data_dir):
    session = _session(tmp_path, data_dir, end=3.40)
    out = tmp_path / "out"
    out.mkdir()
    (out / ".casmocap-batch.lock").write_text(f"{os.getpid()}\n")  # a live process holds it
    with pytest.raises(BatchError, match="another batch"):
        run_batch(read_manifest(session), out, workers=1)
    (out / ".casmocap-batch.lock").write_text("999999999\n")  # no such process
    said = []
    result = run_batch(read_manifest(session), out, workers=1, progress=said.append)
    assert result.ok and any("taking over" in s for s in said)
    assert not (out / ".casmocap-batch.lock").exists()


@pytest.mark.parametrize("text, error, message", [
    ('[[trial]]\nmarkers = "nope.trc"\nmodel = "human"\n', BatchError, "trial 1: markers 'nope.trc' does not exist"),
    ('[[trial]]\nmarkers = "a.trc"\nmodel = "human"\n[[trial]]\nmarkers = "a.trc"\nmodel = "human"\n', BatchError,
     "trials 1 and 2 both write 'a'"),
    ('[[trial]\nmarkers = "a.trc"\n', FileFormatError, "line 1"),
    ('[[trial]]\nmarker = "a.trc"\n', BatchError, "unknown keys"),
    ('[[trial]]\nmarkers = "a.trc"\nmodel = "human"\nend = "late"\n', BatchError, "'end' must be float"),
    ('[[trial]]\nmarkers = "a.trc"\n', BatchError, "give a 'model'"),
])
def test_bad_manifests(tmp_path, text, error, message):
    (tmp_path / "a.trc").write_text("x")
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(error, match=message):
        read_manifest(path)


def test_glob_session(tmp_path, data_dir):
    """Two subjects' files both named markers.trc get names from their folders."""
    trials = session_from_glob(str(data_dir / "nimble-arnold2013-synthetic" / "**" / "markers.trc"), "human")
    assert sorted(t.name for t in trials) == ["subject01_trials_walk2_markers", "subject02_trials_walk2_markers"]


def _small_session(tmp_path, data_dir):
    base = data_dir / "nimble-arnold2013-synthetic"
    path = tmp_path / "small.toml"
    path.write_text(f"""[defaults]
end = 3.45
[[trial]]
markers = "{base / 'subject01' / 'trials' / 'walk2' / 'markers.trc'}"
model = "{base / 'subject01' / 'subject01.osim'}"
name = "a"
[[trial]]
markers = "{base / 'subject02' / 'trials' / 'walk2' / 'markers.trc'}"
model = "{base / 'subject02' / 'subject02.osim'}"
name = "b"
""")
    return path


def _frame_counts(folder, names):
    return {n: len((folder / f"{n}.frames.csv").read_text().splitlines()) - 1 for n in names}


def _check_frames_reported(seen, counts):
    """Every report names running trials with 0 < done <= total frames; each trial's last one
    is its whole count."""
    assert seen, "no frames reported"
    last = {}
    for report in seen:
        for name, (done, total) in report.items():
            assert total == counts[name] and 0 < done <= total
            assert done >= last.get(name, 0)  # the count of a trial never goes back
            last[name] = done
    assert last == counts


def test_batch_reports_the_frames_of_its_running_trials(tmp_path, data_dir):
    session = _session(tmp_path, data_dir)
    seen = []
    result = run_batch(read_manifest(session), tmp_path / "out", workers=2, frames=lambda c: seen.append(dict(c)))
    assert result.ok
    _check_frames_reported(seen, _frame_counts(tmp_path / "out", ("s01", "s02", "gait2392")))
    assert not (tmp_path / "out" / ".casmocap-progress").exists()  # the counts are gone with the batch


def test_batch_on_a_local_dask_cluster_equals_the_pool(tmp_path, data_dir):
    distributed = pytest.importorskip("distributed")
    session = _small_session(tmp_path, data_dir)
    import casmocap

    local = casmocap.run_batch(session, tmp_path / "pool", workers=2)  # a manifest path, through the top-level name
    assert local.ok
    seen = []
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        result = run_batch(read_manifest(session), tmp_path / "dask", client=client, frames=lambda c: seen.append(dict(c)))
    assert result.ok and set(result.solved) == {"a", "b"}
    _check_frames_reported(seen, _frame_counts(tmp_path / "dask", ("a", "b")))
    for name in ("a", "b"):
        assert (tmp_path / "dask" / f"{name}.mot").read_bytes() == (tmp_path / "pool" / f"{name}.mot").read_bytes()


def test_batch_through_scheduler_and_worker_processes(tmp_path, data_dir):
    """`dask scheduler` and `dask worker` started as processes on 127.0.0.1, and `casmocap batch
    --scheduler tcp://127.0.0.1:PORT`; a scheduler that does not answer is an error in seconds."""
    import socket
    import subprocess
    import sys
    import time
    from pathlib import Path

    pytest.importorskip("distributed")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    dask = str(Path(sys.executable).with_name("dask"))
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--dashboard-address", ":0"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        time.sleep(2.0)
        procs.append(subprocess.Popen([dask, "worker", address, "--nworkers", "1", "--nthreads", "1",
                                       "--dashboard-address", ":0"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        time.sleep(3.0)
        session = _small_session(tmp_path, data_dir)
        assert main(["batch", str(session), "-o", str(tmp_path / "out"), "--scheduler", address, "--quiet"]) == 0
        entries = json.loads((tmp_path / "out" / "manifest.json").read_text())["trials"]
        assert {e["status"] for e in entries} == {"done"}
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=20)
    t = time.perf_counter()
    with pytest.raises(BatchError, match="does not answer"):
        from casmocap.batch import connect

        connect(f"tcp://127.0.0.1:{port}", timeout_s=2.0)
    assert time.perf_counter() - t < 15.0


def _pool_workers() -> list[int]:
    """This process's children that are multiprocessing spawn workers (not its resource tracker)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmdline = f.read().replace(b"\0", b" ")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == os.getpid() and b"multiprocessing" in cmdline and b"resource_tracker" not in cmdline:
            out.append(int(entry))
    return out


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="finds the pool's worker through /proc (Linux)")
def test_a_killed_worker_loses_no_trial(tmp_path, data_dir):
    """The pool's worker is killed (SIGKILL, as the kernel's out-of-memory killer does) while it
    holds the trials: the trials it held are solved again one by one, every trial ends done, and the .mot
    files equal those of an undisturbed run."""
    import signal
    import threading
    import time

    session = _session(tmp_path, data_dir, end=4.4)
    quiet = tmp_path / "quiet"
    assert run_batch(session, quiet, workers=1).failed == ()
    killed: list[int] = []

    def kill_the_worker() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            manifest = tmp_path / "out" / "manifest.json"
            running = manifest.is_file() and '"running"' in manifest.read_text()
            workers = _pool_workers()
            if running and workers:
                # at once: the worker holds the trials from here on (it imports, then solves them
                # in about a second on a fast machine: a pause here could let it finish first)
                for pid in workers:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
            time.sleep(0.05)

    lines: list[str] = []
    killer = threading.Thread(target=kill_the_worker, daemon=True)
    killer.start()
    result = run_batch(session, tmp_path / "out", workers=1, progress=lines.append)
    killer.join(timeout=5)
    assert killed, "no worker was seen to kill"
    assert any("a worker process died" in line for line in lines), lines
    assert result.failed == () and set(result.solved) == {"s01", "s02", "gait2392"}
    entries = {e["name"]: e for e in json.loads((tmp_path / "out" / "manifest.json").read_text())["trials"]}
    assert {e["status"] for e in entries.values()} == {"done"}
    for name in ("s01", "s02", "gait2392"):
        assert (tmp_path / "out" / f"{name}.mot").read_bytes() == (quiet / f"{name}.mot").read_bytes()


def test_batch_on_a_terminal_draws_the_frames_of_its_trials(tmp_path, data_dir, repo_root):
    """`casmocap batch` with its output on a terminal (a pseudo-terminal here): the bar below the
    plain lines names the trials and their frames."""
    import pty
    import subprocess
    import sys

    session = _small_session(tmp_path, data_dir)
    leader, follower = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "casmocap.cli", "batch", str(session), "-o", str(tmp_path / "out"),
                             "--workers", "2"], stdout=follower, stderr=subprocess.PIPE, cwd=repo_root)
    os.close(follower)
    chunks = []
    while True:
        try:
            data = os.read(leader, 4096)
        except OSError:  # the terminal closed with the process
            break
        if not data:
            break
        chunks.append(data)
    assert proc.wait(timeout=120) == 0, proc.stderr.read().decode() if proc.stderr else ""
    os.close(leader)
    text = b"".join(chunks).decode()
    counts = _frame_counts(tmp_path / "out", ("a", "b"))
    for name, n in counts.items():
        assert f"{name} {n}/{n}" in text  # its last count, on the bar
    assert "2/2 trials" in text and "a: done in" in text


def test_an_output_folder_that_cannot_be_made_is_an_error_before_any_trial(tmp_path, data_dir, capsys):
    """OUT below a file (no folder can be made there, whoever runs it): a typed error naming the
    folder, exit status 2, and no trial solved."""
    session = _small_session(tmp_path, data_dir)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(BatchError, match="cannot create the output folder"):
        run_batch(read_manifest(session), blocker / "out", workers=1)
    assert main(["batch", str(session), "-o", str(blocker / "out"), "--quiet"]) == 2
    assert "a_file/out" in capsys.readouterr().err
