"""Discrete differential operators of a triangle mesh: Laplacian, vertex areas, bi-Laplacian.

Two presets (``PRESETS``) choose how the operators are discretised:

``"elastiface"`` (the default)
    The cotangent Laplacian and mixed Voronoi vertex areas (Meyer et al. 2003),
    both from libigl (``igl.cotmatrix``, ``igl.massmatrix`` with
    ``MASSMATRIX_TYPE_VORONOI``), as in ElastiFace (Zell & Botsch 2013).
``"thesis"``
    The 2017 thesis' choice: the graph (uniform) Laplacian, ``-degree`` on the
    diagonal and ``1`` per edge, and the constant Voronoi weight ``1/3``: each
    vertex gets a third of the area of its incident triangles.

Conventions: ``L`` is the symmetric, negative semi-definite *stiffness* matrix
and ``M = diag(A)`` the lumped mass (area) matrix, so the discrete
Laplace-Beltrami operator is ``Lap = M^-1 L`` and the fairing energy of
DESIGN.md,

    E_fair (first term) = sum_i A_i ||Lap x_i||^2 = tr(X^T L M^-1 L X),

is the quadratic form of :func:`bilaplacian`. The fitting term of E_fit,
``sum_i A_i ||Lap x_i - Lap xbar_i||^2``, is the same form applied to
``X - Xbar``.

Scale: ``A_i`` grows like length^2 and ``Lap x_i`` like 1/length, so
``sum A_i ||Lap x_i||^2`` is unchanged by scaling, while landmark and
closest-point terms (``||x - y||^2``) grow like length^2. The relative weights
(lambda, mu) of the energies therefore mean different things on a mesh in
millimetres and in metres. :func:`normalization` maps a mesh to unit total
area (or unit bounding-box diagonal) so that the default weights mean the same
on every input; undo it on output.
"""

from __future__ import annotations

from typing import NamedTuple

import igl
import numpy as np
import scipy.sparse as sp

from ..errors import WorkbenchError
from ..model import _float_array, _index_array

__all__ = [
    "PRESETS", "NORMALIZATION_MODES", "mesh_arrays", "face_areas", "laplacian", "vertex_areas",
    "mass_matrix", "laplace_beltrami", "bilaplacian", "Normalization", "normalization",
]

PRESETS = ("elastiface", "thesis")
NORMALIZATION_MODES = ("area", "diagonal")


