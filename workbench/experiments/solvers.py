"""The solver benchmark: factorisations, and the direct solve against (pre)conditioned L-BFGS.

``workbench experiments solvers`` writes ``reports/solvers.{csv,md}`` and
``reports/factorizations.{csv,md}``.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .._files import atomic_write
from ..solvers import _have_cholmod, factorize, fairing_like_problem, minimize_lbfgs, solve_direct

__all__ = ["benchmark_factorizations", "benchmark_solvers", "run_benchmark"]


def _body_of_size(n_vertices: int):
    """The MakeHuman body, decimated (``igl.decimate``) or subdivided once (``igl.upsample``,
    4 triangles per triangle, vertices kept), to about `n_vertices` vertices."""
    import igl

    from ..assets.makehuman import load_body_mesh
    from ..model import Mesh

    body = load_body_mesh()
    V, F = np.array(body.V), np.array(body.F)
    if abs(n_vertices - len(V)) <= 0.02 * len(V):
        return body
    if n_vertices > len(V):
        V, F = igl.upsample(V, F)
        if abs(n_vertices - len(V)) <= 0.02 * len(V):
            return Mesh(V, F, name=f"body-subdivided-{len(V)}")
    V2, F2, _, _ = igl.decimate(V, F, 2 * int(n_vertices))
    return Mesh(V2, F2, name=f"body-{len(V2)}")


def benchmark_factorizations(sizes=(13380, 53514), *, repeats: int = 3):
    """Seconds to factorise and solve the body's ``L M^-1 L + M`` with each available method.

    Parameters
    ----------
    sizes : sequence of int
        Approximate vertex counts (the body, decimated or subdivided once).
    repeats : int, keyword-only
        Best of this many runs.

    Returns
    -------
    pandas.DataFrame
        Columns ``vertices, method, ordering, factor_s, solve_s`` (3 right-hand
        sides), ``nnz_factor`` (non-zeros of ``L``; 0 where not exposed),
        ``triangular`` (whether it gives the triangular factor a preconditioner
        needs). ``cholespy`` is measured when installed (it is not a dependency).
    """
    import pandas as pd

    from ..geometry.operators import bilaplacian, mass_matrix

    rows = []
    for size in sizes:
        mesh = _body_of_size(size)
        A = (bilaplacian(mesh.V, mesh.F) + mass_matrix(mesh.V, mesh.F)).tocsc()
        B = np.random.default_rng(0).normal(size=(A.shape[0], 3))
        for method, ordering, factor, solve, nnz in _factorization_candidates(A):
            fs, ss = [], []
            for _ in range(repeats):
                t0 = time.perf_counter()
                made = factor()
                t1 = time.perf_counter()
                solve(made, B)
                ss.append(time.perf_counter() - t1)
                fs.append(t1 - t0)
            rows.append(dict(vertices=A.shape[0], method=method, ordering=ordering, factor_s=min(fs),
                             solve_s=min(ss), nnz_factor=nnz(made), triangular=method != "cholespy"))
    return pd.DataFrame(rows)


def _factorization_candidates(A: sp.csc_matrix):
    """``(method, ordering, factor(), solve(factor, B), nnz(factor))`` for each installed candidate."""
    def splu(order):
        return lambda: spla.splu(A, permc_spec=order, diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))

    if _have_cholmod():
        from sksparse.cholmod import cholesky

        def cholmod(mode):
            def run():
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    return cholesky(A, ordering_method="amd", mode=mode)
            return run
        for mode in ("simplicial", "supernodal"):
            yield ("cholmod", f"amd {mode}", cholmod(mode), lambda f, B: f.solve_A(B),
                   lambda f: f.L().nnz)
    for order in ("MMD_AT_PLUS_A", "COLAMD"):
        yield "splu", order, splu(order), lambda lu, B: lu.solve(B), lambda lu: lu.L.nnz
    try:
        import cholespy
    except ImportError:
        return
    coo = A.tocoo()

    def chol():
        return cholespy.CholeskySolverD(A.shape[0], coo.row.astype(np.int32), coo.col.astype(np.int32),
                                        coo.data, cholespy.MatrixType.COO)

    def solve(s, B):
        out = np.zeros_like(B)
        s.solve(np.ascontiguousarray(B), out)
        return out
    yield "cholespy", "(its own)", chol, solve, lambda s: 0


def benchmark_solvers(sizes=(5000, 13380, 53514), *, plain_maxeval: int = 1000, maxeval: int = 2000,
                      method: str = "auto", n_landmarks: int = 60, seed: int = 0):
    """Direct solve vs preconditioned vs plain L-BFGS on :func:`fairing_like_problem` of the body.

    The preconditioner factorises the mesh's fixed operator (without the
    landmark term), as a fairing stage does once per mesh.

    Parameters
    ----------
    sizes : sequence of int
        Approximate vertex counts (the MakeHuman body, decimated or subdivided).
    plain_maxeval : int, keyword-only
        Evaluation cap of plain L-BFGS.
    maxeval : int, keyword-only
        Evaluation cap of preconditioned L-BFGS.
    method : str, keyword-only
        :func:`factorize`'s method.

    Returns
    -------
    pandas.DataFrame
        One row per size: ``vertices``, ``factorization``, ``direct_s``,
        ``direct_energy``, then for ``pre`` (preconditioned) and ``plain``:
        ``*_iterations``, ``*_evaluations``, ``*_s`` (factorisation
        included for ``pre``), ``*_energy``, ``*_rel_gap`` = ``(E - E_direct) /
        E_direct``, ``*_result``.
    """
    import pandas as pd

    rows = []
    for size in sizes:
        mesh = _body_of_size(size)
        energy, operator = fairing_like_problem(mesh.V, mesh.F, n_landmarks=n_landmarks, seed=seed)
        X0 = _normalized(mesh)
        X_direct, direct = solve_direct(energy, method=method, stage="benchmark direct")
        start = time.perf_counter()
        factor = factorize(operator, method=method)
        _, pre = minimize_lbfgs(energy.value_and_gradient, X0, preconditioner=factor, maxeval=maxeval,
                                stage="benchmark preconditioned")
        pre = dataclasses.replace(pre, seconds=time.perf_counter() - start, factor_seconds=factor.seconds)
        _, plain = minimize_lbfgs(energy.value_and_gradient, X0, maxeval=plain_maxeval,
                                  stage="benchmark plain")
        row = dict(vertices=energy.n, factorization=factor.method, direct_s=direct.seconds,
                   direct_energy=direct.energy, factor_s=factor.seconds)
        for key, info in (("pre", pre), ("plain", plain)):
            row.update({f"{key}_iterations": info.iterations, f"{key}_evaluations": info.evaluations,
                        f"{key}_s": info.seconds, f"{key}_energy": info.energy,
                        f"{key}_rel_gap": (info.energy - direct.energy) / abs(direct.energy),
                        f"{key}_result": info.result_name})
        rows.append(row)
    return pd.DataFrame(rows)


def _normalized(mesh) -> np.ndarray:
    from ..geometry.operators import normalization
    return normalization(mesh.V, mesh.F).apply(mesh.V)


def run_benchmark(*, out: str | Path = "reports", sizes=(5000, 13380, 53514)) -> tuple:
    """Run both benchmarks and write their tables into `out`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fac = benchmark_factorizations(sizes=tuple(s for s in sizes if s >= 5000))
    sol = benchmark_solvers(sizes=sizes)
    for name, df in (("factorizations", fac), ("solvers", sol)):
        with atomic_write(out / f"{name}.csv") as fh:
            df.to_csv(fh, index=False)
        with atomic_write(out / f"{name}.md") as fh:
            fh.write(f"# {name}\n\nCommand: `workbench experiments solvers`. Factorisations: the best of "
                     "the repeated runs; solves: one run each; seconds on this machine.\n\n")
            fh.write(_markdown(df))
            fh.write("\n")
    return fac, sol


def _markdown(df) -> str:
    from .tables import markdown_table
    return markdown_table(df, digits=4)
