"""``casmocap compare``: problems x solvers from their folders, the tables written to a folder."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from casmocap.benchmark.comparison import compare
from casmocap.benchmark.report import write_results
from casmocap.benchmark.runner import load_entrants, load_problems, select


def _folder(given: str | None, name: str) -> str:
    """The folder of problems or solvers: as given, else ``./name``, else the repository's (the
    folder beside the installed ``casmocap`` package, in a source checkout)."""
    from pathlib import Path

    if given is not None:
        return given
    here = Path(name)
    if here.is_dir():
        return str(here)
    repository = Path(__file__).resolve().parents[2] / name
    if repository.is_dir():
        return str(repository)
    raise FileNotFoundError(f"no '{name}' folder here ({Path.cwd()}) nor in a casmocap source checkout "
                            f"({repository}): they come with the repository; give --{name} FOLDER")


def compare_main(argv: Sequence[str] | None = None) -> int:
    """``casmocap compare``: run problems x solvers from their folders and write the tables."""
    parser = argparse.ArgumentParser(prog="casmocap compare", description=compare_main.__doc__)
    parser.add_argument("--problems", help="folder of problem modules (default: ./problems, else the "
                        "repository's beside the casmocap package)")
    parser.add_argument("--solvers", help="folder of entrant modules (default: ./solvers, else the repository's)")
    parser.add_argument("-o", "--output", default="results", help="output folder")
    parser.add_argument(
        "-p", "--problem", action="append", help="problem name or glob (repeatable)"
    )
    parser.add_argument("-s", "--solver", action="append", help="solver name or glob (repeatable)")
    parser.add_argument(
        "--max-frames", type=int, help="solve only the first frames of each problem"
    )
    parser.add_argument("--no-plots", action="store_true", help="write no PNG")
    parser.add_argument("--opensim-python", metavar="PYTHON",
                        help="the python of an existing environment with OpenSim (default: $CASMOCAP_OPENSIM_PYTHON, "
                             "else casmocap's own, created on first use)")
    parser.add_argument("--no-install", action="store_true",
                        help="install nothing: an entrant whose environment is missing (OpenSim) is a row that says so")
    parser.add_argument(
        "--list", action="store_true", help="list problems and solvers, run nothing"
    )
    args = parser.parse_args(argv)
    try:
        problems = select(load_problems(_folder(args.problems, "problems")), args.problem, "problem")
        entrants = select(load_entrants(_folder(args.solvers, "solvers")), args.solver, "solver")
    except (FileNotFoundError, ImportError, KeyError, ValueError) as exc:
        print(f"casmocap compare: {exc}", file=sys.stderr)
        return 2
    if args.list:
        print("problems:", *(f"  {p.name}: {p.description}" for p in problems), sep="\n")
        print("solvers:", *(f"  {e.name}" for e in entrants), sep="\n")
        return 0
    if args.max_frames is not None and args.max_frames < 1:
        print("casmocap compare: --max-frames must be >= 1", file=sys.stderr)
        return 2
    if args.opensim_python is not None:
        import os
        from pathlib import Path

        if not Path(args.opensim_python).expanduser().is_file():
            print(f"casmocap compare: --opensim-python {args.opensim_python}: no such file", file=sys.stderr)
            return 2
        os.environ["CASMOCAP_OPENSIM_PYTHON"] = str(Path(args.opensim_python).expanduser())
    say = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
    if not args.no_install:
        # an entrant may need an environment of its own (OpenSim's IK tool: a venv with opensim):
        # its ``prepare(progress)`` finds or creates it once, before the problems are solved; a
        # failure is said, and the entrant's rows then give the reason it cannot run
        for entrant in entrants:
            prepare = getattr(entrant, "prepare", None)
            if callable(prepare):
                try:
                    prepare(say)
                except Exception as exc:  # the reason goes in the log; the rows say unsupported
                    say(f"{entrant.name}: could not prepare its environment: {exc}")
    comparison = compare(problems, entrants, max_frames=args.max_frames, progress=say)
    for path in write_results(comparison, args.output, plots=not args.no_plots):
        print(f"wrote {path}")
    return 0