def mesh_arrays(V, F, *, what: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Validate and convert a mesh given as arrays.

    Parameters
    ----------
    V : (n, 3) array_like of float
        Vertex positions (finite).
    F : (m, 3) array_like of int
        Triangles, indices into `V`; at least one.
    what : str, keyword-only
        Names the mesh in error messages.

    Returns
    -------
    V : (n, 3) float64, read-only
    F : (m, 3) int64, read-only

    Raises
    ------
    WorkbenchError
        On a wrong shape, a non-finite coordinate or an index out of range.

    Examples
    --------
    >>> V, F = mesh_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> V.dtype, F.dtype
    (dtype('float64'), dtype('int64'))
    """
    V = _float_array(V, (-1, 3), f"{what}: V")
    F = _index_array(F, (-1, 3), f"{what}: F")
    if len(F) == 0:
        raise WorkbenchError(f"{what}: F: expected at least one triangle, got none")
    if F.min() < 0 or F.max() >= len(V):
        bad = int(np.argwhere((F < 0) | (F >= len(V)))[0][0])
        raise WorkbenchError(f"{what}: F: face {bad} refers to vertices {F[bad].tolist()}, "
                             f"expected indices in [0, {len(V)})")
    return V, F


def _check_preset(preset: str) -> str:
    if preset not in PRESETS:
        raise WorkbenchError(f"unknown operator preset {preset!r}, expected one of {PRESETS}")
    return preset


def face_areas(V, F) -> np.ndarray:
    """Area of every triangle.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    (m,) float64
        ``|(b - a) x (c - a)| / 2`` per face.

    Examples
    --------
    >>> face_areas([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]).tolist()
    [0.5]
    """
    V, F = mesh_arrays(V, F)
    return 0.5 * igl.doublearea(V, F)


def _square(M, n: int) -> sp.csr_matrix:
    """libigl sizes its matrices by the largest referenced vertex: pad to ``(n, n)``."""
    M = sp.csr_matrix(M, dtype=np.float64)
    if M.shape == (n, n):
        return M
    coo = M.tocoo()
    return sp.csr_matrix((coo.data, (coo.row, coo.col)), shape=(n, n))


def _check_finite_operator(L: sp.csr_matrix, V: np.ndarray, F: np.ndarray) -> None:
    if np.all(np.isfinite(L.data)):
        return
    area = 0.5 * igl.doublearea(V, F)
    zero = np.flatnonzero(~(area > 0))
    first = f", the first is face {int(zero[0])} {F[zero[0]].tolist()}" if len(zero) else ""
    raise WorkbenchError(f"cotangent Laplacian: non-finite weights from {len(zero)} zero-area faces{first}; "
                         "remove them (geometry.checks.check_mesh reports them) or use preset='thesis'")


def laplacian(V, F, *, preset: str = "elastiface") -> sp.csr_matrix:
    """The stiffness matrix ``L``: symmetric, negative semi-definite, rows summing to 0.

    ``Lap = M^-1 L`` (with ``M = diag(vertex_areas(V, F))``) is the discrete
    Laplace-Beltrami operator of E_fair and E_fit (DESIGN.md).

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles.
    preset : {"elastiface", "thesis"}, keyword-only
        ``"elastiface"``: cotangent weights ``(cot a_ij + cot b_ij) / 2`` off the
        diagonal (``igl.cotmatrix``); ``"thesis"``: the graph Laplacian, ``1``
        per edge and ``-degree`` on the diagonal (positions are not used).

    Returns
    -------
    (n, n) scipy.sparse.csr_matrix of float64
        Unreferenced vertices have an all-zero row and column.

    Raises
    ------
    WorkbenchError
        Bad arrays, an unknown preset, or (cotangent) zero-area faces, which
        give infinite weights.

    Examples
    --------
    >>> V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    >>> F = [[0, 1, 2], [1, 3, 2]]
    >>> L = laplacian(V, F)
    >>> bool(abs(L - L.T).max() < 1e-15), float(abs(L.sum(axis=1)).max())
    (True, 0.0)
    >>> laplacian(V, F, preset="thesis").diagonal().tolist()
    [-2.0, -3.0, -3.0, -2.0]
    """
    V, F = mesh_arrays(V, F)
    if _check_preset(preset) == "elastiface":
        L = _square(igl.cotmatrix(V, F), len(V))
        _check_finite_operator(L, V, F)
    else:
        W = _edge_adjacency(F, len(V))
        L = (W - sp.diags_array(np.asarray(W.sum(axis=1)).ravel())).tocsr()
    L.sort_indices()
    return sp.csr_matrix(L, dtype=np.float64)


def _edge_adjacency(F: np.ndarray, n: int) -> sp.csr_matrix:
    """``(n, n)`` 0/1 matrix with a 1 for each mesh edge (both directions)."""
    i = F[:, [0, 1, 2]].ravel()
    j = F[:, [1, 2, 0]].ravel()
    W = sp.coo_matrix((np.ones(2 * len(i)), (np.r_[i, j], np.r_[j, i])), shape=(n, n)).tocsr()
    W.data[:] = 1.0                           # an edge shared by two faces was summed twice
    W.setdiag(0.0)                            # a face like [a, a, b] has no edge a-a
    W.eliminate_zeros()
    return W


def vertex_areas(V, F, *, preset: str = "elastiface") -> np.ndarray:
    """The area ``A_i`` attributed to each vertex (the lumped mass matrix's diagonal).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    preset : {"elastiface", "thesis"}, keyword-only
        ``"elastiface"``: mixed Voronoi areas (Meyer et al. 2003; barycentric
        parts for obtuse triangles), ``igl.massmatrix(..., VORONOI)``;
        ``"thesis"``: a third of the area of every incident triangle
        (``igl.massmatrix(..., BARYCENTRIC)``).

    Returns
    -------
    (n,) float64
        Non-negative; summing to the surface area in both presets; ``0`` for
        unreferenced vertices. Zero-area faces (a projected mesh may have
        coincident vertices) add nothing and are left out, as their
        cotangents are undefined.

    Examples
    --------
    >>> V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    >>> F = [[0, 1, 2], [1, 3, 2]]
    >>> float(vertex_areas(V, F).sum()), vertex_areas(V, F, preset="thesis").round(4).tolist()
    (1.0, [0.1667, 0.3333, 0.3333, 0.1667])
    """
    V, F = mesh_arrays(V, F)
    kind = (igl.MASSMATRIX_TYPE_VORONOI if _check_preset(preset) == "elastiface"
            else igl.MASSMATRIX_TYPE_BARYCENTRIC)
    fa = face_areas(V, F)
    keep = fa > 1e-14 * max(float(fa.max(initial=0.0)), 1e-300)
    if not keep.all():
        F = F[keep]
    if len(F) == 0:
        return np.zeros(len(V))
    areas = np.array(_square(igl.massmatrix(V, F, kind), len(V)).diagonal(), dtype=np.float64)
    if not np.all(np.isfinite(areas)):
        raise WorkbenchError(f"vertex_areas: non-finite area at vertex {int(np.argmax(~np.isfinite(areas)))}")
    return areas


def mass_matrix(V, F, *, preset: str = "elastiface") -> sp.csr_matrix:
    """``M = diag(vertex_areas(V, F, preset=preset))`` as an ``(n, n)`` csr float64 matrix.

    Examples
    --------
    >>> mass_matrix([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]).diagonal().round(4).tolist()
    [0.25, 0.125, 0.125]
    """
    return sp.diags_array(vertex_areas(V, F, preset=preset), format="csr")


def bilaplacian(V, F, *, preset: str = "elastiface") -> sp.csr_matrix:
    """The bi-Laplacian energy matrix ``Q = L M^-1 L``.

    ``tr(X^T Q X) = sum_i A_i ||Lap x_i||^2`` with ``Lap = M^-1 L``: the
    smoothness term of E_fair and (applied to ``X - Xbar``) of E_fit in
    DESIGN.md, before its weight ``l1 / sum A`` (``m1 / sum A``).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    preset : {"elastiface", "thesis"}, keyword-only
        Which :func:`laplacian` and :func:`vertex_areas`.

    Returns
    -------
    (n, n) scipy.sparse.csr_matrix of float64
        Symmetric positive semi-definite; its null space holds the constant
        (and, for the cotangent preset on a flat mesh, the linear) functions.

    Raises
    ------
    WorkbenchError
        A vertex with zero area (unreferenced: drop it with
        :func:`workbench.geometry.checks.clean_mesh`), or zero-area faces.

    Examples
    --------
    >>> V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    >>> F = [[0, 1, 2], [1, 3, 2]]
    >>> Q = bilaplacian(V, F)
    >>> import numpy as np
    >>> X = np.asarray(V, float) ** 2                 # a quadratic function: Lap x != 0
    >>> bool(np.trace(X.T @ (Q @ X)) > 0), float(abs(Q @ np.ones(4)).max()) < 1e-12
    (True, True)
    """
    V, F = mesh_arrays(V, F)
    L = laplacian(V, F, preset=preset)
    areas = _positive_areas(V, F, preset, "bilaplacian")
    Q = L @ sp.diags_array(1.0 / areas) @ L
    Q = ((Q + Q.T) * 0.5).tocsr()
    Q.sort_indices()
    return sp.csr_matrix(Q)


def laplace_beltrami(V, F, *, preset: str = "elastiface") -> sp.csr_matrix:
    """The discrete Laplace-Beltrami operator ``Lap = M^-1 L``.

    ``Lap x_i`` is the mean-curvature normal (times 2) at vertex ``i``, the
    quantity whose area-weighted squares E_fair sums; as the ``S`` of a
    least-squares term with weights ``A_i`` it gives the bi-Laplacian energy
    ``sum_i A_i ||(Lap X)_i - T_i||^2`` (E_fit with ``T = Lap Xbar``).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    preset : {"elastiface", "thesis"}, keyword-only

    Returns
    -------
    (n, n) scipy.sparse.csr_matrix of float64
        Not symmetric (rows scaled by ``1 / A_i``).

    Raises
    ------
    WorkbenchError
        As :func:`bilaplacian`.

    Examples
    --------
    >>> import numpy as np
    >>> V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    >>> F = [[0, 1, 2], [1, 3, 2]]
    >>> Lap = laplace_beltrami(V, F)
    >>> float(abs(Lap @ np.ones(4)).max()) < 1e-12                     # constants are harmonic
    True
    >>> (Lap @ np.asarray(V, float))[:, 2].tolist()                     # flat: no normal component
    [0.0, 0.0, 0.0, 0.0]
    """
    V, F = mesh_arrays(V, F)
    L = laplacian(V, F, preset=preset)
    areas = _positive_areas(V, F, preset, "laplace_beltrami")
    return sp.csr_matrix(sp.diags_array(1.0 / areas) @ L)


def _positive_areas(V, F, preset: str, what: str) -> np.ndarray:
    areas = vertex_areas(V, F, preset=preset)
    empty = np.flatnonzero(areas <= 0)
    if len(empty):
        raise WorkbenchError(f"{what}: {len(empty)} vertices have zero area (the first is vertex "
                             f"{int(empty[0])}: unreferenced or only on zero-area faces); "
                             "drop them first (geometry.checks.clean_mesh)")
    return areas


class Normalization(NamedTuple):
    """A similarity ``x -> (x - centre) / scale`` that brings a mesh to a fixed size.

    Unpacks as ``centre, scale = normalization(V, F)``.

    Attributes
    ----------
    centre : (3,) float64
    scale : float
        Positive; a length in the mesh's units.
    """

    centre: np.ndarray
    scale: float

    def apply(self, V) -> np.ndarray:
        """``(n, 3) float64``: ``(V - centre) / scale`` (a new array)."""
        return (np.asarray(V, dtype=np.float64) - self.centre) / self.scale

    def undo(self, X) -> np.ndarray:
        """``(n, 3) float64``: ``X * scale + centre``, the inverse of :meth:`apply`."""
        return np.asarray(X, dtype=np.float64) * self.scale + self.centre


def normalization(V, F, *, mode: str = "area") -> Normalization:
    """The centre and scale that map a mesh to unit size, to make energy weights scale-invariant.

    E_fair and E_fit (DESIGN.md) mix a bi-Laplacian term, unchanged by scaling,
    with landmark and closest-point terms that grow with length^2; evaluated on
    normalised meshes the default weights (l1=0.1, l2=100, ...) mean the same
    on every input. When two meshes enter one energy (joint fairing), compute
    the normalisation on one and apply it to both, so that they stay aligned.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    mode : {"area", "diagonal"}, keyword-only
        ``"area"``: centre = area-weighted centroid of the surface,
        scale = sqrt(total area), so the normalised mesh has area 1;
        ``"diagonal"``: centre = bounding-box centre of the referenced vertices,
        scale = its diagonal, so the normalised box has diagonal 1.

    Returns
    -------
    Normalization
        ``(centre (3,) float64, scale float)`` with ``.apply(V)`` and ``.undo(X)``.

    Raises
    ------
    WorkbenchError
        Unknown mode, or a mesh of zero area / zero extent.

    Examples
    --------
    >>> V = [[0, 0, 0], [2, 0, 0], [0, 2, 0], [2, 2, 0]]
    >>> F = [[0, 1, 2], [1, 3, 2]]
    >>> norm = normalization(V, F)
    >>> norm.centre.tolist(), norm.scale
    ([1.0, 1.0, 0.0], 2.0)
    >>> float(face_areas(norm.apply(V), F).sum())
    1.0
    >>> bool(abs(norm.undo(norm.apply(V)) - V).max() < 1e-15)
    True
    """
    V, F = mesh_arrays(V, F)
    if mode not in NORMALIZATION_MODES:
        raise WorkbenchError(f"normalization: unknown mode {mode!r}, expected one of {NORMALIZATION_MODES}")
    if mode == "area":
        area = 0.5 * igl.doublearea(V, F)
        total = float(area.sum())
        if not total > 0:
            raise WorkbenchError("normalization: the mesh has zero total area")
        centre = (area[:, None] * V[F].mean(axis=1)).sum(axis=0) / total
        scale = float(np.sqrt(total))
    else:
        used = V[np.unique(F)]
        lo, hi = used.min(axis=0), used.max(axis=0)
        scale = float(np.linalg.norm(hi - lo))
        if not scale > 0:
            raise WorkbenchError("normalization: the mesh's vertices all coincide (zero bounding box)")
        centre = (lo + hi) / 2
    centre = np.array(centre, dtype=np.float64)
    centre.setflags(write=False)
    return Normalization(centre, scale)
