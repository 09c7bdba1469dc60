"""The final model (thesis section 3.5): the new source, with source topology and target shape.

Each fitted source vertex's closest point on B_t is stored as (face,
barycentric); B_t has the target's topology, so the same (face, barycentric)
evaluated on the original target M_t puts the vertex on the target's real,
detailed surface.

Projecting a dense mesh onto a coarser or differently meshed surface folds
some triangles over (in creases: armpits, between fingers and toes) even when
the fit did not: on the benchmark's other-topology pairs the projection
flipped 83-116 triangles where the fitted mesh had 0-14 (and projecting the
*true* positions flips 49-58). With ``keep_unfolded=True`` (the default) the
vertices of a triangle that the projection turns over (against the fitted
mesh's normal) keep their fitted position, repeated until none is turned;
that left 14-36 flips on those pairs, moved ~2 % of the vertices at most
1 cm off the surface, and did not change the mean error (0.175 -> 0.173 %).
``FinalModelResult.kept`` marks those vertices; ``keep_unfolded=False`` is
the thesis' plain projection.

Where the stages fitted a decimated copy of a dense target
(:mod:`workbench.stages.decimation`), the target given as ``surface`` is the
one the new source ends on: each position evaluated on the copy is snapped
to its closest point there, and ``faces`` / ``barycentric`` name that
surface's faces.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import WorkbenchError
from ..geometry.closest import ClosestPointQuery, evaluate, mesh_query
from ..model import Mesh
from .base import Stage

__all__ = ["FinalModelParams", "FinalModel", "FinalModelResult"]


@dataclass(frozen=True)
class FinalModelParams:
    """Options of the final model.

    Attributes
    ----------
    keep_unfolded : bool
        Vertices whose projection would turn a triangle over keep their fitted position.
    max_rounds : int
        Cap on the rounds of restoring vertices.
    """

    keep_unfolded: bool = True
    max_rounds: int = 20

    def __post_init__(self):
        if int(self.max_rounds) != self.max_rounds or self.max_rounds < 1:
            raise WorkbenchError(f"FinalModelParams.max_rounds: expected a positive integer, got {self.max_rounds!r}")


@dataclass(frozen=True, eq=False)
class FinalModelResult:
    """The new source and the per-vertex correspondence.

    Attributes
    ----------
    new_source : Mesh
        ``n`` source vertices on the target surface (source faces).
    faces : (n,) int64
        For each source vertex, the target face it lies on (of ``surface`` where one was given).
    barycentric : (n, 3) float64
        Its barycentric coordinates in that face.
    residual : (n,) float64
        Distance from the fitted vertex to B_t (input units): how far the fit was from the target.
    kept : (n,) bool
        Vertices left at their fitted position because projecting them turned a triangle over
        (their ``faces``/``barycentric`` still give their closest point on the target).
    seconds : float
    """

    new_source: Mesh
    faces: np.ndarray
    barycentric: np.ndarray
    residual: np.ndarray
    kept: np.ndarray
    seconds: float = 0.0


class FinalModel(Stage):
    """``FinalModel().run(fitted, faired_target, target[, surface])`` -> :class:`FinalModelResult`.

    `surface` (optional): the dense target whose decimated copy `target` is; the new source
    ends on it.
    """

    name = "final_model"
    version = 2
    Params = FinalModelParams

    @staticmethod
    def compute(p, fitted: Mesh, faired_target: Mesh, target: Mesh, surface: Mesh | None = None) -> FinalModelResult:
        if faired_target.n_vertices != target.n_vertices or not np.array_equal(faired_target.F, target.F):
            raise WorkbenchError("final model: B_t must have the target's topology "
                                 f"({faired_target.n_vertices} vs {target.n_vertices} vertices)")
        cp = ClosestPointQuery(faired_target.V, faired_target.F).query(fitted.V)
        V = evaluate(target, cp.faces, cp.barycentric)
        residual = np.sqrt(cp.sqr_distance)
        if surface is not None:
            cp = mesh_query(surface).query(V)
            V = cp.points.copy()
            target = surface
        if not np.all(np.isfinite(V)):
            raise WorkbenchError("final model: non-finite positions")
        kept = np.zeros(len(V), dtype=bool)
        if p.keep_unfolded:
            F = fitted.F

            def normals(X):
                t = X[F]
                return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

            ref = normals(fitted.V)
            for _ in range(int(p.max_rounds)):
                turned = np.einsum("ij,ij->i", normals(V), ref) < 0
                if not turned.any():
                    break
                vs = np.unique(F[turned])
                V[vs] = fitted.V[vs]
                kept[vs] = True
        new = dataclasses.replace(fitted.with_vertices(V), name=f"new_source({target.name})")
        return FinalModelResult(new_source=new, faces=cp.faces, barycentric=cp.barycentric,
                                residual=residual, kept=kept)
