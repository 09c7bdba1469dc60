"""Quadratic energies and their solvers: sparse direct solve, and nlopt L-BFGS with a preconditioner.

Every energy of the correspondence stage (E_fair, E_fit in DESIGN.md), with the
previous outer iterate, the landmarks and the closest points held fixed, is a
quadratic in the vertex positions ``X (n, 3)``:

    E(X) = tr(X^T A X) - 2 tr(B^T X) + c,        grad E(X) = 2 (A X - B),

with ``A (n, n)`` sparse, symmetric positive (semi-)definite. A
:class:`QuadraticEnergy` keeps both that expanded form (for factorising and
solving) and its terms, e.g. ``sum_i A_i ||Lap x_i||^2`` as a weighted
least-squares term, from which value and gradient are evaluated: on the
13k-vertex body the expanded ``tr(X^T A X)`` is only good to ~3e-8 relative
(its summands are ~1e8 times the result), the sum of squared residuals to
~1e-14, which is what lets L-BFGS be checked against the direct solve to 1e-8
and better. So

* :func:`solve_direct` gives the exact minimiser ``A X = B`` by a sparse
  Cholesky factorisation: the reference that L-BFGS results are checked
  against, and the floor of their cost;
* :func:`minimize_lbfgs` runs nlopt's ``LD_LBFGS`` on any smooth energy with an
  analytic gradient. On a bi-Laplacian energy plain L-BFGS is hopeless (the
  condition number grows like ``n^2``), so it takes a ``preconditioner``: a
  :class:`Factor` ``A0 = R^T R`` of the mesh's fixed operator, factorised once
  and reused by every outer iteration. L-BFGS then works on ``Y = R X``, where
  the Hessian it sees is ``R^-T A R^-1``: the identity plus a low-rank part when
  ``A`` differs from ``A0`` by a few landmark terms.

:func:`factorize` chooses the factorisation: CHOLMOD (scikit-sparse, simplicial
LDL^T with AMD ordering) when it is installed, else SuperLU (``scipy splu``,
symmetric mode, no pivoting, ``MMD_AT_PLUS_A`` ordering); both give the
triangular factor that the change of variables needs. Measured on the
MakeHuman body's ``L M^-1 L + M`` (2 cores, :func:`workbench.experiments.solvers.benchmark_factorizations`):
CHOLMOD 0.04 s at 13k vertices, 0.38 s at 54k; splu 0.06 s / 0.56 s (with
COLAMD 0.16 s / 1.0 s); cholespy 0.13 s / 0.78 s, and it has no triangular
solves, so it cannot precondition.

On :func:`fairing_like_problem` (:func:`workbench.experiments.solvers.benchmark_solvers`), preconditioned
L-BFGS reaches the direct solve's energy to ~1e-12 in 34-61 evaluations
(0.47 s at 13k vertices, 4.3 s at 54k, about half of it nlopt's own
bookkeeping), plain L-BFGS is still 40x-120x above the minimum after 1000
evaluations; the direct solve takes 0.05 s / 0.48 s.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Callable

import nlopt
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import WorkbenchError

__all__ = [
    "LeastSquaresTerm", "QuadraticEnergy", "Factor", "FACTORIZATION_METHODS", "factorize", "SolveInfo", "solve_direct",
    "change_of_variables", "minimize_lbfgs", "NLOPT_MAX_VARIABLES", "fairing_like_problem",
]

FACTORIZATION_METHODS = ("auto", "cholmod", "splu")
_SYMMETRY_TOL = 1e-10
_SINGULAR_PIVOT = 1e-13


# ------------------------------------------------------------------- energies
def _sparse_square(A, what: str) -> sp.csr_matrix:
    if not sp.issparse(A):
        A = np.asarray(A, dtype=np.float64)
        if A.ndim != 2:
            raise WorkbenchError(f"{what}: expected a square matrix, got shape {A.shape}")
    if not (type(A) is sp.csr_matrix and A.dtype == np.float64):      # keep the very object when it is one
        A = sp.csr_matrix(A, dtype=np.float64)
    if A.shape[0] != A.shape[1]:
        raise WorkbenchError(f"{what}: expected a square matrix, got shape {A.shape}")
    if not np.all(np.isfinite(A.data)):
        raise WorkbenchError(f"{what}: the matrix has non-finite entries")
    return A


def _check_symmetric(A: sp.csr_matrix, what: str) -> None:
    if A.nnz == 0:
        return
    asym = abs(A - A.T).max()
    if asym > _SYMMETRY_TOL * abs(A).max():
        raise WorkbenchError(f"{what}: expected a symmetric matrix, |A - A^T| reaches {asym:.3g}")


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class LeastSquaresTerm:
    """``E(X) = sum_k w_k ||(S X)_k - T_k||^2``, evaluated from its residuals.

    Expanded, ``A = S^T W S``, ``B = S^T W T``, ``c = sum_k w_k ||T_k||^2``;
    but ``tr(X^T A X)`` of a bi-Laplacian cancels catastrophically (its terms
    are ~1e8 times the result on a 13k-vertex body, so the energy is only good
    to ~1e-8 relative), while the sum of weighted squared residuals is good
    to rounding. :class:`QuadraticEnergy` keeps its terms for that reason.

    Parameters
    ----------
    S : (K, n) sparse float64
    T : (K, d) float64
    weights : (K,) float64
        Non-negative.
    name : str
    """

    S: sp.csr_matrix
    T: np.ndarray
    weights: np.ndarray
    name: str = ""

    def __post_init__(self):
        S = sp.csr_matrix(self.S, dtype=np.float64)
        if not np.all(np.isfinite(S.data)):
            raise WorkbenchError(f"{self.name or 'least-squares term'}: S has non-finite entries")
        T = np.asarray(self.T, dtype=np.float64)
        if T.ndim != 2 or T.shape[0] != S.shape[0] or not np.all(np.isfinite(T)):
            raise WorkbenchError(f"{self.name or 'least-squares term'}: T: expected finite values of "
                                 f"shape ({S.shape[0]}, d), got {T.shape}")
        w = np.asarray(self.weights, dtype=np.float64)
        if w.shape != (S.shape[0],) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise WorkbenchError(f"{self.name or 'least-squares term'}: weights: expected {S.shape[0]} "
                                 "finite values >= 0")
        object.__setattr__(self, "S", S)
        object.__setattr__(self, "T", _frozen(T))
        object.__setattr__(self, "weights", _frozen(w))

    @property
    def n(self) -> int:
        return self.S.shape[1]

    @property
    def dim(self) -> int:
        return self.T.shape[1]

    def expanded(self) -> tuple[sp.csr_matrix, np.ndarray, float]:
        """``(A, B, c)`` of the expanded form."""
        WS = sp.diags_array(self.weights) @ self.S
        A = sp.csr_matrix(self.S.T @ WS)
        A = sp.csr_matrix((A + A.T) * 0.5)
        return A, np.asarray(WS.T @ self.T), float(np.sum(self.weights * np.einsum("kd,kd->k", self.T, self.T)))

    def value_and_gradient(self, X: np.ndarray) -> tuple[float, np.ndarray]:
        r = self.S @ X - self.T
        wr = self.weights[:, None] * r
        return float(np.sum(r * wr)), 2.0 * np.asarray(self.S.T @ wr)

    def scaled(self, weight: float) -> "LeastSquaresTerm":
        return LeastSquaresTerm(self.S, self.T, self.weights * weight, name=self.name)


@dataclass(frozen=True, eq=False)
class _ExpandedTerm:
    """``tr(X^T A X) - 2 tr(B^T X) + c`` evaluated as written."""

    A: sp.csr_matrix
    B: np.ndarray
    c: float
    name: str = ""

    def expanded(self):
        return self.A, self.B, self.c

    def value_and_gradient(self, X):
        AX = self.A @ X
        return float(np.sum(X * AX) - 2.0 * np.sum(self.B * X) + self.c), 2.0 * (AX - self.B)

    def scaled(self, weight: float) -> "_ExpandedTerm":
        return _ExpandedTerm(self.A * weight, self.B * weight, self.c * weight, name=self.name)


@dataclass(frozen=True, eq=False)
class QuadraticEnergy:
    """``E(X) = tr(X^T A X) - 2 tr(B^T X) + c`` for ``X (n, d)``, a sum of named terms.

    ``A``, ``B``, ``c`` are the expanded form (for direct solves and
    factorisations); the value and gradient are summed over :attr:`terms`,
    least-squares terms from their residuals (accurate to rounding, see
    :class:`LeastSquaresTerm`). Build energies with
    :meth:`least_squares`, ``+`` and :meth:`scaled` (or ``weight * E``).

    Parameters
    ----------
    A : (n, n) sparse (or dense) float64
        Symmetric positive semi-definite.
    B : (n, d) float64, optional
        Zero (with ``d = 3``) by default.
    c : float
        The constant, so that a sum of squares is reported with its true value.
    name : str
        For reports.
    terms : tuple, optional
        Filled by the constructors; by default one term, ``(A, B, c)`` as given.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> E = QuadraticEnergy(sp.identity(2), np.ones((2, 3)), 6.0)      # ||X - 1||^2
    >>> E.value(np.ones((2, 3))), E.gradient(np.zeros((2, 3))).tolist()[0]
    (0.0, [-2.0, -2.0, -2.0])
    """

    A: sp.csr_matrix
    B: np.ndarray | None = None
    c: float = 0.0
    name: str = ""
    terms: tuple = ()

    def __post_init__(self):
        self._validate(check_symmetry=True)

    @classmethod
    def _symmetric(cls, A, B, c, *, name: str, terms: tuple) -> "QuadraticEnergy":
        """The energy of an ``A`` symmetric by construction (a sum or multiple of checked
        operators, ``S^T W S`` symmetrised): validated like any other, without comparing
        ``A`` with ``A^T`` again (on the fitting's 120k unknowns that costs 8 ms a time)."""
        new = object.__new__(cls)
        for key, value in (("A", A), ("B", B), ("c", c), ("name", name), ("terms", terms)):
            object.__setattr__(new, key, value)
        new._validate(check_symmetry=False)
        return new

    def _validate(self, *, check_symmetry: bool) -> None:
        A = _sparse_square(self.A, "QuadraticEnergy.A")
        if check_symmetry:
            _check_symmetric(A, "QuadraticEnergy.A")
        B = np.zeros((A.shape[0], 3)) if self.B is None else np.asarray(self.B, dtype=np.float64)
        if B.ndim != 2 or B.shape[0] != A.shape[0]:
            raise WorkbenchError(f"QuadraticEnergy.B: expected shape ({A.shape[0]}, d), got {B.shape}")
        if not np.all(np.isfinite(B)):
            raise WorkbenchError("QuadraticEnergy.B: non-finite values")
        c = float(self.c)
        if not np.isfinite(c):
            raise WorkbenchError(f"QuadraticEnergy.c: expected a finite number, got {c}")
        B = _frozen(B)
        terms = tuple(self.terms) or (_ExpandedTerm(A, B, c, self.name),)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "c", c)
        object.__setattr__(self, "terms", terms)

    @classmethod
    def least_squares(cls, S, T, *, weights=None, name: str = "") -> "QuadraticEnergy":
        """``E(X) = sum_k w_k ||(S X)_k - T_k||^2``: ``A = S^T W S``, ``B = S^T W T``, ``c = sum_k w_k ||T_k||^2``.

        Parameters
        ----------
        S : (K, n) sparse or dense float64
            Selects or combines vertices (landmark rows with barycentric
            entries, the identity, ``Lap = M^-1 L``).
        T : (K, d) float64
            Targets.
        weights : (K,) float64, optional, keyword-only
            Non-negative; 1 by default.

        Examples
        --------
        >>> import numpy as np, scipy.sparse as sp
        >>> S = sp.csr_matrix(([1.0], ([0], [1])), shape=(1, 3))        # picks vertex 1
        >>> E = QuadraticEnergy.least_squares(S, [[1.0, 2.0, 3.0]], weights=[2.0])
        >>> E.value(np.zeros((3, 3)))
        28.0
        """
        S = sp.csr_matrix(S, dtype=np.float64)
        w = np.ones(S.shape[0]) if weights is None else weights
        term = LeastSquaresTerm(S, T, w, name=name)
        A, B, c = term.expanded()                   # symmetrised by expanded()
        return cls._symmetric(A, B, c, name=name, terms=(term,))

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def dim(self) -> int:
        return self.B.shape[1]

    def _check_x(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.shape != self.B.shape:
            raise WorkbenchError(f"{self.name or 'energy'}: expected X of shape {self.B.shape}, got {X.shape}")
        return X

    def value(self, X) -> float:
        """``E(X)``."""
        return self.value_and_gradient(X)[0]

    def gradient(self, X) -> np.ndarray:
        """``(n, d)``: ``2 (A X - B)``."""
        return self.value_and_gradient(X)[1]

    def value_and_gradient(self, X) -> tuple[float, np.ndarray]:
        """``(E(X), 2 (A X - B))``, summed over the terms."""
        X = self._check_x(X)
        value, grad = 0.0, np.zeros_like(X)
        for term in self.terms:
            v, g = term.value_and_gradient(X)
            value += v
            grad += g
        return value, grad

    def term_values(self, X) -> dict:
        """``{name: value}`` of every term at ``X``, in order.

        Unnamed terms appear as ``"term <i>"``; a repeated name gets ``" #<i>"`` appended.
        """
        X = self._check_x(X)
        out = {}
        for i, term in enumerate(self.terms):
            key = term.name or f"term {i}"
            out[key if key not in out else f"{key} #{i}"] = term.value_and_gradient(X)[0]
        return out

    def __add__(self, other: "QuadraticEnergy") -> "QuadraticEnergy":
        if not isinstance(other, QuadraticEnergy):
            return NotImplemented
        if other.B.shape != self.B.shape:
            raise WorkbenchError(f"QuadraticEnergy: cannot add energies of X shapes {self.B.shape} "
                                 f"and {other.B.shape}")
        name = " + ".join(n for n in (self.name, other.name) if n)
        return QuadraticEnergy._symmetric(self.A + other.A, self.B + other.B, self.c + other.c, name=name,
                                          terms=self.terms + other.terms)

    def with_linear_part(self, B, c: float, *, terms: tuple, name: str | None = None) -> "QuadraticEnergy":
        """The energy with the same operator ``A`` (not re-checked), a new ``B``, ``c`` and terms.

        For outer iterations that only move targets (closest points, previous
        iterates): the terms must expand to this ``A``, which the caller vouches
        for; keeping the very same ``A`` object lets :func:`minimize_lbfgs`
        recognise a preconditioner made from it.
        """
        new = object.__new__(QuadraticEnergy)
        B = np.asarray(B, dtype=np.float64)
        if B.shape != self.B.shape:
            raise WorkbenchError(f"{self.name or 'energy'}: expected B of shape {self.B.shape}, got {B.shape}")
        if not np.all(np.isfinite(B)) or not np.isfinite(c):
            raise WorkbenchError(f"{self.name or 'energy'}: non-finite linear part")
        for key, value in (("A", self.A), ("B", _frozen(B)), ("c", float(c)),
                           ("name", self.name if name is None else name), ("terms", tuple(terms))):
            object.__setattr__(new, key, value)
        return new

    def scaled(self, weight: float) -> "QuadraticEnergy":
        """``weight * E`` (``weight >= 0``)."""
        weight = float(weight)
        if not np.isfinite(weight) or weight < 0:
            raise WorkbenchError(f"QuadraticEnergy.scaled: expected a weight >= 0, got {weight}")
        return QuadraticEnergy._symmetric(self.A * weight, self.B * weight, self.c * weight, name=self.name,
                                          terms=tuple(t.scaled(weight) for t in self.terms))

    def __rmul__(self, weight: float) -> "QuadraticEnergy":
        return self.scaled(weight)


# --------------------------------------------------------------- factorisation
class Factor:
    """A sparse Cholesky-type factorisation ``A = R^T R`` with ``R = sqrt(D) L^T P``.

    ``P`` is the fill-reducing permutation (``(P x)[i] = x[perm[i]]``), ``L``
    unit lower triangular and ``D`` positive diagonal. Use :func:`factorize`
    to make one.

    Attributes
    ----------
    method : str
        ``"cholmod"`` or ``"splu"``.
    n : int
        Size of ``A``.
    seconds : float
        Time the factorisation took.
    """

    method = ""

    def __init__(self, A: sp.csr_matrix, perm: np.ndarray, D: np.ndarray, seconds: float):
        self.n = A.shape[0]
        self.seconds = float(seconds)
        self._A = A
        self._perm = np.asarray(perm, dtype=np.int64)
        self._inverse_perm = np.argsort(self._perm)
        self._sqrt_d = np.sqrt(D)[:, None]

    def __repr__(self) -> str:
        return f"Factor(method={self.method!r}, n={self.n}, seconds={self.seconds:.3f})"

    @property
    def A(self) -> sp.csr_matrix:
        """The factorised matrix."""
        return self._A

    def refactorized(self, A) -> "Factor":
        """A factor of `A`, which has this matrix's sparsity pattern: CHOLMOD reuses the
        ordering and symbolic analysis (only the numeric factorisation is redone)."""
        return factorize(A, method=self.method)

    def remember(self, X, Y) -> None:
        """Record that ``Y = R X``, known to the caller (a linear combination of earlier solves'
        results, say): :func:`minimize_lbfgs` started at ``X`` then skips :meth:`apply_R`."""
        X, Y = np.array(X, dtype=np.float64), np.array(Y, dtype=np.float64)
        if X.shape != Y.shape or X.ndim != 2 or X.shape[0] != self.n:
            raise WorkbenchError(f"Factor.remember: expected two ({self.n}, d) arrays, got {X.shape} and {Y.shape}")
        self._last = (X, Y)

    def image_of(self, X) -> np.ndarray | None:
        """``R X`` if it is known without a solve (``X`` is the last solve's result or was
        :meth:`remember`-ed), else None."""
        memo = getattr(self, "_last", None)
        X = np.asarray(X)
        if memo is not None and memo[0].shape == X.shape and np.array_equal(memo[0], X):
            return memo[1]
        return None

    def _check(self, X, what: str) -> tuple[np.ndarray, bool]:
        X = np.asarray(X, dtype=np.float64)
        vector = X.ndim == 1
        X2 = X[:, None] if vector else X
        if X2.ndim != 2 or X2.shape[0] != self.n:
            raise WorkbenchError(f"Factor.{what}: expected {self.n} rows, got shape {X.shape}")
        return np.ascontiguousarray(X2), vector

    def apply_R(self, X) -> np.ndarray:
        """``(n, d)``: ``R X`` (the change of variables ``Y = R X``)."""
        X, vector = self._check(X, "apply_R")
        Y = self.solve_Rt(self._A @ X)              # R X = R^-T (R^T R) X, without forming L
        return Y[:, 0] if vector else Y

    def solve_R(self, Y) -> np.ndarray:
        """``(n, d)``: ``R^-1 Y`` (back from the preconditioned variables)."""
        Y, vector = self._check(Y, "solve_R")
        X = self._solve_Lt(Y / self._sqrt_d)[self._inverse_perm]
        return X[:, 0] if vector else X

    def solve_Rt(self, G) -> np.ndarray:
        """``(n, d)``: ``R^-T G`` (a gradient in ``X`` to one in ``Y``)."""
        G, vector = self._check(G, "solve_Rt")
        Z = self._solve_L(G[self._perm]) / self._sqrt_d
        return Z[:, 0] if vector else Z

    def solve(self, B) -> np.ndarray:
        """``(n, d)``: ``A^-1 B``."""
        return self.solve_R(self.solve_Rt(B))

    def _solve_L(self, B: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _solve_Lt(self, B: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class _CholmodFactor(Factor):
    method = "cholmod"

    def __init__(self, A: sp.csr_matrix):
        from sksparse.cholmod import cholesky
        start = time.perf_counter()
        factor = _cholmod_call(lambda M: cholesky(M, ordering_method="amd", mode="simplicial"), A)
        self._setup(A, factor, start)

    def _setup(self, A, factor, start):
        D = factor.D()                               # simplicial mode: the factor is L D L^T
        seconds = time.perf_counter() - start
        _check_pivots(D)
        self._cholmod = factor
        Factor.__init__(self, A, factor.P(), D, seconds)

    def refactorized(self, A) -> "Factor":
        A = _sparse_square(A, "refactorized")
        same_pattern = (A.shape == self._A.shape and A.nnz == self._A.nnz
                        and np.array_equal(A.indptr, self._A.indptr) and np.array_equal(A.indices, self._A.indices))
        if not same_pattern:
            return factorize(A, method="cholmod")
        _check_symmetric(A, "refactorized")
        start = time.perf_counter()
        factor = _cholmod_call(self._cholmod.cholesky, A)         # the same ordering and analysis
        new = object.__new__(_CholmodFactor)
        new._setup(A, factor, start)
        return new

    def solve(self, B) -> np.ndarray:
        """``(n, d)``: ``A^-1 B`` (CHOLMOD's own solve)."""
        B, vector = self._check(B, "solve")
        X = self._cholmod.solve_A(B)
        return X[:, 0] if vector else X

    def _solve_L(self, B):
        return self._cholmod.solve_L(B, use_LDLt_decomposition=True)

    def _solve_Lt(self, B):
        return self._cholmod.solve_Lt(B, use_LDLt_decomposition=True)


class _SpluFactor(Factor):
    method = "splu"

    def __init__(self, A: sp.csr_matrix):
        start = time.perf_counter()
        try:
            lu = spla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options=dict(SymmetricMode=True))
        except RuntimeError as exc:
            raise WorkbenchError(f"factorize: the matrix is singular ({exc}); add a term that pins "
                                 "the null space (e.g. a mass or landmark term)") from None
        if not np.array_equal(lu.perm_r, lu.perm_c):
            raise WorkbenchError("factorize: SuperLU pivoted off the diagonal, so the matrix is not "
                                 "symmetric positive definite")
        D = lu.U.diagonal()
        _check_pivots(D)
        self._lu = lu
        self._L = sp.csr_matrix(lu.L)
        self._U = sp.csr_matrix(lu.U)
        seconds = time.perf_counter() - start
        # SuperLU: A[q][:, q] = L U with q = argsort(perm_c), and U = D L^T for an SPD matrix.
        super().__init__(A, np.argsort(lu.perm_c), D, seconds)

    def solve(self, B) -> np.ndarray:
        """``(n, d)``: ``A^-1 B`` (SuperLU's own solve)."""
        B, vector = self._check(B, "solve")
        X = self._lu.solve(B)
        return X[:, 0] if vector else X

    def _solve_L(self, B):
        return spla.spsolve_triangular(self._L, B, lower=True, unit_diagonal=True)

    def _solve_Lt(self, B):
        # L^T = D^-1 U, so L^-T B = U^-1 (D B)
        return spla.spsolve_triangular(self._U, B * self._sqrt_d ** 2, lower=False)


def _cholmod_call(factorise: Callable, A: sp.csr_matrix):
    """``factorise(A as CSC)``, CHOLMOD's refusal of a matrix that is not positive definite as a
    WorkbenchError."""
    from sksparse.cholmod import CholmodError
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")              # CholmodTypeConversionWarning
            return factorise(_as_csc(A))
    except CholmodError as exc:
        raise WorkbenchError(f"factorize: the matrix is not positive definite ({exc}); "
                             "add a term that pins the null space (e.g. a mass or landmark term)") from None


def _as_csc(A: sp.csr_matrix) -> sp.csc_matrix:
    """A symmetric CSR matrix as CSC without converting: its CSR arrays are the CSC arrays of
    ``A^T``, which is ``A`` (to rounding; :func:`factorize` has checked the symmetry)."""
    return sp.csc_matrix((A.data, A.indices, A.indptr), shape=A.shape)


def _check_pivots(D: np.ndarray) -> None:
    """Pivots must be positive and, relative to the largest, above 1e-13: the pivots of an SPD
    matrix lie between its extreme eigenvalues, so a smaller one means a condition number
    beyond what double precision can solve (in practice: a null space rounded to tiny pivots)."""
    bad = np.flatnonzero(~(D > 0))
    if not len(bad) and D.min() <= _SINGULAR_PIVOT * D.max():
        k = int(np.argmin(D))
        raise WorkbenchError(f"factorize: the matrix is numerically singular (pivot {D[k]:.3g} at position {k} "
                             f"of the ordering, the largest is {D.max():.3g}); add a term that pins the null "
                             "space (e.g. a mass or landmark term)")
    if len(bad):
        raise WorkbenchError(f"factorize: the matrix is not positive definite ({len(bad)} pivots <= 0, "
                             f"the first at position {int(bad[0])} of the ordering); add a term that "
                             "pins the null space (e.g. a mass or landmark term)")


def _have_cholmod() -> bool:
    try:
        import sksparse.cholmod  # noqa: F401
    except ImportError:
        return False
    return True


def factorize(A, *, method: str = "auto") -> Factor:
    """Factorise a sparse symmetric positive definite matrix as ``A = R^T R``.

    Parameters
    ----------
    A : (n, n) sparse float64
        Symmetric positive definite.
    method : {"auto", "cholmod", "splu"}, keyword-only
        ``"cholmod"``: CHOLMOD through scikit-sparse (simplicial ``LDL^T``, AMD
        ordering), the fastest measured; ``"splu"``: SuperLU in symmetric mode
        without pivoting (``U = D L^T``), ``MMD_AT_PLUS_A`` ordering;
        ``"auto"``: CHOLMOD when scikit-sparse is installed, else splu.

    Returns
    -------
    Factor
        With ``solve``, ``apply_R``, ``solve_R``, ``solve_Rt``.

    Raises
    ------
    WorkbenchError
        Not square, not symmetric, non-finite, not positive definite, or the
        method is unknown or not installed.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> A = sp.csr_matrix([[4.0, 1.0], [1.0, 3.0]])
    >>> f = factorize(A, method="splu")
    >>> R = f.apply_R(np.eye(2))
    >>> bool(np.allclose(R.T @ R, A.toarray())), bool(np.allclose(A @ f.solve([1.0, 2.0]), [1, 2]))
    (True, True)
    """
    if method not in FACTORIZATION_METHODS:
        raise WorkbenchError(f"factorize: unknown method {method!r}, expected one of {FACTORIZATION_METHODS}")
    A = _sparse_square(A, "factorize")
    _check_symmetric(A, "factorize")
    if method == "auto":
        method = "cholmod" if _have_cholmod() else "splu"
    if method == "cholmod":
        if not _have_cholmod():
            raise WorkbenchError("factorize: method 'cholmod' needs scikit-sparse "
                                 "(pip install scikit-sparse==0.4.16, with Debian's libsuitesparse-dev)")
        return _CholmodFactor(A)
    return _SpluFactor(A)


# ---------------------------------------------------------------------- solves
_RESULT_NAMES = {
    nlopt.SUCCESS: "SUCCESS", nlopt.STOPVAL_REACHED: "STOPVAL_REACHED", nlopt.FTOL_REACHED: "FTOL_REACHED",
    nlopt.XTOL_REACHED: "XTOL_REACHED", nlopt.MAXEVAL_REACHED: "MAXEVAL_REACHED",
    nlopt.MAXTIME_REACHED: "MAXTIME_REACHED", nlopt.FAILURE: "FAILURE", nlopt.INVALID_ARGS: "INVALID_ARGS",
    nlopt.OUT_OF_MEMORY: "OUT_OF_MEMORY", nlopt.ROUNDOFF_LIMITED: "ROUNDOFF_LIMITED",
    nlopt.FORCED_STOP: "FORCED_STOP",
}
_CONVERGED = (nlopt.SUCCESS, nlopt.STOPVAL_REACHED, nlopt.FTOL_REACHED, nlopt.XTOL_REACHED)


@dataclass(frozen=True, eq=False)
class SolveInfo:
    """How a solve went.

    Attributes
    ----------
    stage : str
        The caller's label (in error messages too).
    method : str
        ``"direct:<factor>"``, ``"lbfgs"`` or ``"lbfgs+<factor>"``.
    energy : float
        Energy of the returned ``X``.
    iterations : int
        Evaluations that lowered the best energy so far (L-BFGS accepted steps;
        nlopt does not expose its own counter); 1 for a direct solve.
    evaluations : int
        Energy-and-gradient evaluations.
    seconds : float
        Wall time, factorisation included.
    energies : (evaluations,) float64
        The energy at every evaluation, in order.
    result : int
        nlopt's result code (``nlopt.SUCCESS`` for a direct solve).
    result_name : str
        Its name, e.g. ``"FTOL_REACHED"``, ``"MAXEVAL_REACHED"``.
    converged : bool
        A tolerance was met, or the line search stopped (``FAILURE``,
        ``ROUNDOFF_LIMITED``) with the gradient below ``gtol_rel``.
    gradient_norm : float
        ``||grad||`` at ``X`` in the optimiser's variables, relative to the
        starting point's.
    factor_seconds : float
        Part of ``seconds`` spent factorising (0 when a factor was passed in).
    """

    stage: str
    method: str
    energy: float
    iterations: int
    evaluations: int
    seconds: float
    energies: np.ndarray
    result: int
    result_name: str
    converged: bool
    gradient_norm: float = 0.0
    factor_seconds: float = 0.0


def solve_direct(energy: QuadraticEnergy, *, factor: Factor | None = None, method: str = "auto",
                 refine: int = 0, stage: str = "direct solve") -> tuple[np.ndarray, SolveInfo]:
    """The exact minimiser of a quadratic energy: ``A X = B`` by a sparse factorisation.

    Parameters
    ----------
    energy : QuadraticEnergy
        With ``A`` positive definite.
    factor : Factor, optional, keyword-only
        A factorisation of ``energy.A`` to reuse; made here otherwise.
    method : str, keyword-only
        :func:`factorize`'s method when no factor is given.
    refine : int, keyword-only
        Steps of iterative refinement ``X += A^-1 (B - A X)`` (one extra solve
        each). Measured on the body's fairing problem (condition number ~1e9)
        it changes the energy by less than 1e-14 relative, so none by default.
    stage : str, keyword-only
        Names the solve in errors and in the info.

    Returns
    -------
    X : (n, d) float64
    info : SolveInfo

    Raises
    ------
    WorkbenchError
        ``A`` singular or not positive definite, a factor of the wrong size, or
        a non-finite solution.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> E = QuadraticEnergy(sp.identity(2) * 2.0, np.ones((2, 3)))
    >>> X, info = solve_direct(E)
    >>> X[0].round(12).tolist(), round(info.energy, 12)
    ([0.5, 0.5, 0.5], -3.0)
    """
    if not isinstance(energy, QuadraticEnergy):
        raise WorkbenchError(f"{stage}: expected a QuadraticEnergy, got {type(energy).__name__}")
    start = time.perf_counter()
    try:
        if factor is None:
            factor = factorize(energy.A, method=method)
            factor_seconds = factor.seconds
        else:
            factor_seconds = 0.0
            if factor.n != energy.n:
                raise WorkbenchError(f"factor of size {factor.n} for an energy of size {energy.n}")
    except WorkbenchError as exc:
        raise WorkbenchError(f"{stage}: {exc.message}") from None
    X = factor.solve(energy.B)
    for _ in range(refine):                      # iterative refinement: the operators are ill-conditioned
        X = X + factor.solve(energy.B - energy.A @ X)
    if not np.all(np.isfinite(X)):
        raise WorkbenchError(f"{stage}: the direct solve gave non-finite values")
    value = energy.value(X)
    seconds = time.perf_counter() - start
    info = SolveInfo(stage=stage, method=f"direct:{factor.method}", energy=value, iterations=1,
                     evaluations=1, seconds=seconds, energies=np.array([value]), result=nlopt.SUCCESS,
                     result_name="SUCCESS", converged=True, factor_seconds=factor_seconds)
    return X, info


def change_of_variables(value_and_gradient: Callable, factor: Factor) -> Callable:
    """The energy as a function of ``Y = R X``: ``Y -> (E(R^-1 Y), R^-T grad E(R^-1 Y))``.

    Parameters
    ----------
    value_and_gradient : callable
        ``X (n, d) -> (float, (n, d))``.
    factor : Factor
        ``A0 = R^T R``; for ``E`` with Hessian ``2 A`` the new Hessian is
        ``2 R^-T A R^-1`` (``2 I`` when ``A = A0``).

    Returns
    -------
    callable
        ``Y (n, d) -> (float, (n, d))``.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> A = sp.csr_matrix([[4.0, 1.0], [1.0, 3.0]])
    >>> E = QuadraticEnergy(A, np.ones((2, 1)))
    >>> f = factorize(A, method="splu")
    >>> g = change_of_variables(E.value_and_gradient, f)
    >>> Y = f.apply_R(np.ones((2, 1)))
    >>> bool(np.isclose(g(Y)[0], E.value(np.ones((2, 1)))))
    True
    """
    def in_y(Y):
        value, G = value_and_gradient(factor.solve_R(Y))
        return value, factor.solve_Rt(G)
    return in_y


def _quadratic_in_y(energy: QuadraticEnergy, factor: Factor) -> Callable:
    """``E`` in ``Y = R X`` when ``factor`` factorises ``energy.A`` itself: ``||Y - R^-T B||^2 + E*``.

    ``tr(X^T A X) = ||Y||^2`` exactly, so value and gradient (``2 (Y - R^-T B)``)
    need no solve per evaluation; ``E* = c - ||R^-T B||^2`` is only a constant.
    """
    Bt = factor.solve_Rt(energy.B)
    floor = energy.c - float(np.einsum("ij,ij->", Bt, Bt))

    def in_y(Y):
        D = Y - Bt
        return float(np.einsum("ij,ij->", D, D)) + floor, 2.0 * D
    return in_y


_UNIT = 2.0 ** -0.5


def _unit_hessian(objective: Callable, back: Callable, y0: np.ndarray) -> tuple[Callable, Callable, np.ndarray]:
    """The objective in ``Z = sqrt(2) Y``: an energy whose Hessian in ``Y`` is ``2 I`` (exactly
    when the preconditioner factorises its operator) has Hessian ``I`` in ``Z``, so L-BFGS's
    first step, ``-gradient``, is the Newton step: two evaluations instead of three per solve."""
    def in_z(Z):
        value, G = objective(_UNIT * Z)
        return value, _UNIT * G
    return in_z, (lambda Z: back(_UNIT * Z)), y0 / _UNIT


class _Tracker:
    """Wraps the objective for nlopt: records energies and the best point, refuses NaN."""

    def __init__(self, value_and_gradient, shape, stage, callback, back):
        self.value_and_gradient = value_and_gradient
        self.shape = shape
        self.stage = stage
        self.callback = callback
        self.back = back                     # optimiser variables -> X
        self.energies: list[float] = []
        self.best = np.inf
        self.best_z = None
        self.best_grad_norm = np.inf
        self.first_grad_norm = None
        self.improvements = 0
        self.user_error: BaseException | None = None
        self.stop_requested = False
        self.opt = None

    def __call__(self, z, grad):
        try:
            return self._evaluate(z, grad)
        except BaseException as exc:          # nlopt may re-raise it or turn it into a code: keep it
            if self.user_error is None:
                self.user_error = exc
            self.opt.force_stop()
            raise

    def _evaluate(self, z, grad):
        Z = z.reshape(self.shape)
        value, G = self.value_and_gradient(Z)
        value = float(value)
        G = np.asarray(G, dtype=np.float64)
        k = len(self.energies)
        if G.shape != self.shape:
            raise WorkbenchError(f"{self.stage}: the gradient has shape {G.shape}, expected {self.shape} "
                                 f"(evaluation {k})")
        if not np.isfinite(value) or not np.all(np.isfinite(G)):
            what = "energy" if not np.isfinite(value) else "gradient"
            raise WorkbenchError(f"{self.stage}: non-finite {what} at evaluation {k} "
                                 f"(iteration {self.improvements})")
        self.energies.append(value)
        gnorm = float(np.sqrt(np.einsum("ij,ij->", G, G)))     # not BLAS: its idle threads slow nlopt
        if self.first_grad_norm is None:
            self.first_grad_norm = gnorm
        if value < self.best:
            self.best, self.best_z, self.best_grad_norm = value, z.copy(), gnorm
            self.improvements += 1
        if grad.size:
            grad[:] = G.ravel()
        if self.callback is not None and self.callback(k, value, self.back(Z)):
            self.stop_requested = True
            self.opt.force_stop()
        return value

    def relative_gradient(self) -> float:
        return self.best_grad_norm / max(self.first_grad_norm or 0.0, np.finfo(float).tiny)


def _released(z, grad):
    """The objective a kept optimiser holds between solves (it never runs)."""
    raise WorkbenchError("L-BFGS: a kept optimiser ran without an objective")


NLOPT_MAX_VARIABLES = 2_147_483_647 // 999
"""The most variables one nlopt ``LD_LBFGS`` solve can take: 2149633 (nlopt 2.11). Luksan's PLIS,
which nlopt runs for it, sets its restart counter to ``-999 * n`` in a C ``int``; beyond this ``n``
that overflows and the solve fails at its first step (``FAILURE`` after one evaluation). A fairing of a
source and a target of more than 716544 vertices together, or the fitting of a source of more than
about 239000 vertices (unknowns: vertices and fourth vertices, times 3 coordinates), is larger;
:func:`minimize_lbfgs` then solves the coordinates one at a time."""


def _column(objective: Callable, back: Callable, Z: np.ndarray, col: int) -> tuple[Callable, Callable]:
    """`objective` and `back` as functions of column `col` of ``Z`` (an ``(n, 1)`` array), the other
    columns held at ``Z``'s (which the caller updates as each column is solved)."""
    def embed(zc):
        W = Z.copy()
        W[:, col] = zc[:, 0]
        return W

    def objective_col(zc):
        value, G = objective(embed(zc))
        return value, np.asarray(G)[:, col:col + 1]
    return objective_col, (lambda zc: back(embed(zc)))


def minimize_lbfgs(value_and_gradient: Callable, X0, *, preconditioner: Factor | None = None,
                   ftol_rel: float = 1e-12, xtol_rel: float = 0.0, maxeval: int = 10_000,
                   memory: int | None = None, gtol_rel: float = 1e-6, stage: str = "L-BFGS",
                   callback: Callable | None = None) -> tuple[np.ndarray, SolveInfo]:
    """Minimise a smooth energy with nlopt's L-BFGS (``LD_LBFGS``), optionally preconditioned.

    Parameters
    ----------
    value_and_gradient : callable or QuadraticEnergy
        ``X (n, d) -> (float, (n, d))``: the energy and its analytic gradient.
        A :class:`QuadraticEnergy` whose ``A`` is the very matrix `preconditioner`
        factorises is evaluated in closed form in the preconditioned variables
        (``||Y - R^-T B||^2`` plus a constant: no solve per evaluation, only one
        to map the result back), which is what the fitting's outer iterations use.
    X0 : (n, d) array_like of float
        Starting point (not modified).
    preconditioner : Factor, keyword-only, optional
        ``A0 = R^T R`` of a fixed operator close to the energy's Hessian / 2;
        L-BFGS then optimises over ``Y = R X`` (:func:`change_of_variables`).
    ftol_rel, xtol_rel : float, keyword-only
        nlopt's relative tolerances on the energy and on the variables (``0``
        disables one). ``ftol_rel`` compares energy changes with the energy
        itself, so keep the energy's constant term (``QuadraticEnergy.c``).
    maxeval : int, keyword-only
        Cap on evaluations; reaching it is not an error (``converged=False``):
        the thesis' early-stopped fairing uses it on purpose. Where the
        coordinates are solved one at a time (below), the cap is per coordinate.
    memory : int, keyword-only, optional
        L-BFGS vector storage (nlopt's heuristic by default).
    gtol_rel : float, keyword-only
        When nlopt's line search gives up (``ROUNDOFF_LIMITED``, or the generic
        ``FAILURE`` its L-BFGS reports for it), the result is accepted if the
        gradient has dropped to ``gtol_rel`` times its starting norm (in the
        optimiser's variables), else it is an error.
    stage : str, keyword-only
        Names the solve in the info and in errors.
    callback : callable, keyword-only, optional
        ``callback(evaluation, energy, X)`` after every evaluation; a true
        return value stops the solve (``FORCED_STOP``, not an error).

    Returns
    -------
    X : (n, d) float64
        The best point evaluated (a new array).
    info : SolveInfo

    Raises
    ------
    WorkbenchError
        A NaN or infinite energy or gradient, an nlopt failure code, or a
        roundoff stop far from a minimum, naming `stage` and the iteration;
        more than :data:`NLOPT_MAX_VARIABLES` variables in an energy that is not
        a :class:`QuadraticEnergy`.

    Notes
    -----
    One nlopt solve takes at most :data:`NLOPT_MAX_VARIABLES` variables. A
    :class:`QuadraticEnergy` with more (a dense scan's fairing) is separable by
    column, ``E(X) = sum_d (x_d^T A x_d - 2 b_d^T x_d) + c``, and so is its
    change of variables, which acts on the rows: its columns are then solved one
    after the other, each holding the others at their latest values, which
    reaches the same minimum. The info sums their evaluations.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> E = QuadraticEnergy(sp.diags([1.0, 100.0]), np.ones((2, 3)), 0.0)
    >>> X, info = minimize_lbfgs(E.value_and_gradient, np.zeros((2, 3)))
    >>> bool(np.allclose(X[:, 0], [1.0, 0.01])), info.converged
    (True, True)
    """
    X0 = np.array(X0, dtype=np.float64)
    # X0 = the last solve's result (or a remembered point): its Y is known
    known_y = preconditioner.image_of(X0) if preconditioner is not None else None
    if X0.ndim != 2 or X0.size == 0:
        raise WorkbenchError(f"{stage}: X0: expected shape (n, d), got {X0.shape}")
    if not np.all(np.isfinite(X0)):
        raise WorkbenchError(f"{stage}: X0 has non-finite values")
    if preconditioner is not None and preconditioner.n != X0.shape[0]:
        raise WorkbenchError(f"{stage}: preconditioner of size {preconditioner.n} for X0 of {X0.shape[0]} rows")
    start = time.perf_counter()
    quadratic = isinstance(value_and_gradient, QuadraticEnergy)
    if quadratic and value_and_gradient.B.shape != X0.shape:
        raise WorkbenchError(f"{stage}: X0 of shape {X0.shape} for an energy of shape {value_and_gradient.B.shape}")
    if preconditioner is None:
        objective = value_and_gradient.value_and_gradient if quadratic else value_and_gradient
        back, z0 = (lambda Z: Z), X0
        method = "lbfgs"
    elif quadratic and preconditioner.A is value_and_gradient.A:
        objective = _quadratic_in_y(value_and_gradient, preconditioner)
        back = preconditioner.solve_R
        z0 = known_y if known_y is not None else preconditioner.apply_R(X0)
        method = f"lbfgs+{preconditioner.method}"
    else:
        if quadratic:
            value_and_gradient = value_and_gradient.value_and_gradient
        objective = change_of_variables(value_and_gradient, preconditioner)
        back, z0 = preconditioner.solve_R, preconditioner.apply_R(X0)
        method = f"lbfgs+{preconditioner.method}"
    if preconditioner is not None:
        objective, back, z0 = _unit_hessian(objective, back, z0)
    columns = [None]                                  # None: one solve over every variable
    if X0.size > NLOPT_MAX_VARIABLES:
        if not quadratic or X0.shape[0] > NLOPT_MAX_VARIABLES:
            what = (f"{X0.shape[0]} rows" if quadratic else
                    "an energy that is not a QuadraticEnergy (so not known to be separable by column)")
            raise WorkbenchError(f"{stage}: {X0.size} variables, more than nlopt's L-BFGS takes in one solve "
                                 f"({NLOPT_MAX_VARIABLES}), and {what}; decimate the mesh")
        columns = list(range(X0.shape[1]))
    Z = np.array(z0, dtype=np.float64).reshape(X0.shape)
    trackers, results = [], []
    # a preconditioner serves every outer iteration of a fit: its optimiser is made once (nlopt's
    # set-up of a 120k-variable LD_LBFGS costs 2 ms of the 13 ms a fitting solve spends in nlopt);
    # popped while in use, so two threads never share one
    opt = preconditioner.__dict__.pop("_nlopt", None) if preconditioner is not None else None
    try:
        for col in columns:
            if col is None:
                f, f_back, shape, where = objective, back, X0.shape, stage
            else:
                (f, f_back), shape = _column(objective, back, Z, col), (X0.shape[0], 1)
                where = f"{stage}, coordinate {col}"
            tracker = _Tracker(f, shape, where, callback, f_back)
            size = int(np.prod(shape))
            if opt is None or opt.get_dimension() != size:
                opt = nlopt.opt(nlopt.LD_LBFGS, size)
            tracker.opt = opt
            opt.set_min_objective(tracker)
            opt.set_ftol_rel(float(ftol_rel))
            opt.set_xtol_rel(float(xtol_rel))
            opt.set_maxeval(int(maxeval))
            opt.set_vector_storage(0 if memory is None else int(memory))        # 0: nlopt's heuristic
            try:
                result = _run(opt, tracker, (Z if col is None else Z[:, col]).ravel(), where, gtol_rel)
            finally:
                # break the cycle opt -> objective (tracker) -> opt: the garbage collector cannot free
                # nlopt's C++ object through it, which kept ~750 MB per MakeHuman transfer alive; a kept
                # optimiser lets go of the objective too (it holds the energy and the preconditioner)
                tracker.opt = None
                opt.set_min_objective(_released)
            if tracker.best_z is None:
                raise WorkbenchError(f"{where}: nlopt stopped before evaluating the energy (result {result})")
            if col is None:
                Z = tracker.best_z.reshape(X0.shape)
            else:
                Z[:, col] = tracker.best_z
            trackers.append(tracker)
            results.append(result)
            if result == nlopt.FORCED_STOP:           # the callback asked to stop: not the other columns
                break
    finally:
        if preconditioner is not None and opt is not None:
            preconditioner._nlopt = opt
    X = np.array(back(Z))
    if not np.all(np.isfinite(X)):
        raise WorkbenchError(f"{stage}: non-finite solution at iteration {sum(t.improvements for t in trackers)}")
    if preconditioner is not None:
        # an outer iteration restarting from this X need not map it into Y again (one solve saved)
        preconditioner._last = (X.copy(), _UNIT * Z)
    ok = [r in _CONVERGED or r in (nlopt.FAILURE, nlopt.ROUNDOFF_LIMITED) for r in results]
    result = next((r for r, good in zip(results, ok) if not good), results[-1])
    last = trackers[-1]
    energies = np.concatenate([np.array(t.energies) for t in trackers])
    info = SolveInfo(stage=stage, method=method, energy=last.best, iterations=sum(t.improvements for t in trackers),
                     evaluations=len(energies), seconds=time.perf_counter() - start, energies=energies,
                     result=int(result), result_name=_RESULT_NAMES.get(result, str(result)),
                     converged=bool(all(ok)) and len(results) == len(columns),
                     gradient_norm=max(t.relative_gradient() for t in trackers))
    return X, info


def _run(opt, tracker: _Tracker, z0: np.ndarray, stage: str, gtol_rel: float) -> int:
    """``opt.optimize``, its outcome as an nlopt result code, or WorkbenchError.

    nlopt's L-BFGS reports a line search that cannot make progress as
    ``FAILURE`` or ``ROUNDOFF_LIMITED``; near a minimum that is roundoff, so
    both are accepted when the gradient has dropped to ``gtol_rel`` of its
    starting norm, and are errors otherwise. Every other negative code is an
    error; an exception raised by the energy itself passes through unchanged.
    """
    failure = None
    try:
        opt.optimize(z0)
    except BaseException as exc:                  # nlopt raises its codes as exceptions
        failure = exc
    if tracker.user_error is not None:
        raise tracker.user_error
    code = opt.last_optimize_result()
    where = f"at iteration {tracker.improvements} ({len(tracker.energies)} evaluations)"
    if code == nlopt.FORCED_STOP and tracker.stop_requested:
        return code
    if code in (nlopt.FAILURE, nlopt.ROUNDOFF_LIMITED) and tracker.best_z is not None:
        g = tracker.relative_gradient()
        if g <= gtol_rel:
            return code
        raise WorkbenchError(f"{stage}: L-BFGS stopped ({_RESULT_NAMES[code]}) {where} with the gradient "
                             f"still at {g:.2e} of its starting norm (expected <= {gtol_rel:g})")
    if code < 0 or failure is not None:
        detail = f"{type(failure).__name__}: {failure}" if failure is not None else ""
        raise WorkbenchError(f"{stage}: nlopt failed ({_RESULT_NAMES.get(code, code)}"
                             f"{'; ' + detail if detail else ''}) {where}")
    return code


# ---------------------------------------------------------------- benchmarks
def fairing_like_problem(V, F, *, n_landmarks: int = 60, l1: float = 0.1, l2: float = 100.0,
                         proximity: float = 1.0, offset: float = 0.05, seed: int = 0,
                         preset: str = "elastiface") -> tuple[QuadraticEnergy, sp.csr_matrix]:
    """A test problem shaped like one outer iteration of the non-collapsing E_fair.

    On the mesh normalised to unit area (``operators.normalization``),

        E(X) = l1/sum(A) * tr(X^T L M^-1 L X) + l2/K * sum_k ||x_{i_k} - t_k||^2
               + proximity * sum_i A_i ||x_i - v_i||^2,

    with ``K`` landmark vertices ``i_k`` drawn at random and targets ``t_k`` =
    their positions moved by ``offset`` in random directions.

    Returns
    -------
    energy : QuadraticEnergy
        Of ``X (n, 3)``, in normalised coordinates; three least-squares terms
        (``"bilaplacian"``, ``"landmarks"``, ``"proximity"``).
    operator : (n, n) csr float64
        The mesh's fixed operator ``l1/sum(A) L M^-1 L + proximity M`` (the
        energy's ``A`` without the landmark term): what a preconditioner
        factorises once per mesh.
    """
    from .geometry.operators import laplace_beltrami, normalization, vertex_areas

    norm = normalization(V, F)
    Vn = norm.apply(V)
    areas = vertex_areas(Vn, F, preset=preset)
    n = len(Vn)
    rng = np.random.default_rng(seed)
    idx = rng.choice(n, size=min(n_landmarks, n), replace=False)
    direction = rng.normal(size=(len(idx), 3))
    targets = Vn[idx] + offset * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    S = sp.csr_matrix((np.ones(len(idx)), (np.arange(len(idx)), idx)), shape=(len(idx), n))
    smooth = QuadraticEnergy.least_squares(laplace_beltrami(Vn, F, preset=preset), np.zeros((n, 3)),
                                           weights=areas * (l1 / areas.sum()), name="bilaplacian")
    landmarks = QuadraticEnergy.least_squares(S, targets, weights=np.full(len(idx), l2 / len(idx)),
                                              name="landmarks")
    stay = QuadraticEnergy.least_squares(sp.identity(n, format="csr"), Vn, weights=proximity * areas,
                                         name="proximity")
    energy = smooth + landmarks + stay
    return energy, (smooth.A + stay.A).tocsr()
