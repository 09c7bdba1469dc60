"""Deformation gradients of a triangle mesh, linear in the vertices (Sumner & Popovic 2004).

Each triangle ``(a, b, c)`` gets a fourth vertex ``d = a + n / sqrt(|n|)`` off
its plane (``n`` the unnormalised normal), so that the map taking the rest
triangle's frame ``E0 = [b0 - a0, c0 - a0, d0 - a0]`` to the deformed one
``E = [b - a, c - a, d - a]`` is a full 3x3 matrix ``T = E E0^-1``. With the
fourth vertices kept as free unknowns beside the vertices, ``T`` is linear in
the unknowns, and so is the smoothness ``sum_{f~g} ||T_f - T_g||_F^2`` over
edge-adjacent triangles: zero for any affine map of the whole mesh (the rest
shape included), it lets regions rotate and scale as long as they do so
smoothly, which suits bodies of different proportions.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import solvers
from ..errors import WorkbenchError

__all__ = ["fourth_vertices", "deformation_gradient_operator", "face_adjacency", "gradient_difference_operator"]


def fourth_vertices(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(m, 3) float64``: ``a + n / sqrt(|n|)`` per face (Sumner & Popovic 2004, eq. 1)."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(length <= 0):
        raise WorkbenchError(f"deformation gradients: face {int(np.argmin(length))} has zero area")
    return a + n / np.sqrt(length)


def deformation_gradient_operator(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """The linear map from unknowns ``Y = [X; X4]`` to every face's deformation gradient.

    Parameters
    ----------
    V : (n, 3) float64
        Rest vertices.
    F : (m, 3) int64
        Triangles.

    Returns
    -------
    G : (3 m, n + m) scipy csr float64
        ``(G @ Y)[3 f + k, c] = T_f[c, k]``: row block ``f`` holds the transpose of
        face ``f``'s gradient. ``G @ [V; fourth_vertices(V, F)]`` is the identity in
        every block.

    Examples
    --------
    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]); F = np.array([[0, 1, 2]])
    >>> G = deformation_gradient_operator(V, F)
    >>> np.allclose(G @ np.vstack([V, fourth_vertices(V, F)]), np.eye(3))
    True
    """
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    n, m = len(V), len(F)
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    E0 = np.stack([V[b] - V[a], V[c] - V[a], fourth_vertices(V, F) - V[a]], axis=2)     # (m, 3, 3)
    P = np.linalg.inv(E0)
    f = np.repeat(np.arange(m), 3)
    k = np.tile(np.arange(3), m)
    rows = np.repeat(np.arange(3 * m), 4)
    cols = np.stack([a[f], b[f], c[f], n + f], axis=1).ravel()
    vals = np.stack([-(P[f, 0, k] + P[f, 1, k] + P[f, 2, k]), P[f, 0, k], P[f, 1, k], P[f, 2, k]], axis=1).ravel()
    return sp.csr_matrix((vals, (rows, cols)), shape=(3 * m, n + m))


def face_adjacency(F: np.ndarray) -> np.ndarray:
    """``(p, 2) int64``: pairs of faces sharing an edge (each pair once)."""
    F = np.asarray(F, dtype=np.int64)
    m = len(F)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    face = np.tile(np.arange(m), 3)
    key = e[:, 0] * (int(F.max()) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    key, face = key[order], face[order]
    same = np.flatnonzero(key[1:] == key[:-1])
    return np.stack([face[same], face[same + 1]], axis=1)


def gradient_difference_operator(V: np.ndarray, F: np.ndarray) -> tuple[sp.csr_matrix, int]:
    """The linear map from unknowns ``Y = [X; X4]`` to ``T_f - T_g`` over the edge-adjacent face pairs.

    Parameters
    ----------
    V : (n, 3) float64
        Rest vertices.
    F : (m, 3) int64
        Triangles.

    Returns
    -------
    D : (3 p, n + m) scipy csr float64
        Row block ``k`` holds the transposed difference of pair ``k``'s gradients
        (:func:`face_adjacency`, :func:`deformation_gradient_operator`), so that
        ``||D Y||^2 / p`` is the smoothness ``1/p sum_{f~g} ||T_f - T_g||_F^2``.
    p : int
        The number of pairs.

    Examples
    --------
    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]); F = np.array([[0, 1, 2], [1, 3, 2]])
    >>> D, p = gradient_difference_operator(V, F)
    >>> p, D.shape, bool(np.allclose(D @ np.vstack([V, fourth_vertices(V, F)]), 0))
    (1, (3, 6), True)
    """
    adj = face_adjacency(F)
    p = len(adj)
    pairs = sp.csr_matrix((np.r_[np.ones(p), -np.ones(p)], (np.r_[np.arange(p), np.arange(p)], adj.T.ravel())),
                          shape=(p, len(F)))
    return (sp.kron(pairs, sp.identity(3)) @ deformation_gradient_operator(V, F)).tocsr(), p


def smoothness_energy(V: np.ndarray, F: np.ndarray) -> solvers.QuadraticEnergy:
    """The smoothness ``1/p sum_{f~g} ||T_f - T_g||_F^2`` with the rest frames of ``V``, as an energy of
    ``Y = [X; X4]`` (:func:`gradient_difference_operator`).

    Parameters
    ----------
    V : (n, 3) float64
        Rest vertices.
    F : (m, 3) int64
        Triangles.

    Returns
    -------
    QuadraticEnergy
        Of ``Y (n + m, 3)``, one least-squares term named ``"smoothness"``; zero for any
        affine map of ``[V; fourth_vertices(V, F)]``.

    Raises
    ------
    WorkbenchError
        No two faces share an edge (nothing to compare).

    Examples
    --------
    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]); F = np.array([[0, 1, 2], [1, 3, 2]])
    >>> E = smoothness_energy(V, F)
    >>> Y = np.vstack([V, fourth_vertices(V, F)]) @ np.diag([2.0, 1.0, 1.0])
    >>> E.n, bool(abs(E.value(Y)) < 1e-12)
    (6, True)
    """
    op, p = gradient_difference_operator(V, F)
    if p == 0:
        raise WorkbenchError("deformation smoothness: the mesh has no two faces sharing an edge")
    return solvers.QuadraticEnergy.least_squares(op, np.zeros((op.shape[0], 3)),
                                                 weights=np.full(op.shape[0], 1.0 / p), name="smoothness")
