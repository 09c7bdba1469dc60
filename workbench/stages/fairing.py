"""Joint fairing (thesis section 3.3, after ElastiFace): two detail-free bodies B_s, B_t.

Both meshes are smoothed at once while their landmarks are pulled together:

    E_fair(x_s, x_t) = l1 / (sum A_s + sum A_t) * [sum_i A_i ||Lap x_i^s||^2 + sum_j A_j ||Lap x_j^t||^2]
                     + l2 / K * sum_k w_k ||r_k^s - r_k^t||^2
                     + l3 / K * sum_k w_k ||(r_k^s + r_k^t)/2 - (rbar_k^s + rbar_k^t)/2||^2

with ``Lap = M^-1 L``, ``r_k`` the landmarks (barycentric combinations of
vertices), ``w_k`` the pairs' weights (1 unless :class:`~workbench.model.Landmarks`
carries others) and ``rbar`` the landmarks of the previous outer iteration. Outer
iterations repeat until the landmarks stop moving (a tolerance and a cap).

Two forms:

``form="thesis"``
    the literal E_fair minimised by L-BFGS stopped after a few iterations,
    as the thesis did. Minimised to the end it shrinks both meshes to a
    point (nothing in E_fair keeps the shape), so the early stop *is* the
    regulariser; it is kept to reproduce the thesis.
``form="flow"`` (default)
    an implicit fairing flow that cannot collapse: every outer iteration adds
    the mass-weighted proximity ``1/(tau sum A) * sum_i A_i ||x_i - x_i^prev||^2``
    to E_fair and minimises exactly. One such step is a backward-Euler step of
    the bi-Laplacian flow, which damps a surface wave of length ``w`` by
    ``1 / (1 + tau l1 (2 pi / w)^4)``; ``tau`` is set so that waves shorter
    than ``wavelength`` are halved (or more) at every step while the body's
    shape (longer waves) is kept.

Both meshes are first normalised by one similarity that gives the target
unit total area (centred at its centroid), so that the default weights mean
the same on every input; the result is mapped back.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..errors import WorkbenchError
from ..geometry.operators import laplace_beltrami, normalization, vertex_areas
from ..model import Landmarks, Mesh
from .. import solvers
from .base import Stage

__all__ = ["FairingParams", "FairingResult", "Fairing", "landmark_matrix"]


def landmark_matrix(points, mesh: Mesh) -> sp.csr_matrix:
    """``(K, n)`` sparse: row ``k`` holds the barycentric weights of surface point ``k`` on `mesh`."""
    K = len(points)
    rows = np.repeat(np.arange(K), 3)
    cols = np.concatenate([mesh.F[p.face] for p in points]) if K else np.zeros(0, dtype=np.int64)
    vals = np.concatenate([p.barycentric for p in points]) if K else np.zeros(0)
    return sp.csr_matrix((vals, (rows, cols)), shape=(K, mesh.n_vertices))


@dataclass(frozen=True)
class FairingParams:
    """Parameters of joint fairing (defaults: the thesis' weights).

    Attributes
    ----------
    lambda1, lambda2, lambda3 : float
        Weights of smoothness, landmark agreement and landmark stability (0.1, 100, 1).
    preset : {"elastiface", "thesis"}
        Operators: cotangent Laplacian + mixed Voronoi areas, or graph Laplacian + 1/3 areas.
    form : {"flow", "thesis"}
        Implicit fairing flow (cannot collapse) or the thesis' early-stopped L-BFGS.
    wavelength : float
        ``flow``: the surface wavelength, in units of the target's sqrt(area), below
        which detail is at least halved per outer iteration.
    thesis_lbfgs_iterations : int
        ``thesis``: L-BFGS iterations per outer iteration (the early stop).
    max_iterations : int
        Cap on outer iterations (thesis: 5-10).
    tol : float
        Stop when no landmark moved more than ``tol`` (units of sqrt(area)) in an outer iteration.
    solver : {"lbfgs", "direct"}
        ``lbfgs``: nlopt L-BFGS on variables preconditioned by a sparse Cholesky
        factor of the fixed operator; ``direct``: a sparse direct solve (the reference).
    """

    lambda1: float = 0.1
    lambda2: float = 100.0
    lambda3: float = 1.0
    preset: str = "elastiface"
    form: str = "flow"
    wavelength: float = 0.005
    thesis_lbfgs_iterations: int = 10
    max_iterations: int = 10
    tol: float = 2e-3
    solver: str = "lbfgs"

    def __post_init__(self):
        for name in ("lambda1", "lambda2", "lambda3", "wavelength", "tol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise WorkbenchError(f"FairingParams.{name}: expected a non-negative number, got {v}")
        if self.form not in ("flow", "thesis"):
            raise WorkbenchError(f"FairingParams.form: expected 'flow' or 'thesis', got {self.form!r}")
        if self.form == "flow":
            # the flow's time step is 1 / (lambda1 (2 pi / wavelength)^4): both must be positive
            for name in ("lambda1", "wavelength"):
                if getattr(self, name) == 0:
                    raise WorkbenchError(f"FairingParams.{name}: the flow needs a positive {name}, got 0 "
                                         "(form='thesis' takes lambda1=0)")
        if self.solver not in ("lbfgs", "direct"):
            raise WorkbenchError(f"FairingParams.solver: expected 'lbfgs' or 'direct', got {self.solver!r}")
        if self.max_iterations < 1:
            raise WorkbenchError("FairingParams.max_iterations: expected >= 1")
        if self.thesis_lbfgs_iterations < 1:
            # nlopt reads 0 or less as no limit, and the literal E_fair minimised to the end collapses
            raise WorkbenchError("FairingParams.thesis_lbfgs_iterations: expected >= 1 (the thesis' early stop), "
                                 f"got {self.thesis_lbfgs_iterations}")


@dataclass(frozen=True, eq=False)
class FairingResult:
    """B_s and B_t with their history.

    Attributes
    ----------
    faired_source, faired_target : Mesh
        The detail-free bodies (source and target topology), in the input frame.
    energy : (iterations,) float64
        E_fair (without the proximity term) after each outer iteration, normalised frame.
    landmark_motion : (iterations,) float64
        Largest landmark displacement per outer iteration (units of sqrt(area)).
    landmark_gap : (iterations,) float64
        RMS distance between corresponding landmarks r^s, r^t after each iteration.
    iterations : int
    solver_info : list of dict
        Per outer iteration: evaluations, iterations and seconds of the solve.
    seconds : float
    """

    faired_source: Mesh
    faired_target: Mesh
    energy: np.ndarray
    landmark_motion: np.ndarray
    landmark_gap: np.ndarray
    iterations: int
    solver_info: list = field(default_factory=list)
    seconds: float = 0.0


class Fairing(Stage):
    """Joint fairing of an aligned source and a target (see the module docstring).

    ``Fairing(**params).run(source, target, landmarks)`` -> :class:`FairingResult`.
    """

    name = "fairing"
    version = 3
    Params = FairingParams

    @staticmethod
    def compute(p: FairingParams, source: Mesh, target: Mesh, landmarks: Landmarks) -> FairingResult:
        if len(landmarks) < 3:
            raise WorkbenchError(f"fairing: needs at least 3 landmark pairs, got {len(landmarks)}")
        landmarks.check_on(source, target)
        norm = normalization(target.V, target.F, mode="area")     # the target gets unit area
        Xs, Xt = norm.apply(source.V), norm.apply(target.V)
        ns, nt = len(Xs), len(Xt)
        Ss, St = landmark_matrix(landmarks.source, source), landmark_matrix(landmarks.target, target)
        K = Ss.shape[0]
        w_pairs = landmarks.pair_weights()                      # (K,), ones unless the pairs carry weights
        As, At = vertex_areas(Xs, source.F, preset=p.preset), vertex_areas(Xt, target.F, preset=p.preset)
        area_sum = float(As.sum() + At.sum())
        # E_fair over x = [x_s; x_t] as least-squares terms (values exact to rounding):
        Lap = sp.block_diag([laplace_beltrami(Xs, source.F, preset=p.preset),
                             laplace_beltrami(Xt, target.F, preset=p.preset)], format="csr")
        areas = np.concatenate([As, At])
        D = sp.hstack([Ss, -St], format="csr")                  # r^s - r^t
        T = sp.hstack([Ss, St], format="csr") * 0.5             # (r^s + r^t) / 2
        Q = solvers.QuadraticEnergy
        fixed = (Q.least_squares(Lap, np.zeros((ns + nt, 3)), weights=(p.lambda1 / area_sum) * areas,
                                 name="smoothness")
                 + Q.least_squares(D, np.zeros((K, 3)), weights=(p.lambda2 / K) * w_pairs, name="landmark gap"))
        if p.form == "flow":
            # backward Euler on the bi-Laplacian flow: waves of length `wavelength` halved per step
            k4 = (2 * np.pi / p.wavelength) ** 4
            tau = 1.0 / (p.lambda1 / area_sum * k4)
            proximity_w = areas / (tau * area_sum)
        X = np.vstack([Xs, Xt])
        energies, motions, gaps, infos = [], [], [], []
        R_prev = T @ X                                           # (K, 3) mean landmark positions
        factor = None
        from .. import progress
        pbar = progress.bar("fairing", p.max_iterations)
        for it in range(p.max_iterations):
            energy = fixed + Q.least_squares(T, R_prev, weights=(p.lambda3 / K) * w_pairs, name="landmark stay")
            if p.form == "flow":
                proximity = Q.least_squares(sp.identity(ns + nt, format="csr"), X, weights=proximity_w,
                                            name="proximity")
                if factor is None:                               # the operator is the same every iteration
                    step = energy + proximity
                    try:
                        factor = solvers.factorize(step.A)
                    except WorkbenchError as exc:
                        raise WorkbenchError(f"fairing (outer iteration {it}): {exc}") from None
                else:                                            # so keep it: the solve is in closed form
                    step = step.with_linear_part(energy.B + proximity.B, energy.c + proximity.c,
                                                 terms=energy.terms + proximity.terms)
            where = f"fairing (outer iteration {it})"
            if p.form == "flow" and p.solver == "direct":
                X_new, info = solvers.solve_direct(step, factor=factor, stage=where)
            elif p.form == "flow":
                X_new, info = solvers.minimize_lbfgs(step, X, preconditioner=factor, stage=where)
            else:
                X_new, info = solvers.minimize_lbfgs(energy, X, preconditioner=None,
                                                     maxeval=p.thesis_lbfgs_iterations, stage=where)
            if not np.all(np.isfinite(X_new)):
                raise WorkbenchError(f"{where}: the solve gave non-finite positions")
            R_new = T @ X_new
            energies.append(float(energy.value_and_gradient(X_new)[0]))
            motions.append(float(np.linalg.norm(R_new - R_prev, axis=1).max()))
            gaps.append(float(np.sqrt(np.mean(np.sum((D @ X_new) ** 2, axis=1)))))
            infos.append(info)
            X, R_prev = X_new, R_new
            progress.report("fairing", it, p.max_iterations, energies[-1])
            pbar.update(1)
            pbar.set_postfix(energy=f"{energies[-1]:.4g}")
            if motions[-1] < p.tol:
                break
        pbar.close()
        Vs, Vt = norm.undo(X[:ns]), norm.undo(X[ns:])
        return FairingResult(
            faired_source=dataclasses.replace(source.with_vertices(Vs), name=f"B_s({source.name})"),
            faired_target=dataclasses.replace(target.with_vertices(Vt), name=f"B_t({target.name})"),
            energy=np.array(energies), landmark_motion=np.array(motions), landmark_gap=np.array(gaps),
            iterations=len(energies), solver_info=infos)
