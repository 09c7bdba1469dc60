"""Joint positions on the target (thesis section 4.2): each joint as a combination of the vertices it moves.

Every source joint ``J`` that influences vertices ``v_i`` (non-zero skin
weight ``w_i``) is written as ``sum_i c_i v_i`` with the coefficients

    c = argmin  w1 ||sum_i c_i v_i - J||^2 + w2 sum_i (c_i - w_i / sum w)^2 + w3 (sum_i c_i - 1)^2

(the thesis' joint energy). The first term reproduces the joint, the second
keeps the coefficients close to the normalised skin weights (so the joint
follows the vertices that move with it), the third makes the combination
affine (so it moves with a translation of the mesh). The same ``c`` applied
to the new source (source topology, target shape) gives the target joint.

For each joint the positions are first centred on the weighted centroid of
its vertices and divided by their weighted spread (RMS distance to that
centroid), so the weights mean the same for a finger and for the pelvis and
on every input; and ``w2`` is multiplied by the number of influenced
vertices, so it weighs a joint with 30 vertices like one with 3000
(``sum (c_i - w_i)^2`` shrinks like ``1/n``). With ``w1 = w3 = 1`` and a
small ``w2`` the joint is reproduced almost exactly by the affine
combination closest to the skin weights; a large ``w2`` pulls the joint
towards the weighted centroid of its vertices.

Joints that influence no vertex (end sites, MakeHuman's face-helper bones,
an unweighted root) are placed from their parent: ``J_t = P_t + s R (J_s - P_s)``
with ``P`` the parent joint, ``R`` the best-fit rotation of the nearest
influenced ancestor's vertices (source -> new source, weighted Kabsch; for
a root written over its children, those vertices) and
``s`` the length ratio of the parent's own bone (grandparent -> parent),
falling back to the ratio of the ancestor's vertex spreads when that bone
has no length. A root without influence is written over the vertices its
children influence, with the same energy.

Solved by nlopt L-BFGS with the analytic gradient
``2 w1 V (V^T c - J) + 2 w2 (c - w) + 2 w3 (1^T c - 1) 1``, or
(``solver="direct"``) exactly: with ``A = [sqrt(w1) V^T; sqrt(w3) 1^T]``
(4 x n) the minimum is ``c = w + A^T (A A^T + w2 I)^-1 (b - A w)``, a 4 x 4 solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import WorkbenchError
from ..model import Mesh, Skeleton
from ..skinning import joint_positions
from .base import Stage

__all__ = ["JointParams", "JointResult", "JointPlacement", "joint_energy", "joint_coefficients",
           "kabsch", "influence_sets"]


@dataclass(frozen=True)
class JointParams:
    """Weights of the joint energy and the solver.

    Attributes
    ----------
    w1 : float
        Reproduce the source joint (positions in units of the spread of its vertices).
    w2 : float
        Stay close to the normalised skin weights (times the number of influenced vertices).
    w3 : float
        Affine combination (coefficients sum to 1).
    min_weight : float
        A vertex counts as influenced by a joint when its weight exceeds this.
    solver : {"lbfgs", "direct"}
        nlopt L-BFGS with the analytic gradient, or the exact 4 x 4 solve.
    tol : float
        L-BFGS relative tolerance on the energy.
    """

    w1: float = 1.0
    w2: float = 1e-4
    w3: float = 1.0
    min_weight: float = 0.0
    solver: str = "lbfgs"
    tol: float = 1e-12

    def __post_init__(self):
        for k in ("w1", "w2", "w3"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise WorkbenchError(f"JointParams.{k}: expected a non-negative number, got {v!r}")
        if self.w2 <= 0 and self.w1 <= 0:
            raise WorkbenchError("JointParams: w1 and w2 cannot both be 0")
        if self.w2 <= 0:
            raise WorkbenchError("JointParams.w2: must be > 0 (it makes the problem well posed)")
        if not 0 <= self.min_weight < 1:
            raise WorkbenchError(f"JointParams.min_weight: expected a value in [0, 1), got {self.min_weight!r}")
        if self.solver not in ("lbfgs", "direct"):
            raise WorkbenchError(f"JointParams.solver: expected 'lbfgs' or 'direct', got {self.solver!r}")
        if not (isinstance(self.tol, (int, float)) and np.isfinite(self.tol) and self.tol >= 0):
            raise WorkbenchError(f"JointParams.tol: expected a non-negative number, got {self.tol!r}")


@dataclass(frozen=True, eq=False)
class JointResult:
    """The target's joint positions and how each was found.

    Attributes
    ----------
    positions : (J, 3) float64
        World positions of the target joints (the new source's frame).
    source_positions : (J, 3) float64
        The source's rest joint positions.
    method : (J,) str
        ``"coefficients"`` (influenced), ``"children"`` (an unweighted root
        written over its children's vertices) or ``"parent"`` (placed from the parent).
    reproduction : (J,) float64
        ``|sum c_i v_i - J|`` on the source, in input units (0 for parent-placed joints).
    evaluations : (J,) int64
        L-BFGS evaluations per joint (0 for the direct solve and parent-placed joints).
    seconds : float
    """

    positions: np.ndarray
    source_positions: np.ndarray
    method: np.ndarray
    reproduction: np.ndarray
    evaluations: np.ndarray
    seconds: float = 0.0


def influence_sets(weights, *, min_weight: float = 0.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per joint, the vertices it influences and their weights.

    Parameters
    ----------
    weights : (n, J) scipy.sparse matrix of float64
        Skin weights.
    min_weight : float, keyword-only
        Keep weights above this.

    Returns
    -------
    list of ((k,) int64, (k,) float64)
        For each of the ``J`` joints, vertex indices and weights (empty when it influences nothing).
    """
    W = sp.csc_matrix(weights)
    out = []
    for j in range(W.shape[1]):
        lo, hi = W.indptr[j], W.indptr[j + 1]
        idx, w = W.indices[lo:hi].astype(np.int64), W.data[lo:hi]
        keep = w > min_weight
        out.append((idx[keep], w[keep]))
    return out


def joint_energy(c: np.ndarray, V: np.ndarray, J: np.ndarray, w: np.ndarray, *, w1: float, w2: float,
                 w3: float) -> tuple[float, np.ndarray]:
    """The joint energy and its gradient.

    Parameters
    ----------
    c : (k,) float64
        Coefficients.
    V : (k, 3) float64
        The influenced vertices.
    J : (3,) float64
        The joint.
    w : (k,) float64
        Normalised skin weights (summing to 1).
    w1, w2, w3 : float, keyword-only
        The energy's weights (``w2`` as used, already scaled).

    Returns
    -------
    (float, (k,) float64)
        ``E(c)`` and ``dE/dc``.

    Examples
    --------
    >>> V = np.eye(3); w = np.full(3, 1 / 3)
    >>> e, g = joint_energy(w, V, w @ V, w, w1=1, w2=1, w3=1)
    >>> round(e, 12), bool(np.abs(g).max() < 1e-12)
    (0.0, True)
    """
    r = c @ V - J
    d = c - w
    s = c.sum() - 1.0
    E = w1 * (r @ r) + w2 * (d @ d) + w3 * s * s
    g = 2 * w1 * (V @ r) + 2 * w2 * d + 2 * w3 * s
    return float(E), g


def _direct(V: np.ndarray, J: np.ndarray, w: np.ndarray, w1: float, w2: float, w3: float) -> np.ndarray:
    A = np.vstack([np.sqrt(w1) * V.T, np.sqrt(w3) * np.ones(len(w))])          # (4, k)
    b = np.concatenate([np.sqrt(w1) * J, [np.sqrt(w3)]])
    y = np.linalg.solve(A @ A.T + w2 * np.eye(4), b - A @ w)
    return w + A.T @ y


def _lbfgs(V: np.ndarray, J: np.ndarray, w: np.ndarray, w1: float, w2: float, w3: float, tol: float,
           joint: str) -> tuple[np.ndarray, int]:
    """nlopt's L-BFGS on the joint energy from the skin weights, through :func:`solvers.minimize_lbfgs`
    (its handling of nlopt's stop codes: a line search that gives up at round-off near the minimum
    is accepted, any other failure is a WorkbenchError naming the joint and the iteration)."""
    from .. import solvers

    def value_and_gradient(X):
        E, g = joint_energy(X[:, 0], V, J, w, w1=w1, w2=w2, w3=w3)
        return E, g[:, None]

    c, info = solvers.minimize_lbfgs(value_and_gradient, w[:, None], ftol_rel=tol, maxeval=2000,
                                     stage=f"joint placement (joint {joint!r})")
    return c[:, 0], info.evaluations


def joint_coefficients(V, J, w, *, w1: float = 1.0, w2: float = 1e-4, w3: float = 1.0,
                       solver: str = "direct", tol: float = 1e-12, joint: str = "joint") -> tuple[np.ndarray, int]:
    """Coefficients writing one joint as a combination of its vertices (the thesis' joint energy).

    Parameters
    ----------
    V : (k, 3) float64
        Influenced vertices (centred and scaled here, see the module notes).
    J : (3,) float64
        The joint.
    w : (k,) float64
        Skin weights of the vertices (normalised here to sum 1).
    w1, w2, w3 : float, keyword-only
        The energy's weights; ``w2`` is used times ``k``.
    solver : {"direct", "lbfgs"}, keyword-only
    tol : float, keyword-only
        L-BFGS relative energy tolerance.
    joint : str, keyword-only
        The joint's name, for errors.

    Returns
    -------
    c : (k,) float64
    evaluations : int
        L-BFGS evaluations (0 for the direct solve).

    Examples
    --------
    >>> V = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> c, _ = joint_coefficients(V, np.array([0.2, 0.2, 0.2]), np.ones(4))
    >>> np.round(c @ V, 4).tolist(), round(float(c.sum()), 4)
    ([0.2, 0.2, 0.2], 1.0)
    """
    V = np.asarray(V, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0 or w.shape != (len(V),):
        raise WorkbenchError(f"joint placement: joint {joint!r}: expected V (k, 3) and w (k,), "
                             f"got {V.shape} and {w.shape}")
    J = np.asarray(J, dtype=np.float64)
    if J.shape != (3,):
        raise WorkbenchError(f"joint placement: joint {joint!r}: expected J (3,), got {J.shape}")
    if not (np.all(np.isfinite(V)) and np.all(np.isfinite(J)) and np.all(np.isfinite(w))):
        raise WorkbenchError(f"joint placement: joint {joint!r}: non-finite vertices, joint or weights")
    if w.sum() <= 0 or w.min() < 0:
        raise WorkbenchError(f"joint placement: joint {joint!r}: weights must be non-negative with a positive sum")
    w = w / w.sum()
    w2k = w2 * len(w)
    mu = w @ V
    sigma = _spread(V, w) or 1.0
    X = (V - mu) / sigma
    Jn = (np.asarray(J, dtype=np.float64) - mu) / sigma
    if solver == "direct":
        return _direct(X, Jn, w, w1, w2k, w3), 0
    return _lbfgs(X, Jn, w, w1, w2k, w3, tol, joint)


def kabsch(X: np.ndarray, Y: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """The rotation best taking centred points `X` onto centred points `Y` (weighted least squares).

    Parameters
    ----------
    X, Y : (k, 3) float64
        Corresponding points (each set centred on its own weighted centroid here).
    w : (k,) float64, optional
        Non-negative weights.

    Returns
    -------
    (3, 3) float64
        ``R`` minimising ``sum w_i ||R x_i - y_i||^2``, ``det R = +1``; identity for fewer than 2 points.

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    >>> X = np.random.default_rng(0).normal(size=(10, 3))
    >>> np.allclose(kabsch(X, X @ R.T), R)
    True
    """
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    if len(X) < 2:
        return np.eye(3)
    w = np.ones(len(X)) if w is None else np.asarray(w, dtype=np.float64)
    w = w / w.sum()
    Xc = X - w @ X
    Yc = Y - w @ Y
    H = (Xc * w[:, None]).T @ Yc
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    if d == 0:
        d = 1.0
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


def _spread(X: np.ndarray, w: np.ndarray) -> float:
    w = w / w.sum()
    Xc = X - w @ X
    return float(np.sqrt(w @ np.einsum("ij,ij->i", Xc, Xc)))


class JointPlacement(Stage):
    """``JointPlacement(**params).run(source_mesh, skeleton, weights, new_source)`` -> :class:`JointResult`.

    Parameters of ``run``
    ---------------------
    source_mesh : Mesh
        The source's bind mesh, ``n`` vertices.
    skeleton : Skeleton
        The source skeleton (rest pose = bind pose), ``J`` joints.
    weights : (n, J) scipy.sparse matrix of float64
        The source's skin weights.
    new_source : Mesh
        Source topology, target shape (``n`` vertices).
    """

    name = "joint_placement"
    version = 2
    Params = JointParams

    @staticmethod
    def compute(p: JointParams, source_mesh: Mesh, skeleton: Skeleton, weights, new_source: Mesh) -> JointResult:
        n = source_mesh.n_vertices
        if new_source.n_vertices != n:
            raise WorkbenchError(f"joint placement: the new source has {new_source.n_vertices} vertices, "
                                 f"the source {n}: it must have the source's topology")
        if not sp.issparse(weights) or weights.shape != (n, skeleton.n_joints):
            raise WorkbenchError(f"joint placement: expected sparse weights of shape ({n}, {skeleton.n_joints}), "
                                 f"got {getattr(weights, 'shape', type(weights).__name__)}")
        Vs, Vt = source_mesh.V, new_source.V
        Js = joint_positions(skeleton)
        scale = float(np.linalg.norm(np.ptp(Vs, axis=0))) or 1.0
        sets = influence_sets(weights, min_weight=p.min_weight)
        own = list(sets)                         # the vertices each joint was placed over
        nJ = skeleton.n_joints
        Jt = np.full((nJ, 3), np.nan)
        method = np.array(["parent"] * nJ, dtype=object)
        repro = np.zeros(nJ)
        evals = np.zeros(nJ, dtype=np.int64)

        def solve(j: int, idx: np.ndarray, w: np.ndarray) -> None:
            c, k = joint_coefficients(Vs[idx], Js[j], w, w1=p.w1, w2=p.w2, w3=p.w3, solver=p.solver, tol=p.tol,
                                      joint=skeleton.names[j])
            Jt[j] = c @ Vt[idx]
            repro[j] = float(np.linalg.norm(c @ Vs[idx] - Js[j]))
            evals[j] = k

        for j, (idx, w) in enumerate(sets):
            if len(idx):
                solve(j, idx, w)
                method[j] = "coefficients"
        for j in range(nJ):                      # unweighted roots: over their children's vertices
            if skeleton.parents[j] < 0 and method[j] == "parent":
                kids = [k for k in skeleton.children(j) if len(sets[k][0])]
                if kids:
                    idx = np.concatenate([sets[k][0] for k in kids])
                    w = np.concatenate([sets[k][1] for k in kids])
                    uniq, inv = np.unique(idx, return_inverse=True)
                    own[j] = (uniq, np.bincount(inv, weights=w))
                    solve(j, *own[j])
                    method[j] = "children"
                else:
                    raise WorkbenchError(f"joint placement: root joint {skeleton.names[j]!r} and its children "
                                         "influence no vertex; cannot place it")

        rotation_cache: dict = {}

        def limb(j: int) -> tuple[np.ndarray, float, int]:
            """Rotation and spread ratio of the nearest ancestor-or-self that has vertices."""
            a = j
            while a >= 0 and not len(own[a][0]):
                a = int(skeleton.parents[a])
            if a < 0:
                return np.eye(3), 1.0, -1
            if a not in rotation_cache:
                idx, w = own[a]
                R = kabsch(Vs[idx], Vt[idx], w)
                ss = _spread(Vs[idx], w)
                rotation_cache[a] = (R, _spread(Vt[idx], w) / ss if ss > 0 else 1.0)
            R, s = rotation_cache[a]
            return R, s, a

        for j in range(nJ):                      # parents come first (pre-order)
            if method[j] != "parent":
                continue
            par = int(skeleton.parents[j])
            R, s, _ = limb(par)
            g = int(skeleton.parents[par])
            if g >= 0:
                ls = np.linalg.norm(Js[par] - Js[g])
                if ls > 1e-9 * scale:
                    s = float(np.linalg.norm(Jt[par] - Jt[g]) / ls)
            Jt[j] = Jt[par] + s * (R @ (Js[j] - Js[par]))
        if not np.all(np.isfinite(Jt)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(Jt), axis=1))[0])
            raise WorkbenchError(f"joint placement: joint {skeleton.names[bad]!r} got a non-finite position")
        return JointResult(positions=Jt, source_positions=Js, method=method.astype(str), reproduction=repro,
                           evaluations=evals)
