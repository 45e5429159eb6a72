"""A 3D viewer of a reconstruction in one self-contained HTML page.

``casmocap view OUT.mot --model M [--markers M.trc] [--environment SCENE.toml] -o VIEW.html``
writes a page that any current browser opens without network access: the skeleton (a segment from
each body's parent to the body, a dot at each body origin), the experimental markers, the model's
markers and the error line between each pair, the body proxies and the scene's obstacles, with a
time slider, play/pause (space bar), the name under the pointer (a body, a marker and its error)
and a camera that orbits (drag), pans (right drag) and zooms (wheel); the camera follows the body along the floor unless told not to. The page's address sets
where it starts: ``#frame=K`` (0-based), ``hide=proxies,grid`` (layers off), ``follow=0``,
``play=1``.

It draws with three.js 0.170.0 and its OrbitControls, vendored in ``casmocap/viewer/vendor``
(MIT; version and checksums in its README) and embedded gzip-compressed: the page unpacks them
with the browser's ``DecompressionStream`` and imports them as modules from ``blob:`` URLs. The
trial's arrays are embedded as base64 float32 (gzip-compressed too); a non-finite value (a missing
marker, a frame whose coordinates are not finite) is drawn as nothing, never as a zero. Only the
segments, markers and error lines with finite ends are drawn.

The page reports what it drew in the ``data-*`` attributes of its ``#status`` element (the frame
shown, the screen position of every body origin, the number of draw calls; ``data-error`` if a
script failed), which is what the tests read from a headless browser.
"""

from __future__ import annotations

import base64
import gzip
import hashlib
import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import CasmocapError
from casmocap.io.atomic import write_text_atomic
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories, Motion, nearest_samples

_HERE = Path(__file__).resolve().parent
_VENDOR = _HERE / "vendor"
#: the vendored files and their sha256 (vendor/README.md): checked before they are embedded
VENDORED = {
    "three.module.min.js": "08fd7545d13d2c7fb65ab691530a802dafefd638596501854f267d0fb13c39e7",
    "OrbitControls.js": "80efaadea4f8a636a65fb0bd08bfef62f3d93a0bb94e2e7500f23176c5c07f4e",
}
THREE_VERSION = "0.170.0"

STYLE = {
    "background": "#1f2328", "bone": "#f2f2f2", "joint": "#ffd23f", "measured": "#3fa9ff",
    "model_marker": "#ff8c1a", "error": "#ff3b3b", "proxy": "#7fd67f", "obstacle": "#b0b4ba",
    "joint_radius": 0.012, "marker_radius": 0.009,
}


def _vendored(name: str) -> bytes:
    data = (_VENDOR / name).read_bytes()
    if hashlib.sha256(data).hexdigest() != VENDORED[name]:
        raise CasmocapError(f"{_VENDOR / name}: not the vendored three.js {THREE_VERSION} file (checksum differs); reinstall casmocap")
    return data


def _packed(raw: bytes) -> str:
    """gzip (no timestamp: the same input gives the same page) then base64."""
    return base64.b64encode(gzip.compress(raw, compresslevel=9, mtime=0)).decode("ascii")


def _floats(a: NDArray) -> str:
    return _packed(np.ascontiguousarray(a, dtype="<f4").tobytes())


