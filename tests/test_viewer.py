"""The 3D viewer: a self-contained page with the pinned three.js, the trial's data exact, and a
real headless browser that draws the skeleton where the page says and moves it with the slider."""

from __future__ import annotations

import base64
import gzip
import hashlib
import json
import re
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pytest
from _browser import Browser

from casmocap.cli import main
from casmocap.errors import CasmocapError, CoordinateError
from casmocap.fk import q_from_motion
from casmocap.io import read_motion, write_motion
from casmocap.kinematics import Kinematics
from casmocap.model.osim import load_osim
from casmocap.motion import Motion
from casmocap.viewer import VENDORED, viewer_data, viewer_page


def _blocks(page: str) -> dict[str, bytes]:
    """The page's embedded blocks, unpacked (base64, then gunzip)."""
    found = re.findall(r'<script type="application/octet-stream" id="([^"]+)">([A-Za-z0-9+/=]+)</script>', page)
    return {name: gzip.decompress(base64.b64decode(b64)) for name, b64 in found}


def _trial(page: str) -> dict:
    return json.loads(re.search(r'<script type="application/json" id="trial">(.*?)</script>', page, re.S).group(1))


@pytest.fixture(scope="module")
def solved(tmp_path_factory, data_dir):
    folder = data_dir / "nimble-arnold2013-synthetic" / "subject01"
    markers = folder / "trials" / "walk2" / "markers.trc"
    model = folder / "subject01.osim"
    out = tmp_path_factory.mktemp("view") / "walk.mot"
    assert main(["ik", str(markers), "--model", str(model), "--end", "3.5", "-o", str(out), "--quiet"]) == 0
    return out, model, markers


def test_page_embeds_the_pinned_three_js_and_fetches_nothing(solved, tmp_path):
    mot, model, markers = solved
    view = tmp_path / "view.html"
    assert main(["view", str(mot), "--model", str(model), "--markers", str(markers), "-o", str(view), "--quiet"]) == 0
    page = view.read_text()
    assert "http://" not in page and "https://" not in page  # nothing is fetched when it opens
    blocks = _blocks(page)
    for name, digest in VENDORED.items():  # the vendored files, byte for byte
        key = {"three.module.min.js": "three-js", "OrbitControls.js": "orbit-js"}[name]
        assert hashlib.sha256(blocks[key]).hexdigest() == digest
    assert b'const t="170"' in blocks["three-js"]  # three.js r170
    trial = _trial(page)
    assert trial["n_frames"] == read_motion(mot).n_frames
    assert {"origins", "measured", "model_markers", "proxy_a", "proxy_b"} <= set(trial["arrays"])


