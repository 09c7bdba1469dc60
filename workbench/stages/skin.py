"""Skin transfer (thesis ch. 5): the source's skinning weights carried onto the target mesh.

The correspondence stages end with the *new source*: the source's topology
(``n`` vertices, the source's weights ``W``) with the target's shape, lying on
the target's surface. The target itself has ``m`` vertices and any topology.
Three ways to give it weights are offered (``SkinTransferParams.method``):

``"closest"``
    The baseline, what Blender's *Nearest Face Interpolated* data transfer
    does: each target vertex takes the barycentric blend of the weights of the
    corners of the new-source face its closest point lies on
    (:func:`closest_point_weights`).
``"thesis"`` (the default)
    The thesis' transfer: the same blend (eq. 5.1), then *filtering*
    (Algorithm 5.1): a target vertex whose Voronoi area ``A_t`` exceeds the
    area the blend stands for gathers new-source vertices ring by ring until
    the areas match, and takes the area-weighted mean of their weights
    (:func:`thesis_weights`, :func:`transfer_matrix`). A coarse target then
    keeps the thin influences its vertices would otherwise step over.
``"inpainting"``
    Abdrashitov, Raichstat, Monsen and Hill, *Robust Skin Weights Transfer
    via Weight Inpainting*, SIGGRAPH Asia 2023 Technical Communications: the
    blend is trusted only where the closest point is near and its normal
    agrees; the other vertices' weights are inpainted by minimising
    ``tr(W^T Q W)``, ``Q = -L + L M^-1 L`` (:func:`inpainting_weights`,
    :func:`inpaint_weights`).

Every method ends alike: clamp to ``[0, 1]``, normalise the rows to sum 1,
keep at most ``max_influences`` joints per vertex (:func:`limit_influences`).
Everything is sparse-matrix algebra; the transfer from MakeHuman's 13380
vertices to a 5353-vertex target with 212 joints takes about 0.1 s.

Shapes: ``n`` new-source vertices, ``m`` target vertices, ``J`` joints.

Examples
--------
>>> import numpy as np, scipy.sparse as sp
>>> from workbench.model import Mesh
>>> square = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]])
>>> W = sp.csr_matrix(np.array([[1.0, 0.0], [0.5, 0.5], [0.5, 0.5], [0.0, 1.0]]))
>>> middle = Mesh([[0.5, 0.5, 0.0], [0, 0, 0], [1, 0, 0]], [[0, 1, 2]])
>>> r = SkinTransfer(method="closest", cache=False).run(square, W, middle)
>>> r.weights.toarray().round(3).tolist()
[[0.5, 0.5], [1.0, 0.0], [0.5, 0.5]]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..errors import WorkbenchError
from ..geometry.closest import ClosestPointQuery, ClosestPoints, canonical_faces
from ..geometry.operators import PRESETS, bilaplacian, laplacian, vertex_areas
from ..model import TIE_DIGITS, Mesh
from ..solvers import factorize
from .base import Stage

__all__ = [
    "METHODS", "SkinTransferParams", "SkinTransferResult", "SkinTransfer",
    "check_weights", "limit_influences", "barycentric_matrix", "closest_point_weights",
    "transfer_matrix", "thesis_weights", "vertex_normals", "match_vertices",
    "inpainting_operator", "inpaint_weights", "inpainting_weights",
]

METHODS = ("thesis", "inpainting", "closest")
_SUM_TOL = 1e-6


# ------------------------------------------------------------------ validation
def check_weights(W, n: int | None = None, *, what: str = "weights") -> sp.csr_matrix:
    """Validate skinning weights and return them as a clean csr matrix.

    Parameters
    ----------
    W : (n, J) scipy.sparse matrix or array_like of float
        Non-negative, finite, every row summing to 1 (to 1e-6).
    n : int, optional
        The number of rows expected.
    what : str, keyword-only
        Names the weights in error messages.

    Returns
    -------
    (n, J) scipy.sparse.csr_matrix of float64
        A copy, explicit zeros removed, indices sorted.

    Raises
    ------
    WorkbenchError
        Wrong shape, a non-finite or negative value, or a row not summing to 1,
        naming the first bad row.

    Examples
    --------
    >>> check_weights([[0.5, 0.5], [1.0, 0.0]], 2).nnz
    3
    >>> check_weights([[0.5, 0.4]])
    Traceback (most recent call last):
    ...
    workbench.errors.WorkbenchError: weights: row 0 sums to 0.9, expected 1
    """
    if sp.issparse(W):
        W = sp.csr_matrix(W, dtype=np.float64, copy=True)
    else:
        try:
            A = np.asarray(W, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise WorkbenchError(f"{what}: expected a sparse matrix or an array of numbers, "
                                 f"got {type(W).__name__}") from exc
        if A.ndim != 2:
            raise WorkbenchError(f"{what}: expected shape (n, J), got {A.shape}")
        W = sp.csr_matrix(A)
    if W.ndim != 2 or W.shape[1] == 0:
        raise WorkbenchError(f"{what}: expected shape (n, J) with J >= 1, got {W.shape}")
    if n is not None and W.shape[0] != n:
        raise WorkbenchError(f"{what}: expected {n} rows (one per vertex), got shape {W.shape}")
    W.sum_duplicates()
    bad = ~np.isfinite(W.data) | (W.data < 0)
    if np.any(bad):
        k = int(np.argmax(bad))
        row = int(np.searchsorted(W.indptr, k, side="right") - 1)
        kind = "a non-finite" if not np.isfinite(W.data[k]) else "a negative"
        raise WorkbenchError(f"{what}: row {row} has {kind} weight {W.data[k]!r} "
                             f"(joint {int(W.indices[k])})")
    W.eliminate_zeros()
    W.sort_indices()
    sums = np.asarray(W.sum(axis=1)).ravel()
    off = np.flatnonzero(np.abs(sums - 1.0) > _SUM_TOL)
    if len(off):
        r = int(off[0])
        raise WorkbenchError(f"{what}: row {r} sums to {sums[r]:.6g}, expected 1"
                             + (f" ({len(off)} rows are off)" if len(off) > 1 else ""))
    return W


def _check_mesh(mesh, what: str) -> Mesh:
    if not isinstance(mesh, Mesh):
        raise WorkbenchError(f"{what}: expected a Mesh, got {type(mesh).__name__}")
    return mesh


def _check_k(k, what: str = "max_influences") -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise WorkbenchError(f"{what}: expected an integer >= 1, got {k!r}")
    return int(k)


# ------------------------------------------------------------------ influences
def limit_influences(W, k: int) -> sp.csr_matrix:
    """Keep each row's `k` largest weights and renormalise the row to sum 1.

    Vectorised: the non-zeros are sorted by (row, -value, column) with
    ``np.lexsort`` and ranked within their row; ties keep the lower joint index
    (as :meth:`workbench.model.Skin.limited` does). Values are compared to 1e-12 of
    their row's largest (:data:`workbench.model.TIE_DIGITS`): artists' weights often tie exactly
    (two bones at 0.1 each), and a blend that carries a vertex's weights with a
    rounding-sized share of its neighbours' (``1 - 1e-15``, ``1e-15``) must not
    break such a tie another way than the weights themselves do.

    Parameters
    ----------
    W : (m, J) scipy.sparse matrix of float64
        Non-negative weights (rows need not sum to 1).
    k : int
        The most joints a row keeps (>= 1).

    Returns
    -------
    (m, J) scipy.sparse.csr_matrix of float64
        At most `k` non-zeros per row, rows summing to 1.

    Raises
    ------
    WorkbenchError
        A row that is all zero (naming it), a negative or non-finite weight,
        or ``k < 1``.

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> W = sp.csr_matrix([[0.1, 0.2, 0.3, 0.4], [0.0, 0.5, 0.0, 0.5]])
    >>> limit_influences(W, 2).toarray().round(4).tolist()
    [[0.0, 0.0, 0.4286, 0.5714], [0.0, 0.5, 0.0, 0.5]]
    """
    k = _check_k(k, "limit_influences: k")
    W = sp.csr_matrix(W, dtype=np.float64, copy=True)
    W.sum_duplicates()
    if W.nnz and (not np.all(np.isfinite(W.data)) or W.data.min() < 0):
        i = int(np.argmax(~np.isfinite(W.data) | (W.data < 0)))
        row = int(np.searchsorted(W.indptr, i, side="right") - 1)
        raise WorkbenchError(f"limit_influences: row {row} has weight {W.data[i]!r}, expected finite and >= 0")
    W.eliminate_zeros()
    m = W.shape[0]
    counts = np.diff(W.indptr)
    empty = np.flatnonzero(counts == 0)
    if len(empty):
        raise WorkbenchError(f"limit_influences: row {int(empty[0])} has no weight (all zero)"
                             + (f"; {len(empty)} rows are empty" if len(empty) > 1 else ""))
    rows = np.repeat(np.arange(m), counts)
    top = np.maximum.reduceat(W.data, W.indptr[:-1])        # every row has a weight (checked above)
    order = np.lexsort((W.indices, -np.round(W.data / top[rows], TIE_DIGITS), rows))   # rows stay grouped
    rank = np.arange(W.nnz) - W.indptr[rows]                # rows[order] == rows
    keep = order[rank < k]
    r, c, v = rows[keep], W.indices[keep], W.data[keep]
    sums = np.bincount(r, weights=v, minlength=m)
    out = sp.csr_matrix((v / sums[r], (r, c)), shape=W.shape)
    out.sort_indices()
    return out


# ------------------------------------------------------------------ the blend (eq. 5.1)
def barycentric_matrix(faces, barycentric, F, n: int) -> sp.csr_matrix:
    """The sparse matrix of barycentric interpolation: ``(B @ X)[i] = sum_c bary[i, c] X[F[faces[i], c]]``.

    Parameters
    ----------
    faces : (m,) int64
        A face of ``F`` per point.
    barycentric : (m, 3) float64
        The point's coordinates on that face.
    F : (f, 3) int64
        The faces of the mesh interpolated (``n`` vertices).
    n : int
        Its number of vertices.

    Returns
    -------
    (m, n) scipy.sparse.csr_matrix of float64
        Up to three non-zeros per row (a corner repeated in a degenerate face is summed).

    Examples
    --------
    >>> B = barycentric_matrix([0], [[0.5, 0.25, 0.25]], [[0, 1, 2]], 3)
    >>> B.toarray().tolist()
    [[0.5, 0.25, 0.25]]
    """
    faces = np.asarray(faces, dtype=np.int64)
    bary = np.asarray(barycentric, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    m = len(faces)
    B = sp.csr_matrix((bary.ravel(), (np.repeat(np.arange(m), 3), F[faces].ravel())), shape=(m, n))
    B.sum_duplicates()
    B.eliminate_zeros()
    return B


def _closest(source_mesh: Mesh, target: Mesh) -> ClosestPoints:
    """The target vertices' closest points, on edges and vertices named by the mesh's lowest face
    (:func:`~workbench.geometry.closest.canonical_faces`): the filtering's rings grow from the
    face's corners, and the tree's choice among equally close faces is rounding."""
    cp = ClosestPointQuery(source_mesh.V, source_mesh.F).query(target.V)
    faces, bary = canonical_faces(source_mesh.F, cp.faces, cp.barycentric)
    return ClosestPoints(cp.sqr_distance, faces, cp.points, bary)


def closest_point_weights(source_mesh: Mesh, source_weights, target: Mesh, *,
                          max_influences: int = 4) -> sp.csr_matrix:
    """The baseline: each target vertex takes the blended weights at its closest point on `source_mesh`.

    What Blender's *Nearest Face Interpolated* vertex-group transfer does,
    and the thesis' eq. 5.1 without filtering: ``limit(B @ W)`` with ``B``
    the :func:`barycentric_matrix` of the closest points.

    Parameters
    ----------
    source_mesh : Mesh
        ``n`` vertices (the new source: it lies on the target's surface).
    source_weights : (n, J) scipy.sparse.csr_matrix of float64
        Rows summing to 1.
    target : Mesh
        ``m`` vertices.
    max_influences : int, keyword-only

    Returns
    -------
    (m, J) scipy.sparse.csr_matrix of float64
        Rows summing to 1, at most `max_influences` non-zeros each.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> from workbench.model import Mesh
    >>> tri = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> W = sp.csr_matrix(np.eye(3))
    >>> probe = Mesh([[0.5, 0.5, 1.0], [0, 0, 0], [1, 0, 0]], [[0, 1, 2]])
    >>> closest_point_weights(tri, W, probe).toarray().round(3)[0].tolist()
    [0.0, 0.5, 0.5]
    """
    _check_mesh(source_mesh, "closest_point_weights: source_mesh")
    _check_mesh(target, "closest_point_weights: target")
    W = check_weights(source_weights, source_mesh.n_vertices, what="closest_point_weights: source_weights")
    cp = _closest(source_mesh, target)
    B = barycentric_matrix(cp.faces, cp.barycentric, source_mesh.F, source_mesh.n_vertices)
    return limit_influences(B @ W, _check_k(max_influences))


# ------------------------------------------------------------------ filtering (Algorithm 5.1)
def _adjacency(F: np.ndarray, n: int) -> sp.csr_matrix:
    """``(n, n)`` csr float64: 1 per mesh edge (both directions) and on the diagonal."""
    i = F[:, [0, 1, 2]].ravel()
    j = F[:, [1, 2, 0]].ravel()
    d = np.arange(n)
    A = sp.csr_matrix((np.ones(2 * len(i) + n), (np.r_[i, j, d], np.r_[j, i, d])), shape=(n, n))
    A.data[:] = 1.0
    return A


def _rings(adjacency: sp.csr_matrix, areas: np.ndarray, corners: np.ndarray,
           need: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Grow rings from each row's face corners until the missing area `need` is collected.

    Returns the contributions ``C (p, n)``: area ``a_v`` for every vertex of a
    complete ring, ``a_v * fraction`` for the last one, and the number of
    rings each row used. All rows advance together, one sparse product per ring.
    """
    p, n = len(corners), adjacency.shape[0]
    reach = sp.csr_matrix((np.ones(3 * p), (np.repeat(np.arange(p), 3), corners.ravel())), shape=(p, n))
    reach.data[:] = 1.0
    active = np.arange(p)
    need = need.astype(np.float64).copy()
    tol = 1e-9 * np.maximum(need, np.finfo(float).tiny)
    rings_used = np.zeros(p, dtype=np.int64)
    out_r, out_c, out_v = [], [], []
    while len(active):
        grown = reach @ adjacency
        grown.data[:] = 1.0
        ring = (grown - reach).tocsr()
        ring.eliminate_zeros()
        ring_area = ring @ areas
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(ring_area > 0, np.minimum(1.0, need[active] / ring_area), 0.0)
        rr = np.repeat(np.arange(len(active)), np.diff(ring.indptr))
        out_r.append(active[rr])
        out_c.append(ring.indices)
        out_v.append(areas[ring.indices] * frac[rr])
        rings_used[active] += ring.getnnz(axis=1) > 0
        need[active] -= frac * ring_area
        go_on = (need[active] > tol[active]) & (ring.getnnz(axis=1) > 0)   # an empty ring: all collected
        active = active[go_on]
        reach = grown[go_on]
    C = sp.csr_matrix((np.concatenate(out_v), (np.concatenate(out_r), np.concatenate(out_c))), shape=(p, n))
    C.sum_duplicates()
    C.eliminate_zeros()
    return C, rings_used


def transfer_matrix(new_source: Mesh, target: Mesh, *, filtering: bool = True, preset: str = "elastiface",
                    closest: ClosestPoints | None = None) -> tuple[sp.csr_matrix, np.ndarray]:
    """The thesis' weight transfer as one sparse matrix: ``W_target = T @ W_source`` (before limiting).

    Blend (eq. 5.1): row ``i`` of ``T`` holds the barycentric coordinates
    ``b`` of target vertex ``i``'s closest point on face ``f`` of the new
    source. That blend stands for the *blended area*
    ``A_b = sum_c b_c a_{F[f, c]}`` (``a`` the new source's vertex areas).

    Filtering (Algorithm 5.1): where the target vertex's own Voronoi area
    ``A_t`` exceeds ``A_b``, rings of new-source vertices are added around
    the face (ring 1: the corners' neighbours, ring 2: theirs, ...), each
    vertex counting with its area ``a_v``, until the collected area reaches
    ``A_t``; the last ring counts with the fraction of its area still
    missing. The row becomes the area-weighted mean
    ``(A_b * blend + sum_v c_v e_v) / (A_b + sum_v c_v)``: the first set (the
    face's corners) enters with its barycentric weighting and the blended
    area, so the row tends continuously to the blend as ``A_t -> A_b``.

    Parameters
    ----------
    new_source : Mesh
        ``n`` vertices on the target's surface.
    target : Mesh
        ``m`` vertices.
    filtering : bool, keyword-only
        Apply Algorithm 5.1 (else ``T`` is the blend of eq. 5.1 alone).
    preset : {"elastiface", "thesis"}, keyword-only
        The vertex areas (:func:`workbench.geometry.operators.vertex_areas`):
        mixed Voronoi, or a third of the incident triangles.
    closest : ClosestPoints, optional, keyword-only
        The target vertices' closest points on the new source, if already known.

    Returns
    -------
    T : (m, n) scipy.sparse.csr_matrix of float64
        Non-negative, rows summing to 1.
    filtered : (m,) bool
        The rows Algorithm 5.1 extended (``A_t > A_b``).

    Examples
    --------
    A target vertex standing for four times the area of a source vertex
    gathers the neighbours of its corner:

    >>> import numpy as np
    >>> from workbench.model import Mesh
    >>> g = np.stack(np.meshgrid(np.arange(5.0), np.arange(5.0)), -1).reshape(-1, 2)
    >>> q = [[i, i + 1, i + 6, i + 5] for i in range(20) if i % 5 < 4]
    >>> F = [[a, b, c] for a, b, c, d in q] + [[a, c, d] for a, b, c, d in q]
    >>> fine = Mesh(np.c_[g, np.zeros(25)], F)
    >>> coarse = Mesh([[2, 2, 0], [0, 0, 0], [4, 0, 0], [4, 4, 0], [0, 4, 0]],
    ...               [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    >>> T, filtered = transfer_matrix(fine, coarse)
    >>> bool(filtered[0]), T[0].nnz > 1, round(float(T.sum(axis=1).max()), 12)
    (True, True, 1.0)
    """
    _check_mesh(new_source, "transfer_matrix: new_source")
    _check_mesh(target, "transfer_matrix: target")
    if preset not in PRESETS:
        raise WorkbenchError(f"transfer_matrix: unknown preset {preset!r}, expected one of {PRESETS}")
    n, m = new_source.n_vertices, target.n_vertices
    cp = _closest(new_source, target) if closest is None else closest
    B = barycentric_matrix(cp.faces, cp.barycentric, new_source.F, n)
    filtered = np.zeros(m, dtype=bool)
    if not filtering:
        return B, filtered
    a_s = vertex_areas(new_source.V, new_source.F, preset=preset)
    a_t = vertex_areas(target.V, target.F, preset=preset)
    a_b = B @ a_s
    need = a_t - a_b
    filtered = need > 1e-9 * np.maximum(a_t, 0.0)
    rows = np.flatnonzero(filtered)
    if len(rows) == 0:
        return B, filtered
    C, _ = _rings(_adjacency(new_source.F, n), a_s, new_source.F[cp.faces[rows]], need[rows])
    total = a_b[rows] + np.asarray(C.sum(axis=1)).ravel()
    scale = np.ones(m)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale[rows] = np.where(total > 0, a_b[rows] / total, 1.0)
        inv = np.where(total > 0, 1.0 / total, 0.0)
    place = sp.csr_matrix((inv, (rows, np.arange(len(rows)))), shape=(m, len(rows)))
    E = place @ C                                             # row rows[r] of E = C[r] / total[r]
    T = (sp.diags_array(scale) @ B + E).tocsr()
    T.sum_duplicates()
    return T, filtered


def thesis_weights(new_source: Mesh, source_weights, target: Mesh, *, filtering: bool = True,
                   max_influences: int = 4, preset: str = "elastiface",
                   closest: ClosestPoints | None = None) -> tuple[sp.csr_matrix, np.ndarray]:
    """The thesis' skin transfer: blend (eq. 5.1), filter (Algorithm 5.1), normalise, limit.

    Parameters
    ----------
    new_source : Mesh
        ``n`` vertices on the target's surface.
    source_weights : (n, J) scipy.sparse.csr_matrix of float64
        Rows summing to 1.
    target : Mesh
        ``m`` vertices.
    filtering, preset, closest
        As in :func:`transfer_matrix`.
    max_influences : int, keyword-only

    Returns
    -------
    W : (m, J) scipy.sparse.csr_matrix of float64
        Rows summing to 1, at most `max_influences` non-zeros.
    filtered : (m,) bool
        The vertices Algorithm 5.1 extended.
    """
    W = check_weights(source_weights, new_source.n_vertices, what="thesis_weights: source_weights")
    k = _check_k(max_influences)
    T, filtered = transfer_matrix(new_source, target, filtering=filtering, preset=preset, closest=closest)
    return limit_influences(T @ W, k), filtered


# ------------------------------------------------------------------ inpainting (Abdrashitov et al. 2023)
def vertex_normals(mesh: Mesh) -> np.ndarray:
    """Area-weighted vertex normals.

    Returns
    -------
    (n, 3) float64
        Unit length; zero for a vertex on no (non-degenerate) face.

    Examples
    --------
    >>> from workbench.model import Mesh
    >>> vertex_normals(Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])).tolist()[0]
    [0.0, 0.0, 1.0]
    """
    V, F = mesh.V, mesh.F
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])     # twice the area, outward
    N = np.stack([np.bincount(F.ravel(), weights=np.repeat(fn[:, d], 3), minlength=len(V))
                  for d in range(3)], axis=1)
    norm = np.linalg.norm(N, axis=1, keepdims=True)
    return np.divide(N, norm, out=np.zeros_like(N), where=norm > 0)


