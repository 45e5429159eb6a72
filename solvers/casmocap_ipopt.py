"""casmocap's own solvers as entrants: the lexicographic IPOPT and the hierarchical Newton path.

- ``casmocap-ipopt-1level``: the problem's objective in one level (its ``single_level``, else
  every task in one level): what a non-prioritised IK minimises, OpenSim's formulation.
- ``casmocap-ipopt-levels``: the problem's hierarchy, one IPOPT NLP per level.
- ``...-codegen``: the same with the NLP functions compiled to C (cached on disk by a hash of the
  generated code; the first run pays the compilation, reported as setup time).
- ``casmocap-gn-levels``: the hierarchical Newton fast path (``--method gauss-newton``), IPOPT
  where it does not converge.

Marker trials go through :class:`casmocap.reconstruct.TrialReconstructor` (root fit on the first
frame, warm starts); effector problems through the solver frame by frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from casmocap.benchmark import EntrantResult, ProblemData, run_casmocap
from casmocap.ik.lexicographic import IpoptSettings
from casmocap.reconstruct import Method

Structure = Literal["single-level", "levels"]


@dataclass(frozen=True)
class CasmocapEntrant:
    """One configuration of casmocap's IK.

    Attributes:
        name: the entrant's name in the tables.
        structure: one level, or the problem's priority levels.
        method: IPOPT per level, or the hierarchical Newton fast path with IPOPT fallback.
        codegen: compile the NLP functions to C.
    """

    name: str
    structure: Structure = "levels"
    method: Method = "ipopt"
    codegen: bool = False
    #: non-penetration is a level-0 constraint of every level (casmocap.collision)
    handles_environment = True

    def supports(self, problem: ProblemData) -> bool | str:
        return True  # any model and hierarchy casmocap can build

    def run(self, problem: ProblemData) -> EntrantResult:
        hierarchy = (
            problem.flat_hierarchy() if self.structure == "single-level" else problem.hierarchy
        )
        settings = replace(IpoptSettings(), codegen=self.codegen)
        result = run_casmocap(problem, hierarchy, settings, self.method)
        notes = (f"{len(hierarchy.levels)} level(s)",)
        return replace(result, notes=notes)


ENTRANTS = (
    CasmocapEntrant("casmocap-ipopt-1level", "single-level"),
    CasmocapEntrant("casmocap-ipopt-levels", "levels"),
    CasmocapEntrant("casmocap-ipopt-1level-codegen", "single-level", codegen=True),
    CasmocapEntrant("casmocap-ipopt-levels-codegen", "levels", codegen=True),
    CasmocapEntrant("casmocap-gn-levels", "levels", method="gauss-newton"),
)
