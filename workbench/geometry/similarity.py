"""Closed-form similarity alignment of corresponding point sets (absolute orientation).

Minimises, over scale ``s``, rotation ``R`` and translation ``t``,

    E(s, R, t) = sum_k w_k ||s R a_k + t - b_k||^2                      (DESIGN.md)

after Horn, Hilden & Negahdaripour (1988), "Closed-form solution of absolute
orientation using orthonormal matrices", JOSA A 5(7). With the weighted
centroids removed (``a'_k = a_k - abar``, ``b'_k = b_k - bbar``) the optimal
rotation maximises ``tr(R^T H)`` for the cross-covariance
``H = sum_k w_k b'_k a'_k^T``; Horn et al. give it as the orthonormal factor of
``H``'s polar decomposition, computed here from the SVD ``H = U S V^T`` as
``R = U D V^T``. Then ``s = tr(D S) / sum_k w_k |a'_k|^2`` (the least-squares
scale of the stated objective, Horn's "asymmetric" form) and
``t = bbar - s R abar``.

Special cases, each with a defined answer (never NaN):

* **Reflections**: when ``det(U V^T) < 0`` the best orthonormal matrix is a
  reflection; unless ``reflection=True``, ``D = diag(1, 1, -1)`` flips the
  direction of the smallest singular value, which gives the best proper
  rotation.
* **Coplanar points** (rank of ``H`` is 2): the rotation is still unique (the
  third direction is ``u1 x u2``); with ``reflection=True`` the mirror image
  fits exactly as well, and the proper rotation is returned.
* **Collinear points** (rank 1): every rotation taking ``v1`` to ``u1`` is
  optimal (a one-parameter family about the line); the one returned is the
  rotation of smallest angle, about ``v1 x u1`` (the identity when the lines are
  already parallel; a half turn about a fixed perpendicular axis when they are
  opposite).
* **Uncorrelated points** (``H = 0``): every rotation is optimal; the identity is
  returned (and ``s = 0`` with ``scale=True``).
* **Fewer than 3 points** (with a rotation to fit; 1 otherwise) or **all points
  of a set coinciding** (when a rotation or a scale is fitted): WorkbenchError.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import WorkbenchError
from ..model import _float_array

__all__ = ["Similarity", "similarity"]

_RANK_TOL = 1e-10          # singular values below this fraction of the largest count as zero
_COINCIDENT_TOL = 1e-12    # spread below this fraction of the coordinates' size counts as zero


@dataclass(frozen=True, eq=False)
class Similarity:
    """A similarity transform ``x -> s R x + t`` and how well it fitted.

    Attributes
    ----------
    s : float
        Scale (``>= 0``; ``1`` when not fitted).
    R : (3, 3) float64
        Orthonormal; a rotation (``det = +1``) unless fitted with ``reflection=True``.
    t : (3,) float64
        Translation.
    residual_rms : float
        ``sqrt(sum_k w_k ||s R a_k + t - b_k||^2 / sum_k w_k)``.
    residuals : (k,) float64
        ``||s R a_k + t - b_k||`` per pair.
    rank : int
        Rank of the cross-covariance ``H`` (3 in general, 2 coplanar, 1
        collinear, 0 uncorrelated (``H = 0``); -1 when no rotation was fitted).
    n_points : int
        Pairs with a positive weight.
    """

    s: float
    R: np.ndarray
    t: np.ndarray
    residual_rms: float = 0.0
    residuals: np.ndarray | None = None
    rank: int = -1
    n_points: int = 0

    def __post_init__(self):
        R = _float_array(self.R, (3, 3), "Similarity.R")
        t = _float_array(self.t, (3,), "Similarity.t")
        object.__setattr__(self, "s", float(self.s))
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        if self.residuals is not None:
            object.__setattr__(self, "residuals", _float_array(self.residuals, (-1,), "Similarity.residuals"))

    @classmethod
    def identity(cls) -> "Similarity":
        """``x -> x``."""
        return cls(1.0, np.eye(3), np.zeros(3))

    @property
    def matrix(self) -> np.ndarray:
        """``(4, 4) float64``: ``[[s R, t], [0, 1]]``, acting on column vectors ``(x, 1)``."""
        T = np.eye(4)
        T[:3, :3] = self.s * self.R
        T[:3, 3] = self.t
        return T

    @property
    def is_reflection(self) -> bool:
        """True when ``det R < 0``."""
        return bool(np.linalg.det(self.R) < 0)

    def apply(self, V) -> np.ndarray:
        """``(n, 3) float64``: ``s R v + t`` for every row ``v`` of ``V (n, 3)`` (a new array)."""
        V = _float_array(V, (-1, 3), "Similarity.apply: V")
        return self.s * (V @ self.R.T) + self.t

    def inverse(self) -> "Similarity":
        """The inverse transform ``y -> R^T (y - t) / s`` (WorkbenchError if ``s == 0``)."""
        if self.s == 0:
            raise WorkbenchError("Similarity.inverse: a zero scale cannot be inverted")
        return Similarity(1.0 / self.s, self.R.T, -(self.R.T @ self.t) / self.s)


def similarity(A, B, *, scale: bool = True, rotation: bool = True, translation: bool = True,
               reflection: bool = False, weights=None) -> Similarity:
    """The similarity ``(s, R, t)`` minimising ``sum_k w_k ||s R a_k + t - b_k||^2``.

    Parameters
    ----------
    A : (k, 3) array_like of float
        Source points ``a_k`` (e.g. the source landmarks r^s).
    B : (k, 3) array_like of float
        Target points ``b_k``, paired with `A` row by row (r^t).
    scale, rotation, translation : bool, keyword-only
        Which parts to fit; a part not fitted is the identity (``s = 1``,
        ``R = I``, ``t = 0``).
    reflection : bool, keyword-only
        Allow an improper orthonormal ``R`` (``det = -1``) when it fits better.
        With ``rotation=False`` and ``reflection=False`` the scale is kept
        ``>= 0``.
    weights : (k,) array_like of float, optional, keyword-only
        Non-negative weights ``w_k`` (not all zero); equal by default.

    Returns
    -------
    Similarity
        With ``.apply(V)``, ``.matrix``, ``residual_rms`` and ``rank``.

    Raises
    ------
    WorkbenchError
        Mismatched or non-finite arrays, negative weights, fewer than 3 pairs
        (with a rotation) or 1 pair, or all points of a set at one place when
        a rotation or a scale is to be fitted.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float)       # 90 deg about z
    >>> fit = similarity(A, 2 * A @ Rz.T + [1, 2, 3])
    >>> round(fit.s, 12), np.allclose(fit.R, Rz), np.allclose(fit.t, [1, 2, 3]), fit.residual_rms < 1e-12
    (2.0, True, True, True)
    """
    A = _float_array(A, (-1, 3), "similarity: A")
    B = _float_array(B, (len(A), 3), "similarity: B")
    w = _weights(weights, len(A))
    needed = 3 if rotation else 1
    n_points = int(np.count_nonzero(w))
    if n_points < needed:
        fitted = "a rotation" if rotation else "a similarity"
        raise WorkbenchError(f"similarity: expected at least {needed} point pairs (with positive weight) "
                             f"to fit {fitted}, got {n_points}")
    w = w / w.sum()
    ca = w @ A if translation else np.zeros(3)
    cb = w @ B if translation else np.zeros(3)
    A0, B0 = A - ca, B - cb
    spread_a = float(w @ np.einsum("ij,ij->i", A0, A0))
    _check_spread(A0, A, spread_a, "source (A)", scale or rotation)
    _check_spread(B0, B, float(w @ np.einsum("ij,ij->i", B0, B0)), "target (B)", rotation)
    H = (w[:, None] * B0).T @ A0
    if rotation:
        R, rank, trace = _best_orthonormal(H, reflection=reflection)
    else:
        R, rank, trace = np.eye(3), -1, float(np.trace(H))
    s = 1.0
    if scale:
        s = trace / spread_a if spread_a > 0 else 1.0
        if not rotation and not reflection:
            s = max(s, 0.0)
    t = cb - s * (R @ ca)
    res = np.linalg.norm(s * (A @ R.T) + t - B, axis=1)
    rms = float(np.sqrt(w @ res ** 2))
    return Similarity(s, R, t, residual_rms=rms, residuals=res, rank=rank, n_points=n_points)


def _weights(weights, k: int) -> np.ndarray:
    if weights is None:
        return np.ones(k)
    w = _float_array(weights, (k,), "similarity: weights")
    if np.any(w < 0):
        raise WorkbenchError(f"similarity: weights: expected values >= 0, got {float(w.min())} "
                             f"at pair {int(np.argmin(w))}")
    return np.array(w)


def _check_spread(centred: np.ndarray, points: np.ndarray, spread: float, what: str, needed: bool) -> None:
    if not needed:
        return
    size = max(float(np.abs(points).max()), 1.0)
    if np.sqrt(spread) <= _COINCIDENT_TOL * size:
        raise WorkbenchError(f"similarity: the {what} points all coincide; expected points spread "
                             "out in space to fit a rotation or a scale")


def _best_orthonormal(H: np.ndarray, *, reflection: bool) -> tuple[np.ndarray, int, float]:
    """``(R, rank(H), tr(R^T H))`` with R maximising ``tr(R^T H)``, as documented above."""
    U, S, Vt = np.linalg.svd(H)
    if S[0] <= 0:
        return np.eye(3), 0, 0.0
    rank = int(np.count_nonzero(S > _RANK_TOL * S[0]))
    if rank == 1:
        R = _smallest_rotation(Vt[0], U[:, 0])
        return R, 1, float(S[0])
    d = np.sign(np.linalg.det(U @ Vt))
    if reflection and rank == 3:
        d = 1.0
    D = np.array([1.0, 1.0, d])
    return (U * D) @ Vt, rank, float(S @ D)


def _smallest_rotation(v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The rotation of smallest angle taking unit vector `v` to unit vector `u`."""
    axis = np.cross(v, u)
    sin, cos = np.linalg.norm(axis), float(v @ u)
    if sin < 1e-12:
        if cos > 0:
            return np.eye(3)
        helper = np.eye(3)[int(np.argmin(np.abs(v)))]        # a half turn about an axis perpendicular to v
        axis = np.cross(v, helper)
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    axis /= sin
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + sin * K + (1 - cos) * (K @ K)