def match_vertices(new_source: Mesh, target: Mesh, *, distance_threshold: float = 0.05,
                   angle_threshold: float = 30.0, allow_flipped: bool = False,
                   closest: ClosestPoints | None = None) -> np.ndarray:
    """Which target vertices trust their closest point on the new source (the paper's matching).

    A target vertex is matched when its closest point is within
    ``distance_threshold * diag`` (``diag`` = the target's bounding-box
    diagonal) and the angle between its vertex normal and the new source's
    barycentrically interpolated normal there is at most `angle_threshold`.

    Parameters
    ----------
    new_source, target : Mesh
        ``n`` and ``m`` vertices.
    distance_threshold : float, keyword-only
        A fraction of the target's bounding-box diagonal (paper: 0.05).
    angle_threshold : float, keyword-only
        Degrees (paper: 30).
    allow_flipped : bool, keyword-only
        Also accept normals pointing the opposite way (angle ``180 - a``). The
        authors' reference code does not; some re-implementations (the
        Blender add-on *Robust Weight Transfer*) do, for solid clothing whose
        inner side faces the body. Off by default: our meshes are consistently
        oriented, and a flipped match usually means the closest point is on the
        wrong side of a thin part.
    closest : ClosestPoints, optional, keyword-only

    Returns
    -------
    (m,) bool
    """
    cp = _closest(new_source, target) if closest is None else closest
    lo, hi = target.bounds()
    diag = float(np.linalg.norm(hi - lo))
    Ns = vertex_normals(new_source)
    n_interp = np.einsum("kc,kcd->kd", cp.barycentric, Ns[new_source.F[cp.faces]])
    n_t = vertex_normals(target)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = np.einsum("kd,kd->k", n_interp, n_t) / (np.linalg.norm(n_interp, axis=1) * np.linalg.norm(n_t, axis=1))
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    if allow_flipped:
        angle = np.minimum(angle, 180.0 - angle)
    near = cp.sqr_distance <= (distance_threshold * diag) ** 2
    return near & (angle <= angle_threshold)                  # NaN angles (zero normals): unmatched


