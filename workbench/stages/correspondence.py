"""The final model (thesis section 3.5): the new source, with source topology and target shape.

Each fitted source vertex's closest point on B_t is stored as (face,
barycentric); B_t has the target's topology, so the same (face, barycentric)
evaluated on the original target M_t puts the vertex on the target's real,
detailed surface.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import WorkbenchError
from ..geometry.closest import ClosestPointQuery, evaluate
from ..model import Mesh
from .base import Stage

__all__ = ["FinalModelParams", "FinalModel", "FinalModelResult"]


@dataclass(frozen=True)
class FinalModelParams:
    """No options yet; kept so the stage is keyed like the others."""


@dataclass(frozen=True, eq=False)
class FinalModelResult:
    """The new source and the per-vertex correspondence.

    Attributes
    ----------
    new_source : Mesh
        ``n`` source vertices on the target surface (source faces).
    faces : (n,) int64
        For each source vertex, the target face it lies on.
    barycentric : (n, 3) float64
        Its barycentric coordinates in that face.
    residual : (n,) float64
        Distance from the fitted vertex to B_t (input units): how far the fit was from the target.
    seconds : float
    """

    new_source: Mesh
    faces: np.ndarray
    barycentric: np.ndarray
    residual: np.ndarray
    seconds: float = 0.0


class FinalModel(Stage):
    """``FinalModel().run(fitted, faired_target, target)`` -> :class:`FinalModelResult`."""

    name = "final_model"
    version = 1
    Params = FinalModelParams

    @staticmethod
    def compute(p, fitted: Mesh, faired_target: Mesh, target: Mesh) -> FinalModelResult:
        if faired_target.n_vertices != target.n_vertices or not np.array_equal(faired_target.F, target.F):
            raise WorkbenchError("final model: B_t must have the target's topology "
                                 f"({faired_target.n_vertices} vs {target.n_vertices} vertices)")
        cp = ClosestPointQuery(faired_target.V, faired_target.F).query(fitted.V)
        V = evaluate(target, cp.faces, cp.barycentric)
        if not np.all(np.isfinite(V)):
            raise WorkbenchError("final model: non-finite positions")
        new = dataclasses.replace(fitted.with_vertices(V), name=f"new_source({target.name})")
        return FinalModelResult(new_source=new, faces=cp.faces, barycentric=cp.barycentric,
                                residual=np.sqrt(cp.sqr_distance))
