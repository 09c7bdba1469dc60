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

from dataclasses import dataclass

import igl
import numpy as np

from ..errors import WorkbenchError
from ..model import Mesh, _float_array, _index_array
from .operators import mesh_arrays

__all__ = ["ClosestPoints", "ClosestPointQuery", "closest_points", "evaluate", "barycentric_on_faces"]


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