def inpainting_operator(target: Mesh, *, preset: str = "elastiface") -> sp.csr_matrix:
    """The paper's energy matrix ``Q = -L + L M^-1 L`` of the target.

    ``L = 2 * igl.cotmatrix`` (entries ``cot a_ij + cot b_ij``, the factor 2 as
    in the authors' reference code), in libigl's sign convention: symmetric
    *negative* semi-definite, so ``-L`` (Dirichlet energy) and ``L M^-1 L``
    (Laplacian energy, ``M`` the Voronoi mass matrix) are both positive
    semi-definite and so is ``Q``; constants are in its null space. The mesh is
    used in its own units, as in the paper, so the balance of the two terms
    depends on them (they weigh equally at wavelengths of about one unit).

    Parameters
    ----------
    target : Mesh
        ``m`` vertices, every one on a face of positive area.
    preset : {"elastiface", "thesis"}, keyword-only
        ``"elastiface"``: cotangent ``L``, Voronoi ``M`` (the paper);
        ``"thesis"``: graph Laplacian and barycentric areas.

    Returns
    -------
    (m, m) scipy.sparse.csr_matrix of float64
        Symmetric positive semi-definite.
    """
    V, F = target.V, target.F
    L = laplacian(V, F, preset=preset)
    Q = (-2.0 * L + 4.0 * bilaplacian(V, F, preset=preset)).tocsr()
    Q = ((Q + Q.T) * 0.5).tocsr()
    Q.sort_indices()
    return Q


