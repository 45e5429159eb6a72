"""A session of shared trials through `casmocap batch`: 1 and 2 workers, against single runs.

Usage::

    python benchmarks/batch.py [--data ../shared/data] [--repeat 3]

The session: the Arnold2013 subjects' walks on their own and on the generic model, OpenSim's
Gait2392 IK setup and its gait10dof walk (each trial repeated under another name: 12 trials). Printed: the
batch's wall time with 1 and 2 workers (fresh output folders, in one run), the sum of the same
trials run one by one as `casmocap ik` commands, the batch on a local Dask cluster (2 worker
processes, started before the clock), whether every output equals the single run's (the .mot
byte for byte), and a resume: the 2-worker batch run as a ``casmocap batch`` process that is
killed (SIGKILL to it and its workers) once half the trials are done, then run again: which
trials the rerun redid, its wall time, and whether the outputs equal the uninterrupted batch's.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from casmocap.batch import read_manifest, run_batch  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args()
    d = args.data
    arnold = d / "nimble-arnold2013-synthetic"
    base = [
        ("s01", f'markers = "{arnold}/subject01/trials/walk2/markers.trc"\nmodel = "{arnold}/subject01/subject01.osim"'),
        ("s02", f'markers = "{arnold}/subject02/trials/walk2/markers.trc"\nmodel = "{arnold}/subject02/subject02.osim"'),
        ("gait2392", f'setup = "{d}/osim-gait2392-walk/subject01_Setup_IK.xml"'),
        ("gait10dof", f'markers = "{d}/osim-gait10dof-walk/subject01_walk.trc"\n'
                      f'model = "{d}/osim-gait10dof-walk/subject01.osim"'),
        ("s02_generic", f'markers = "{arnold}/subject02/trials/walk2/markers.trc"\nmodel = "{arnold}/unscaled_generic.osim"'),
        ("s01_generic", f'markers = "{arnold}/subject01/trials/walk2/markers.trc"\nmodel = "{arnold}/unscaled_generic.osim"'),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        text = "".join(f'[[trial]]\nname = "{name}_{k}"\n{body}\n' for k in range(args.repeat) for name, body in base)
        session = work / "session.toml"
        session.write_text(text)
        trials = read_manifest(session)
        walls = {}
        for workers in (1, 2):
            t = time.perf_counter()
            result = run_batch(trials, work / f"out{workers}", workers=workers)
            walls[workers] = time.perf_counter() - t
            assert result.ok, result.failed
        from distributed import Client, LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
                Client(cluster) as client:
            client.run(lambda: None)  # the workers up before the clock starts, as a pool's are not
            t = time.perf_counter()
            result = run_batch(trials, work / "outdask", client=client)
            walls["dask"] = time.perf_counter() - t
            assert result.ok, result.failed
        t = time.perf_counter()
        same = True
        for trial in trials:
            s = trial.settings
            out = work / "single" / f"{trial.name}.mot"
            out.parent.mkdir(exist_ok=True)
            cmd = [sys.executable, "-m", "casmocap.cli", "ik", "-o", str(out), "--quiet"]
            cmd += [s["markers"]] if "markers" in s else []
            cmd += ["--model", s["model"]] if "model" in s else []
            cmd += ["--setup", s["setup"]] if "setup" in s else []
            subprocess.run(cmd, check=True)
            same &= out.read_bytes() == (work / "out2" / f"{trial.name}.mot").read_bytes() \
                == (work / "outdask" / f"{trial.name}.mot").read_bytes()
        single = time.perf_counter() - t
        resume = killed_and_resumed(session, work / "killed", work / "out2", len(trials))
    print(f"### `casmocap batch`: {len(trials)} trials\n")
    print("| run | wall [s] | speed-up against 1 worker | against the single commands |")
    print("|---|---|---|---|")
    print(f"| {len(trials)} single `casmocap ik` commands, one after the other | {single:.1f} | | 1.00x |")
    for w in (1, 2):
        print(f"| batch, {w} worker{'s' if w > 1 else ''} | {walls[w]:.1f} | {walls[1] / walls[w]:.2f}x | {single / walls[w]:.2f}x |")
    print(f"| batch on a local Dask cluster, 2 worker processes | {walls['dask']:.1f} | {walls[1] / walls['dask']:.2f}x "
          f"| {single / walls['dask']:.2f}x |")
    print(f"\nevery .mot (pool and Dask) equal to the single run's: {same}")
    print("\n| resume after a kill | trials done before the kill | left running or pending | redone by the rerun "
          "| skipped by the rerun | rerun wall [s] | outputs equal the uninterrupted batch's |")
    print("|---|---|---|---|---|---|---|")
    print(f"| 2 workers, killed at half | {resume['done_before']} | {resume['unfinished']} | {resume['redone']} "
          f"| {resume['skipped']} | {resume['wall']:.1f} | {resume['same']} |")
    return 0


def killed_and_resumed(session: Path, out: Path, reference: Path, n_trials: int) -> dict:
    """Run ``casmocap batch`` (2 workers) as a process, kill it and its workers once half the
    trials are done, rerun it; what the rerun redid and whether the outputs equal ``reference``'s."""
    cmd = [sys.executable, "-m", "casmocap.cli", "batch", str(session), "-o", str(out), "--workers", "2", "--quiet"]
    proc = subprocess.Popen(cmd, start_new_session=True)  # its own process group: the workers die with it
    manifest = out / "manifest.json"
    statuses: list[str] = []
    while proc.poll() is None:
        try:
            statuses = [e["status"] for e in json.loads(manifest.read_text())["trials"]]
        except (OSError, ValueError, KeyError):
            statuses = []
        if statuses.count("done") >= n_trials // 2:
            os.killpg(proc.pid, signal.SIGKILL)
            break
        time.sleep(0.05)
    proc.wait()
    statuses = [e["status"] for e in json.loads(manifest.read_text())["trials"]]
    done_before = statuses.count("done")
    t = time.perf_counter()
    result = run_batch(read_manifest(session), out, workers=2)
    wall = time.perf_counter() - t
    assert result.ok, result.failed
    same = all((out / f"{name}.mot").read_bytes() == (reference / f"{name}.mot").read_bytes()
               for name in result.entries)
    return {"done_before": done_before, "unfinished": n_trials - done_before, "redone": len(result.solved),
            "skipped": len(result.skipped), "wall": wall, "same": same}


if __name__ == "__main__":
    raise SystemExit(main())
