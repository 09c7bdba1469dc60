"""A dense target's working copy (not in the thesis): the stages fit a decimated target, the final
model ends on the target as given.

The source (MakeHuman's body: 13380 vertices) cannot carry the detail of a scan of a million
vertices, but the fairing factorises a bi-Laplacian over both meshes together, and its cost grows
faster than the target's vertex count. Measured (2026-12-24, AMD EPYC, 2 cores; the benchmark's
tall heavy man on MPFB2's `notoes` topology upsampled by libigl, automatic landmarks, one run each):

- 196322 target vertices: 27 s (the two fairings 11.5 s, the two fits 9.9 s, the landmarks 3.9 s);
- 785282 target vertices: 157 s (the fairings 110 s, the fits 23 s, the landmarks 16 s), 3.3 GB;
  before nlopt's variable limit was worked around (:data:`workbench.solvers.NLOPT_MAX_VARIABLES`)
  its fairing failed.

So a target of more than ``max_target_vertices`` vertices is decimated to about that many; the
landmarks, alignment, posing, fairing, fitting and refinement use the decimated copy, and the final
model (:mod:`workbench.stages.correspondence`) snaps the new source onto the target as given.
:func:`workbench.correspond` reports the copy as ``CorrespondenceResult.fit_target`` (None where the
target was used as it is).

The copy is made by quadric error (libigl ``qslim``), which keeps the surface best. A triangle with
an angle under :data:`MIN_ANGLE` degrees would make the fairing's cotangent operators numerically
singular, so the vertices of such slivers are moved half-way to the centroid of their neighbours
along their tangent plane and put back onto the target's surface, a few rounds
(:data:`RELAX_ROUNDS`) until no sliver is left. Failing that, the copy is made by shortest-edge
collapse (libigl ``decimate``: well-shaped triangles, a less faithful surface), and failing that too
the target is used as it is (WARNING).

libigl's collapses need an edge-manifold, consistently oriented mesh, which the pipeline does not
require of a target: one face turned over made ``qslim`` and ``decimate`` allocate until the process
was killed (past 20 GB, on the benchmark's child), and a vertex where two holes touch (a "bowtie")
made both return nothing. So the copy is made from the target with each non-manifold vertex split
into one vertex per fan of its faces and the faces oriented consistently per component (libigl
``bfs_orient``; each component keeps the orientation most of its faces had); where that is not
possible (an edge on more than two faces, a non-orientable component) the target is used as it is
(WARNING). The copy only serves the fit, so a split vertex's seam in it changes nothing the user
gets. The checks take about 2 s on the 785282-vertex target below (the grouping of its half-edges
and the connected components of its corners), against 15-25 s for the qslim.

Measured on the 785282-vertex target above (it is the
12272-vertex one subdivided, so flat between those vertices, which leaves qslim's collapses free to
make slivers), decimated to 100002 vertices:

- qslim alone (14-17 s) kept the surface to 1e-6 of the height but left angles of 0 degrees (513
  triangles under 1 degree), and the fairing's factorisation failed (pivots from 3e5 to 2e19);
- moving the slivers' vertices took three rounds and 0.28 s; the surface is 0.0001 % of the height off
  on average, 0.037 % at most, and no angle is under 1.07 degrees. Through that copy the whole
  correspondence took 31.1 s with true landmarks and 36.9 s with automatic ones, against 59.2 s and
  140.5 s on the target as it is (peak memory 584-604 MiB against 2.9-3.0 GB), at mean / p95 error
  0.163 / 0.523 % against 0.166 / 0.543 (true landmarks) and 0.243 / 0.963 against 0.244 / 0.898 %
  (automatic ones);
- ``decimate`` (7.5 s) left no angle under 2.1 degrees, but its surface is 0.013 % off on average and
  0.21 % at most (at the finger tips): through its copy the errors rose to 0.184 / 0.577 % and
  0.293 / 1.045 % (15.4 and 23.3 s).

On a quarter-density copy of the benchmark's child (its 3345-vertex target subdivided once, then
decimated back to 3345) qslim recovered the surface exactly and ``decimate`` was 0.12 % off on average,
2.1 % at most: true landmarks gave 0.203 % mean error on the subdivided target as it is, 0.137 %
through qslim's copy (whose vertices are the target's before the subdivision) and 0.454 % through
decimate's.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from ..errors import WorkbenchError
from ..model import Mesh
from .base import Stage

__all__ = ["DecimationParams", "DecimationResult", "Decimation", "MAX_TARGET_VERTICES", "MIN_ANGLE",
           "RELAX_ROUNDS", "decimate_to", "min_angles"]

logger = logging.getLogger(__name__)

MAX_TARGET_VERTICES = 100_000
"""The default ``max_target_vertices``: 7.5 times the MakeHuman body's vertices."""

MIN_ANGLE = 1.0
"""Degrees: the smallest angle a copy's triangles may keep (see the module docstring)."""

RELAX_ROUNDS = 10
"""Rounds of moving the slivers' vertices before another decimation is tried."""