def inpaint_weights(target: Mesh, W, known, *, preset: str = "elastiface") -> sp.csr_matrix:
    """Solve for the unknown rows of `W` by minimising ``tr(W^T Q W)`` with the known rows fixed.

    ``Q_uu W_u = -Q_uk W_k`` (Q from :func:`inpainting_operator`), one sparse
    factorisation (:func:`workbench.solvers.factorize`) for all columns that
    are non-zero in some known row (the others stay zero). Nothing is clamped:
    the solution may leave ``[0, 1]`` slightly; its rows still sum to 1
    (``Q 1 = 0``).

    Parameters
    ----------
    target : Mesh
        ``m`` vertices.
    W : (m, J) scipy.sparse matrix of float64
        Only the `known` rows are read.
    known : (m,) bool
        At least one; every connected component of the target needs one.
    preset : {"elastiface", "thesis"}, keyword-only

    Returns
    -------
    (m, J) scipy.sparse.csr_matrix of float64
        The known rows of `W` and the solved rows.

    Raises
    ------
    WorkbenchError
        No known row, or a connected component without one (naming a vertex of it).
    """
    m = target.n_vertices
    known = np.asarray(known, dtype=bool)
    if known.shape != (m,):
        raise WorkbenchError(f"inpaint_weights: known: expected shape ({m},), got {known.shape}")
    W = sp.csr_matrix(W, dtype=np.float64)
    if W.shape[0] != m:
        raise WorkbenchError(f"inpaint_weights: W: expected {m} rows, got shape {W.shape}")
    if not known.any():
        raise WorkbenchError("inpaint_weights: no known vertex to inpaint from")
    if known.all():
        return W.copy()
    _, labels = connected_components(_adjacency(target.F, m), directed=False)
    orphans = np.flatnonzero(np.bincount(labels, weights=known, minlength=labels.max() + 1)[labels] == 0)
    if len(orphans):
        raise WorkbenchError(f"inpaint_weights: vertex {int(orphans[0])} is in a part of the target with "
                             f"no known vertex ({len(orphans)} such vertices)")
    u, k = np.flatnonzero(~known), np.flatnonzero(known)
    Wk = W[k]
    cols = np.flatnonzero(Wk.getnnz(axis=0) > 0)
    Q = inpainting_operator(target, preset=preset)
    Qu = Q[u]
    Quu, Quk = Qu[:, u], Qu[:, k]
    rhs = -(Quk @ Wk[:, cols]).toarray()
    try:
        Wu = factorize(Quu).solve(rhs)
    except WorkbenchError as exc:
        raise WorkbenchError(f"inpaint_weights: {exc.message}") from None
    solved = sp.csr_matrix((Wu.ravel(), (np.repeat(u, len(cols)), np.tile(cols, len(u)))), shape=W.shape)
    keep = sp.diags_array(known.astype(np.float64)) @ W
    out = (keep + solved).tocsr()
    out.sort_indices()
    return out


