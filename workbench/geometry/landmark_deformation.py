"""Smooth deformations of a mesh that carry its landmarks to their targets.

Three building blocks of the fitting's landmark-shaped rest frames
(:mod:`workbench.stages.reference`):

- :func:`smooth_gradient_fit`: the vertices whose deformation gradients vary
  least over the surface (Sumner & Popovic 2004; the fitting's smoothness,
  :mod:`workbench.geometry.deformation`) while their landmarks reach given
  points. Any affine map costs nothing, so a region that only grows or shrinks
  (a child's larger head) keeps its shape; its weak spot is a limb that both
  stretches and turns, whose interpolated gradients blend and shorten it.
- :func:`face_scales` and :func:`scaled_poisson`: the mesh rebuilt, by a Poisson
  solve, from its own triangle gradients each scaled by a factor, so that a
  region grows without turning.
- :func:`biharmonic_offsets`: displacements that are biharmonic over the surface
  (libigl ``harmonic``, k = 2) and take given values at handle vertices. They
  carry translations and stretches along a limb well, but a growth of a closed
  part (a head) is not biharmonic on its surface: from a few handles it
  overshoots and deforms the part.

Every energy is solved by nlopt's L-BFGS on variables preconditioned by its own
operator's factorisation (:func:`workbench.solvers.minimize_lbfgs`), so each
solve takes two evaluations.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import solvers
from ..errors import WorkbenchError
from .deformation import fourth_vertices, smoothness_energy
from .operators import face_areas, mesh_arrays, normalization

__all__ = ["smooth_gradient_fit", "face_scales", "scaled_poisson", "biharmonic_offsets"]


def _minimize(energy: solvers.QuadraticEnergy, X0: np.ndarray, stage: str) -> np.ndarray:
    factor = solvers.factorize(energy.A)
    X, _ = solvers.minimize_lbfgs(energy, X0, preconditioner=factor, stage=stage)
    return X


def smooth_gradient_fit(V, F, S, P, *, weight: float = 10.0) -> np.ndarray:
    """The deformation of ``(V, F)`` with the smoothest deformation gradients that takes ``S X`` to ``P``.

    Minimises ``1/p sum_{f~g} ||T_f - T_g||_F^2 + weight / K sum_k ||(S X)_k - P_k||^2``
    over the vertices and the faces' fourth vertices (Sumner & Popovic 2004, eq. 1-3),
    where ``T_f`` maps face ``f`` of ``V`` to its image and ``p`` counts the
    edge-adjacent face pairs; lengths are taken in units of ``sqrt(area(V))``, so the
    weight means the same on any scale (the fitting's stiffest schedule entry without
    its closest points: ``mu1 = 1``, ``mu3 = 10``). A pull of ``1e-6`` towards the rest
    positions keeps what the landmarks leave free (three of them leave a rotation) where
    it was.

    Parameters
    ----------
    V : (n, 3) float64
        Rest vertices.
    F : (m, 3) int64
        Triangles.
    S : (K, n) sparse float64
        Landmark rows (barycentric weights of each landmark on ``V``'s faces).
    P : (K, 3) float64
        Where the landmarks go.
    weight : float, keyword-only
        Landmark weight (positive).

    Returns
    -------
    X : (n, 3) float64

    Examples
    --------
    An affine map of the landmarks is an affine map of the whole mesh:

    >>> from workbench.assets.synthetic import tube_mesh
    >>> tube = tube_mesh(rings=6, segments=8); V, F = tube.V, tube.F
    >>> A = np.array([[1.2, 0.1, 0.0], [0.0, 0.9, 0.0], [0.0, 0.0, 1.1]])
    >>> S = sp.identity(len(V), format="csr")[::5]
    >>> X = smooth_gradient_fit(V, F, S, S @ V @ A.T + 1.0)
    >>> bool(np.allclose(X, V @ A.T + 1.0, atol=1e-6))
    True
    """
    V, F = mesh_arrays(V, F, what="smooth_gradient_fit")
    S = sp.csr_matrix(S, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    n, m = len(V), len(F)
    if S.shape[1] != n or P.shape != (S.shape[0], 3) or S.shape[0] == 0 or not np.all(np.isfinite(P)):
        raise WorkbenchError(f"smooth_gradient_fit: S {S.shape} and P {P.shape}: expected (K, {n}) and (K, 3), K > 0")
    if not (np.isfinite(weight) and weight > 0):
        raise WorkbenchError(f"smooth_gradient_fit: weight must be positive, got {weight}")
    norm = normalization(V, F)                           # unit area: the weight means the same on any scale
    U, Q = norm.apply(V), norm.apply(P)
    smooth = smoothness_energy(U, F)
    Q_ = solvers.QuadraticEnergy.least_squares
    S_pad = sp.hstack([S, sp.csr_matrix((S.shape[0], m))]).tocsr()
    lm = Q_(S_pad, Q, weights=np.full(S.shape[0], weight / S.shape[0]), name="landmarks")
    Y0 = np.vstack([U, fourth_vertices(U, F)])
    # what neither term decides (an affine map that a few landmarks leave free) stays as it was
    rest = Q_(sp.identity(n + m, format="csr"), Y0, weights=np.full(n + m, 1e-6 / (n + m)), name="rest")
    Y = _minimize(smooth + lm + rest, Y0, "smooth_gradient_fit")
    return norm.undo(Y[:n])


def face_scales(V, X, F) -> np.ndarray:
    """``(m,) float64``: each face's linear scale from ``V`` to ``X``, ``sqrt(area_X / area_V)``.

    Examples
    --------
    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> face_scales(V, 2 * V, [[0, 1, 2]]).tolist()
    [2.0]
    """
    V, F = mesh_arrays(V, F, what="face_scales")
    X, _ = mesh_arrays(X, F, what="face_scales")
    if X.shape != V.shape:
        raise WorkbenchError(f"face_scales: X {X.shape} must have V's shape {V.shape}")
    a = face_areas(V, F)
    if np.any(a <= 0):
        raise WorkbenchError(f"face_scales: face {int(np.argmin(a))} of V has zero area")
    return np.sqrt(face_areas(X, F) / a)


def scaled_poisson(V, F, scales) -> np.ndarray:
    """``(n, 3) float64``: the mesh whose triangle gradients are ``V``'s, each scaled by its face's factor.

    Minimises ``sum_f A_f ||grad_f X - s_f grad_f V||^2`` (libigl ``grad``, ``A_f`` the
    face areas of ``V``) plus ``1e-6`` of a mass-weighted pull to ``V`` that fixes
    the translation; the result keeps ``V``'s mass-weighted centroid. Constant
    factors give ``V`` scaled about that centroid.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    scales : (m,) float64
        Positive factors.

    Examples
    --------
    >>> from workbench.assets.synthetic import tube_mesh
    >>> tube = tube_mesh(rings=6, segments=8); V, F = tube.V, tube.F
    >>> X = scaled_poisson(V, F, np.full(len(F), 1.5))
    >>> c = V.mean(axis=0)
    >>> bool(np.allclose(X - X.mean(axis=0), 1.5 * (V - c), atol=1e-3))
    True
    """
    import igl

    V, F = mesh_arrays(V, F, what="scaled_poisson")
    s = np.asarray(scales, dtype=np.float64)
    if s.shape != (len(F),) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise WorkbenchError(f"scaled_poisson: scales: expected {len(F)} positive factors, got shape {s.shape}")
    a = face_areas(V, F)
    if np.any(a <= 0):
        raise WorkbenchError(f"scaled_poisson: face {int(np.argmin(a))} has zero area")
    norm = normalization(V, F)
    U = norm.apply(V)
    G = sp.csr_matrix(igl.grad(U, F))                     # (3m, n): d/dx of every face, then d/dy, then d/dz
    w = np.tile(a / a.sum(), 3)
    mass = np.asarray(igl.massmatrix(U, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal()).ravel()
    Q_ = solvers.QuadraticEnergy.least_squares
    energy = (Q_(G, (G @ U) * np.tile(s, 3)[:, None], weights=w, name="scaled gradients")
              + Q_(sp.identity(len(V), format="csr"), U, weights=1e-6 * mass / mass.sum(), name="position"))
    X = _minimize(energy, U * float(np.median(s)), "scaled_poisson")
    X += (mass @ (U - X)) / mass.sum()                    # the mass-weighted centroid where it was
    return norm.undo(X)


def biharmonic_offsets(V, F, handles, offsets) -> np.ndarray:
    """``(n, 3) float64``: displacements biharmonic over ``(V, F)`` (libigl ``harmonic``, k = 2) that are
    ``offsets`` at ``handles``.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    handles : (h,) int64
        Distinct vertex indices (at least one per connected component).
    offsets : (h, 3) float64

    Examples
    --------
    A translation of every handle moves the whole mesh:

    >>> from workbench.assets.synthetic import tube_mesh
    >>> tube = tube_mesh(rings=6, segments=8); V, F = tube.V, tube.F
    >>> D = biharmonic_offsets(V, F, np.array([0, 20, 40]), np.tile([0.0, 0.5, 0.0], (3, 1)))
    >>> bool(np.allclose(D, [0.0, 0.5, 0.0]))
    True
    """
    import igl

    V, F = mesh_arrays(V, F, what="biharmonic_offsets")
    b = np.asarray(handles, dtype=np.int64)
    D = np.asarray(offsets, dtype=np.float64)
    if b.ndim != 1 or len(b) == 0 or len(np.unique(b)) != len(b) or b.min() < 0 or b.max() >= len(V):
        raise WorkbenchError(f"biharmonic_offsets: handles: expected distinct vertex indices below {len(V)}")
    if D.shape != (len(b), 3) or not np.all(np.isfinite(D)):
        raise WorkbenchError(f"biharmonic_offsets: offsets: expected finite values of shape ({len(b)}, 3), "
                             f"got {D.shape}")
    out = np.asarray(igl.harmonic(V, F, b, np.ascontiguousarray(D), 2), dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise WorkbenchError("biharmonic_offsets: libigl's harmonic solve gave non-finite values "
                             "(a component without a handle?)")
    return out
