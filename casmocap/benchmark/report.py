"""The results of a comparison as files: summary tables, per-frame figures and plots.

:func:`write_results` writes ``summary.csv``, ``summary.md``, ``frames.csv``, one PNG per problem
(when matplotlib is installed) and ``summary.html`` (the tables with each problem's plots embedded:
one self-contained page) into a folder.
"""

from __future__ import annotations

import base64
import html
import platform
from dataclasses import replace
from pathlib import Path

import numpy as np

from casmocap.benchmark.comparison import SUMMARY_COLUMNS, Comparison
from casmocap.io.atomic import write_text_atomic
from casmocap.io.records import write_rows_csv


def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def summary_markdown(comparison: Comparison) -> str:
    """The summary table in Markdown, one section per problem, unsupported rows included."""
    columns = SUMMARY_COLUMNS[1:]
    lines = [
        "# IK method comparison", "",
        f"Machine: {platform.platform()}, Python {platform.python_version()}, "
        f"{platform.processor() or platform.machine()}. Times are per frame on this machine.", "",
        "Errors are computed from the model's forward kinematics of each returned posture: tracking "
        "error over the markers/effector points the tasks track [mm]; joint error over rotational "
        "coordinates against the ground truth [deg]; priority violation = max over frames of "
        "F_1(q) - F_1* (top-level objective above casmocap IPOPT's top-level-only optimum); limit "
        "violation = max joint-limit excursion [rad or m].", "",
    ]  # fmt: skip
    lines += [f"- {n}" for n in comparison.notes]
    rows = comparison.rows()
    for problem in dict.fromkeys(r["problem"] for r in rows):
        lines += ["", f"## {problem}", "", comparison.descriptions.get(str(problem), ""), "",
                  "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]  # fmt: skip
        lines += ["| " + " | ".join(_cell(r[c]).replace("|", "/") for c in columns) + " |"
                  for r in rows if r["problem"] == problem]  # fmt: skip
    return "\n".join(lines) + "\n"


def summary_html(comparison: Comparison, plots: dict[str, Path]) -> str:
    """The summary as one self-contained HTML page: per problem its table and its plot (the PNG
    embedded as a data URL: nothing is fetched when it opens)."""
    columns = SUMMARY_COLUMNS[1:]
    rows = comparison.rows()
    esc = html.escape
    parts = [f"<p>Machine: {esc(platform.platform())}, Python {esc(platform.python_version())}. Times are per frame "
             "on this machine; errors from the model's forward kinematics of each returned posture (see summary.md).</p>"]
    parts += [f"<ul>{''.join(f'<li>{esc(n)}</li>' for n in comparison.notes)}</ul>"] if comparison.notes else []
    for problem in dict.fromkeys(str(r["problem"]) for r in rows):
        head = "".join(f"<th>{esc(c)}</th>" for c in columns)
        body = "".join("<tr>" + "".join(f"<td>{esc(_cell(r[c]))}</td>" for c in columns) + "</tr>"
                       for r in rows if str(r["problem"]) == problem)
        parts.append(f"<h2>{esc(problem)}</h2><p>{esc(comparison.descriptions.get(problem, ''))}</p>"
                     f"<table><tr>{head}</tr>{body}</table>")
        if problem in plots:
            data = base64.b64encode(plots[problem].read_bytes()).decode("ascii")
            parts.append(f'<img alt="{esc(problem)}: tracking error and time per frame" src="data:image/png;base64,{data}">')
    style = ("body{font-family:sans-serif;margin:2em;color:#222}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:2px 6px;font-size:12px;text-align:left}img{max-width:100%}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>IK method comparison</title><style>{style}</style>"
            f"</head><body><h1>IK method comparison</h1>{''.join(parts)}</body></html>\n")


def frame_rows(comparison: Comparison) -> list[dict[str, object]]:
    """One row per solved frame: times, figures and the level objectives from FK."""
    out: list[dict[str, object]] = []
    for o in comparison.outcomes:
        if o.result is None or o.metrics is None or o.times is None:
            continue
        r, m = o.result, o.metrics
        for i in range(len(r.q)):
            row: dict[str, object] = {
                "problem": o.problem, "solver": o.solver, "frame": i, "time_s": f"{o.times[i]:.6f}",
                "success": int(r.success[i]), "time_ms": _cell(float(r.times_ms[i])),
                "iterations": _cell(float(r.iterations[i])),
                "error_rms_mm": _cell(float(m.error_rms_mm[i])),
                "error_max_mm": _cell(float(m.error_max_mm[i])),
                "joint_rms_deg": _cell(float(m.joint_rms_deg[i])),
                "priority_excess": _cell(float(m.priority_excess[i])),
                "limit_violation": _cell(float(m.limit_violation[i])),
            }  # fmt: skip
            if m.penetration_mm is not None and m.discrepancy_mm is not None and np.isfinite(m.penetration_mm[i]):
                row["penetration_mm"] = _cell(float(m.penetration_mm[i]))
                row["discrepancy_mm"] = _cell(float(m.discrepancy_mm[i]))
            for k, f in enumerate(m.level_objectives[i], start=1):
                row[f"objective_L{k}"] = f"{f:.10g}"
            out.append({k: ("" if v == "nan" else v) for k, v in row.items()})
    return out


def write_plots(comparison: Comparison, folder: Path) -> list[Path]:
    """One PNG per problem: tracking error and time per frame, one line per entrant.

    Returns the files written; an empty list when matplotlib is not installed.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        return []
    written = []
    for problem in dict.fromkeys(o.problem for o in comparison.outcomes):
        solved = [o for o in comparison.outcomes if o.problem == problem and o.metrics is not None]
        if not solved:
            continue
        fig = Figure(figsize=(8, 6), layout="constrained")
        FigureCanvasAgg(fig)
        err_ax, time_ax = fig.subplots(2, 1, sharex=True)
        for o in solved:
            assert o.metrics is not None and o.result is not None  # narrowed above
            err_ax.plot(o.metrics.error_rms_mm, label=o.solver, lw=1)
            time_ax.plot(o.result.times_ms, label=o.solver, lw=1)
        err_ax.set(ylabel="tracking RMS error [mm]", title=problem)
        time_ax.set(ylabel="time per frame [ms]", xlabel="frame", yscale="log")
        err_ax.legend(fontsize="small")
        path = folder / f"{problem}.png"
        fig.savefig(path, dpi=100)
        written.append(path)
    return written


def write_results(comparison: Comparison, folder: str | Path, *, plots: bool = True) -> list[Path]:
    """Write ``summary.csv``, ``summary.md``, ``frames.csv``, ``summary.html`` and the plots into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    notes = list(comparison.notes)
    pngs = write_plots(comparison, folder) if plots else []
    if plots and not pngs and any(o.metrics is not None for o in comparison.outcomes):
        notes.append("matplotlib is not installed: plots skipped (pip install casmocap[plot])")
    comparison = replace(comparison, notes=tuple(notes))
    rows = [{k: _cell(v) for k, v in r.items()} for r in comparison.rows()]
    csv_path = write_rows_csv(folder / "summary.csv", rows)
    md_path = folder / "summary.md"
    write_text_atomic(md_path, summary_markdown(comparison))
    frames_path = write_rows_csv(folder / "frames.csv", frame_rows(comparison))
    html_path = folder / "summary.html"
    write_text_atomic(html_path, summary_html(comparison, {p.stem: p for p in pngs}))
    return [csv_path, md_path, frames_path, html_path, *pngs]