def _clamp_normalize(W: sp.csr_matrix) -> sp.csr_matrix:
    W = sp.csr_matrix(W, copy=True)
    W.data = np.clip(W.data, 0.0, 1.0)
    W.eliminate_zeros()
    sums = np.asarray(W.sum(axis=1)).ravel()
    empty = np.flatnonzero(sums <= 0)
    if len(empty):
        raise WorkbenchError(f"skin transfer: vertex {int(empty[0])} has no positive weight left after clamping")
    return sp.csr_matrix(sp.diags_array(1.0 / sums) @ W)


def inpainting_weights(new_source: Mesh, source_weights, target: Mesh, *, distance_threshold: float = 0.05,
                       angle_threshold: float = 30.0, max_influences: int = 4, filtering: bool = False,
                       preset: str = "elastiface", allow_flipped: bool = False,
                       closest: ClosestPoints | None = None) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
    """Abdrashitov et al. 2023: keep the blend where the match is good, inpaint the rest.

    1. Blend: the closest-point weights (eq. 5.1; with ``filtering=True``
       the thesis' Algorithm 5.1 too, see :func:`transfer_matrix`).
    2. Match (:func:`match_vertices`): near enough and normals agreeing.
    3. Inpaint (:func:`inpaint_weights`) the unmatched rows. A connected part
       of the target with no matched vertex keeps its blended weights (the
       system would be singular there).
    4. Clamp to ``[0, 1]``, normalise, limit to `max_influences`. The paper's
       optional post-smoothing of the inpainted region is not done.

    Parameters
    ----------
    new_source : Mesh
        ``n`` vertices.
    source_weights : (n, J) scipy.sparse.csr_matrix of float64
    target : Mesh
        ``m`` vertices.
    distance_threshold, angle_threshold, allow_flipped
        As in :func:`match_vertices`.
    max_influences : int, keyword-only
    filtering : bool, keyword-only
        Filter the blend (default False, as in the paper).
    preset : {"elastiface", "thesis"}, keyword-only
        Operators of the inpainting (and areas of the filtering).
    closest : ClosestPoints, optional, keyword-only

    Returns
    -------
    W : (m, J) scipy.sparse.csr_matrix of float64
    matched : (m,) bool
    filtered : (m,) bool

    Raises
    ------
    WorkbenchError
        No target vertex is matched.
    """
    W = check_weights(source_weights, new_source.n_vertices, what="inpainting_weights: source_weights")
    k = _check_k(max_influences)
    cp = _closest(new_source, target) if closest is None else closest
    T, filtered = transfer_matrix(new_source, target, filtering=filtering, preset=preset, closest=cp)
    blend = T @ W
    matched = match_vertices(new_source, target, distance_threshold=distance_threshold,
                             angle_threshold=angle_threshold, allow_flipped=allow_flipped, closest=cp)
    if not matched.any():
        raise WorkbenchError(f"inpainting: no target vertex has a match within {distance_threshold:g} of the "
                             f"bounding-box diagonal and {angle_threshold:g} degrees")
    known = matched.copy()
    if not known.all():
        _, labels = connected_components(_adjacency(target.F, target.n_vertices), directed=False)
        orphan = np.bincount(labels, weights=known, minlength=labels.max() + 1)[labels] == 0
        known |= orphan
        out = inpaint_weights(target, blend, known, preset=preset)
    else:
        out = blend
    return limit_influences(_clamp_normalize(out), k), matched, filtered