def _plane_quad(point: NDArray, normal: NDArray, centre: NDArray, size: float) -> tuple[list[float], list[int]]:
    """A square of side ``size`` on the plane, centred on ``centre``'s projection onto it."""
    n = normal / np.linalg.norm(normal)
    c = centre - float(np.dot(centre - point, n)) * n
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    h = size / 2
    corners = [c + h * (su * u + sv * v) for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return [float(x) for p in corners for x in p], [0, 1, 2, 0, 2, 3]


def _obstacles(scene: Any, centre: NDArray, size: float) -> list[dict[str, Any]]:
    from casmocap.collision.scene import Box, CapsuleObstacle, HalfSpace, MeshObstacle, Sphere

    out: list[dict[str, Any]] = []
    for o in scene.obstacles:
        if isinstance(o, HalfSpace):
            vertices, faces = _plane_quad(np.asarray(o.point, float), np.asarray(o.normal, float), centre, size)
            out.append({"name": o.name, "kind": "plane", "vertices": vertices, "faces": faces})
        elif isinstance(o, Box):
            out.append({"name": o.name, "kind": "box", "center": list(map(float, o.center)),
                        "size": list(map(float, o.size)), "rotation": [float(x) for x in np.asarray(o.rotation).reshape(-1)]})
        elif isinstance(o, Sphere):
            out.append({"name": o.name, "kind": "sphere", "center": list(map(float, o.center)), "radius": float(o.radius)})
        elif isinstance(o, CapsuleObstacle):
            out.append({"name": o.name, "kind": "capsule", "a": list(map(float, o.a)), "b": list(map(float, o.b)),
                        "radius": float(o.radius)})
        elif isinstance(o, MeshObstacle):
            out.append({"name": o.name, "kind": "mesh", "vertices": [float(x) for x in np.asarray(o.mesh.vertices).reshape(-1)],
                        "faces": [int(i) for i in np.asarray(o.mesh.faces).reshape(-1)]})
    return out


def paired_markers(markers: MarkerTrajectories, times: NDArray, names: Sequence[str]) -> NDArray[np.float64]:
    """(n_frames, len(names), 3) measured positions at ``times``: the sample nearest in time
    within half a sample interval of the marker data, NaN where there is none (another time
    range, another rate) or the marker is absent from the data."""
    out = np.full((len(times), len(names), 3), np.nan)
    k, near = nearest_samples(times, markers.times)
    for j, name in enumerate(names):
        if name in markers.names:
            column = markers.positions[:, markers.index(name)]
            out[near, j] = column[k[near]]
    return out


def viewer_data(
    model: Model, motion: Motion, *, markers: MarkerTrajectories | None = None, scene: Any = None,
    proxies: tuple = (), flags: Sequence[str] | None = None, kinematics: Kinematics | None = None,
) -> dict[str, Any]:
    """What the page draws, as JSON-ready data (arrays packed; see the module docstring).

    Raises:
        CoordinateError: the motion lacks coordinates of the model (named).
        CasmocapError: the motion has no frames.
    """
    from casmocap.collision import Contacts, Environment, Scene
    from casmocap.fk import q_from_motion

    if motion.n_frames == 0:
        raise CasmocapError(f"{motion.source or 'motion'}: the motion has no frames: nothing to view")
    kin = kinematics or Kinematics(model)
    q = q_from_motion(model, motion)
    n = q.shape[0]
    good = np.isfinite(q).all(axis=1)
    names = list(model.body_names)
    origins = np.full((n, len(names), 3), np.nan)
    model_markers = np.full((n, len(model.markers), 3), np.nan)
    if good.any():
        frames = kin.body_frames.map(int(good.sum()))
        _, org = frames(q[good].T)  # origins stacked: (n_bodies, 3 n_good)
        origins[good] = np.asarray(org).reshape(len(names), -1, 3).transpose(1, 0, 2)
        model_markers[good] = kin.markers(q[good])
    index = {b: i for i, b in enumerate(names)}
    segments = [[index[j.parent], index[j.child]] for j in model.joints if j.parent in index and j.child in index]
    arrays: dict[str, str] = {"origins": _floats(origins)}
    marker_names = list(model.marker_names)
    if markers is not None:
        arrays["measured"] = _floats(paired_markers(markers, np.asarray(motion.times, float), marker_names))
        arrays["model_markers"] = _floats(model_markers)
    elif marker_names:
        arrays["model_markers"] = _floats(model_markers)
    contacts = Contacts(model, Environment(scene if scene is not None else Scene(()), tuple(proxies)))
    proxy_list = [{"name": p.name, "body": p.body, "radius": float(p.radius)} for p in contacts.proxies]
    if proxy_list:
        a = np.full((n, len(proxy_list), 3), np.nan)
        b = np.full((n, len(proxy_list), 3), np.nan)
        for i in np.flatnonzero(good):
            a[i], b[i] = contacts.proxy_ends(q[i])
        arrays["proxy_a"], arrays["proxy_b"] = _floats(a), _floats(b)
    # the view: the camera looks at the middle of the motion from the side, the grid under it
    finite = origins[np.isfinite(origins).all(axis=2)]
    up = np.array([0.0, 1.0, 0.0])
    roots = [index[j.child] for j in model.joints if j.parent not in index and j.child in index]
    root = roots[0] if roots else 0
    if finite.size:
        lo, hi = finite.min(axis=0), finite.max(axis=0)
        extent = float(max(np.max(hi - lo), 1.0))
        # the body's own size (largest extent within one frame), for the camera distance
        per_frame = [np.ptp(f[np.isfinite(f).all(axis=1)], axis=0).max() for f in origins[good] if np.isfinite(f).any()]
        body = float(max(np.median(per_frame), 0.5)) if per_frame else 1.0
        floor = (lo + hi) / 2
        floor[1] = lo[1] - 0.1
        start = origins[int(np.flatnonzero(good)[0]), root] if good.any() else (lo + hi) / 2
        centre = start if np.isfinite(start).all() else (lo + hi) / 2
    else:
        centre, extent, floor, body = np.zeros(3), 2.0, np.zeros(3), 1.0
    eye = centre + np.array([0.0, 0.2, 1.0]) * (1.8 * body + 0.6)
    grid_size = float(np.ceil(extent + 2.0))
    obstacles = _obstacles(scene, centre, grid_size) if scene is not None else []
    return {
        "n_frames": n, "times": [float(t) for t in motion.times], "bodies": names, "segments": segments,
        "marker_names": marker_names, "proxies": proxy_list, "obstacles": obstacles, "arrays": arrays,
        "flags": list(flags) if flags is not None else None, "up": up.tolist(),
        "view": {"target": centre.tolist(), "eye": eye.tolist(), "root": root},
        "grid": {"center": floor.tolist(), "size": grid_size, "step": 0.5},
        "style": STYLE, "source": motion.source or "",
    }


_LOADER = """
const status = document.getElementById("status");
function fail(message) {
  status.dataset.error = String(message);
  const banner = document.getElementById("error");
  banner.textContent = "The viewer could not start: " + message;
  banner.style.display = "block";
}
window.addEventListener("error", (e) => fail(e.message));
// what the page's scripts (three.js included) report on the console is kept for tests and scripts
const said = [];
for (const level of ["error", "warn"]) {
  const original = console[level].bind(console);
  console[level] = (...args) => { said.push(level + ": " + args.map(String).join(" ")); status.dataset.console = said.join("\\n"); original(...args); };
}
window.addEventListener("unhandledrejection", (e) => fail(e.reason));
async function bytes(id) {
  const b64 = document.getElementById(id).textContent.trim();
  const raw = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
  const stream = new Blob([raw]).stream().pipeThrough(new DecompressionStream("gzip"));
  return new Uint8Array(await new Response(stream).arrayBuffer());
}
const text = async (id) => new TextDecoder().decode(await bytes(id));
const moduleURL = (source) => URL.createObjectURL(new Blob([source], { type: "text/javascript" }));
try {
  if (!window.WebGL2RenderingContext && !window.WebGLRenderingContext) throw new Error("this browser has no WebGL");
  const threeURL = moduleURL(await text("three-js"));
  const orbit = (await text("orbit-js")).replace(/from\\s*['"]three['"]/g, `from "${threeURL}"`);
  const THREE = await import(threeURL);
  const { OrbitControls } = await import(moduleURL(orbit));
  const { start } = await import(moduleURL(await text("viewer-js")));
  const data = JSON.parse(document.getElementById("trial").textContent);
  for (const [name, id] of Object.entries(data.arrays)) {
    const b = await bytes("array-" + name);
    data.arrays[name] = new Float32Array(b.buffer, b.byteOffset, b.byteLength / 4);
  }
  window.casmocapViewer = start(THREE, OrbitControls, data, status);
} catch (e) {
  fail(e && e.message ? e.message : e);
}
"""

_STYLE = (
    "html,body{margin:0;height:100%;background:#1f2328;color:#e6e6e6;font:13px sans-serif;overflow:hidden}"
    "#view{position:absolute;top:0;left:0;width:100%;height:calc(100% - 64px)}"
    "#bar{position:absolute;bottom:0;left:0;right:0;height:64px;padding:6px 10px;box-sizing:border-box;background:#2b3038}"
    "#bar .row{display:flex;align-items:center;gap:10px}#frame{flex:1}"
    "#layers label{margin-right:10px;white-space:nowrap}#title{position:absolute;top:6px;left:10px;opacity:.8}"
    "#error{display:none;position:absolute;top:40%;left:10%;right:10%;padding:1em;background:#5a1e1e;color:#fff}"
    "button{min-width:4.5em}"
    "#tip{display:none;position:absolute;pointer-events:none;padding:2px 6px;background:#000c;border-radius:3px}"
)


def build_viewer(data: dict[str, Any], title: str = "casmocap viewer") -> str:
    """The viewer page for :func:`viewer_data`'s ``data``."""
    payload = dict(data)
    arrays = payload.pop("arrays")
    payload["arrays"] = {name: name for name in arrays}
    trial = json.dumps(payload, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    blocks = [
        f'<script type="application/octet-stream" id="three-js">{_packed(_vendored("three.module.min.js"))}</script>',
        f'<script type="application/octet-stream" id="orbit-js">{_packed(_vendored("OrbitControls.js"))}</script>',
        f'<script type="application/octet-stream" id="viewer-js">{_packed((_HERE / "viewer.js").read_bytes())}</script>',
        *(f'<script type="application/octet-stream" id="array-{name}">{value}</script>' for name, value in arrays.items()),
        f'<script type="application/json" id="trial">{trial}</script>',
    ]
    t = html.escape(title)
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{t}</title><style>{_STYLE}</style></head><body>"
        f"<canvas id='view'></canvas><div id='title'>{t}</div><div id='error'></div><div id='tip'></div>"
        "<div id='bar'><div class='row'><button id='play'>play</button>"
        "<input id='frame' type='range' min='0' max='0' value='0' step='1' aria-label='frame'></div>"
        "<div class='row'><span id='info'></span></div><div class='row' id='layers'></div></div>"
        "<div id='status' hidden></div>"
        + "".join(blocks)
        + f'<script type="module">{_LOADER}</script>'
        f"<!-- three.js {THREE_VERSION} (MIT), embedded: see casmocap/viewer/vendor -->"
        "</body></html>\n"
    )


def records_beside(motion_path: str | Path, records_path: str | Path | None = None) -> Path:
    """The per-frame record of a solved motion: ``records_path``, else ``OUT.frames.csv`` beside ``OUT.mot``."""
    return Path(records_path) if records_path else Path(motion_path).with_name(Path(motion_path).stem + ".frames.csv")


def record_flags(rows: Sequence[dict[str, str]], motion: Motion) -> list[str] | None:
    """Each frame's flags from the record's rows, or None where the record is not this motion's."""
    return [r.get("flags") or "" for r in rows] if rows and len(rows) == motion.n_frames else None


def viewer_page(
    motion_path: str | Path, model_path: str | Path, *, markers_path: str | Path | None = None,
    environment_path: str | Path | None = None, proxies_path: str | Path | None = None,
    records_path: str | Path | None = None,
) -> str:
    """The viewer page of a solved motion (see the module docstring).

    Raises:
        CasmocapError: unreadable inputs (the readers' typed errors), a motion that does not
            match the model (the coordinates named).
    """
    from casmocap.io import read_markers, read_motion
    from casmocap.io.records import read_rows_csv
    from casmocap.model.loading import load_model

    model = load_model(model_path)
    motion = read_motion(motion_path, rotational=model)
    markers = read_markers(markers_path) if markers_path is not None else None
    scene = None
    proxies: tuple = ()
    if environment_path is not None:
        from casmocap.collision import load_scene

        scene = load_scene(environment_path)
    if proxies_path is not None:
        from casmocap.collision import load_proxies

        proxies = load_proxies(proxies_path, model)
    records_file = records_beside(motion_path, records_path)
    rows = read_rows_csv(records_file) if records_file.is_file() else []
    data = viewer_data(model, motion, markers=markers, scene=scene, proxies=proxies, flags=record_flags(rows, motion))
    return build_viewer(data, f"casmocap: {Path(motion_path).name} on {model.name}")


def write_viewer(path: str | Path, motion_path: str | Path, model_path: str | Path, **options: Any) -> None:
    """Write :func:`viewer_page`'s page atomically."""
    write_text_atomic(path, viewer_page(motion_path, model_path, **options))
