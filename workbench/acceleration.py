"""Anderson acceleration of a fixed-point iteration ``x <- G(x)``.

The fitting's outer iterations are such an iteration: ``G`` recomputes the
closest points of ``x`` and solves the quadratic energy they define, as in
iterative closest point (ICP). Near its fixed point this converges linearly and,
with a weak stiffness, slowly. Anderson acceleration (Anderson 1965; in the
"type II" form of Walker & Ni 2011, as Pavlov et al. 2018, "AA-ICP", apply it to
ICP) replaces the next iterate by the combination of the last ``m + 1`` maps
``G(x_i)`` whose residuals ``f_i = G(x_i) - x_i`` combine to the smallest norm:

    gamma = argmin_gamma || f_k - dF gamma ||,   x_{k+1} = G(x_k) - dG gamma,

with ``dF``, ``dG`` the differences of consecutive residuals and maps. On a
linear map with an unbounded window it matches GMRES (Walker & Ni); on ICP it
is a secant method that may overshoot, so :class:`Anderson` is safeguarded in
the manner of Zhang, Yao & Deng 2022 ("Fast and robust iterative closest
point", who compare the energy; the fitting's backward pairs make its iteration
no exact descent of one energy, so here the residual is compared): an
extrapolated point whose own residual is larger than the residual at the last
accepted point is thrown away, the caller goes back to that point's map, and
the history starts again.
"""

from __future__ import annotations

import numpy as np

from .errors import WorkbenchError

__all__ = ["Anderson"]


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """``<a, b>`` over all entries (einsum, not BLAS: the products are memory-bound, and BLAS's
    idle threads slow what runs next)."""
    return float(np.einsum("i,i->", a.ravel(), b.ravel()))


class Anderson:
    """Anderson acceleration with a window of ``m`` past residuals and a residual safeguard.

    Parameters
    ----------
    m : int
        Window (past steps kept); ``m >= 1``.
    regularization : float, keyword-only
        Tikhonov term of the small least-squares problem, relative to its largest
        diagonal entry (keeps it well posed when residuals become parallel).

    Examples
    --------
    A linear contraction ``G(x) = A x + b``: plain iteration needs ~175 steps
    to 1e-8 (``0.9^k``), the accelerated one a handful.

    >>> import numpy as np
    >>> A = np.diag([0.9, 0.5, 0.1]); b = np.ones(3); x = np.zeros(3)
    >>> acc = Anderson(3)
    >>> for k in range(8):
    ...     g = A @ x + b
    ...     x = acc.step(x, g)
    >>> bool(np.allclose(x, np.linalg.solve(np.eye(3) - A, b)))
    True
    """

    def __init__(self, m: int, *, regularization: float = 1e-10):
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
            raise WorkbenchError(f"Anderson: expected a window m >= 1, got {m!r}")
        if not (np.isfinite(regularization) and regularization >= 0):
            raise WorkbenchError(f"Anderson: expected regularization >= 0, got {regularization!r}")
        self.m = int(m)
        self.regularization = float(regularization)
        self.reset()

    def reset(self) -> None:
        """Forget the history (the next :meth:`step` returns ``g`` itself)."""
        self._last = None                 # (f, g, image) of the last accepted point
        self._dF: list[np.ndarray] = []   # differences of consecutive residuals, maps and images
        self._dG: list[np.ndarray] = []
        self._dT: list[np.ndarray] = []
        self.image = None                 # the combined image of the last step (see :meth:`step`)
        self.accelerated = False          # whether the last step returned an extrapolated point
        self.plain_residual = np.inf      # residual norm at the last accepted point
        self._plain_g = None

    def rejects(self, x, g) -> bool:
        """Whether the extrapolated point ``x`` (last returned by :meth:`step`) is to be thrown away:
        its residual ``||g - x||`` exceeds the residual at the last accepted point. The caller then
        goes back to :attr:`fallback` (that point's map) and calls :meth:`reset`."""
        if not self.accelerated:
            return False
        d = np.asarray(g, dtype=np.float64) - np.asarray(x, dtype=np.float64)
        r = float(np.sqrt(_dot(d, d)))
        return not np.isfinite(r) or r > self.plain_residual

    @property
    def fallback(self) -> np.ndarray:
        """``G`` at the last accepted point: where the iteration goes on after a rejection."""
        if self._plain_g is None:
            raise WorkbenchError("Anderson.fallback: no plain step taken yet")
        return self._plain_g

    def step(self, x, g, *, image=None) -> np.ndarray:
        """The next iterate, given the current one ``x`` and its map ``g = G(x)``.

        Parameters
        ----------
        x, g : (...) array_like of float
            The same shape.
        image : array_like of float, keyword-only, optional
            ``T g`` for a linear map ``T`` the caller needs at the new iterate too
            (the fitting's change of variables ``Y = R X``): combined with the same
            coefficients, it is :attr:`image` afterwards (``T`` of the returned
            iterate). Give it on every step since the last reset, or never.

        Returns
        -------
        ndarray, the shape of ``x``
            The accelerated iterate (``g`` itself on the first step after a reset).
        """
        x = np.asarray(x, dtype=np.float64)
        g = np.array(g, dtype=np.float64)
        if x.shape != g.shape:
            raise WorkbenchError(f"Anderson.step: x {x.shape} and g {g.shape} differ in shape")
        f = g - x
        r = float(np.sqrt(_dot(f, f)))
        if not np.isfinite(r):
            raise WorkbenchError("Anderson.step: non-finite residual")
        t = None if image is None else np.array(image, dtype=np.float64)
        if self._last is not None and (t is None) != (self._last[2] is None):
            raise WorkbenchError("Anderson.step: give an image on every step since the reset, or never")
        # the caller has checked :meth:`rejects`: this point is accepted, and the residuals of the
        # accepted points must not grow from here on
        self.plain_residual = r
        self._plain_g = g
        if self._last is not None:
            f0, g0, t0 = self._last
            self._dF.append(f - f0)
            self._dG.append(g - g0)
            if t is not None:
                self._dT.append(t - t0)
            if len(self._dF) > self.m:
                for h in (self._dF, self._dG, self._dT):
                    if h:
                        h.pop(0)
        self._last = (f, g, t)
        self.image = None if t is None else t.copy()
        if not self._dF:
            self.accelerated = False
            return g.copy()
        k = len(self._dF)
        H = np.empty((k, k))
        b = np.empty(k)
        for i in range(k):                   # einsum, not BLAS: the tall products are memory-bound
            b[i] = _dot(self._dF[i], f)
            for j in range(i + 1):
                H[i, j] = H[j, i] = _dot(self._dF[i], self._dF[j])
        H[np.diag_indices_from(H)] += self.regularization * max(float(H.diagonal().max()), np.finfo(float).tiny)
        try:
            gamma = np.linalg.solve(H, b)
        except np.linalg.LinAlgError:
            gamma = None
        if gamma is None or not np.all(np.isfinite(gamma)):
            self.accelerated = False          # start the history again from this point
            self._dF, self._dG, self._dT = [], [], []
            return g.copy()
        self.accelerated = True
        out = g.copy()
        for c, d in zip(gamma, self._dG):
            out -= c * d
        if t is not None:
            for c, d in zip(gamma, self._dT):
                self.image -= c * d
        return out