@dataclass(frozen=True)
class DecimationParams:
    """How dense a target the stages work on.

    Attributes
    ----------
    max_target_vertices : int or None
        A target with more vertices is decimated to about this many for the stages before the
        final model; None: never.
    """

    max_target_vertices: int | None = MAX_TARGET_VERTICES

    def __post_init__(self):
        v = self.max_target_vertices
        if v is not None and (isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 100):
            raise WorkbenchError(f"decimation: max_target_vertices must be an integer >= 100 or None, got {v!r}")


@dataclass(frozen=True, eq=False)
class DecimationResult:
    """The target the stages work on.

    Attributes
    ----------
    mesh : Mesh
        The target itself, or its decimated copy.
    decimated : bool
    seconds : float
    """

    mesh: Mesh
    decimated: bool
    seconds: float = 0.0


def min_angles(V, F) -> np.ndarray:
    """``(m,) float64``: each triangle's smallest angle, in degrees (0 for a degenerate one).

    >>> min_angles(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]])).round(6).tolist()
    [45.0]
    """
    T = np.asarray(V, dtype=np.float64)[np.asarray(F, dtype=np.int64)]
    out = np.full(len(T), 180.0)
    for i in range(3):
        a, b = T[:, (i + 1) % 3] - T[:, i], T[:, (i + 2) % 3] - T[:, i]
        norms = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
        cos = np.divide(np.einsum("ij,ij->i", a, b), norms, out=np.ones(len(T)), where=norms > 0)
        out = np.minimum(out, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return out


def _compact(U, G) -> tuple[np.ndarray, np.ndarray]:
    U, G = np.asarray(U, dtype=np.float64), np.asarray(G, dtype=np.int64)
    used = np.unique(G)                            # a decimation may leave vertices on no face
    remap = np.full(len(U), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return U[used], remap[G]


def _relax_slivers(U: np.ndarray, G: np.ndarray, surface) -> tuple[np.ndarray, bool]:
    """``U`` with the vertices of triangles under :data:`MIN_ANGLE` moved half-way to their neighbours'
    centroid along their tangent plane and put back on `surface` (a ClosestPointQuery), for up to
    :data:`RELAX_ROUNDS` rounds; and whether no sliver is left."""
    import igl

    A = igl.adjacency_matrix(G).tocsr()
    degree = np.maximum(np.asarray(A.sum(axis=1)).ravel(), 1.0)
    X = U.copy()
    for _ in range(RELAX_ROUNDS):
        bad = min_angles(X, G) < MIN_ANGLE
        if not bad.any():
            return X, True
        vs = np.unique(G[bad])
        N = np.asarray(igl.per_vertex_normals(X, G), dtype=np.float64)[vs]
        step = (A[vs] @ X) / degree[vs, None] - X[vs]
        step -= np.einsum("ij,ij->i", step, N)[:, None] * N
        X[vs] = surface.query(X[vs] + 0.5 * step).points
    return X, bool(min_angles(X, G).min() >= MIN_ANGLE)


def _half_edges(F: np.ndarray) -> np.ndarray:
    """``(3 m, 2) int64``: face ``f``'s half-edges at rows ``3 f .. 3 f + 2``, from corner ``i`` to ``i + 1``."""
    return np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)


def _edge_pairs(F: np.ndarray) -> tuple[np.ndarray, bool]:
    """The pairs of half-edges (rows of :func:`_half_edges`) on one undirected edge, ``(p, 2) int64``,
    and whether every edge is on at most two faces."""
    H = np.sort(_half_edges(F), axis=1)
    # integer keys: np.unique(..., axis=0) took 10 s on the 785282-vertex target's 4.7 M half-edges, this 0.4 s
    _, inverse, counts = np.unique(H[:, 0] * (int(F.max(initial=0)) + 1) + H[:, 1], return_inverse=True,
                                   return_counts=True)
    order = np.argsort(inverse.ravel(), kind="stable")
    two = (np.cumsum(counts) - counts)[counts == 2]
    return np.stack([order[two], order[two + 1]], axis=1), bool(counts.max(initial=0) <= 2)


def _split_fans(V: np.ndarray, F: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``V, F`` with every vertex whose faces form several fans (joined through shared edges) split
    into one vertex per fan; a mesh without such a vertex comes back as it is."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    H = _half_edges(F)
    tail = np.arange(len(H))                                   # corner 3 f + i: the tail of half-edge 3 f + i
    head = 3 * (tail // 3) + (tail % 3 + 1) % 3
    a, b = pairs[:, 0], pairs[:, 1]
    same = H[a, 0] == H[b, 0]                                  # the two half-edges run the same way
    rows = np.concatenate([tail[a], head[a]])
    cols = np.concatenate([np.where(same, tail[b], head[b]), np.where(same, head[b], tail[b])])
    G = sp.csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(len(H), len(H)))
    n, label = connected_components(G, directed=False)
    if n == len(np.flatnonzero(np.bincount(F.ravel()))):      # one fan per vertex
        return V, F
    Vn = np.empty((n, 3))
    Vn[label] = V[F.ravel()]
    return Vn, label.reshape(-1, 3).astype(np.int64)


def _oriented(F: np.ndarray) -> np.ndarray | None:
    """``F`` oriented consistently per component (each keeps the orientation most of its faces had),
    or None where a component cannot be; ``F`` itself where it already is."""
    import igl

    from ..geometry.checks import _edge_findings

    def consistent(G):
        return _edge_findings(G, int(G.max(initial=0)) + 1)["n_inconsistent_edges"] == 0

    if consistent(F):
        return F
    G, C = igl.bfs_orient(F)
    G, C = np.asarray(G, dtype=np.int64), np.asarray(C, dtype=np.int64).ravel()
    kept = (G == F).all(1) | (G == np.roll(F, 1, axis=1)).all(1) | (G == np.roll(F, 2, axis=1)).all(1)
    turned = np.bincount(C, weights=~kept) > np.bincount(C) / 2
    G = np.where(turned[C][:, None], G[:, ::-1], G)
    return G if consistent(G) else None


def _collapsible(mesh: Mesh) -> tuple[np.ndarray, np.ndarray] | None:
    """``mesh``'s ``V, F`` as libigl's collapses need them (see the module docstring), or None."""
    V, F = np.asarray(mesh.V, dtype=np.float64), np.asarray(mesh.F, dtype=np.int64)
    pairs, manifold = _edge_pairs(F)
    if not manifold:
        return None
    V, F = _split_fans(V, F, pairs)
    F = _oriented(F)
    return None if F is None else (V, F)


def _collapse(how: str, V: np.ndarray, F: np.ndarray, faces: int) -> tuple[np.ndarray, np.ndarray] | None:
    """libigl's ``qslim`` or ``decimate`` of ``V, F`` to `faces` faces, compacted; None where it fails."""
    import igl

    try:
        out = getattr(igl, how)(V, F, faces)
    except (MemoryError, RuntimeError, ValueError) as exc:
        logger.info("decimation: libigl's %s failed: %s", how, exc)
        return None
    U, G = out[-4:-2]
    if np.asarray(G).ndim != 2 or len(G) == 0 or not np.all(np.isfinite(U)):
        logger.info("decimation: libigl's %s returned no mesh", how)
        return None
    return _compact(U, G)


def decimate_to(mesh: Mesh, n_vertices: int) -> Mesh:
    """``mesh`` decimated to about ``n_vertices`` vertices (see the module docstring for how).

    Each collapse removes one vertex and two faces, so the face count asked for is the faces less
    twice the vertices to remove. Vertices left on no face are dropped. Where no usable copy can be
    made (an edge on three faces, a component that cannot be oriented, libigl failing, slivers left),
    `mesh` itself is returned and a WARNING logged.

    Examples
    --------
    >>> from workbench.assets.synthetic import tube_mesh
    >>> tube = tube_mesh(rings=40, segments=24)
    >>> tube.n_vertices, decimate_to(tube, 400).n_vertices
    (962, 400)
    """
    remove = mesh.n_vertices - int(n_vertices)
    if remove <= 0:
        return mesh
    from ..geometry.closest import mesh_query

    name = mesh.name or "the target"
    ready = _collapsible(mesh)
    if ready is None:
        logger.warning("decimation: %s has an edge on more than two faces or a component that cannot be oriented, "
                       "which libigl's collapses cannot take; it is used as it is (%d vertices)", name, mesh.n_vertices)
        return mesh
    V, F = ready
    faces = max(4, len(F) - 2 * (len(V) - int(n_vertices)))
    how, out = "qslim", _collapse("qslim", V, F, faces)
    good = out is not None
    if good:
        U, G = out
        if min_angles(U, G).min() < MIN_ANGLE:
            U, good = _relax_slivers(U, G, mesh_query(mesh))
    if not good:
        logger.info("decimation: quadric error left no copy of %s without an angle under %g degrees; "
                    "collapsing the shortest edges instead", name, MIN_ANGLE)
        how, out = "decimate", _collapse("decimate", V, F, faces)
        if out is None or min_angles(*out).min() < MIN_ANGLE:
            logger.warning("decimation: no copy of %s without an angle under %g degrees; it is used as it is "
                           "(%d vertices)", name, MIN_ANGLE, mesh.n_vertices)
            return mesh
        U, G = out
    return Mesh(U, G, name=f"{mesh.name or 'target'}-{how}{len(U)}")


class Decimation(Stage):
    """``Decimation(max_target_vertices=...).run(target)`` -> :class:`DecimationResult`."""

    name = "decimation"
    version = 1
    Params = DecimationParams

    @staticmethod
    def compute(p: DecimationParams, target: Mesh) -> DecimationResult:
        if p.max_target_vertices is None or target.n_vertices <= p.max_target_vertices:
            return DecimationResult(mesh=target, decimated=False)
        work = decimate_to(target, p.max_target_vertices)
        if work is target:
            return DecimationResult(mesh=target, decimated=False)
        logger.info("the target's %d vertices are more than max_target_vertices=%d: the stages fit a copy "
                    "decimated to %d, the final model ends on the target as given", target.n_vertices,
                    p.max_target_vertices, work.n_vertices)
        return DecimationResult(mesh=dataclasses.replace(work, name=f"{target.name or 'target'} (decimated)"),
                                decimated=True)
