"""The ``casmocap`` command line: info, fk, ik, calibrate-subject, triangulate, demo, ....

Every command reports a typed casmocap error as one line on stderr and exits with status 2; an
unexpected exception is not hidden.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from casmocap.errors import CasmocapError, FileFormatError, MarkerError

MARKER_SUFFIXES = {".trc", ".c3d"}


def _output(path: str, suffixes: Sequence[str] | None = None, what: str = "") -> Path:
    """An output file whose folder exists and whose suffix is one of ``suffixes``, checked
    before any work (a typed error otherwise)."""
    output = Path(path)
    if suffixes is not None and output.suffix.lower() not in suffixes:
        raise FileFormatError(output, f"the output must be {what} ({', '.join(suffixes)})")
    if not output.parent.is_dir():
        raise FileFormatError(output, f"the output folder {output.parent} does not exist")
    return output


# -- info -------------------------------------------------------------------------------------
def _model_info(path: str) -> dict[str, Any]:
    from casmocap.model.loading import load_model

    model = load_model(path)
    return {
        "kind": "model",
        "name": model.name,
        "path": str(path),
        "bodies": len(model.bodies),
        "coordinates": len(model.coordinates),
        "independent_coordinates": model.n_q,
        "markers": len(model.markers),
        "up_axis": model.up_axis,
        "body_names": list(model.body_names),
        "coordinate_table": [
            {
                "name": c.name,
                "type": c.motion_type.value,
                "range": list(c.range),
                "default": c.default,
                "locked": c.locked,
                "clamped": c.clamped,
                "coupled": c.name not in model.q_names,
            }
            for c in model.coordinates
        ],
        "marker_table": [{"name": m.name, "body": m.body, "offset": m.offset.tolist()} for m in model.markers],
    }


def _print_model_info(info: dict[str, Any]) -> None:
    print(f"model {info['name']} ({info['path']})")
    print(f"  {info['bodies']} bodies, {info['coordinates']} coordinates "
          f"({info['independent_coordinates']} independent), {info['markers']} markers, up axis {info['up_axis']}")
    print("  coordinates:")
    for c in info["coordinate_table"]:
        unit = "rad" if c["type"] == "rotational" else "m"
        extra = " locked" if c["locked"] else ""
        extra += " coupled" if c["coupled"] else ""
        print(f"    {c['name']:<28} [{c['range'][0]:+.4f}, {c['range'][1]:+.4f}] {unit}  default {c['default']:+.4f}{extra}")
    print("  markers:")
    for m in info["marker_table"]:
        print(f"    {m['name']:<20} on {m['body']}")


def _cmd_info(args: argparse.Namespace) -> int:
    path = args.file
    suffix = Path(path).suffix.lower()
    if suffix in MARKER_SUFFIXES:
        from casmocap.io import marker_summary, read_markers_with_report

        options: dict[str, Any] = {"zeros_as_missing": not args.keep_zeros}
        if args.units:
            options["units"] = args.units
        if args.axes:
            options["axes"] = args.axes
        if suffix == ".c3d" and not args.in_process:
            options["isolate"] = True
        read = read_markers_with_report(path, **options)
        info = {"kind": "markers", "path": str(path), **marker_summary(read.trajectories, read.report)}
        if args.json:
            print(json.dumps(info, default=_json_default))
            return 0
        rate = "unknown" if info["rate"] is None else f"{info['rate']:g} Hz"
        span = "no frames" if info["start"] is None else f"t = {info['start']:g}..{info['end']:g} s"
        print(f"markers {path}")
        print(f"  {info['markers']} markers, {info['frames']} frames at {rate}, units {info['units']}, {span}")
        if info.get("zero_samples_converted"):
            print(f"  {info['zero_samples_converted']} all-zero samples read as missing (--keep-zeros keeps them)")
        for warning in info.get("warnings", []):
            print(f"  warning: {warning}")
        for name, frac in info["missing_fraction"].items():
            print(f"    {name:<20} missing {100 * frac:5.1f} %")
        return 0
    info = _model_info(path)
    if args.json:
        print(json.dumps(info, default=_json_default))
    else:
        _print_model_info(info)
    return 0


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj)}")


# -- fk ---------------------------------------------------------------------------------------
def _cmd_fk(args: argparse.Namespace) -> int:
    from casmocap.fk import markers_along_motion
    from casmocap.io import read_motion, write_markers
    from casmocap.model.loading import load_model

    model = load_model(args.model)
    motion = read_motion(args.motion, rotational=model)
    traj = markers_along_motion(model, motion)
    write_markers(args.output, traj, units=args.units)
    if not args.quiet:
        print(f"wrote {args.output}: {traj.n_markers} markers x {traj.n_frames} frames")
    if args.proxies_out:
        from casmocap.collision import Contacts, Environment, Scene, load_proxies
        from casmocap.fk import q_from_motion
        from casmocap.io.records import write_rows_csv

        extra = load_proxies(args.proxies, model) if args.proxies else ()
        contacts = Contacts(model, Environment(Scene(()), extra))
        rows = []
        for t, q in zip(motion.times, q_from_motion(model, motion)):
            a, b = contacts.proxy_ends(q)
            for proxy, pa, pb in zip(contacts.proxies, a, b):
                rows.append({"time": f"{t:.6f}", "proxy": proxy.name, "body": proxy.body,
                             "ax": f"{pa[0]:.6f}", "ay": f"{pa[1]:.6f}", "az": f"{pa[2]:.6f}",
                             "bx": f"{pb[0]:.6f}", "by": f"{pb[1]:.6f}", "bz": f"{pb[2]:.6f}",
                             "radius": f"{proxy.radius:.6f}"})
        write_rows_csv(args.proxies_out, rows)
        if not args.quiet:
            print(f"wrote {args.proxies_out}: {len(contacts.proxies)} proxies x {motion.n_frames} frames [m]")
    return 0


# -- proxies ----------------------------------------------------------------------------------
def _cmd_proxies(args: argparse.Namespace) -> int:
    from casmocap.collision import default_proxies, write_proxies
    from casmocap.collision.proxies import model_proxies
    from casmocap.model.loading import load_model

    model = load_model(args.model)
    own = model_proxies(model)
    proxies = own if own and not args.defaults else default_proxies(model)
    write_proxies(args.output, proxies)
    if not args.quiet:
        kind = "the model's own" if proxies is own else "defaults derived from its joints and markers"
        print(f"wrote {args.output}: {len(proxies)} proxies ({kind})")
    return 0


# -- ik ---------------------------------------------------------------------------------------
def _cmd_ik(args: argparse.Namespace) -> int:
    from casmocap.session import IKRun, run_ik

    run = IKRun(
        markers=args.markers, model=args.model, setup=args.setup, hierarchy=args.hierarchy,
        start=args.start, end=args.end, units=args.units, axes=args.axes, isolate_c3d=not args.in_process,
        relabel=args.relabel, reject_outliers=args.reject_outliers, output=args.output,
        single_level=args.single_level,
        pelvis_feet=args.pelvis_feet,
        codegen=args.codegen, method=args.method, hessian=args.hessian, jobs=args.jobs, environment=args.environment,
        proxies=args.proxies, self_collision=args.self_collision,
    )
    summary = run_ik(run, progress=not args.quiet)
    if not args.quiet:
        for line in summary.lines():
            print(line)
    return 0


# -- scale-factors ----------------------------------------------------------------------------
def _cmd_scale_factors(args: argparse.Namespace) -> int:
    from casmocap.calibration import scale_factors
    from casmocap.calibration.subject import generic_model, measurements_report
    from casmocap.io import read_markers
    from casmocap.io.opensim_scale import read_scale_setup, write_scale_set

    setup = read_scale_setup(args.setup)
    model_path, model = generic_model(setup, args.model)
    marker_file = args.markers or setup.scaler.marker_file
    needs_markers = "measurements" in setup.scaler.scaling_order
    if needs_markers and marker_file is None:
        raise FileFormatError(setup.source, "its measurements need a marker file: pass --markers STATIC.trc")
    markers = read_markers(marker_file) if needs_markers and marker_file is not None else None
    factors = scale_factors(model, setup.scaler, markers)
    if args.output:
        out = Path(args.output)
        if out.suffix.lower() == ".json":
            from casmocap.io.atomic import write_text_atomic

            payload = {
                "setup": str(setup.source),
                "model": str(model_path),
                "frames": list(factors.frames),
                "bodies": {b: [float(x) for x in f] for b, f in factors.bodies.items()},
                "measurements": measurements_report(factors),
                "notes": list(factors.notes),
            }
            write_text_atomic(out, json.dumps(payload, indent=1) + "\n")
        else:
            write_scale_set(out, factors.bodies)
    if not args.quiet:
        for m in factors.measurements:
            print(f"measurement {m.name}: " + (f"dropped ({m.dropped})" if m.dropped else f"{m.factor:.6f}"))
        for note in factors.notes:
            print(f"note: {note}")
        for body, f in factors.bodies.items():
            print(f"{body}: {f[0]:.6f} {f[1]:.6f} {f[2]:.6f}")
        if args.output:
            print(f"wrote {args.output}")
    return 0


# -- calibrate-subject ------------------------------------------------------------------------
def _cmd_calibrate_subject(args: argparse.Namespace) -> int:
    from casmocap.calibration import calibrate_from_setup, calibrate_from_trials

    output = Path(args.output) if args.output else None
    report = Path(args.report) if args.report else (output.with_suffix(".report.json") if output else None)
    if args.setup:
        if args.height is not None or args.generic_height is not None:
            raise CasmocapError("--height and --generic-height are for a calibration without --setup "
                                "(a Scale setup's measurements scale the model)")
        result = calibrate_from_setup(args.setup, model_path=args.model, output=output, report=report,
                                      refine_on=args.refine_on, refine_frames=args.refine_frames)
    else:
        if not (args.model and (args.trial or args.static) and output):
            raise CasmocapError("without --setup, give --model GENERIC.osim, one or more --trial MOVE.trc "
                                "(or --static STATIC.trc) and -o SUBJECT.osim")
        for label, value in (("--mass", args.mass), ("--height", args.height), ("--generic-height", args.generic_height)):
            if value is not None and not value > 0:
                raise CasmocapError(f"{label} must be > 0, got {value}")
        if (args.height is None) != (args.generic_height is None):
            raise CasmocapError("--height needs --generic-height (the generic model's standing height, from its "
                                "documentation: e.g. 1.80 m for OpenSim's Gait2392 and Gait2354), and the other way round")
        result = calibrate_from_trials(args.model, args.trial or [], frames=args.refine_frames, mass=args.mass,
                                       output=output, report=report, static=args.static,
                                       functional=args.functional or (), functional_method=args.functional_method,
                                       per_axis=args.scaling == "per-axis", selection=args.frames_from,
                                       height=args.height, generic_height=args.generic_height)
    if not args.quiet:
        for line in result.lines():
            print(line)
        if report is not None:
            print(f"wrote {report}")
    return 0


# -- triangulate ------------------------------------------------------------------------------
def _cmd_triangulate(args: argparse.Namespace) -> int:
    from casmocap.cameras.pipeline import triangulate_trial
    from casmocap.cameras.triangulation import TriangulationSettings
    from casmocap.io import write_markers
    from casmocap.io.axes import AxisMap
    from casmocap.io.records import write_rows_csv

    output = _output(args.output)
    if args.unlabelled:
        return _triangulate_unlabelled(args, output)
    output = _output(args.output, sorted(MARKER_SUFFIXES), "a marker file")
    axes = AxisMap.parse(args.axes) if args.axes else None  # checked before any work
    if not args.trajectory_gate >= 0:
        raise CasmocapError(f"--trajectory-gate must be >= 0 mm (0: no check), got {args.trajectory_gate}")
    try:
        settings = TriangulationSettings(
            min_cameras=args.min_cameras, max_reprojection_px=args.max_reprojection, min_confidence=args.min_confidence,
            robust=args.robust, criterion=args.criterion, max_pair_dissent=args.max_pair_dissent,
            trajectory_gate_m=None if args.trajectory_gate == 0 else args.trajectory_gate * 1e-3,
            max_leverage=args.max_leverage)
    except ValueError as exc:
        raise CasmocapError(str(exc)) from exc
    if not args.rate > 0:
        raise CasmocapError(f"--rate must be > 0 Hz, got {args.rate}")
    trial = triangulate_trial(args.calibration, args.points2d, units=args.units, rate=args.rate,
                              keypoints=args.keypoints, person=args.person, settings=settings)
    records = output.with_name(output.name + ".points.csv")
    write_rows_csv(records, trial.rows(axes))
    options: dict[str, Any] = {} if axes is None else {"axes": axes}
    write_markers(output, trial.markers, **options)
    summary = trial.summary()
    if not args.quiet:
        print(f"triangulated {summary['frames']} frames x {summary['markers']} markers from {len(trial.rig)} cameras: "
              f"{summary['points_reconstructed']} of {summary['points_seen']} points seen "
              f"({summary['reconstructed_fraction_of_seen']:.1%}), reprojection median "
              f"{summary['reprojection_px_median'] or float('nan'):.2f} px, p95 {summary['reprojection_px_p95'] or float('nan'):.2f} px")
        for reason, count in summary["not_reconstructed"].items():
            print(f"  not reconstructed: {count} points: {reason}")
        for note in summary["notes"]:
            print(f"  note: {note}")
        print(f"wrote {output} and {records}")
    return 0


def _triangulate_unlabelled(args: argparse.Namespace, output: Path) -> int:
    from casmocap.cameras.calibration_file import read_calibration
    from casmocap.cameras.matching import match_frame, read_unlabelled_csv
    from casmocap.io.axes import AxisMap
    from casmocap.io.records import write_rows_csv

    if output.suffix.lower() != ".csv":
        raise FileFormatError(output, "with --unlabelled the output is a CSV of points per frame (no labels, no tracks)")
    if len(args.points2d) != 1:
        raise CasmocapError("--unlabelled reads one CSV of detections (frame,camera,x,y)")
    axes = AxisMap.parse(args.axes) if args.axes else None
    rig = read_calibration(args.calibration, args.units)
    frames, detections = read_unlabelled_csv(args.points2d[0], rig)
    rows, total = [], 0
    for frame, dets in zip(frames, detections):
        got = match_frame(rig, dets, epipolar_px=args.max_reprojection, max_reprojection_px=args.max_reprojection,
                          min_cameras=max(args.min_cameras, 3))
        pts = got.points if axes is None else axes.points_world_to_file(got.points)
        for i, p in enumerate(pts):
            rows.append({"frame": int(frame), "time": float(frame) / args.rate, "point": i, "x": float(p[0]), "y": float(p[1]),
                         "z": float(p[2]), "error_px": float(got.error_px[i]), "n_cameras": int((got.detections[i] >= 0).sum())})
        total += len(pts)
    write_rows_csv(output, rows)
    if not args.quiet:
        print(f"matched {total} points over {len(frames)} frames (unlabelled, at least 3 cameras each); wrote {output}")
    return 0


# -- calibrate-cameras ------------------------------------------------------------------------
def _cmd_calibrate_cameras(args: argparse.Namespace) -> int:
    import glob

    from casmocap.cameras.boards import BoardError
    from casmocap.cameras.calibration_file import write_calibration
    from casmocap.cameras.pipeline import calibrate_from_images, refine_calibration
    from casmocap.io.atomic import write_text_atomic

    output = _output(args.output)
    report_path = Path(args.report) if args.report else output.with_suffix(".report.json")
    units = args.units or "m"
    if args.wand:
        if not (args.intrinsics_from and args.wand_length):
            raise CasmocapError("--wand OBS needs --intrinsics-from CALIB.toml and --wand-length A-B=LENGTH")
        lengths = {}
        for item in args.wand_length:
            pair, sep, value = item.partition("=")
            a, dash, b = pair.partition("-")
            try:
                length = float(value) * {"m": 1.0, "mm": 1e-3, "cm": 1e-2}[units]
            except ValueError as exc:
                raise CasmocapError(f"--wand-length {item!r}: expected A-B=LENGTH (in --units)") from exc
            if not (sep and dash and a and b) or not length > 0:
                raise CasmocapError(f"--wand-length {item!r}: expected A-B=LENGTH with a length > 0")
            lengths[(a, b)] = length
        from casmocap.cameras.pipeline import calibrate_from_wand, read_known_points

        world = read_known_points(args.world_markers, units) if args.world_markers else None
        rig, report = calibrate_from_wand(args.intrinsics_from, [args.wand], lengths, rate=args.rate,
                                          world=world)
        summary = (f"wand: {report['observations']} observations, median reprojection {report['median_px']['after']:.2f} px, "
                   f"wand lengths within {report['wand_length_rms_mm']:.2f} mm RMS"
                   + ("" if world is None else f"; world from {len(world)} markers "
                      f"(misfit {report['world_markers']['rms_misfit_mm']:.2f} mm)"))
    elif args.refine:
        if args.images or args.board:
            raise CasmocapError("--refine adjusts an existing calibration on --points2d: give no --board/--images")
        if not args.points2d:
            raise CasmocapError("--refine CALIB.toml needs --points2d OBS.csv (or OpenPose folders)")
        rig, report = refine_calibration(args.refine, args.points2d, units=args.units, rate=args.rate,
                                         keypoints=args.keypoints, intrinsics=args.intrinsics)
        summary = (f"bundle adjustment on {report['observations']} observations of {report['points']} points: "
                   f"median reprojection {report['median_px']['before']:.2f} -> {report['median_px']['after']:.2f} px")
    else:
        if not (args.board and args.images):
            raise CasmocapError("give --board SPEC and --images CAM=GLOB (one per camera), or --refine CALIB --points2d OBS")
        images: dict[str, list[str]] = {}
        for item in args.images:
            cam, sep, pattern = item.partition("=")
            if not sep or not cam or not pattern:
                raise CasmocapError(f"--images {item!r}: expected CAM=GLOB, e.g. left='data/left*.jpg'")
            files = sorted(glob.glob(pattern))
            if not files:
                raise FileFormatError(pattern, f"no image matches the pattern of camera '{cam}'")
            if cam in images:
                raise CasmocapError(f"camera '{cam}' is given twice")
            images[cam] = files
        try:
            rig, report = calibrate_from_images(images, args.board, units=units, fisheye=args.fisheye,
                                                fix_aspect=args.fix_aspect, world_view=args.world_view)
        except BoardError as exc:
            raise CasmocapError(str(exc)) from exc
        parts = [f"{c['camera']}: RMS {c['rms_px']:.3f} px on {sum(v['used'] for v in c['views'])} of "
                 f"{len(c['views'])} images" for c in report["cameras"]]
        ba = report.get("bundle_adjustment")
        summary = "; ".join(parts) + ("" if ba is None else f"; bundle adjustment median {ba['median_px']['after']:.3f} px")
    write_calibration(output, rig, units=units)
    write_text_atomic(report_path, json.dumps(report, indent=1, default=float) + "\n")
    if not args.quiet:
        print(summary)
        for cam in report.get("cameras", []):
            for v in cam.get("views", []) if isinstance(cam, dict) else []:
                if v.get("reason"):
                    print(f"  {cam['camera']}: {v['image']}: {v['reason']}")
        print(f"wrote {output} and {report_path}")
    return 0


# -- export -----------------------------------------------------------------------------------
def _cmd_export(args: argparse.Namespace) -> int:
    from casmocap.fk import markers_along_motion, q_from_motion
    from casmocap.io import read_motion, write_markers
    from casmocap.io.bvh import write_bvh
    from casmocap.io.records import write_rows_csv
    from casmocap.model.loading import load_model

    output = _output(args.output)
    fmt = args.format or output.suffix.lower().lstrip(".")
    if fmt not in ("bvh", "trc", "c3d", "csv"):
        raise FileFormatError(output, f"unknown export format '{fmt}' (bvh, trc, c3d, csv)")
    model = load_model(args.model)
    motion = read_motion(args.motion, rotational=model)
    if motion.n_frames == 0:
        raise FileFormatError(args.motion, "no frame to export")
    q = q_from_motion(model, motion)
    if fmt == "bvh":
        step = float(np.median(np.diff(motion.times))) if motion.n_frames > 1 else 0.01
        write_bvh(output, model, q, step, units=args.units or "m")
    elif fmt in ("trc", "c3d"):
        write_markers(output, markers_along_motion(model, motion))
    else:
        rows = []
        for k, t in enumerate(motion.times):
            row: dict[str, Any] = {"time": float(t)}
            for i, n in enumerate(model.q_names):
                rot = model.coordinate(n).is_rotational
                row[f"{n}_{'deg' if rot else 'm'}"] = float(np.degrees(q[k, i]) if rot else q[k, i])
            rows.append(row)
        write_rows_csv(output, rows)
    if not args.quiet:
        print(f"wrote {output} ({fmt}, {motion.n_frames} frames)")
    return 0


# -- report -----------------------------------------------------------------------------------
def _cmd_report(args: argparse.Namespace) -> int:
    from casmocap.report import write_report

    output = _output(args.output, [".html", ".htm"], "an HTML page")
    write_report(output, args.motion, args.model, markers_path=args.markers, reference_path=args.reference,
                 records_path=args.records, viewer=not args.no_viewer, environment_path=args.environment)
    if not args.quiet:
        print(f"wrote {output}")
    return 0


# -- view -------------------------------------------------------------------------------------
def _cmd_view(args: argparse.Namespace) -> int:
    from casmocap.viewer import write_viewer

    output = _output(args.output, [".html", ".htm"], "an HTML page")
    write_viewer(output, args.motion, args.model, markers_path=args.markers, environment_path=args.environment,
                 proxies_path=args.proxies, records_path=args.records)
    if not args.quiet:
        print(f"wrote {output} (open it in a browser; no network needed)")
    return 0


# -- batch ------------------------------------------------------------------------------------
def _cmd_batch(args: argparse.Namespace) -> int:
    from casmocap.batch import read_manifest, run_batch, session_from_folder, session_from_glob

    if args.glob:
        if args.session or not args.model:
            raise CasmocapError("--glob PATTERN takes --model MODEL and no session file")
        trials = session_from_glob(args.glob, args.model)
    elif args.session:
        source = Path(args.session)
        trials = session_from_folder(source) if source.is_dir() else read_manifest(source)
    else:
        raise CasmocapError("give a session manifest (SESSION.toml), a folder of IK setups, or --glob PATTERN --model M")
    if args.workers is not None and args.workers < 1:
        raise CasmocapError(f"--workers {args.workers}: give a number of processes >= 1")
    client = None
    if args.scheduler:
        from casmocap.batch import connect

        client = connect(args.scheduler)
    finished = [0]
    running: dict[str, tuple[int, int]] = {}
    terminal = sys.stdout.isatty()

    def bar() -> None:
        """On a terminal, the bar over the trials and the frames of the running ones."""
        width = 30
        filled = width * finished[0] // max(len(trials), 1)
        frames = "".join(f"; {name} {done}/{total}" for name, (done, total) in running.items())
        print(f"\r\033[K[{'#' * filled}{'.' * (width - filled)}] {finished[0]}/{len(trials)} trials{frames}",
              end="", flush=True)

    def report(line: str) -> None:
        """Plain lines, and on a terminal the bar below them."""
        if any(word in line for word in (": done in", ": failed:", ": up to date")):
            finished[0] += 1
            running.pop(line.split(":")[0], None)
        if terminal:
            print(f"\r\033[K{line}")
            bar()
        else:
            print(line)

    def frames(counts: dict[str, tuple[int, int]]) -> None:
        running.clear()
        running.update(counts)
        bar()

    try:
        result = run_batch(trials, args.output, workers=args.workers, retry_failed=not args.keep_failed,
                           progress=None if args.quiet else report, client=client,
                           frames=frames if terminal and not args.quiet else None)
        if not args.quiet and terminal:
            print()
    finally:
        if client is not None:
            client.close()
    if not args.quiet:
        print(f"{len(result.solved)} solved, {len(result.skipped)} up to date, {len(result.failed)} failed "
              f"({len(trials)} trials); manifest: {Path(args.output) / 'manifest.json'}")
        for name in result.failed:
            err = result.entries[name].get("error", {})
            print(f"  failed: {name}: {err.get('type')}: {err.get('message')}")
    return 0 if result.ok else 1


# -- label ------------------------------------------------------------------------------------
def _cmd_label(args: argparse.Namespace) -> int:
    from casmocap.io import read_markers, write_markers
    from casmocap.io.records import write_rows_csv
    from casmocap.labelling import relabel
    from casmocap.model.loading import load_model

    output = _output(args.output, sorted(MARKER_SUFFIXES), "a marker file")
    if not args.gate > 0:
        raise CasmocapError(f"--gate must be > 0 mm, got {args.gate}")
    model = load_model(args.model)
    options: dict[str, Any] = {}
    if Path(args.markers).suffix.lower() == ".c3d" and not args.in_process:
        options["isolate"] = True
    data = read_markers(args.markers, **options)
    if not args.unlabelled and not set(model.marker_names) & set(data.names):
        raise MarkerError(f"{args.markers}: none of its labels ({', '.join(data.names[:4])}, ...) is a marker of "
                          f"model '{model.name}' ({', '.join(model.marker_names[:4])}, ...): if its points are "
                          "unlabelled, add --unlabelled", markers=())
    lab = relabel(model, data, gate_m=args.gate * 1e-3, unlabelled=args.unlabelled)
    rows = [{"frame": f, "time": float(lab.trajectories.times[f]), "label": new, "was": old}
            for f, c in enumerate(lab.changed) for new, old in c]
    rows += [{"frame": f, "time": float(lab.trajectories.times[f]), "label": "", "was": old}
             for f, u in enumerate(lab.unassigned) for old in u]
    changes = output.with_name(output.name + ".labels.csv")
    write_rows_csv(changes, sorted(rows, key=lambda r: (r["frame"], r["label"])))
    write_markers(output, lab.trajectories)
    if not args.quiet:
        n = len(lab.frames_changed)
        print(f"relabelled {n} of {lab.trajectories.n_frames} frames; "
              f"{sum(len(u) for u in lab.unassigned)} points outside every gate ({args.gate:g} mm)")
        print(f"wrote {output} and {changes}")
    return 0


# -- demo -------------------------------------------------------------------------------------
def _cmd_demo(args: argparse.Namespace) -> int:
    from casmocap.demo import run_demo

    report = run_demo(Path(args.output), n_frames=args.frames, seed=args.seed, progress=not args.quiet)
    for line in report:
        print(line)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="casmocap",
        description="Skeleton posture reconstruction from optical motion capture.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("info", help="summarise a marker file (.trc, .c3d) or a model (.osim, human)")
    p.add_argument("file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--units", choices=["m", "mm", "cm"], help="override the file's declared units")
    p.add_argument("--axes", help="re-express axes, e.g. 'XZ-Y' (see casmocap.io.axes)")
    p.add_argument("--keep-zeros", action="store_true", help="keep all-zero samples (default: missing)")
    p.add_argument("--isolate", action="store_true", help=argparse.SUPPRESS)  # the default now; kept for old scripts
    p.add_argument("--in-process", action="store_true",
                   help="parse a C3D in this process (faster; by default a child process with memory and time "
                        "limits parses it, so that a malformed file cannot crash or hang the command)")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("fk", help="marker trajectories of a model moved along a motion")
    p.add_argument("--model", required=True, help=".osim file or 'human[:HEIGHT]'")
    p.add_argument("--motion", required=True, help=".mot/.sto coordinates")
    p.add_argument("-o", "--output", required=True, help="output .trc or .c3d")
    p.add_argument("--units", default="m", choices=["m", "mm"], help="units of the output file")
    p.add_argument("--proxies-out", metavar="PROXIES.csv",
                   help="also write the proxies' end points [m] per frame (with --proxies: those added)")
    p.add_argument("--proxies", metavar="PROXIES.toml", help="proxies added to the model's")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_fk)

    p = sub.add_parser("proxies", help="write a model's collision proxies as an editable TOML file")
    p.add_argument("model", help=".osim file or 'human[:HEIGHT]'")
    p.add_argument("-o", "--output", required=True, help="output PROXIES.toml")
    p.add_argument("--defaults", action="store_true", help="the defaults derived from joints and markers, "
                   "even where the model has its own")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_proxies)

    p = sub.add_parser("ik", help="reconstruct a trial (prioritised IK)")
    p.add_argument("markers", nargs="?", help="marker file (.trc, .c3d); default: from --setup")
    p.add_argument("--model", help=".osim file or 'human[:HEIGHT]'; default: from --setup")
    p.add_argument("--setup", help="OpenSim InverseKinematicsTool setup XML")
    p.add_argument("--hierarchy", help="hierarchy TOML (default: all markers, then hold the posture)")
    levels = p.add_mutually_exclusive_group()
    levels.add_argument("--single-level", action="store_true", help="all markers in one level (OpenSim's problem)")
    levels.add_argument("--pelvis-feet", action="store_true", help="pelvis/feet markers, other markers, hold posture")
    p.add_argument("--start", type=float, help="first time [s]")
    p.add_argument("--end", type=float, help="last time [s]")
    p.add_argument("--units", choices=["m", "mm", "cm"], help="the unit the marker file's numbers are in "
                   "(overrides its header)")
    p.add_argument("--axes", help="re-express the marker file's axes in the model's, e.g. 'XZ-Y' for Z-up data on a "
                   "Y-up model (see casmocap.io.axes)")
    p.add_argument("--in-process", action="store_true",
                   help="parse a C3D in this process (by default: a child process with memory and time limits)")
    p.add_argument("--reject-outliers", action="store_true",
                   help="solve a frame again without the markers far off the model while the others fit "
                        "(flag outliers_rejected:<markers>)")
    p.add_argument("--relabel", action="store_true",
                   help="relabel the markers frame by frame from the skeleton's prediction (undoes swaps; the first "
                        "frame's labels are trusted)")
    p.add_argument("-o", "--output", help="output .mot (default: from --setup, else MARKERS.mot)")
    p.add_argument("--codegen", action="store_true", help="compile the NLP to C (cached)")
    p.add_argument(
        "--hessian", default=None, choices=["exact", "gauss-newton"],
        help="Hessian given to IPOPT (default: the library's measured choice)",
    )
    p.add_argument(
        "--method", default="gauss-newton", choices=["ipopt", "gauss-newton"],
        help="hierarchical Newton fast path with IPOPT fallback (default), or IPOPT per level",
    )
    p.add_argument(
        "--environment", metavar="SCENE.toml",
        help="obstacles the body's proxies must stay out of (planes, spheres, boxes, capsules, meshes; "
        "see casmocap.collision)",
    )
    p.add_argument(
        "--proxies", metavar="PROXIES.toml",
        help="proxies added to the model's (its own, or defaults from its joints and markers; see "
        "'casmocap proxies')",
    )
    p.add_argument(
        "--self-collision", action="store_true",
        help="keep the proxies out of one another too (bodies not joined by a joint and apart at the "
        "default posture)",
    )
    p.add_argument(
        "--jobs", type=int, default=1,
        help="solve chunks of frames in N processes (same result as one; see casmocap.chunks)",
    )
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_ik)

    p = sub.add_parser("calibrate-subject", help="a subject model from an OpenSim Scale setup (scale, place markers)")
    p.add_argument("--setup", help="OpenSim ScaleTool setup XML (without it: --model, --trial and -o)")
    p.add_argument("--model", help="generic model (default: the setup's)")
    p.add_argument("--trial", action="append", metavar="MOVE.trc",
                   help="without --setup: movement trial(s) to fit scales, offsets and postures on (repeatable)")
    p.add_argument("--static", metavar="STATIC.trc", help="without --setup: a static trial whose frames join the fit")
    p.add_argument("--functional", action="append", metavar="JOINT",
                   help="without --setup: find this joint's centre functionally (SCoRE) on the trials and fit the "
                        "model's joint centre to it (repeatable, e.g. --functional hip_r --functional hip_l)")
    p.add_argument("--functional-method", choices=["score", "sphere"], default="score",
                   help="functional centre method (default score)")
    p.add_argument("--scaling", choices=["per-axis", "uniform"], default="per-axis",
                   help="without --setup: one scale factor per axis of each body (default) or one per body")
    p.add_argument("--mass", type=float, help="without --setup: the subject's mass [kg]")
    p.add_argument("--height", type=float, metavar="M",
                   help="without --setup: the subject's standing height [m] (with --generic-height): every body's "
                        "scale factors are drawn toward height / generic height (bodies no marker measures follow it)")
    p.add_argument("--generic-height", type=float, metavar="M",
                   help="the generic model's standing height [m], from its documentation (e.g. 1.80 for Gait2392)")
    p.add_argument("-o", "--output", help="subject model .osim (default: the setup's output model)")
    p.add_argument("--report", help="report JSON (default: OUTPUT.report.json)")
    p.add_argument("--refine-on", metavar="MOVE.trc",
                   help="then fit scales, marker offsets and postures together on frames of this movement trial")
    p.add_argument("--refine-frames", type=int, default=12,
                   help="frames of --refine-on (or of each --trial) fitted (default 12)")
    p.add_argument("--frames-from", choices=["range", "even"], default="range",
                   help="without --setup: each trial's frames spread over its range of motion (default; from IK "
                        "of every frame on the generic model) or evenly in time")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_calibrate_subject)

    p = sub.add_parser("scale-factors", help="segment scale factors of an OpenSim Scale setup (measurements, manual)")
    p.add_argument("--setup", required=True, help="OpenSim ScaleTool setup XML")
    p.add_argument("--model", help="generic model (default: the setup's)")
    p.add_argument("--markers", help="marker file of the measurements (default: the setup's)")
    p.add_argument("-o", "--output", help="write the factors: .xml (an OpenSim ScaleSet) or .json (with the measurements)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_scale_factors)

    p = sub.add_parser("calibrate-cameras", help="camera intrinsics and extrinsics from board images, or bundle "
                       "adjustment of a calibration on 2D correspondences")
    p.add_argument("--board", help="chessboard:COLSxROWS:SQUARE (inner corners) or charuco:COLSxROWS:SQUARE:MARKER:DICT")
    p.add_argument("--images", action="append", metavar="CAM=GLOB",
                   help="one camera's board images (repeatable; the i-th images of all cameras are simultaneous)")
    p.add_argument("--refine", metavar="CALIB.toml", help="adjust this calibration on --points2d correspondences")
    p.add_argument("--wand", metavar="OBS.csv", help="extrinsics from a wand recording (labelled 2D observations)")
    p.add_argument("--wand-length", action="append", metavar="A-B=LENGTH",
                   help="with --wand: a known distance between two wand markers, in --units (repeatable)")
    p.add_argument("--intrinsics-from", metavar="CALIB.toml", help="with --wand: the cameras and their intrinsics")
    p.add_argument("--world-markers", metavar="KNOWN.csv",
                   help="with --wand: markers (an L-frame) at known world positions, CSV marker,x,y,z in --units")
    p.add_argument("--points2d", nargs="+", metavar="OBS", help="with --refine: a CSV or OpenPose folders")
    p.add_argument("--keypoints", help="with OpenPose folders: body_25, body_25b or coco_17")
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--intrinsics", action="store_true", help="with --refine: adjust the intrinsics too")
    p.add_argument("--units", choices=["m", "mm", "cm"],
                   help="unit of the board's lengths and of the calibration written (default m); with --refine, "
                        "of the calibration read when it has no 'units' key")
    p.add_argument("--fisheye", action="store_true", help="OpenCV's fisheye model")
    p.add_argument("--fix-aspect", action="store_true", help="fx = fy (OpenCV's CALIB_FIX_ASPECT_RATIO)")
    p.add_argument("--world-view", type=int, metavar="I",
                   help="the board in simultaneous view I (0-based) is the world frame (default: the first camera's)")
    p.add_argument("-o", "--output", required=True, help="calibration TOML written")
    p.add_argument("--report", help="report JSON (default: OUTPUT.report.json)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_calibrate_cameras)

    p = sub.add_parser("triangulate", help="markers from calibrated cameras and 2D observations")
    p.add_argument("--calibration", required=True, help="calibration .toml (anipose/Pose2Sim/casmocap) or OpenCV .yml/.xml")
    p.add_argument("--points2d", required=True, nargs="+", metavar="OBS",
                   help="a CSV (frame,camera,marker,x,y[,confidence][,time]) or OpenPose JSON folders (DIR or CAMERA=DIR)")
    p.add_argument("--units", choices=["m", "mm", "cm"],
                   help="the calibration's length unit when the file has no 'units' key (default m)")
    p.add_argument("--keypoints", help="with OpenPose folders: body_25, body_25b or coco_17")
    p.add_argument("--person", type=int, default=0, help="with OpenPose folders: which person (default 0)")
    p.add_argument("--rate", type=float, default=100.0, help="frame rate [Hz]: time = frame / rate (default 100)")
    p.add_argument("--min-cameras", type=int, default=2)
    p.add_argument("--max-reprojection", type=float, default=15.0, metavar="PX",
                   help="a camera (or, with --criterion rms, a point) beyond this is an outlier [px] (default 15)")
    p.add_argument("--min-confidence", type=float, default=0.0, help="ignore detections below this confidence")
    p.add_argument("--max-pair-dissent", type=int, metavar="N",
                   help="refuse a point resting on two cameras when more than N other cameras that see it disagree "
                        "(0: the strictest; default: never; for rigs of many cameras with gross outliers)")
    p.add_argument("--trajectory-gate", type=float, default=20.0, metavar="MM",
                   help="refuse a point resting on two cameras that lies farther than this from its marker's path "
                        "(interpolated from the points three or more cameras agree on; widened by the marker's jitter "
                        "and speed) [mm] (default 20; 0: no check)")
    p.add_argument("--max-leverage", type=float, default=0.95, metavar="L",
                   help="check by the trajectory too a point on 3 or more cameras one of which has a leverage above "
                        "this (the others barely check it: two cameras facing each other and a third) (default 0.95; "
                        "1: two-camera points only)")
    p.add_argument("--robust", choices=["ransac", "exclusion", "none"], default="ransac")
    p.add_argument("--criterion", choices=["each", "rms"], default="each",
                   help="each camera within --max-reprojection (default), or the point's RMS (Pose2Sim's rule)")
    p.add_argument("--axes", help="re-express the output axes, e.g. 'ZXY' for Pose2Sim's Y-up TRC (see casmocap.io.axes)")
    p.add_argument("--unlabelled", action="store_true",
                   help="detections without labels (CSV frame,camera,x,y): epipolar matching, points per frame to a CSV "
                        "(--max-reprojection is also the epipolar threshold; at least 3 cameras per point)")
    p.add_argument("-o", "--output", required=True, help="output .trc or .c3d (and OUTPUT.points.csv); with --unlabelled a .csv")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_triangulate)

    p = sub.add_parser("export", help="a solved motion as BVH, model-marker TRC/C3D or a coordinate CSV")
    p.add_argument("motion", help=".mot/.sto of the model's coordinates (e.g. casmocap ik's output)")
    p.add_argument("--model", required=True, help=".osim file or 'human[:HEIGHT]'")
    p.add_argument("--format", choices=["bvh", "trc", "c3d", "csv"], help="default: from the output's suffix")
    p.add_argument("--units", choices=["m", "cm"], help="BVH lengths (default m)")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("report", help="a self-contained HTML report of a solved motion (plots and summary)")
    p.add_argument("motion", help=".mot of the solve (its .frames.csv beside it is read too)")
    p.add_argument("--model", required=True, help=".osim file or 'human[:HEIGHT]'")
    p.add_argument("--markers", help="the marker data, for the marker errors per frame and per marker")
    p.add_argument("--reference", help="a reference motion (OpenSim's result, ground truth) to overlay")
    p.add_argument("--records", help="the per-frame record (default: MOTION's .frames.csv)")
    p.add_argument("--environment", metavar="SCENE.toml", help="the scene's obstacles, drawn in the 3D viewer")
    p.add_argument("--no-viewer", action="store_true", help="leave the 3D viewer out of the report (about 0.5 MB smaller)")
    p.add_argument("-o", "--output", required=True, help="REPORT.html")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("view", help="a 3D viewer of a solved motion in one HTML page (three.js, no network needed)")
    p.add_argument("motion", help=".mot of the solve (its .frames.csv beside it gives the flags per frame)")
    p.add_argument("--model", required=True, help=".osim file or 'human[:HEIGHT]'")
    p.add_argument("--markers", help="the marker data: drawn with the model's markers and the error between them")
    p.add_argument("--environment", metavar="SCENE.toml", help="the scene's obstacles")
    p.add_argument("--proxies", metavar="PROXIES.toml", help="proxies added to the model's (drawn with them)")
    p.add_argument("--records", help="the per-frame record (default: MOTION's .frames.csv)")
    p.add_argument("-o", "--output", required=True, help="VIEW.html")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("batch", help="a session of trials in parallel, resumable (manifest.json in OUT)")
    p.add_argument("session", nargs="?", help="session manifest (TOML) or a folder of OpenSim IK setups")
    p.add_argument("--glob", help="marker files (e.g. 'data/**/*.trc'), with --model")
    p.add_argument("--model", help="with --glob: the model of every trial")
    p.add_argument("-o", "--output", required=True, help="output folder (OUT/<trial>.mot, .frames.csv, manifest.json)")
    p.add_argument("--workers", type=int, help="processes (default: one per core)")
    p.add_argument("--keep-failed", action="store_true", help="do not redo trials a previous run left failed")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="a Dask distributed scheduler to run the trials on (pip install -e \".[dask]\")")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_batch)

    p = sub.add_parser("label", help="relabel markers from the skeleton's prediction (swaps undone, lost labels back)")
    p.add_argument("markers", help="marker file (.trc, .c3d); its first frame's labels are trusted")
    p.add_argument("--model", required=True, help=".osim file or 'human[:HEIGHT]'")
    p.add_argument("--gate", type=float, default=50.0, help="a point farther than this from a predicted marker "
                   "is not that marker [mm] (default 50)")
    p.add_argument("--unlabelled", action="store_true",
                   help="the file's labels mean nothing (an unlabelled C3D's *12 points): the first frame is "
                        "labelled from nothing, the output's markers are the model's")
    p.add_argument("--in-process", action="store_true", help="parse a C3D in this process")
    p.add_argument("-o", "--output", required=True, help="relabelled .trc or .c3d (and OUTPUT.labels.csv)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_label)

    sub.add_parser("compare", help="run problems x solvers, write tables and plots (see compare --help)")

    p = sub.add_parser("demo", help="generate a synthetic trial on the built-in human and reconstruct it")
    p.add_argument("-o", "--output", default="casmocap-demo", help="output folder")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "compare":  # its own parser: casmocap.benchmark.compare_main
        from casmocap.benchmark import compare_main

        try:
            return compare_main(argv[1:])
        except CasmocapError as exc:
            print(f"casmocap compare: error: {exc}", file=sys.stderr)
            return 2
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except BrokenPipeError:  # output piped into e.g. `head`
        sys.stderr.close()
        return 0
    except CasmocapError as exc:
        print(f"casmocap {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
