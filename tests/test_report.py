"""The HTML report: self-contained, with the plots and the figures of the solve."""

from __future__ import annotations

import re

from casmocap.cli import main


def test_report_of_a_solved_walk(tmp_path, data_dir):
    folder = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    markers = folder / "trials" / "walk2" / "markers.trc"
    model = folder / "subject01.osim"
    out = tmp_path / "walk.mot"
    assert main(["ik", str(markers), "--model", str(model), "--end", "3.6", "-o", str(out), "--quiet"]) == 0
    report = tmp_path / "walk.html"
    assert main(["report", str(out), "--model", str(model), "--markers", str(markers),
                 "--reference", str(folder / "coordinates.sto"), "-o", str(report), "--quiet"]) == 0
    page = report.read_text()
    images = re.findall(r'src="data:image/png;base64,[A-Za-z0-9+/=]+"', page)
    assert len(images) >= 4  # errors per frame, per marker, joint angles, flags
    assert "http://" not in page and "https://" not in page  # nothing fetched when it opens
    assert "hip_flexion_r" in page and "solved" in page and "sha256" in page
    worst = re.search(r"<h3>Worst marker of the frame</h3><table><tr><th>marker</th><th>frames</th></tr>(.*?)</table>", page)
    assert worst is not None
    table = re.findall(r"<td>([^<]+)</td><td>(\d+)</td>", worst.group(1))
    from casmocap.io.records import read_rows_csv
    from casmocap.model.osim import load_osim

    # every frame has one worst marker (the exact model: which one is round-off, so only counted)
    n_frames = len(read_rows_csv(out.with_name("walk.frames.csv")))
    counts = [int(c) for _, c in table]
    assert counts == sorted(counts, reverse=True) and {n for n, _ in table} <= set(load_osim(model).marker_names)
    assert sum(counts) == n_frames or (len(table) == 10 and sum(counts) < n_frames)
    # the solve's settings, from the casmocap= line casmocap ik wrote in the .mot's header
    assert "casmocap 0.1.0, gauss-newton" in page and "level 2: hold" in page and "end = 3.6" in page
    rms = re.search(r"coordinate RMS against the reference, mean</th><td>([0-9.e-]+) deg", page)
    assert rms is not None and float(rms.group(1)) < 1e-6  # the exact model: the solve is the truth
    assert main(["report", str(out), "--model", str(model), "-o", str(tmp_path / "x.txt"), "--quiet"]) == 2


def test_report_renders_in_a_headless_browser(tmp_path, data_dir):
    """The page opened by a real browser (Chromium, headless, no network): its screenshot shows
    the plots (matplotlib's blue lines and bars present well down the page)."""
    import shutil
    import subprocess

    import numpy as np
    import pytest

    browser = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if browser is None:
        pytest.skip("no Chromium on this machine (.ci/run installs it: apt-get install chromium)")
    folder = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    markers = folder / "trials" / "walk2" / "markers.trc"
    model = folder / "subject01.osim"
    assert main(["ik", str(markers), "--model", str(model), "--end", "3.5", "-o", str(tmp_path / "w.mot"), "--quiet"]) == 0
    assert main(["report", str(tmp_path / "w.mot"), "--model", str(model), "--markers", str(markers),
                 "-o", str(tmp_path / "w.html"), "--quiet"]) == 0
    shot = tmp_path / "shot.png"
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1200,3000",
                    f"--screenshot={shot}", (tmp_path / "w.html").as_uri()], capture_output=True, timeout=120, check=False)
    assert shot.is_file()
    import matplotlib.image

    pixels = matplotlib.image.imread(shot)[..., :3]
    blue = (np.abs(pixels - np.array([0.12, 0.47, 0.71])) < 0.08).all(axis=2)  # matplotlib's first colour
    rows = np.flatnonzero(blue.any(axis=1))
    assert rows.size > 200 and rows.max() > 1500  # the plots are drawn, down the page


def test_report_pairs_a_reference_by_time_and_says_what_it_lacks(tmp_path, data_dir):
    """A reference covering half of the trial is paired frame by frame where it has frames and
    said to lack the others: never extrapolated."""
    import numpy as np

    from casmocap.io import read_motion, write_motion
    from casmocap.model.osim import load_osim
    from casmocap.motion import Motion
    from casmocap.report import build_report

    folder = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    model_path = folder / "subject01.osim"
    out = tmp_path / "walk.mot"
    assert main(["ik", str(folder / "trials" / "walk2" / "markers.trc"), "--model", str(model_path), "--end", "3.6",
                 "-o", str(out), "--quiet"]) == 0
    model = load_osim(model_path)
    motion = read_motion(out, rotational=model)
    half = motion.n_frames // 2
    shifted = np.array(motion.values, dtype=float)[:half]
    shifted[:, motion.names.index("hip_flexion_r")] += np.radians(1.0)  # 1 deg off where it exists
    reference = tmp_path / "ref.mot"
    write_motion(reference, Motion(motion.names, motion.times[:half], shifted), rotational=model)
    page = build_report(out, str(model_path), reference_path=reference, viewer=False)
    assert f"{half} of {motion.n_frames} ({motion.n_frames - half} frames of the motion have none" in page
    row = re.search(r"<td>hip_flexion_r</td><td>([0-9.]+)</td>", page)
    assert row is not None and abs(float(row.group(1)) - 1.0) < 1e-3  # the paired frames only