# ------------------------------------------------------------------ the stage
@dataclass(frozen=True)
class SkinTransferParams:
    """Options of :class:`SkinTransfer`.

    Attributes
    ----------
    method : {"thesis", "inpainting", "closest"}
        See the module docstring.
    filtering : bool
        Algorithm 5.1 on the blend (``"thesis"`` and ``"inpainting"``;
        ``"closest"`` is the unfiltered baseline whatever this says). On by default for both;
        ``method="inpainting", filtering=False`` is the inpainting paper's own form.
    max_influences : int
        Joints per vertex kept (>= 1).
    preset : {"elastiface", "thesis"}
        Vertex areas (filtering) and operators (inpainting).
    distance_threshold : float
        Inpainting: fraction of the target's bounding-box diagonal (> 0).
    angle_threshold : float
        Inpainting: degrees, in (0, 180].
    """

    method: str = "thesis"
    filtering: bool = True
    max_influences: int = 4
    preset: str = "elastiface"
    distance_threshold: float = 0.05
    angle_threshold: float = 30.0

    def __post_init__(self):
        if self.method not in METHODS:
            raise WorkbenchError(f"SkinTransferParams.method: expected one of {METHODS}, got {self.method!r}")
        if not isinstance(self.filtering, (bool, np.bool_)):
            raise WorkbenchError(f"SkinTransferParams.filtering: expected True or False, got {self.filtering!r}")
        _check_k(self.max_influences, "SkinTransferParams.max_influences")
        if self.preset not in PRESETS:
            raise WorkbenchError(f"SkinTransferParams.preset: expected one of {PRESETS}, got {self.preset!r}")
        for name, lo, hi, expected in (("distance_threshold", 0.0, np.inf, "a finite number > 0"),
                                       ("angle_threshold", 0.0, 180.0, "a value in (0, 180]")):
            value = getattr(self, name)
            try:
                x = float(value)
            except (TypeError, ValueError):
                raise WorkbenchError(f"SkinTransferParams.{name}: expected a number, got {value!r}") from None
            if not (np.isfinite(x) and lo < x <= hi):
                raise WorkbenchError(f"SkinTransferParams.{name}: expected {expected}, got {value!r}")
            object.__setattr__(self, name, x)
        object.__setattr__(self, "filtering", bool(self.filtering))
        object.__setattr__(self, "max_influences", int(self.max_influences))


