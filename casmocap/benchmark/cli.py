"""``casmocap compare``: problems x solvers from their folders, the tables written to a folder."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from casmocap.benchmark.comparison import compare
from casmocap.benchmark.report import write_results
from casmocap.benchmark.runner import load_entrants, load_problems, select


def compare_main(argv: Sequence[str] | None = None) -> int:
    """``casmocap compare``: run problems x solvers from their folders and write the tables."""
    parser = argparse.ArgumentParser(prog="casmocap compare", description=compare_main.__doc__)
    parser.add_argument("--problems", default="problems", help="folder of problem modules")
    parser.add_argument("--solvers", default="solvers", help="folder of entrant modules")
    parser.add_argument("-o", "--output", default="results", help="output folder")
    parser.add_argument(
        "-p", "--problem", action="append", help="problem name or glob (repeatable)"
    )
    parser.add_argument("-s", "--solver", action="append", help="solver name or glob (repeatable)")
    parser.add_argument(
        "--max-frames", type=int, help="solve only the first frames of each problem"
    )
    parser.add_argument("--no-plots", action="store_true", help="write no PNG")
    parser.add_argument(
        "--list", action="store_true", help="list problems and solvers, run nothing"
    )
    args = parser.parse_args(argv)
    try:
        problems = select(load_problems(args.problems), args.problem, "problem")
        entrants = select(load_entrants(args.solvers), args.solver, "solver")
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
    comparison = compare(problems, entrants, max_frames=args.max_frames,
                         progress=lambda line: print(line, file=sys.stderr, flush=True))  # fmt: skip
    for path in write_results(comparison, args.output, plots=not args.no_plots):
        print(f"wrote {path}")
    return 0
