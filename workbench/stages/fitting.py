"""Fitting (thesis section 3.4): deform the faired source B_s onto the faired target B_t.

    E_fit(x) = m1 / sum A * sum_i A_i ||Lap x_i - delta_i||^2 + m2 / n * sum_i ||x_i - c_i||^2
             + m3 / K * sum_k w_k ||r_k^s - rbar_k^t||^2

``Lap = M^-1 L`` of B_s (fixed), ``delta_i`` the Laplacian coordinates of B_s,
``c_i`` the closest point of ``x_i`` on B_t (recomputed every outer
iteration, libigl AABB tree), ``rbar^t`` the target landmarks on B_t and ``w_k``
the pairs' weights (1 unless :class:`~workbench.model.Landmarks` carries others).
For fixed ``c`` the energy is quadratic with a constant operator, so one
factorisation serves every outer iteration.

By default ``c_i`` is symmetric (``symmetric > 0``, :func:`symmetric_targets`):
the closest point blended with the target vertices whose nearest source
vertex is ``x_i``, so that a part of the target no source vertex lands on
(a finger) still pulls the nearest source part towards it; ``symmetric=0`` is
the thesis' one-way closest point. The blend keeps the term's weight, so the
operator, and its factorisation, stay the same.

``rotate_laplacian=True`` rotates each ``delta_i`` by the best
rotation of vertex ``i``'s one-ring from B_s to the current ``x`` (the local
step of as-rigid-as-possible deformation) before each solve. The linear
Laplacian-coordinate term of the thesis is not rotation-invariant: where a
limb bends or tilts differently on the target, its unrotated coordinates
resist the fit; ``False`` (default) reproduces the thesis. With the
stiffness schedule (``anneal``) the benchmark found no gain from the rotations
(0.199 vs 0.202 % mean error) at four times the cost, so they are off by default.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .. import solvers
from ..acceleration import Anderson
from ..errors import WorkbenchError
from ..geometry.closest import ClosestPointQuery
from ..geometry.deformation import fourth_vertices, smoothness_energy
from ..geometry.operators import laplace_beltrami, laplacian, normalization, vertex_areas
from ..model import Landmarks, Mesh
from ..threads import num_threads
from .base import Stage
from .fairing import landmark_matrix

__all__ = ["FittingParams", "FittingResult", "Fitting", "one_ring_rotations"]


@dataclass(frozen=True)
class FittingParams:
    """Parameters of the fit (defaults: the thesis' weights).

    Attributes
    ----------
    mu1 : float
        Stiffness (1; 10 for stiff, 0.1 to follow detail), scaled by `anneal`.
    regularizer : {"deformation", "laplacian"}
        ``laplacian``: the thesis' term ``sum_i A_i ||Lap x_i - delta_i||^2``;
        ``deformation`` (default): the smoothness of the triangles' deformation
        gradients, ``1/P sum_{f~g} ||T_f - T_g||^2`` over the ``P`` edge-adjacent
        pairs (Sumner & Popovic 2004; see :mod:`workbench.geometry.deformation`),
        which lets body parts rotate and scale smoothly. Measured on the benchmark's
        child: 0.44 -> 0.14 % mean error, 889 -> 31 flipped triangles.
    mu2 : float
        Closest-point attraction (1).
    mu3 : float
        Landmark attraction (thesis: 10). With one-way closest points the benchmark
        had measured 100 better (0.26 -> 0.21 % mean error on the tall heavy man);
        with the symmetric ones 10 is as good or better (0.073 vs 0.073 %, 0.28 vs
        0.28 % p95 on three pairs), so the thesis' value is back.
        :func:`workbench.correspond` lowers it to ``AUTO_LANDMARK_MU3`` for
        automatic landmarks unless it is given.
    preset : {"elastiface", "thesis"}
    rotate_laplacian : bool
        Rotate the Laplacian coordinates by each one-ring's best rotation (see module docstring).
    anneal : tuple of float
        Stiffness schedule: the fit runs once per entry with ``mu1 * entry``, each
        continuing from the previous one (as non-rigid ICP lowers its stiffness),
        so the body is first matched stiffly and then in detail. ``(1.0,)`` is the thesis.
    max_iterations : int
        Cap on outer iterations per schedule entry (closest points recomputed each; thesis: 2-3).
    tol : float
        Stop when no vertex moved more than ``tol`` (units of sqrt(area)).
    distance_rtol : float
        Also leave a schedule entry (after two solves) when the mean distance to B_t
        fell by less than this fraction in an outer iteration; 0 (default) leaves
        only where it rose (on the benchmark's pairs that ends about a quarter of the
        late entries, the others end on ``tol``): 0.005 saved 10-25 % of the time and
        cost up to 0.06 points of p95 error on the benchmark's pairs.
    solver : {"lbfgs", "direct"}
    symmetric : float
        Weight of the backward closest points (target vertex -> nearest source
        vertex) against the forward ones, 0 for the thesis' one-way closest points;
        see :func:`symmetric_targets`. One-way closest points let a source finger
        sit on the wrong target finger with nothing pulling towards the empty one;
        measured on the short thin woman (true landmarks): 0.233 -> 0.093 % mean
        error, 0.93 -> 0.28 % p95 (the ring and little fingers had swapped).
        The default 4 is for given landmarks: against 2, the mean error of 21
        benchmark pairs with true landmarks (same pose and T-posed) fell on 20 and
        stayed on one (to 0.0001), by up to 0.004 points (median 0.1088 -> 0.1072 %);
        p95 fell on 16 and rose on 3, by at most 0.009 points.
        :func:`workbench.correspond` keeps ``AUTO_SYMMETRIC`` = 2 for automatic
        landmarks unless it is given: with their slides a stronger backward pull
        can lock a part a vertex ring off, and 4 in the refit went both ways there.
    landmark_anneal : bool
        Scale the landmark weight with the stiffness schedule too (``mu3 * entry``),
        so landmarks and smoothness keep their ratio while the closest points take
        over; ``False`` keeps ``mu3`` fixed, as non-rigid ICP does. Landmarks then
        place the body and its parts, and the surface decides the detail: measured
        on four benchmark pairs with automatic landmarks, 0.20-0.30 -> 0.15-0.21 %
        mean error; with true landmarks unchanged (0.078-0.103 against 0.082-0.101 %).
    late_entries : int
        With a ``late_reference`` (see :class:`Fitting`), the last this many
        schedule entries take their rest frames from it instead of from
        ``reference`` (0: ``reference`` all through). The pipeline passes the
        aligned source where ``reference`` is the posed one: the posed frames keep
        the stiff steps from pulling the limbs back into the source's pose, but
        they also carry what the posing's handles forced into the trunk and thighs
        (landmark offsets that are differences of shape, not of pose); once the
        limbs are in place the last, most flexible entry measures smoothness
        against the undistorted aligned source. Measured on six T-posed targets
        (2026-12-19, decimated to 40 %): true landmarks 0.109-0.162 -> 0.102-0.157 %
        mean and 0.48-0.73 -> 0.43-0.70 % p95, better on all six; automatic
        landmarks 0.228-0.325 -> 0.213-0.319 % mean, better on all six. From the
        last two entries on: mixed (the tall heavy man's p95 0.48 -> 0.39, the
        short thin woman's 0.49 -> 0.50); from the second: worse (median mean
        0.131 -> 0.154 %). On same-pose targets with given landmarks the pipeline
        passes the landmark-shaped frames of :mod:`workbench.stages.reference`
        instead, their smooth ones as ``late_reference`` for the last
        ``pipeline.LANDMARK_LATE_ENTRIES`` = 2 entries.
    late_iterations : int
        Cap on the outer iterations of each late entry (30; ``max_iterations``
        for the others): with the weak late stiffness the posed frames' slides
        relax slowly. Measured on the same six targets (true landmarks, mean %):
        10 (as the other entries) 0.102-0.157, 20 0.099-0.145, 30 0.099-0.138,
        50 0.099-0.137 (the child 0.157 / 0.145 / 0.138 / 0.136, the slim woman
        0.131 / 0.123 / 0.118 / 0.113); automatic landmarks with 30: 0.206-0.305
        against 0.213-0.319 with 10.
    anderson : int
        Anderson acceleration of the outer iterations (:class:`workbench.acceleration.Anderson`,
        this window; 0, the default: off) in the first ``anderson_entries`` schedule
        entries. Each entry is a fixed-point iteration (closest points, then a solve);
        the extrapolation from the last maps moves further per iteration, and an
        extrapolated point whose residual grows is thrown away. The ``distance_rtol``
        rule is not applied in an accelerated entry (extrapolated points' distances
        rise and fall). Measured on 18 pairs with true landmarks (the benchmark's nine
        same-pose and three T-posed, six of three held-out shapes; 2026-12-22), window
        3 against off (887 outer iterations): in the first two entries 837 iterations,
        p95 better on 7 pairs and worse on 10 (by at most 0.007 points); in all four
        994 iterations, mean error better on 12 and worse on 4, p95 better on 12 and
        worse on 5 (by at most 0.012; mean p95 of the 18 0.323 -> 0.316 %): accelerated
        entries no longer end where the mean distance rose, so they run longer. It buys
        accuracy with time, not time: off by default (ARCHITECTURE, "Anderson acceleration").
    anderson_entries : int
        How many leading schedule entries ``anderson`` accelerates (2).
    """

    mu1: float = 1.0
    mu2: float = 1.0
    mu3: float = 10.0
    regularizer: str = "deformation"
    preset: str = "elastiface"
    rotate_laplacian: bool = False
    anneal: tuple = (1.0, 0.1, 0.01, 0.001)
    max_iterations: int = 10
    tol: float = 1e-4
    distance_rtol: float = 0.0
    solver: str = "lbfgs"
    symmetric: float = 4.0
    landmark_anneal: bool = True
    late_entries: int = 1
    late_iterations: int = 30
    anderson: int = 0
    anderson_entries: int = 2

    def __post_init__(self):
        for name in ("mu1", "mu2", "mu3", "tol", "symmetric", "distance_rtol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise WorkbenchError(f"FittingParams.{name}: expected a non-negative number, got {v}")
        if self.mu2 == 0 and self.mu3 == 0:
            raise WorkbenchError("FittingParams: mu2 and mu3 cannot both be 0 (nothing pulls towards the target)")
        if self.mu1 == 0 and self.regularizer == "deformation":
            raise WorkbenchError("FittingParams.mu1: the deformation regulariser needs mu1 > 0 (its fourth "
                                 "vertices have no other term), got 0; regularizer='laplacian' takes mu1=0")
        if self.solver not in ("lbfgs", "direct"):
            raise WorkbenchError(f"FittingParams.solver: expected 'lbfgs' or 'direct', got {self.solver!r}")
        if self.regularizer not in ("deformation", "laplacian"):
            raise WorkbenchError("FittingParams.regularizer: expected 'deformation' or 'laplacian', "
                                 f"got {self.regularizer!r}")
        if self.max_iterations < 1:
            raise WorkbenchError("FittingParams.max_iterations: expected >= 1")
        for name, low in (("late_entries", 0), ("late_iterations", 1), ("anderson", 0), ("anderson_entries", 0)):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < low:
                raise WorkbenchError(f"FittingParams.{name}: expected an integer >= {low}, got {v!r}")
        if not isinstance(self.landmark_anneal, (bool, np.bool_)):
            raise WorkbenchError(f"FittingParams.landmark_anneal: expected True or False, got {self.landmark_anneal!r}")
        anneal = tuple(float(a) for a in self.anneal)
        if not anneal or not all(np.isfinite(a) and a > 0 for a in anneal):
            raise WorkbenchError(f"FittingParams.anneal: expected positive multipliers, got {self.anneal!r}")
        object.__setattr__(self, "anneal", anneal)


@dataclass(frozen=True, eq=False)
class FittingResult:
    """The fitted source and its history.

    Attributes
    ----------
    fitted : Mesh
        Source topology, lying on (near) B_t, in the input frame.
    distance : (iterations + 1,) float64
        Mean distance to B_t before the first solve and after each outer iteration (input units).
    energy : (iterations,) float64
        E_fit after each solve (normalised frame).
    iterations : int
    solver_info : list of dict
    seconds : float
    """

    fitted: Mesh
    distance: np.ndarray
    energy: np.ndarray
    iterations: int
    solver_info: list = field(default_factory=list)
    seconds: float = 0.0


def symmetric_targets(forward: np.ndarray, X: np.ndarray, Xt: np.ndarray, weight: float) -> np.ndarray:
    """``(n, 3)``: each source vertex's pull target, its closest point blended with the target
    vertices that have it as their nearest source vertex.

    Parameters
    ----------
    forward : (n, 3) float64
        The closest point on the target of every source vertex ``X``.
    X : (n, 3) float64
        The current source vertices.
    Xt : (nt, 3) float64
        The target's vertices.
    weight : float
        Weight of the backward pairs relative to the forward ones, in total: each
        target vertex counts ``weight * n / nt``, so the two directions weigh the
        same on any resolution of the target.

    Returns
    -------
    (n, 3) float64
        ``(f_i + w sum_{j -> i} t_j) / (1 + w #{j -> i})``.

    Examples
    --------
    >>> X = np.array([[0.0, 0, 0], [1, 0, 0]]); f = X + [0, 0.1, 0]
    >>> symmetric_targets(f, X, np.array([[0.0, 0, 0], [3, 0, 0]]), 1.0)[1].tolist()
    [2.0, 0.05, 0.0]
    """
    from scipy.spatial import cKDTree
    n, nt = len(X), len(Xt)
    # a tree for one query: the unbalanced build takes half the time (1.4 vs 2.5 ms at 13k
    # vertices) and its query is as fast; dropping the compaction too makes the query slower
    # two threads: 12.8 -> 7.6 ms for the 12272 vertices of the benchmark's other topology, 5353 as fast;
    # a batch worker takes its share of the cores (workbench.threads)
    _, nearest = cKDTree(X, balanced_tree=False).query(Xt, workers=num_threads())
    w = weight * n / nt
    count = np.bincount(nearest, minlength=n).astype(np.float64)
    back = np.stack([np.bincount(nearest, weights=Xt[:, k], minlength=n) for k in range(3)], axis=1)
    return (forward + w * back) / (1.0 + w * count)[:, None]


def one_ring_rotations(L: sp.spmatrix, X0: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``(n, 3, 3)``: per vertex, the rotation best mapping its one-ring edges of `X0` onto `X`.

    Edge ``(i, j)`` is weighted by ``max(L[i, j], 0)`` (cotangent weights);
    the rotation maximises ``sum_j w_ij (x_j - x_i) . R (x0_j - x0_i)`` (Kabsch, no reflection).
    """
    C = sp.triu(L, k=1).tocoo()
    i, j, w = C.row, C.col, np.maximum(C.data, 0.0) + 1e-12
    e0, e = X0[j] - X0[i], X[j] - X[i]
    outer = w[:, None, None] * np.einsum("ka,kb->kab", e, e0)
    S = np.zeros((len(X), 3, 3))
    np.add.at(S, i, outer)
    np.add.at(S, j, outer)
    U, _, Vt = np.linalg.svd(S)
    d = np.sign(np.linalg.det(U @ Vt))
    U[:, :, 2] *= d[:, None]
    return U @ Vt


class _RestFrames:
    """The unit smoothness term of E_fit with the rest frames of `Xr` (normalised frame), and what the
    rotated Laplacian coordinates need (``L``, ``Lap``, ``delta0``, ``weights``; Laplacian regulariser only).

    Operators come from a reference mesh (the aligned or the posed source), not from B_s: fairing
    shrinks small features (fingers, toes) into near-degenerate triangles whose cotangents and areas
    would make the system numerically singular; the Laplacian coordinates are B_s's (`X0`). Every
    reference of the same topology gives the same sparsity pattern.
    """

    def __init__(self, Xr: np.ndarray, X0: np.ndarray, F: np.ndarray, p: FittingParams):
        Q = solvers.QuadraticEnergy
        self.L = self.Lap = self.delta0 = self.weights = None
        if p.regularizer == "deformation":
            # 1/P sum over edge-adjacent face pairs of ||T_f - T_g||^2, linear in [x; fourth vertices]
            self.unit = smoothness_energy(Xr, F)
        else:
            self.L = laplacian(Xr, F, preset=p.preset)
            A_s = vertex_areas(Xr, F, preset=p.preset)
            self.weights = A_s / float(A_s.sum())
            self.Lap = laplace_beltrami(Xr, F, preset=p.preset)
            self.delta0 = self.Lap @ X0                                # Laplacian coordinates of B_s
            self.unit = Q.least_squares(self.Lap, self.delta0, weights=self.weights, name="smoothness")


class Fitting(Stage):
    """Fit B_s onto B_t (see the module docstring).

    ``Fitting(**params).run(faired_source, faired_target, landmarks, reference, late_reference)``
    -> :class:`FittingResult`; `reference` (optional, the aligned source) gives the rest frames
    (of the deformation gradients' smoothness, or the Laplacian and the areas with
    ``regularizer="laplacian"``), `late_reference` (optional) those of the last
    ``late_entries`` schedule entries.
    """

    name = "fitting"
    version = 7
    Params = FittingParams

    @staticmethod
    def compute(p: FittingParams, source: Mesh, target: Mesh, landmarks: Landmarks,
                reference: Mesh | None = None, late_reference: Mesh | None = None) -> FittingResult:
        if len(landmarks) < 3:
            raise WorkbenchError(f"fitting: needs at least 3 landmark pairs, got {len(landmarks)}")
        landmarks.check_on(source, target)
        norm = normalization(target.V, target.F, mode="area")     # the target gets unit area
        X0, Xt = norm.apply(source.V), norm.apply(target.V)
        n = len(X0)
        for what, ref in (("reference", reference), ("late_reference", late_reference)):
            if ref is not None and (ref.n_vertices != n or not np.array_equal(ref.F, source.F)):
                raise WorkbenchError(f"fitting: the {what} mesh must have the faired source's topology")
        # the schedule entry from which late_reference gives the rest frames (None: never)
        late_from = None if late_reference is None or not p.late_entries else max(0, len(p.anneal) - p.late_entries)
        first = late_reference if late_from == 0 else reference
        rest = _RestFrames(X0 if first is None else norm.apply(first.V), X0, source.F, p)
        S = landmark_matrix(landmarks.source, source)
        K = S.shape[0]
        R_t = landmark_matrix(landmarks.target, target) @ Xt          # (K, 3) target landmarks on B_t
        Q = solvers.QuadraticEnergy
        if p.regularizer == "deformation":
            # unknowns Y = [x; fourth vertices]; rest frames from the reference, start from B_s
            m = source.n_faces
            X = np.vstack([X0, fourth_vertices(X0, source.F)])
            pad = lambda M: sp.hstack([M, sp.csr_matrix((M.shape[0], m))]).tocsr()
        else:
            X = X0.copy()
            pad = lambda M: M
        I_n, S_n = pad(sp.identity(n, format="csr")), pad(S)
        query = ClosestPointQuery(Xt, target.F)
        distances, energies, infos = [], [], []
        it = 0
        landmark_term = Q.least_squares(S_n, R_t, weights=(p.mu3 / K) * landmarks.pair_weights(), name="landmarks")
        w_closest = np.full(n, p.mu2 / n)
        from .. import progress
        # outer iterations per entry: the late ones have the posed frames' slides to undo
        caps = [p.late_iterations if late_from is not None and k >= late_from else p.max_iterations
                for k in range(len(p.anneal))]
        total = sum(caps)
        pbar = progress.bar("fitting", total)
        cp = None
        closest_A = solvers.LeastSquaresTerm(I_n, np.zeros((n, 3)), w_closest).expanded()[0]
        factor = None
        for stage_k, factor_k in enumerate(p.anneal):
            mu1 = p.mu1 * factor_k
            if stage_k == late_from and stage_k > 0:     # the same sparsity: the factor keeps its analysis
                rest = _RestFrames(norm.apply(late_reference.V), X0, source.F, p)
            # smoothness + landmarks: the same operator all through this entry; scaling the unit
            # smoothness keeps the sparsity pattern, so every entry's factor reuses the first analysis
            landmarks_k = landmark_term.scaled(factor_k) if p.landmark_anneal else landmark_term
            fixed = landmarks_k + rest.unit.scaled(mu1)
            # E_fit as a sum of least-squares terms (value and gradient exact to rounding); only the
            # closest points change between outer iterations, so the operator is built and factorised
            # once per schedule entry (CHOLMOD reusing the first entry's ordering and analysis)
            operator = None
            cap = caps[stage_k]
            acc = Anderson(p.anderson) if p.anderson and stage_k < p.anderson_entries else None
            plain = X                                   # the last solve's result (X may be extrapolated)
            for _k in range(cap):
                if cp is None:
                    cp = query.nearest(X[:n])
                    distances.append(float(np.sqrt(cp[0]).mean()) * norm.scale)
                # (not where extrapolated points come and go: the safeguard judges those)
                if acc is None and _k >= 2 and distances[-2] - distances[-1] < p.distance_rtol * distances[-1]:
                    pbar.update(cap - _k)
                    break                              # this stiffness has matched what it can
                targets = cp[1]
                if p.symmetric > 0:
                    targets = symmetric_targets(targets, X[:n], Xt, p.symmetric)
                moving = fixed
                if p.regularizer == "laplacian" and p.rotate_laplacian and it > 0:
                    # rotated Laplacian coordinates change the targets of the smoothness term, not its operator
                    delta = np.einsum("nab,nb->na", one_ring_rotations(rest.L, X0, X), rest.delta0)
                    moving = landmarks_k + Q.least_squares(rest.Lap, delta, weights=mu1 * rest.weights,
                                                             name="smoothness")
                closest = solvers.LeastSquaresTerm(I_n, targets, w_closest, name="closest points")
                B_c = np.zeros_like(X)                   # = I_n^T W targets, without expanding I_n^T W I_n again
                B_c[:n] = w_closest[:, None] * targets
                c_c = float(np.einsum("i,ij,ij->", w_closest, targets, targets))
                where = f"fitting (schedule {stage_k}, outer iteration {it})"
                if operator is None:
                    operator = fixed + Q(closest_A, B_c, c_c, terms=(closest,))
                    try:
                        if factor is None or factor.A.shape != operator.A.shape:
                            factor = solvers.factorize(operator.A)
                        elif factor.A is not operator.A:
                            factor = factor.refactorized(operator.A)
                    except WorkbenchError as exc:
                        raise WorkbenchError(f"{where}: {exc}") from None
                energy = operator.with_linear_part(moving.B + B_c, moving.c + c_c, terms=moving.terms + (closest,),
                                                   name="E_fit")
                if p.solver == "direct":
                    X_new, info = solvers.solve_direct(energy, factor=factor, stage=where)
                else:
                    X_new, info = solvers.minimize_lbfgs(energy, X, preconditioner=factor, stage=where)
                if not np.all(np.isfinite(X_new)):
                    raise WorkbenchError(f"{where}: the solve gave non-finite positions")
                energies.append(float(info.energy))
                infos.append(info)
                moved = float(np.linalg.norm(X_new[:n] - X[:n], axis=1).max())
                if acc is not None and moved >= p.tol:
                    if acc.rejects(X, X_new):               # the extrapolation overshot: back to the last map
                        X_new = plain
                        acc.reset()
                    else:
                        plain = X_new
                        X_new = acc.step(X, X_new, image=factor.image_of(X_new))
                        if acc.image is not None:            # R X of the combination, known without a solve
                            factor.remember(X_new, acc.image)
                X, cp = X_new, None
                progress.report("fitting", it, total, energies[-1])
                pbar.update(1)
                pbar.set_postfix(stiffness=f"{mu1:.3g}", energy=f"{energies[-1]:.4g}")
                it += 1
                if moved < p.tol:
                    pbar.update(cap - 1 - _k)
                    plain = X
                    break
            if acc is not None and plain is not X:        # an entry ends on a solve's result, not on an extrapolation
                X, cp = plain, None
        pbar.close()
        X = X[:n]
        if cp is None:
            distances.append(float(np.sqrt(query.nearest(X)[0]).mean()) * norm.scale)
        fitted = dataclasses.replace(source.with_vertices(norm.undo(X)), name=f"fitted({source.name})")
        return FittingResult(fitted=fitted, distance=np.array(distances), energy=np.array(energies),
                             iterations=len(energies), solver_info=infos)