@dataclass(frozen=True, eq=False)
class SkinTransferResult:
    """The target's weights.

    Attributes
    ----------
    weights : (m, J) scipy.sparse.csr_matrix of float64
        Non-negative, rows summing to 1, at most ``max_influences`` non-zeros.
    matched : (m,) bool or None
        Inpainting: the vertices whose blended weights were kept.
    filtered : (m,) bool
        The vertices Algorithm 5.1 extended.
    seconds : float
    """

    weights: sp.csr_matrix
    matched: np.ndarray | None
    filtered: np.ndarray
    seconds: float = 0.0


class SkinTransfer(Stage):
    """``SkinTransfer().run(new_source, source_weights, target)`` -> :class:`SkinTransferResult`."""

    name = "skin_transfer"
    version = 1
    Params = SkinTransferParams

    @staticmethod
    def compute(p: SkinTransferParams, new_source: Mesh, source_weights, target: Mesh) -> SkinTransferResult:
        _check_mesh(new_source, "skin transfer: new_source")
        _check_mesh(target, "skin transfer: target")
        W = check_weights(source_weights, new_source.n_vertices, what="skin transfer: source_weights")
        cp = _closest(new_source, target)
        matched = None
        if p.method == "closest":
            Wt, filtered = thesis_weights(new_source, W, target, filtering=False, max_influences=p.max_influences,
                                          preset=p.preset, closest=cp)
        elif p.method == "thesis":
            Wt, filtered = thesis_weights(new_source, W, target, filtering=p.filtering,
                                          max_influences=p.max_influences, preset=p.preset, closest=cp)
        else:
            Wt, matched, filtered = inpainting_weights(
                new_source, W, target, distance_threshold=p.distance_threshold, angle_threshold=p.angle_threshold,
                max_influences=p.max_influences, filtering=p.filtering, preset=p.preset, closest=cp)
        if not np.all(np.isfinite(Wt.data)):
            row = int(np.searchsorted(Wt.indptr, int(np.argmax(~np.isfinite(Wt.data))), side="right") - 1)
            raise WorkbenchError(f"skin transfer: non-finite weight at target vertex {row}")
        for a in (Wt.data, Wt.indices, Wt.indptr):
            a.setflags(write=False)
        return SkinTransferResult(weights=Wt, matched=matched, filtered=filtered)