def test_embedded_positions_are_the_model_forward_kinematics(solved):
    """Body origins and model markers in the page equal casmocap's FK of the motion (float32),
    and the measured markers equal the marker file's samples at the motion's times."""
    mot, model_path, markers_path = solved
    page = viewer_page(mot, model_path, markers_path=markers_path)
    trial, blocks = _trial(page), _blocks(page)
    n, nb, nm = trial["n_frames"], len(trial["bodies"]), len(trial["marker_names"])
    origins = np.frombuffer(blocks["array-origins"], "<f4").reshape(n, nb, 3)
    model_markers = np.frombuffer(blocks["array-model_markers"], "<f4").reshape(n, nm, 3)
    model = load_osim(model_path)
    kin = Kinematics(model)
    motion = read_motion(mot, rotational=model)
    q = q_from_motion(model, motion)
    for k in (0, n // 2, n - 1):
        poses = kin.body_poses(q[k])
        expected = np.array([poses[b].translation for b in trial["bodies"]])
        assert np.abs(origins[k] - expected).max() < 1e-6  # float32 of metres: ~0.1 um
        assert np.abs(model_markers[k] - kin.markers(q[k])).max() < 1e-6
    from casmocap.io import read_markers

    data = read_markers(markers_path)
    measured = np.frombuffer(blocks["array-measured"], "<f4").reshape(n, nm, 3)
    k = n // 3
    j = int(np.argmin(np.abs(data.times - motion.times[k])))
    name = trial["marker_names"][5]
    assert np.abs(measured[k, 5] - data.positions[j, data.index(name)]).max() < 1e-6
    # every joint of the model is a segment from its parent body to its child body
    assert len(trial["segments"]) == sum(1 for jt in model.joints if jt.parent != "ground")


def _with_gaps(mot: Path, model_path: Path, out: Path, gaps: dict[int, slice | int]) -> tuple[Path, Motion, np.ndarray]:
    """``mot`` written again to ``out`` with NaN at ``gaps`` (frame -> columns)."""
    model = load_osim(model_path)
    motion = read_motion(mot, rotational=model)
    values = np.array(motion.values, dtype=float)
    for frame, columns in gaps.items():
        values[frame, columns] = np.nan
    write_motion(out, Motion(motion.names, motion.times, values, motion.source), rotational=model)
    return out, motion, values


def test_non_finite_frames_are_gaps_not_zeros(solved, tmp_path):
    mot, model_path, _ = solved
    # frame 3 all NaN; frame 4 one coordinate NaN: enough for no posture on that frame
    broken, motion, values = _with_gaps(mot, model_path, tmp_path / "broken.mot", {3: slice(None), 4: 2})
    model = load_osim(model_path)
    page = viewer_page(broken, model_path)
    trial, blocks = _trial(page), _blocks(page)
    origins = np.frombuffer(blocks["array-origins"], "<f4").reshape(trial["n_frames"], -1, 3)
    assert np.isnan(origins[3]).all() and np.isnan(origins[4]).all()
    assert np.isfinite(origins[5]).all() and np.isfinite(origins[2]).all()
    values[4, 2] = np.inf  # an infinite value is no motion at all: the reader refuses it, naming the line
    write_motion(broken, Motion(motion.names, motion.times, values, motion.source), rotational=model)
    with pytest.raises(CasmocapError, match=r"broken.mot:\d+: column \d+ is infinite"):
        viewer_page(broken, model_path)


def test_bad_inputs_are_typed_errors(solved, tmp_path, data_dir):
    mot, model_path, _ = solved
    other = data_dir / "osim-gait2392-walk" / "subject01_simbody.osim"
    if other.is_file():
        with pytest.raises(CoordinateError, match="no column for coordinates"):
            viewer_page(mot, other)
        assert main(["view", str(mot), "--model", str(other), "-o", str(tmp_path / "v.html"), "--quiet"]) == 2
    model = load_osim(model_path)
    motion = read_motion(mot, rotational=model)
    empty = tmp_path / "empty.mot"
    write_motion(empty, Motion(motion.names, motion.times[:0], np.zeros((0, len(motion.names))), None), rotational=model)
    with pytest.raises(CasmocapError, match=r"empty\.mot:8: no data rows"):  # the reader refuses it
        viewer_page(empty, model_path)
    with pytest.raises(CasmocapError, match="no frames: nothing to view"):  # and so does the API
        viewer_data(model, Motion(motion.names, motion.times[:0], np.zeros((0, len(motion.names)))))
    assert main(["view", str(mot), "--model", str(model_path), "-o", str(tmp_path / "v.txt"), "--quiet"]) == 2
    assert not (tmp_path / "v.html").exists()


# -- a real browser ---------------------------------------------------------------------------
STATUS = "({...document.getElementById('status').dataset})"
LOADED = "(s => !!s && (s.dataset.ready === '1' || !!s.dataset.error))(document.getElementById('status'))"


def _png(data: bytes) -> np.ndarray:
    import io

    import matplotlib.image

    return matplotlib.image.imread(io.BytesIO(data), format="png")[..., :3]


def _shown(browser: Browser, page: Path, fragment: str) -> dict:
    browser.open(page.as_uri() + "#" + quote(fragment, safe="=&,"))
    browser.wait_for(LOADED)
    status = browser.evaluate(STATUS)
    assert status.get("ready") == "1" and "error" not in status, status
    return status


def test_the_browser_draws_the_skeleton_where_the_page_says_and_the_slider_moves_it(solved, tmp_path):
    mot, model, markers = solved
    view = tmp_path / "view.html"
    assert main(["view", str(mot), "--model", str(model), "--markers", str(markers), "-o", str(view), "--quiet"]) == 0
    n = _trial(view.read_text())["n_frames"]
    with Browser() as browser:
        # only the joints and the bones: the joints are drawn unlit, in their own colour
        first = _shown(browser, view, "frame=0&follow=0&hide=proxies,markers,model markers,marker errors,grid")
        pixels = _png(browser.screenshot())
        assert pixels.std() > 0.02  # not blank
        yellow = (np.abs(pixels - np.array([1.0, 0.824, 0.247])) < 0.12).all(axis=2)  # the joints' #ffd23f
        joints = [p for p in json.loads(first["joints"]) if p is not None]
        h, w = yellow.shape
        hits = sum(bool(yellow[max(y - 3, 0): y + 4, max(x - 3, 0): x + 4].any()) for x, y in joints if 0 <= x < w and 0 <= y < h)
        assert len(joints) == len(_trial(view.read_text())["bodies"])
        assert hits >= 0.8 * len(joints)  # a dot where the page projected each joint (a few hide others)
        assert yellow.sum() < 0.02 * yellow.size  # and not everywhere
        # the pointer on the root body's origin names it (or a body whose origin is drawn there too)
        trial = _trial(view.read_text())
        screen = json.loads(first["joints"])
        x, y = screen[trial["view"]["root"]]
        browser.move(x, y)
        label = browser.wait_for("document.getElementById('status').dataset.hover")
        near = {f"{trial['bodies'][b]} (body origin)" for b, p in enumerate(screen) if p and abs(p[0] - x) <= 4 and abs(p[1] - y) <= 4}
        assert label in near, (label, near)
        browser.move(5, 5)  # the empty corner: no name
        browser.wait_for("document.getElementById('status').dataset.hover === ''")
        # the slider dragged with the mouse, as a user does: another frame, the skeleton moved on screen
        left, top, width, height = browser.evaluate(
            "(r => [r.left, r.top, r.width, r.height])(document.getElementById('frame').getBoundingClientRect())")
        browser.drag((left + 6, top + height / 2), (left + width / 2, top + height / 2))
        browser.wait_for("document.getElementById('status').dataset.frame !== '0'")
        moved = browser.evaluate(STATUS)
        assert abs(int(moved["frame"]) - n / 2) < 0.1 * n
        a = np.array(joints)
        b = np.array([p for p in json.loads(moved["joints"]) if p is not None])
        assert np.abs(a - b).max() > 5  # pixels
        assert np.abs(_png(browser.screenshot()) - pixels).max() > 0.2
        # play advances the frames by itself
        browser.evaluate("document.getElementById('play').click()")
        browser.wait_for(f"document.getElementById('status').dataset.frame !== '{moved['frame']}'", timeout=10)
        assert not browser.exceptions, browser.exceptions
        assert not browser.console, browser.console  # nothing said on the console, three.js included


def test_the_browser_leaves_non_finite_frames_empty(solved, tmp_path):
    mot, model_path, _ = solved
    broken, _, _ = _with_gaps(mot, model_path, tmp_path / "broken.mot", {2: slice(None)})
    view = tmp_path / "broken.html"
    assert main(["view", str(broken), "--model", str(model_path), "-o", str(view), "--quiet"]) == 0
    with Browser() as browser:
        assert all(p is None for p in json.loads(_shown(browser, view, "frame=2")["joints"]))  # nothing drawn
        assert all(p is not None for p in json.loads(_shown(browser, view, "frame=3")["joints"]))
        assert not browser.exceptions and not browser.console, (browser.exceptions, browser.console)


def test_the_report_embeds_the_viewer_and_it_runs_there(solved, tmp_path):
    mot, model, markers = solved
    report = tmp_path / "report.html"
    assert main(["report", str(mot), "--model", str(model), "--markers", str(markers), "-o", str(report), "--quiet"]) == 0
    assert "<iframe" in report.read_text()
    with Browser() as browser:
        browser.open(report.as_uri())
        frame = "document.querySelector('iframe').contentDocument"
        browser.wait_for("(f => !!f && !!f.contentDocument && !!f.contentDocument.getElementById('status')"
                         " && f.contentDocument.getElementById('status').dataset.ready === '1')(document.querySelector('iframe'))")
        assert browser.evaluate(f"{frame}.getElementById('status').dataset.error") is None
        assert not browser.exceptions and not browser.console, (browser.exceptions, browser.console)
    plain = tmp_path / "plain.html"
    assert main(["report", str(mot), "--model", str(model), "--no-viewer", "-o", str(plain), "--quiet"]) == 0
    assert "<iframe" not in plain.read_text() and plain.stat().st_size < report.stat().st_size / 2


def test_viewer_of_opensims_own_result_on_the_gait2392_walk(data_dir):
    """OpenSim's IK output (degrees) for its Gait2392 walk: the page's model markers sit on the
    measured ones to within the IK's centimetre residuals, frame by frame."""
    folder = data_dir / "osim-gait2392-walk"
    page = viewer_page(folder / "OutputReference" / "subject01_walk1_ik.mot", folder / "subject01_simbody.osim",
                       markers_path=folder / "subject01_walk1.trc")
    trial, blocks = _trial(page), _blocks(page)
    n, nm = trial["n_frames"], len(trial["marker_names"])
    measured = np.frombuffer(blocks["array-measured"], "<f4").reshape(n, nm, 3)
    model = np.frombuffer(blocks["array-model_markers"], "<f4").reshape(n, nm, 3)
    gap = np.linalg.norm(measured - model, axis=2)
    seen = np.isfinite(gap)
    # the stored IK result runs to 4.0 s, the marker file to 2.5 s: frames past its end have no
    # measured markers (nothing drawn), those within it have those the file has
    from casmocap.io import read_markers

    data = read_markers(folder / "subject01_walk1.trc")
    within = np.array(trial["times"]) <= data.times[-1] + 1e-9
    in_file = np.array([m in data.names for m in trial["marker_names"]])  # the walk lacks the static-only markers
    assert within.sum() > 100 and seen[np.ix_(within, in_file)].all() and not seen[~within].any() and not seen[:, ~in_file].any()
    assert np.median(gap[seen]) < 0.03  # metres: the IK's residuals, not a wrong unit or frame
