"""A self-contained HTML report of a reconstruction: plots and a summary, no network needed.

``casmocap report OUT.mot --model M [--markers M.trc] [--reference REF.mot] -o REPORT.html``: the
figures are matplotlib PNGs embedded in the page (base64 data URLs); nothing is fetched when it is
opened. From the solved motion, its per-frame record (``OUT.frames.csv``, when beside it), the
marker data and a reference motion (OpenSim's result, or ground truth):

- marker error per frame (RMS and maximum, from the record or recomputed with the model's forward
  kinematics; which marker is the worst, and on how many frames) and per marker (RMS over the
  trial);
- every rotational coordinate over time, its joint limits shaded, the reference overlaid, with the
  RMS difference to the reference in a table;
- the record's flags over time (which frames were flagged, and why), each level's objective per
  frame, the joint limits active and, for a solve with a scene, the smallest clearance and the
  penetration per frame;
- a summary: frames, success rate, marker error statistics, inputs with their sha256, versions;
- the 3D viewer of :mod:`casmocap.viewer` in a frame at the top (``viewer=False`` leaves it out).
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any

import numpy as np

from casmocap.io.atomic import write_text_atomic


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _settings_rows(header: dict[str, str]) -> list[tuple[str, str]]:
    """The solve's settings from the ``casmocap=`` line that ``casmocap ik`` writes in the .mot
    header (:func:`casmocap.session.solve_settings`)."""
    import json

    try:
        settings = json.loads(header["casmocap"])
        levels = settings.pop("levels")
    except (KeyError, ValueError, TypeError, AttributeError):
        return [("solver settings", "not recorded in the motion file (it was not written by casmocap ik)")]
    rows = [("solved by", f"casmocap {settings.pop('version', '?')}, {settings.pop('method', '?')}"
                          + (", compiled functions" if settings.pop("codegen", False) else ""))]
    for k, level in enumerate(levels, start=1):
        tasks = ", ".join(level.get("tasks", []))
        rows.append((f"level {k}: {level.get('name', '')}",
                     f"{tasks} (tolerance {level.get('absolute_tolerance')} + {level.get('relative_tolerance')} relative)"))
    chosen = {k: v for k, v in settings.items() if v not in (None, False)}
    if chosen:
        rows.append(("settings", ", ".join(f"{k} = {v}" for k, v in sorted(chosen.items()))))
    return rows


def _column(records: list[dict[str, str]], name: str) -> np.ndarray:
    out = []
    for r in records:
        try:
            out.append(float(r.get(name) or "nan"))
        except ValueError:
            out.append(float("nan"))
    return np.array(out)


def _record_sections(records: list[dict[str, str]], plt: Any) -> list[str]:
    """Plots of the per-frame record: each level's objective, the active joint limits and, where
    the solve had a scene, the smallest clearance and the penetration."""
    out: list[str] = []
    t = _column(records, "time")
    levels = [k for k in records[0] if k.startswith("objective_L")]
    if levels:
        fig, ax = plt.subplots(figsize=(9, 3))
        for k in levels:
            v = _column(records, k)
            ax.plot(t, np.where(v > 0, v, np.nan), label=f"level {k.removeprefix('objective_L')}")
        ax.set_yscale("log")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("objective F_k")
        ax.legend(fontsize=7)
        out.append(f'<h2>Objective of each level per frame</h2><img alt="objectives per level" src="{_png(fig)}">')
    limits = sorted({c for r in records for c in (r.get("active_limits") or "").split(";") if c})
    if limits:
        fig, ax = plt.subplots(figsize=(9, 0.35 * len(limits) + 1))
        for y, name in enumerate(limits):
            at = [tk for tk, r in zip(t, records) if name in (r.get("active_limits") or "").split(";")]
            ax.scatter(at, [y] * len(at), s=6)
        ax.set_yticks(range(len(limits)), limits)
        ax.set_xlabel("time [s]")
        out.append(f'<h2>Joint limits active</h2><img alt="active limits" src="{_png(fig)}">')
    if "min_clearance_mm" in records[0]:
        fig, ax = plt.subplots(figsize=(9, 3))
        ax.plot(t, _column(records, "min_clearance_mm"), label="smallest clearance")
        ax.plot(t, _column(records, "penetration_mm"), label="penetration")
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("[mm]")
        ax.legend(fontsize=7)
        out.append(f'<h2>Clearance from the scene</h2><img alt="clearance" src="{_png(fig)}">')
    return out


def build_report(
    motion_path: str | Path, model_path: str, *, markers_path: str | Path | None = None,
    reference_path: str | Path | None = None, records_path: str | Path | None = None,
    viewer: bool = True, environment_path: str | Path | None = None,
) -> str:
    """The report's HTML text (see the module docstring).

    Raises:
        CasmocapError: unreadable inputs (typed errors of the readers).
    """
    try:
        import matplotlib
    except ImportError:
        from casmocap.errors import CasmocapError

        raise CasmocapError("the report draws with matplotlib: pip install -e \".[plot]\"") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from casmocap.batch import sha256, versions
    from casmocap.fk import markers_along_motion, q_from_motion
    from casmocap.io import MOTION_SUFFIXES, read_markers, read_motion
    from casmocap.io.mot import read_mot_with_report
    from casmocap.io.records import read_rows_csv
    from casmocap.model.loading import load_model
    from casmocap.motion import nearest_samples
    from casmocap.viewer import paired_markers, record_flags, records_beside

    model = load_model(model_path)
    if Path(motion_path).suffix.lower() not in MOTION_SUFFIXES:
        read_motion(motion_path)  # the reader's typed error for a file that is no motion
    read = read_mot_with_report(motion_path, rotational=model)
    motion = read.motion
    q = q_from_motion(model, motion)
    t = motion.times
    records_file = records_beside(motion_path, records_path)
    records = read_rows_csv(records_file) if records_file.is_file() else []
    sections: list[str] = []
    summary: list[tuple[str, str]] = [("frames", str(motion.n_frames)),
                                      ("time", f"{t[0]:.3f} - {t[-1]:.3f} s" if len(t) else "-")]
    summary += _settings_rows(dict(read.report.header))
    if records:
        ok = [r.get("success") == "1" for r in records]
        summary.append(("solved", f"{sum(ok)} of {len(ok)} ({100 * sum(ok) / max(len(ok), 1):.1f} %)"))
    # marker errors
    per_marker: dict[str, float] = {}
    data = read_markers(markers_path) if markers_path is not None else None
    if data is not None:
        fk = markers_along_motion(model, motion)
        names = [n for n in fk.names if n in data.names]
        _, near = nearest_samples(t, data.times)
        err = np.linalg.norm(fk.select(tuple(names)).positions - paired_markers(data, t, names), axis=2) * 1e3  # mm
        if not near.all():
            summary.append(("marker data", f"{int((~near).sum())} of {len(t)} frames of the motion have no marker sample at their time"))
        with np.errstate(invalid="ignore"):
            rms_frame = np.sqrt(np.nanmean(err**2, axis=1))
            max_frame = np.nanmax(np.where(np.isfinite(err), err, -np.inf), axis=1)
            per_marker = {n: float(np.sqrt(np.nanmean(err[:, j] ** 2))) for j, n in enumerate(names)}
        seen = np.isfinite(err).any(axis=1)
        worst_frame = [names[int(np.nanargmax(row))] if ok else "" for row, ok in zip(err, seen)]
        summary.append(("marker RMS, median / max over frames", f"{np.nanmedian(rms_frame):.2f} / {np.nanmax(rms_frame):.2f} mm"))
    elif records:
        rms_frame, max_frame = _column(records, "marker_rms_mm"), _column(records, "marker_max_mm")
        worst_frame = [r.get("worst_marker") or "" for r in records]
        summary.append(("marker RMS, median / max over frames", f"{np.nanmedian(rms_frame):.2f} / {np.nanmax(rms_frame):.2f} mm"))
    else:
        rms_frame = max_frame = None
        worst_frame = []
    if rms_frame is not None and max_frame is not None:
        fig, ax = plt.subplots(figsize=(9, 3))
        ax.plot(t[: len(rms_frame)], rms_frame, label="RMS")
        ax.plot(t[: len(max_frame)], max_frame, label="max", alpha=0.7)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("marker error [mm]")
        ax.legend()
        sections.append(f'<h2>Marker error per frame</h2><img alt="marker error per frame" src="{_png(fig)}">')
        counts: dict[str, int] = {}
        for name in worst_frame:
            if name:
                counts[name] = counts.get(name, 0) + 1
        if counts:  # which marker is the frame's worst, and how often
            top = sorted(counts.items(), key=lambda kv: -kv[1])[:10]
            cells = "".join(f"<tr><td>{html.escape(n)}</td><td>{c}</td></tr>" for n, c in top)
            sections.append("<h3>Worst marker of the frame</h3><table><tr><th>marker</th><th>frames</th></tr>"
                            f"{cells}</table>")
    if per_marker:
        order = sorted(per_marker, key=lambda n: -per_marker[n])
        fig, ax = plt.subplots(figsize=(9, max(3, 0.18 * len(order))))
        ax.barh(order[::-1], [per_marker[n] for n in order[::-1]])
        ax.set_xlabel("RMS error over the trial [mm]")
        sections.append(f'<h2>Marker error per marker</h2><img alt="marker error per marker" src="{_png(fig)}">')
    # coordinates
    reference = read_motion(reference_path, rotational=model) if reference_path is not None else None
    if reference is not None:
        # paired by time (the nearest reference frame within half its interval), never interpolated
        # across or extrapolated beyond it
        ref_idx, ref_near = nearest_samples(t, reference.times)
        summary.append(("reference frames paired by time",
                        f"{int(ref_near.sum())} of {len(t)}" + ("" if ref_near.all() else
                        f" ({int((~ref_near).sum())} frames of the motion have none: left out of the differences)")))
    rot = [i for i, n in enumerate(model.q_names) if model.coordinate(n).is_rotational]
    diffs: list[tuple[str, float]] = []
    if rot:
        cols = 4
        rows_n = int(np.ceil(len(rot) / cols))
        fig, axes = plt.subplots(rows_n, cols, figsize=(12, 2.2 * rows_n), squeeze=False, sharex=True)
        for k, i in enumerate(rot):
            ax = axes[k // cols][k % cols]
            name = model.q_names[i]
            c = model.coordinate(name)
            if c.clamped and np.isfinite(c.range).all() and max(abs(c.range[0]), abs(c.range[1])) < 2 * np.pi:
                ax.axhspan(np.degrees(c.range[0]), np.degrees(c.range[1]), color="0.92", zorder=0)
            ax.plot(t, np.degrees(q[:, i]), lw=1.2, label="solved")
            if reference is not None and name in reference.names and ref_near.any():
                ref = np.where(ref_near, reference.column(name)[ref_idx], np.nan)
                ax.plot(t, np.degrees(ref), lw=1.0, ls="--", label="reference")
                diffs.append((name, float(np.degrees(np.sqrt(np.nanmean((q[:, i] - ref) ** 2))))))
            ax.set_title(name, fontsize=8)
            ax.tick_params(labelsize=7)
        for k in range(len(rot), rows_n * cols):
            axes[k // cols][k % cols].axis("off")
        axes[0][0].legend(fontsize=7)
        sections.append(f'<h2>Joint angles [deg] (limits shaded)</h2><img alt="joint angles" src="{_png(fig)}">')
    if diffs:
        rows_html = "".join(f"<tr><td>{html.escape(n)}</td><td>{d:.3f}</td></tr>" for n, d in diffs)
        mean = float(np.mean([d for _, d in diffs]))
        summary.append(("coordinate RMS against the reference, mean", f"{mean:.3f} deg"))
        sections.append(f"<h2>Against the reference</h2><table><tr><th>coordinate</th><th>RMS [deg]</th></tr>"
                        f"{rows_html}</table>")
    # flags
    if records:
        kinds = sorted({f.split(":")[0] for r in records for f in (r.get("flags") or "").split(";") if f})
        if kinds:
            fig, ax = plt.subplots(figsize=(9, 0.4 * len(kinds) + 1))
            for y, kind in enumerate(kinds):
                frames = [float(r["time"]) for r in records
                          if any(f.split(":")[0] == kind for f in (r.get("flags") or "").split(";"))]
                ax.scatter(frames, [y] * len(frames), s=6)
            ax.set_yticks(range(len(kinds)), kinds)
            ax.set_xlabel("time [s]")
            sections.append(f'<h2>Flags over time</h2><img alt="flags" src="{_png(fig)}">')
    if viewer and motion.n_frames:
        from casmocap.viewer import build_viewer, viewer_data

        # from what the report has read already: the model, the motion, the markers, the record
        scene = None
        if environment_path is not None:
            from casmocap.collision import load_scene

            scene = load_scene(environment_path)
        page = build_viewer(viewer_data(model, motion, markers=data, scene=scene, flags=record_flags(records, motion)),
                            f"casmocap: {Path(motion_path).name} on {model.name}")
        sections.insert(0, "<h2>3D view</h2><iframe title='3D view' style='width:100%;height:560px;border:0' "
                           f"srcdoc=\"{html.escape(page, quote=True)}\"></iframe>")
    if records:
        sections += _record_sections(records, plt)
    inputs = [("motion", motion_path), ("model", model_path), ("markers", markers_path), ("reference", reference_path),
              ("record", records_file if records else None)]
    for label, path in inputs:
        if path is not None and Path(str(path)).is_file():
            summary.append((f"{label}", f"{path} (sha256 {sha256(path)[:16]}...)"))
    summary += [(k, v) for k, v in versions().items()]
    table = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in summary)
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 8px;text-align:left;font-size:13px}"
             "img{max-width:100%}")
    title = html.escape(f"casmocap report: {Path(motion_path).name}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{title}</title><style>{style}</style></head>"
            f"<body><h1>{title}</h1><h2>Summary</h2><table>{table}</table>{''.join(sections)}</body></html>\n")


def write_report(path: str | Path, motion_path: str | Path, model_path: str, **options: Any) -> None:
    """Write :func:`build_report`'s page atomically."""
    write_text_atomic(path, build_report(motion_path, model_path, **options))
