"""Closest points on a triangle mesh, as positions and as (face, barycentric) surface points.

Fitting (E_fit in DESIGN.md) asks for the closest point ``c_i`` on the faired
target of every source vertex at each outer iteration, and the final model
re-evaluates the last ``(face, barycentric)`` answers on the original target.
:class:`ClosestPointQuery` builds libigl's AABB tree of a mesh once and answers
any number of queries against it; :func:`closest_points` is the one-shot form.
:func:`evaluate` turns ``(face, barycentric)`` back into positions, on the
same mesh or on any mesh of the same topology.
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass

import igl
import numpy as np

from ..errors import WorkbenchError
from ..model import Mesh, _float_array, _index_array
from .operators import mesh_arrays

__all__ = ["ClosestPoints", "ClosestPointQuery", "mesh_query", "closest_points", "evaluate", "barycentric_on_faces",
           "canonical_faces"]


@dataclass(frozen=True, eq=False)
class ClosestPoints:
    """The answer of a closest-point query for ``k`` points.

    Attributes
    ----------
    sqr_distance : (k,) float64
        Squared distance from each query point to the mesh.
    faces : (k,) int64
        The face the closest point lies on.
    points : (k, 3) float64
        The closest points.
    barycentric : (k, 3) float64
        Their barycentric coordinates on ``faces`` (>= 0, rows summing to 1),
        so ``evaluate((V, F), faces, barycentric)`` gives ``points`` back.
    """

    sqr_distance: np.ndarray
    faces: np.ndarray
    points: np.ndarray
    barycentric: np.ndarray

    def __post_init__(self):
        for name in ("sqr_distance", "faces", "points", "barycentric"):
            a = np.array(getattr(self, name))
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    def __len__(self) -> int:
        return len(self.faces)

    @property
    def distance(self) -> np.ndarray:
        """``(k,) float64``: the (unsquared) distances."""
        return np.sqrt(self.sqr_distance)


class ClosestPointQuery:
    """A mesh with its AABB tree, answering closest-point queries.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles.

    Notes
    -----
    The tree (``igl.AABB``) is built once here, in O(m log m), and reused by
    every :meth:`query`; a copy of ``V`` and ``F`` is kept, so the caller may
    change its arrays afterwards. Build a new query when the mesh moves.

    Examples
    --------
    >>> q = ClosestPointQuery([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> hit = q.query([[0.25, 0.25, 2.0]])
    >>> hit.sqr_distance.tolist(), hit.faces.tolist(), hit.barycentric.tolist()
    ([4.0], [0], [[0.5, 0.25, 0.25]])
    """

    def __init__(self, V, F):
        self.V, self.F = mesh_arrays(V, F, what="ClosestPointQuery")
        self._tree = igl.AABB()
        self._tree.init(self.V, self.F)

    @property
    def n_vertices(self) -> int:
        return len(self.V)

    @property
    def n_faces(self) -> int:
        return len(self.F)

    def query(self, P) -> ClosestPoints:
        """Closest points on the mesh of the points ``P``.

        Parameters
        ----------
        P : (k, 3) array_like of float
            Query points (finite); ``k`` may be 0.

        Returns
        -------
        ClosestPoints
        """
        sqr_d, faces, points = self._raw(P)
        bary = barycentric_on_faces(self.V, self.F, faces, points)
        return ClosestPoints(sqr_d, faces, points, bary)

    def nearest(self, P) -> tuple[np.ndarray, np.ndarray]:
        """``(sqr_distance (k,) float64, points (k, 3) float64)``: :meth:`query` without the faces
        and barycentric coordinates, for loops that only need the positions (the fitting's
        outer iterations).

        Examples
        --------
        >>> q = ClosestPointQuery([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
        >>> d2, C = q.nearest([[2.0, 0.0, 0.0]])
        >>> d2.tolist(), C.tolist()
        ([1.0], [[1.0, 0.0, 0.0]])
        """
        sqr_d, _, points = self._raw(P)
        return sqr_d, points

    def _raw(self, P) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        P = _float_array(P, (-1, 3), "closest points: P")
        if len(P) == 0:
            return np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
        sqr_d, faces, points = self._tree.squared_distance(self.V, self.F, np.ascontiguousarray(P))
        return (np.asarray(sqr_d, dtype=np.float64), np.asarray(faces, dtype=np.int64),
                np.asarray(points, dtype=np.float64))


_MESH_QUERIES: "weakref.WeakKeyDictionary[Mesh, ClosestPointQuery]" = weakref.WeakKeyDictionary()
_MESH_QUERIES_LOCK = threading.Lock()


def mesh_query(mesh: Mesh) -> ClosestPointQuery:
    """The :class:`ClosestPointQuery` of `mesh`, built once per :class:`~workbench.model.Mesh` object.

    A Mesh's arrays are read-only, so its tree stays valid; it is let go with the mesh. For a dense
    target the tree is worth keeping: building it takes 2.0 s at 785282 vertices, and the pipeline
    asks for it in the decimation, in carrying landmarks onto the target and in every final model.

    Parameters
    ----------
    mesh : Mesh

    Returns
    -------
    ClosestPointQuery

    Examples
    --------
    >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> mesh_query(m) is mesh_query(m)
    True
    """
    if not isinstance(mesh, Mesh):
        raise WorkbenchError(f"mesh_query: expected a Mesh, got {type(mesh).__name__}")
    with _MESH_QUERIES_LOCK:
        query = _MESH_QUERIES.get(mesh)
    if query is None:
        query = ClosestPointQuery(mesh.V, mesh.F)
        with _MESH_QUERIES_LOCK:
            query = _MESH_QUERIES.setdefault(mesh, query)
    return query


def closest_points(P, V, F) -> ClosestPoints:
    """Closest points on the mesh ``(V, F)`` of the points ``P`` (one query; see :class:`ClosestPointQuery`).

    Parameters
    ----------
    P : (k, 3) float64
        Query points.
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    ClosestPoints
        ``sqr_distance (k,)``, ``faces (k,) int64``, ``points (k, 3)``,
        ``barycentric (k, 3)``.

    Examples
    --------
    >>> V = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    >>> closest_points([[2.0, 0.0, 0.0]], V, [[0, 1, 2]]).points.tolist()
    [[1.0, 0.0, 0.0]]
    """
    return ClosestPointQuery(V, F).query(P)


def barycentric_on_faces(V, F, faces, points) -> np.ndarray:
    """Barycentric coordinates of points lying on given faces.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    faces : (k,) int64
        One face per point.
    points : (k, 3) float64
        Points on (or projected onto) those faces.

    Returns
    -------
    (k, 3) float64
        Clipped to ``>= 0`` and rescaled to sum to 1. On a zero-area face
        (where ``igl.barycentric_coordinates`` gives NaN) the point is
        expressed on the nearest of the face's edges, which is exact for a face
        that has collapsed to a segment or a point.

    Examples
    --------
    >>> V = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]                  # a collapsed face
    >>> barycentric_on_faces(V, [[0, 1, 2]], [0], [[1.5, 0, 0]]).tolist()
    [[0.0, 0.5, 0.5]]
    """
    V, F = mesh_arrays(V, F, what="barycentric")
    faces = _check_faces(faces, len(F), "barycentric")
    points = _float_array(points, (len(faces), 3), "barycentric: points")
    corners = V[F[faces]]                                     # (k, 3, 3)
    bary = igl.barycentric_coordinates(points, np.ascontiguousarray(corners[:, 0]),
                                       np.ascontiguousarray(corners[:, 1]),
                                       np.ascontiguousarray(corners[:, 2]))
    bad = ~np.all(np.isfinite(bary), axis=1)
    if np.any(bad):
        bary[bad] = _barycentric_on_edges(points[bad], corners[bad])
    bary = np.clip(bary, 0.0, None)
    return bary / bary.sum(axis=1, keepdims=True)


def _barycentric_on_edges(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """For degenerate triangles: coordinates of the projection onto the nearest edge."""
    k = len(points)
    best = np.full(k, np.inf)
    out = np.zeros((k, 3))
    rows = np.arange(k)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        pa, pb = corners[:, a], corners[:, b]
        d = pb - pa
        dd = np.einsum("ij,ij->i", d, d)
        t = np.where(dd > 0, np.einsum("ij,ij->i", points - pa, d) / np.where(dd > 0, dd, 1.0), 0.0)
        t = np.clip(t, 0.0, 1.0)
        dist = np.sum((pa + t[:, None] * d - points) ** 2, axis=1)
        better = dist < best
        best[better] = dist[better]
        out[better] = 0.0
        out[rows[better], a] = 1.0 - t[better]
        out[rows[better], b] += t[better]
    return out


def _check_faces(faces, n_faces: int, what: str) -> np.ndarray:
    faces = _index_array(faces, (-1,), f"{what}: faces")
    if len(faces) and (faces.min() < 0 or faces.max() >= n_faces):
        k = int(np.argmax((faces < 0) | (faces >= n_faces)))
        raise WorkbenchError(f"{what}: point {k} is on face {int(faces[k])}, "
                             f"expected a face index in [0, {n_faces})")
    return faces


def evaluate(mesh_or_VF, faces, barycentric) -> np.ndarray:
    """Positions of surface points ``(face, barycentric)`` on a mesh.

    With the faces and barycentric coordinates found on one mesh (e.g. the
    faired target B_t) this evaluates them on another mesh of the same
    topology (the original target M_t): the final model of DESIGN.md.

    Parameters
    ----------
    mesh_or_VF : Mesh or (V, F)
        ``V : (n, 3) float64``, ``F : (m, 3) int64``.
    faces : (k,) int64
        Indices into ``F``.
    barycentric : (k, 3) float64
        Coordinates on each face (used as given; rows should sum to 1).

    Returns
    -------
    (k, 3) float64
        ``sum_j barycentric[:, j] * V[F[faces, j]]``.

    Examples
    --------
    >>> V = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    >>> evaluate((V, [[0, 1, 2]]), [0, 0], [[1, 0, 0], [0, 0.5, 0.5]]).tolist()
    [[0.0, 0.0, 0.0], [0.5, 0.5, 0.0]]
    """
    if isinstance(mesh_or_VF, Mesh):
        V, F = mesh_or_VF.V, mesh_or_VF.F
    else:
        try:
            V, F = mesh_or_VF
        except (TypeError, ValueError):
            raise WorkbenchError("evaluate: expected a Mesh or a pair (V, F)") from None
        V, F = mesh_arrays(V, F, what="evaluate")
    faces = _check_faces(faces, len(F), "evaluate")
    bary = _float_array(barycentric, (len(faces), 3), "evaluate: barycentric")
    return np.einsum("kj,kjd->kd", bary, V[F[faces]])


def canonical_faces(F, faces, barycentric, *, tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """The same surface points, each on the lowest-numbered face that holds it.

    A closest point on an edge (one barycentric coordinate zero) or at a vertex (two
    zero) lies on every face around that edge or vertex, and which of them a
    query reports depends on the order its tree visits boxes, so on rounding: on
    another CPU the same query can name another face. Points outside a convex
    edge, a wedge of space, all project onto the edge, so this is not a rare tie.
    Where the face matters beyond the position (the skin transfer grows its rings
    from the face's corners), this makes the choice the mesh's own.

    Parameters
    ----------
    F : (m, 3) int64
        Triangles.
    faces : (k,) int64
        A face per point.
    barycentric : (k, 3) float64
        Coordinates on those faces (rows summing to 1).
    tol : float, keyword-only
        Coordinates at most this are taken as zero.

    Returns
    -------
    faces : (k,) int64
    barycentric : (k, 3) float64
        The same points (the coordinates of an edge's or vertex's corners carried
        over, the other corners 0); points inside a face are unchanged.

    Examples
    --------
    >>> F = [[0, 1, 2], [2, 1, 3]]                     # two faces sharing the edge (1, 2)
    >>> f, b = canonical_faces(F, [1, 1, 1], [[0.25, 0.75, 0.0], [0.0, 0.0, 1.0], [0.2, 0.3, 0.5]])
    >>> f.tolist(), b.tolist()              # on the edge, at vertex 3 (only on face 1), inside
    ([0, 1, 1], [[0.0, 0.75, 0.25], [0.0, 0.0, 1.0], [0.2, 0.3, 0.5]])
    """
    F = _index_array(F, (-1, 3), "canonical_faces: F")
    faces = _check_faces(faces, len(F), "canonical_faces")
    bary = _float_array(barycentric, (len(faces), 3), "canonical_faces: barycentric").copy()
    faces = faces.copy()
    zero = bary <= tol
    n = int(F.max()) + 1 if len(F) else 0
    # at a vertex: the lowest face around it
    at_vertex = np.flatnonzero(zero.sum(axis=1) == 2)
    if len(at_vertex):
        v = F[faces[at_vertex], np.argmax(bary[at_vertex], axis=1)]
        first = np.full(n, len(F), dtype=np.int64)
        np.minimum.at(first, F.ravel(), np.repeat(np.arange(len(F)), 3))
        faces[at_vertex] = first[v]
        bary[at_vertex] = (F[first[v]] == v[:, None]).astype(np.float64)
    # on an edge: the lowest face holding both its ends
    on_edge = np.flatnonzero(zero.sum(axis=1) == 1)
    if len(on_edge):
        corners = F[faces[on_edge]]
        keep = ~zero[on_edge]                                          # (p, 3), two True per row
        ends = corners[keep].reshape(-1, 2)
        weights = bary[on_edge][keep].reshape(-1, 2)
        lo, hi = ends.min(axis=1), ends.max(axis=1)
        e = np.sort(np.stack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=1), axis=2).reshape(-1, 2)
        key = e[:, 0] * n + e[:, 1]
        owner = np.repeat(np.arange(len(F)), 3)
        order = np.lexsort((owner, key))                               # by edge, then by face
        key, owner = key[order], owner[order]
        new = owner[np.searchsorted(key, lo * n + hi)]
        faces[on_edge] = new
        b = np.zeros((len(on_edge), 3))
        for j in range(2):
            b += (F[new] == ends[:, [j]]) * weights[:, [j]]
        bary[on_edge] = b
    return faces, bary
