"""Mesh defects the correspondence method cares about: find them, refuse or repair them.

:func:`check_mesh` reports, in one vectorised pass:

* zero-area faces (collapsed to a segment or a point, or repeating a vertex):
  the cotangent Laplacian divides by their area -> **refused**;
* non-manifold edges (shared by more than two faces) and duplicate faces (the
  same three vertices twice, which also makes their edges non-manifold): the
  Laplacian and the closest-point "inside" are not defined there -> **refused**;
* unreferenced vertices: they get zero area and make ``M^-1`` infinite ->
  **repaired** by :func:`clean_mesh`, which drops them (logged) and returns the
  map back to the input's numbering;
* zero-area and duplicate faces can be **repaired** too, as the correspondence does on
  both of its meshes: :func:`drop_degenerate_faces` drops them (logged) and returns the
  kept faces' indices; a zero-area face covers no surface, and a duplicate covers the
  same surface twice (:func:`check_mesh` itself still refuses them);
* several connected components, boundary edges and inconsistently oriented
  edges: the method copes with them -> **reported only**.

"Refused" means :class:`~workbench.errors.WorkbenchError` naming the count and
the first offending face or edge (``strict=True``, the default).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import igl
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..errors import WorkbenchError
from ..model import Mesh

__all__ = ["drop_degenerate_faces", "MeshReport", "check_mesh", "clean_mesh"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class MeshReport:
    """What :func:`check_mesh` found on a mesh.

    Attributes
    ----------
    what : str
        The mesh's label in messages.
    n_vertices, n_faces : int
    zero_area_faces : (z,) int64
        Faces whose area is at most ``area_tol * diagonal^2`` (includes faces
        repeating a vertex index).
    unreferenced_vertices : (u,) int64
        Vertices on no face.
    component_sizes : (c,) int64
        Number of vertices of each connected component (unreferenced vertices
        not counted), largest first.
    non_manifold_edges : (e, 2) int64
        Edges ``(i, j)``, ``i < j``, shared by more than two faces.
    duplicate_faces : (d,) int64
        Faces with the same three vertices as an earlier face (in any order).
    n_boundary_edges : int
        Edges on exactly one face (holes, open ends).
    n_inconsistent_edges : int
        Edges traversed twice in the same direction (neighbouring faces with
        opposite orientations).
    """

    what: str
    n_vertices: int
    n_faces: int
    zero_area_faces: np.ndarray
    unreferenced_vertices: np.ndarray
    component_sizes: np.ndarray
    non_manifold_edges: np.ndarray
    duplicate_faces: np.ndarray
    n_boundary_edges: int
    n_inconsistent_edges: int
    _faces: np.ndarray | None = field(default=None, repr=False)

    @property
    def n_components(self) -> int:
        return len(self.component_sizes)

    @property
    def fatal(self) -> list[str]:
        """Messages for the defects the method cannot live with (empty when there are none)."""
        out = []
        if len(self.zero_area_faces):
            f = int(self.zero_area_faces[0])
            out.append(f"{len(self.zero_area_faces)} zero-area faces (the first is face {f} "
                       f"{self._faces[f].tolist()})")
        if len(self.duplicate_faces):
            f = int(self.duplicate_faces[0])
            out.append(f"{len(self.duplicate_faces)} duplicate faces (the first is face {f} "
                       f"{self._faces[f].tolist()})")
        if len(self.non_manifold_edges):
            out.append(f"{len(self.non_manifold_edges)} non-manifold edges (on more than two faces; "
                       f"the first is edge {self.non_manifold_edges[0].tolist()})")
        return out

    @property
    def notes(self) -> list[str]:
        """Messages for the defects the method copes with (repaired or only reported)."""
        out = []
        if len(self.unreferenced_vertices):
            out.append(f"{len(self.unreferenced_vertices)} unreferenced vertices (the first is vertex "
                       f"{int(self.unreferenced_vertices[0])}); clean_mesh drops them")
        if self.n_components > 1:
            out.append(f"{self.n_components} connected components (vertices: "
                       f"{self.component_sizes[:5].tolist()}{' ...' if self.n_components > 5 else ''})")
        if self.n_boundary_edges:
            out.append(f"{self.n_boundary_edges} boundary edges")
        if self.n_inconsistent_edges:
            out.append(f"{self.n_inconsistent_edges} inconsistently oriented edges")
        return out

    @property
    def ok(self) -> bool:
        """True when nothing is fatal."""
        return not self.fatal

    def raise_if_fatal(self) -> None:
        """WorkbenchError listing the fatal defects, if any."""
        if self.fatal:
            raise WorkbenchError(f"{self.what}: " + "; ".join(self.fatal))

    def summary(self) -> str:
        """One line: sizes, then every finding."""
        found = self.fatal + self.notes
        return (f"{self.what}: {self.n_vertices} vertices, {self.n_faces} faces"
                + (": " + "; ".join(found) if found else ": no defects"))


def check_mesh(mesh: Mesh, *, what: str = "mesh", strict: bool = True, area_tol: float = 1e-12) -> MeshReport:
    """Find the defects listed in the module docstring.

    Parameters
    ----------
    mesh : Mesh
        ``V : (n, 3) float64``, ``F : (m, 3) int64``.
    what : str, keyword-only
        Names the mesh in messages (e.g. ``"target mesh"``).
    strict : bool, keyword-only
        Raise on fatal defects (zero-area faces, duplicate faces, non-manifold
        edges); with ``False`` only report them.
    area_tol : float, keyword-only
        A face is zero-area when its area is at most ``area_tol`` times the
        squared bounding-box diagonal.

    Returns
    -------
    MeshReport

    Raises
    ------
    WorkbenchError
        With ``strict``, naming each fatal defect's count and first instance.

    Notes
    -----
    Vectorised (sorting and ``np.unique`` on edge keys, one sparse
    connected-components pass): about 0.1 s for 50k vertices.

    Examples
    --------
    >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]], [[0, 1, 2]])
    >>> r = check_mesh(m)
    >>> r.unreferenced_vertices.tolist(), r.n_components, r.n_boundary_edges, r.ok
    ([3], 1, 3, True)
    >>> bad = Mesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]])
    >>> check_mesh(bad, what="target")
    Traceback (most recent call last):
    ...
    workbench.errors.WorkbenchError: target: 1 zero-area faces (the first is face 0 [0, 1, 2])
    """
    if not isinstance(mesh, Mesh):
        raise WorkbenchError(f"{what}: expected a Mesh, got {type(mesh).__name__}")
    V, F = mesh.V, mesh.F
    n = len(V)
    report = MeshReport(
        what=what, n_vertices=n, n_faces=len(F),
        zero_area_faces=_zero_area_faces(V, F, area_tol),
        unreferenced_vertices=np.flatnonzero(np.bincount(F.ravel(), minlength=n) == 0),
        component_sizes=_component_sizes(F, n),
        duplicate_faces=_duplicate_faces(F),
        _faces=F,
        **_edge_findings(F, n),
    )
    if strict:
        report.raise_if_fatal()
    return report


def _zero_area_faces(V: np.ndarray, F: np.ndarray, area_tol: float) -> np.ndarray:
    used = V[np.unique(F)]
    diagonal = float(np.linalg.norm(used.max(axis=0) - used.min(axis=0)))
    area = 0.5 * igl.doublearea(V, F)
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    return np.flatnonzero(repeated | ~(area > area_tol * diagonal ** 2))


def _component_sizes(F: np.ndarray, n: int) -> np.ndarray:
    i = F.ravel()
    j = np.roll(F, -1, axis=1).ravel()
    graph = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    _, labels = connected_components(graph, directed=False)
    used = np.zeros(n, dtype=bool)
    used[i] = True
    sizes = np.bincount(labels[used])
    sizes = sizes[sizes > 0]
    return np.sort(sizes)[::-1].astype(np.int64)


def _duplicate_faces(F: np.ndarray) -> np.ndarray:
    key = np.sort(F, axis=1)
    order = np.lexsort((key[:, 2], key[:, 1], key[:, 0]))      # stable: equal faces keep their order
    k = key[order]
    repeat = np.r_[False, np.all(k[1:] == k[:-1], axis=1)]     # all but the first of each equal run
    return np.sort(order[repeat])                               # (np.unique(axis=0) took 4x as long)


def _edge_findings(F: np.ndarray, n: int) -> dict:
    a = F.ravel()
    b = np.roll(F, -1, axis=1).ravel()
    real = a != b
    a, b = a[real], b[real]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    undirected, counts = np.unique(lo * n + hi, return_counts=True)
    _, directed_counts = np.unique(a * n + b, return_counts=True)
    bad = undirected[counts > 2]
    return dict(
        non_manifold_edges=np.stack([bad // n, bad % n], axis=1).astype(np.int64),
        n_boundary_edges=int(np.count_nonzero(counts == 1)),
        n_inconsistent_edges=int(np.count_nonzero(directed_counts > 1)),
    )


def clean_mesh(mesh: Mesh, *, what: str | None = None) -> tuple[Mesh, np.ndarray]:
    """Drop unreferenced vertices (the one repair done here), logged at INFO level.

    Parameters
    ----------
    mesh : Mesh
    what : str, optional, keyword-only
        Names the mesh in the log (default: its name).

    Returns
    -------
    cleaned : Mesh
        The same faces (renumbered), groups and name; its ``vertex_map`` is the
        input's composed with the map below (the index in the original file).
        The input itself when nothing was dropped.
    vertex_map : (n_kept,) int64
        For each vertex of ``cleaned``, its index in ``mesh``.

    Examples
    --------
    >>> m = Mesh([[9, 9, 9], [0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 2, 3]])
    >>> cleaned, back = clean_mesh(m)
    >>> cleaned.n_vertices, cleaned.F.tolist(), back.tolist()
    (3, [[0, 1, 2]], [1, 2, 3])
    """
    if not isinstance(mesh, Mesh):
        raise WorkbenchError(f"clean_mesh: expected a Mesh, got {type(mesh).__name__}")
    keep = np.flatnonzero(np.bincount(mesh.F.ravel(), minlength=mesh.n_vertices) > 0)
    if len(keep) == mesh.n_vertices:
        return mesh, np.arange(mesh.n_vertices, dtype=np.int64)
    dropped = np.setdiff1d(np.arange(mesh.n_vertices), keep)
    log.info("%s: dropped %d unreferenced vertices (the first is vertex %d)",
             what or mesh.name or "mesh", len(dropped), int(dropped[0]))
    new_index = np.full(mesh.n_vertices, -1, dtype=np.int64)
    new_index[keep] = np.arange(len(keep))
    origin = keep if mesh.vertex_map is None else mesh.vertex_map[keep]
    cleaned = Mesh(mesh.V[keep], new_index[mesh.F], name=mesh.name, groups=mesh.groups, vertex_map=origin)
    return cleaned, keep.astype(np.int64)


def drop_degenerate_faces(mesh: Mesh, *, what: str | None = None,
                          area_tol: float = 1e-12) -> tuple[Mesh, np.ndarray]:
    """Drop zero-area and duplicate faces, logged at WARNING level.

    A zero-area face covers no surface and a duplicate covers its surface twice, so
    the surface stays the same; the correspondence drops both on either mesh
    (``pipeline._checked``), the target's only giving closest points and the
    source's no deformation gradient. Vertices left on no face stay;
    :func:`clean_mesh` drops them.

    Parameters
    ----------
    mesh : Mesh
    what : str, optional, keyword-only
        Names the mesh in the log (default: its name).
    area_tol : float, keyword-only
        As in :func:`check_mesh`.

    Returns
    -------
    repaired : Mesh
        The kept faces in their order, with the same vertices, name and
        ``vertex_map``; groups keep their kept faces (renumbered). The input
        itself when nothing was dropped.
    face_map : (m_kept,) int64
        For each face of ``repaired``, its index in ``mesh``.

    Examples
    --------
    >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], [[0, 1, 2], [0, 1, 3], [2, 1, 0]])
    >>> repaired, kept = drop_degenerate_faces(m)      # face 1 is flat, face 2 repeats face 0
    >>> repaired.F.tolist(), kept.tolist()
    ([[0, 1, 2]], [0])
    """
    if not isinstance(mesh, Mesh):
        raise WorkbenchError(f"drop_degenerate_faces: expected a Mesh, got {type(mesh).__name__}")
    V, F = np.asarray(mesh.V, dtype=np.float64), np.asarray(mesh.F, dtype=np.int64)
    zero = _zero_area_faces(V, F, area_tol)
    duplicate = _duplicate_faces(F)
    drop = np.union1d(zero, duplicate)
    if len(drop) == 0:
        return mesh, np.arange(mesh.n_faces, dtype=np.int64)
    if len(drop) == mesh.n_faces:
        raise WorkbenchError(f"{what or mesh.name or 'mesh'}: every face is zero-area or a duplicate")
    log.warning("%s: dropped %d zero-area and %d duplicate faces (the first is face %d %s)",
                what or mesh.name or "mesh", len(zero), len(np.setdiff1d(duplicate, zero)), int(drop[0]),
                F[drop[0]].tolist())
    keep = np.setdiff1d(np.arange(mesh.n_faces), drop)
    new_index = np.full(mesh.n_faces, -1, dtype=np.int64)
    new_index[keep] = np.arange(len(keep))
    groups = {}
    for name, faces in mesh.groups.items():
        g = new_index[faces]
        groups[name] = g[g >= 0]
    repaired = Mesh(mesh.V, F[keep], name=mesh.name, groups=groups, vertex_map=mesh.vertex_map)
    return repaired, keep.astype(np.int64)
