"""Quadratic energies, factorisations, direct and (preconditioned) L-BFGS solves (workbench.solvers)."""

import igl
import nlopt
import numpy as np
import pytest
import scipy.sparse as sp

from workbench.errors import WorkbenchError
from workbench.geometry.operators import normalization
from workbench.solvers import (Factor, QuadraticEnergy, change_of_variables, factorize,
                               fairing_like_problem, minimize_lbfgs, solve_direct)

try:
    import sksparse.cholmod  # noqa: F401
    METHODS = ["cholmod", "splu"]
except ImportError:                                          # pragma: no cover - depends on the machine
    METHODS = ["splu"]


def sphere(subdivisions, *, bumpy=0.05, seed=0):
    V, F = igl.icosahedron()
    V, F = igl.upsample(V, F, subdivisions)
    V = V / np.linalg.norm(V, axis=1, keepdims=True)
    return V * (1 + bumpy * np.random.default_rng(seed).uniform(-1, 1, size=(len(V), 1))), F


def random_spd(n, seed=0):
    M = sp.random(n, n, density=0.05, random_state=seed)
    return (M @ M.T + sp.identity(n)).tocsr()


def central_difference_check(value_and_gradient, X, seed=0, h=1e-5, directions=4):
    """Largest relative error between the analytic and central-difference directional derivatives."""
    rng = np.random.default_rng(seed)
    _, G = value_and_gradient(X)
    worst = 0.0
    for _ in range(directions):
        D = rng.normal(size=X.shape)
        numeric = (value_and_gradient(X + h * D)[0] - value_and_gradient(X - h * D)[0]) / (2 * h)
        analytic = float(np.sum(G * D))
        worst = max(worst, abs(numeric - analytic) / max(abs(analytic), 1e-300))
    return worst


@pytest.fixture(scope="module")
def fairing():
    V, F = sphere(4)                                          # 2562 vertices
    energy, operator = fairing_like_problem(V, F, n_landmarks=20)
    return energy, operator, normalization(V, F).apply(V)


# ------------------------------------------------------------------- energies
def test_every_energy_gradient_matches_central_differences(fairing):
    energy, operator, X0 = fairing
    rng = np.random.default_rng(1)
    X = X0 + 0.01 * rng.normal(size=X0.shape)
    assert central_difference_check(energy.value_and_gradient, X) < 1e-6
    for term in energy.terms:
        assert central_difference_check(term.value_and_gradient, X) < 1e-6
    expanded = QuadraticEnergy(random_spd(30), rng.normal(size=(30, 3)), 2.0)
    Y = rng.normal(size=(30, 3))
    assert central_difference_check(expanded.value_and_gradient, Y) < 1e-6
    S = sp.random(12, 30, density=0.2, random_state=3)
    ls = QuadraticEnergy.least_squares(S, rng.normal(size=(12, 3)), weights=rng.uniform(0, 2, 12))
    assert central_difference_check((0.5 * ls + expanded).value_and_gradient, Y) < 1e-6
    factor = factorize(operator)
    in_y = change_of_variables(energy.value_and_gradient, factor)
    assert central_difference_check(in_y, factor.apply_R(X)) < 1e-6


def test_least_squares_terms_agree_with_their_expanded_form():
    rng = np.random.default_rng(2)
    S = sp.random(15, 20, density=0.3, random_state=4)
    T = rng.normal(size=(15, 3))
    w = rng.uniform(0, 3, 15)
    E = QuadraticEnergy.least_squares(S, T, weights=w, name="fit")
    X = rng.normal(size=(20, 3))
    direct = np.sum(w[:, None] * (S @ X - T) ** 2)
    expanded = np.sum(X * (E.A @ X)) - 2 * np.sum(E.B * X) + E.c
    assert E.value(X) == pytest.approx(direct, rel=1e-13)
    assert expanded == pytest.approx(direct, rel=1e-10)
    assert np.allclose(E.gradient(X), 2 * (E.A @ X - E.B))
    both = E + 2.0 * E
    assert both.value(X) == pytest.approx(3 * direct, rel=1e-13)
    values = both.term_values(X)
    assert list(values) == ["fit", "fit #1"]
    assert values["fit"] == pytest.approx(direct) and values["fit #1"] == pytest.approx(2 * direct)


def test_bilaplacian_energy_is_accurate_where_the_expanded_form_is_not(fairing):
    energy, _, _ = fairing
    X, _ = solve_direct(energy)
    expanded = QuadraticEnergy(energy.A, energy.B, energy.c)

    def spread(E):                        # energies at points 1e-15 apart: should be equal
        values = [E.value(X * (1 + k * 1e-15)) for k in range(8)]
        return np.ptp(values) / np.mean(values)

    assert spread(energy) < 1e-14                     # measured 2e-15 (terms from residuals)
    assert spread(expanded) > 10 * spread(energy)     # measured 5e-13 here, 3e-8 on the body
    assert expanded.value(X) == pytest.approx(energy.value(X), rel=1e-9)


def test_energy_input_is_checked():
    with pytest.raises(WorkbenchError, match="expected a symmetric matrix"):
        QuadraticEnergy(sp.csr_matrix([[1.0, 2.0], [0.0, 1.0]]))
    with pytest.raises(WorkbenchError, match=r"B: expected shape \(2, d\)"):
        QuadraticEnergy(sp.identity(2), np.zeros((3, 3)))
    E = QuadraticEnergy(sp.identity(2))
    with pytest.raises(WorkbenchError, match=r"expected X of shape \(2, 3\)"):
        E.value(np.zeros((3, 3)))
    with pytest.raises(WorkbenchError, match="weights: expected 1 finite values >= 0"):
        QuadraticEnergy.least_squares(sp.identity(2, format="csr")[:1], np.zeros((1, 3)), weights=[-1.0])
    with pytest.raises(WorkbenchError, match="cannot add"):
        E + QuadraticEnergy(sp.identity(3))


def test_sums_and_multiples_of_checked_energies_stay_checked():
    """``+``, ``scaled`` and ``least_squares`` skip the comparison with ``A^T`` (their operators
    are symmetric by construction) but still validate the rest."""
    rng = np.random.default_rng(4)
    S = sp.random(30, 10, density=0.3, random_state=5, format="csr")
    E = QuadraticEnergy.least_squares(S, rng.normal(size=(30, 3)), name="a")
    F = QuadraticEnergy(sp.identity(10, format="csr") * 2.0, rng.normal(size=(10, 3)), 1.0, name="b")
    for G in (E + F, E.scaled(3.0), 0.5 * F):
        assert abs(G.A - G.A.T).max() < 1e-15
        assert not G.B.flags.writeable and isinstance(G.c, float)
        X = rng.normal(size=(10, 3))
        assert G.value(X) == pytest.approx(float(np.sum(X * (G.A @ X)) - 2 * np.sum(G.B * X) + G.c), rel=1e-10)
    with pytest.raises(WorkbenchError, match="expected finite values"):
        QuadraticEnergy.least_squares(S, np.full((30, 3), np.nan))
    with pytest.raises(WorkbenchError, match="expected a weight >= 0"):
        E.scaled(-1.0)


# --------------------------------------------------------------- factorisation
@pytest.mark.parametrize("method", METHODS)
def test_factor_is_a_triangular_change_of_variables(method):
    A = random_spd(60, seed=5)
    f = factorize(A, method=method)
    assert isinstance(f, Factor) and f.method == method and f.n == 60
    R = f.apply_R(np.eye(60))
    assert np.allclose(R.T @ R, A.toarray(), atol=1e-10)
    P = np.eye(60)[f._perm]                                  # R P^T is upper triangular
    assert np.allclose(np.tril(R @ P.T, -1), 0, atol=1e-12)
    rng = np.random.default_rng(6)
    Y = rng.normal(size=(60, 3))
    assert np.allclose(f.apply_R(f.solve_R(Y)), Y)
    assert np.allclose(R.T @ f.solve_Rt(Y), Y)
    assert np.allclose(A @ f.solve(Y), Y)
    assert f.solve(Y[:, 0]).shape == (60,)


@pytest.mark.parametrize("method", METHODS)
def test_factorize_refuses_what_it_cannot_factor(method):
    singular = sp.diags([1.0, 0.0, 2.0]).tocsr()
    with pytest.raises(WorkbenchError, match="not positive definite|singular"):
        factorize(singular, method=method)
    indefinite = sp.diags([1.0, -1.0, 2.0]).tocsr()
    with pytest.raises(WorkbenchError, match="not positive definite"):
        factorize(indefinite, method=method)
    with pytest.raises(WorkbenchError, match="symmetric"):
        factorize(sp.csr_matrix([[2.0, 1.0], [0.0, 2.0]]), method=method)


def test_factorize_method_choice():
    with pytest.raises(WorkbenchError, match="unknown method 'lu'"):
        factorize(sp.identity(3), method="lu")
    assert factorize(sp.identity(3)).method == METHODS[0]
    with pytest.raises(WorkbenchError, match=r"expected a square matrix"):
        factorize(sp.csr_matrix(np.ones((2, 3))))


# ---------------------------------------------------------------------- solves
@pytest.mark.parametrize("method", METHODS)
def test_direct_solve_is_the_minimum(method, fairing):
    energy, _, _ = fairing
    X, info = solve_direct(energy, method=method, stage="fairing")
    assert info.converged and info.method == f"direct:{method}" and info.energy == energy.value(X)
    _, G = energy.value_and_gradient(X)
    assert np.linalg.norm(G) < 1e-6 * np.linalg.norm(energy.gradient(np.zeros_like(X)))
    D = np.random.default_rng(7).normal(size=X.shape)
    assert energy.value(X + 1e-4 * D) > info.energy


def test_direct_solve_of_a_singular_energy_names_the_stage():
    V, F = sphere(1)
    energy, _ = fairing_like_problem(V, F, n_landmarks=3, proximity=0.0)
    bilaplacian_only = QuadraticEnergy(energy.A - energy.terms[1].expanded()[0])
    with pytest.raises(WorkbenchError, match="^fitting: .*(positive definite|singular)"):
        solve_direct(bilaplacian_only, stage="fitting")


@pytest.mark.parametrize("method", METHODS)
def test_preconditioned_lbfgs_reaches_the_direct_energy_and_plain_lbfgs_does_not(method, fairing):
    energy, operator, X0 = fairing
    _, direct = solve_direct(energy)
    factor = factorize(operator, method=method)     # the mesh's operator, without the landmark term
    X, pre = minimize_lbfgs(energy.value_and_gradient, X0, preconditioner=factor, stage="fairing")
    gap = (pre.energy - direct.energy) / direct.energy
    assert pre.converged and pre.result_name == "FTOL_REACHED" and pre.method == f"lbfgs+{method}"
    assert -1e-12 < gap < 1e-8
    assert pre.evaluations < 80 and pre.iterations <= pre.evaluations == len(pre.energies)
    assert pre.energies.min() == pre.energy == energy.value(X)
    budget = 3 * pre.evaluations
    _, plain = minimize_lbfgs(energy.value_and_gradient, X0, maxeval=budget, stage="fairing")
    assert plain.result_name == "MAXEVAL_REACHED" and not plain.converged
    assert (plain.energy - direct.energy) / direct.energy > 1e-4


def test_lbfgs_does_not_modify_its_start_and_solves_a_small_problem():
    E = QuadraticEnergy(sp.diags([1.0, 10.0, 100.0]).tocsr(), np.ones((3, 2)), 0.0)
    X0 = np.zeros((3, 2))
    X, info = minimize_lbfgs(E.value_and_gradient, X0)
    assert np.array_equal(X0, np.zeros((3, 2)))
    assert np.allclose(X, [[1, 1], [0.1, 0.1], [0.01, 0.01]], rtol=1e-8)
    assert info.converged and info.seconds > 0 and info.result in (nlopt.SUCCESS, nlopt.FTOL_REACHED)


def test_nan_energy_or_gradient_is_an_error_naming_stage_and_iteration():
    E = QuadraticEnergy(sp.diags([1.0, 10.0]).tocsr(), np.ones((2, 3)))
    calls = []

    def breaks_after_three(X):
        calls.append(1)
        value, G = E.value_and_gradient(X)
        return (np.nan, G) if len(calls) > 3 else (value, G)

    with pytest.raises(WorkbenchError, match=r"^fitting: non-finite energy at evaluation 3 \(iteration \d+\)"):
        minimize_lbfgs(breaks_after_three, np.zeros((2, 3)), stage="fitting")

    def nan_gradient(X):
        value, G = E.value_and_gradient(X)
        return value, G * np.nan

    with pytest.raises(WorkbenchError, match="fairing: non-finite gradient at evaluation 0"):
        minimize_lbfgs(nan_gradient, np.zeros((2, 3)), stage="fairing")


def test_nlopt_failure_is_an_error_naming_stage_and_iteration():
    E = QuadraticEnergy(sp.diags([1.0, 10.0]).tocsr(), np.ones((2, 3)))

    def wrong_gradient(X):                          # points uphill: the line search cannot succeed
        value, G = E.value_and_gradient(X)
        return value, -G

    with pytest.raises(WorkbenchError, match=r"^fitting: (L-BFGS stopped|nlopt failed) .*at iteration \d+"):
        minimize_lbfgs(wrong_gradient, np.zeros((2, 3)), stage="fitting")


def test_errors_of_the_energy_pass_through_unchanged():
    def broken(X):
        raise KeyError("no such landmark")

    with pytest.raises(KeyError, match="no such landmark"):
        minimize_lbfgs(broken, np.zeros((2, 3)))


def test_callback_and_maxeval_stop_early_without_error():
    E = QuadraticEnergy(sp.diags(np.logspace(0, 4, 50)).tocsr(), np.ones((50, 3)))
    seen = []

    def stop_at_five(k, energy, X):
        seen.append((k, energy, X.shape))
        return k >= 4

    X, info = minimize_lbfgs(E.value_and_gradient, np.zeros((50, 3)), callback=stop_at_five)
    assert info.result_name == "FORCED_STOP" and not info.converged and info.evaluations == 5
    assert seen[0] == (0, 0.0, (50, 3)) and np.isfinite(X).all()
    _, capped = minimize_lbfgs(E.value_and_gradient, np.zeros((50, 3)), maxeval=7)
    assert capped.result_name == "MAXEVAL_REACHED" and capped.evaluations == 7 and not capped.converged


def test_lbfgs_input_is_checked():
    E = QuadraticEnergy(sp.identity(4))
    with pytest.raises(WorkbenchError, match=r"X0: expected shape \(n, d\)"):
        minimize_lbfgs(E.value_and_gradient, np.zeros(4))
    with pytest.raises(WorkbenchError, match="non-finite"):
        minimize_lbfgs(E.value_and_gradient, np.full((4, 3), np.nan))
    with pytest.raises(WorkbenchError, match="preconditioner of size 3"):
        minimize_lbfgs(E.value_and_gradient, np.zeros((4, 3)), preconditioner=factorize(sp.identity(3)))


@pytest.mark.parametrize("how", ["plain", "preconditioned", "exact"])
def test_more_variables_than_nlopt_takes_are_solved_a_coordinate_at_a_time(how, fairing, monkeypatch):
    """Above NLOPT_MAX_VARIABLES a QuadraticEnergy's columns are solved one after the other: the same
    minimum as one solve over all of them, every column's evaluations counted."""
    import workbench.solvers as solvers

    energy, operator, X0 = fairing
    if how == "plain":                               # plain L-BFGS on the bi-Laplacian would take thousands
        d = np.logspace(0, 2, 200)
        energy = QuadraticEnergy(sp.diags(d).tocsr(), np.random.default_rng(1).normal(size=(200, 3)), 5.0)
        X0 = np.zeros((200, 3))
    _, direct = solve_direct(energy)
    kwargs = {"plain": {}, "preconditioned": dict(preconditioner=factorize(operator)),
              "exact": dict(preconditioner=factorize(energy.A))}[how]
    X_one, one = minimize_lbfgs(energy, X0, stage="fairing", **kwargs)
    monkeypatch.setattr(solvers, "NLOPT_MAX_VARIABLES", X0.size - 1)
    seen = []
    X_cols, cols = minimize_lbfgs(energy, X0, stage="fairing", callback=lambda k, e, X: seen.append(X.shape), **kwargs)
    assert cols.converged and cols.evaluations == len(cols.energies) == len(seen) > one.evaluations
    assert set(seen) == {X0.shape}                     # the callback sees whole X, as without the split
    assert abs(cols.energy - direct.energy) <= 1e-9 * abs(direct.energy)
    assert cols.energy == pytest.approx(energy.value(X_cols), rel=1e-10)
    assert np.abs(X_cols - X_one).max() <= 1e-5 * np.abs(X_one).max()


def test_more_variables_than_nlopt_takes_are_refused_where_the_columns_may_be_coupled(monkeypatch):
    import workbench.solvers as solvers

    E = QuadraticEnergy(sp.diags([1.0, 10.0, 100.0]).tocsr(), np.ones((3, 2)), 0.0)
    monkeypatch.setattr(solvers, "NLOPT_MAX_VARIABLES", 5)
    with pytest.raises(WorkbenchError, match=r"^fitting: 6 variables, more than nlopt's L-BFGS takes in one solve "
                                             r"\(5\), and an energy that is not a QuadraticEnergy"):
        minimize_lbfgs(E.value_and_gradient, np.zeros((3, 2)), stage="fitting")
    monkeypatch.setattr(solvers, "NLOPT_MAX_VARIABLES", 2)
    with pytest.raises(WorkbenchError, match=r"6 variables, .* \(2\), and 3 rows; decimate the mesh"):
        minimize_lbfgs(E, np.zeros((3, 2)), stage="fitting")


def test_a_solve_beyond_nlopts_int_overflow_succeeds():
    """nlopt 2.11's LD_LBFGS fails at once beyond 2149633 variables (-999 n overflows an int in Luksan's
    PLIS); 800000 x 3 of them, a dense scan's fairing, are solved column by column."""
    from workbench.solvers import NLOPT_MAX_VARIABLES

    n = 800_000
    assert 3 * n > NLOPT_MAX_VARIABLES == 2149633
    B = np.random.default_rng(0).normal(size=(n, 3))
    A = sp.diags(np.linspace(1.0, 2.0, n)).tocsr()
    E = QuadraticEnergy(A, B, 0.0, name="scan")
    X, info = minimize_lbfgs(E, np.zeros((n, 3)), preconditioner=factorize(A), stage="fairing")
    assert info.converged and info.evaluations <= 9
    assert np.abs(X - B / np.linspace(1.0, 2.0, n)[:, None]).max() < 1e-9


@pytest.mark.assets
def test_preconditioned_lbfgs_on_the_makehuman_body():
    from workbench.assets.makehuman import load_body_mesh

    body = load_body_mesh()
    energy, operator = fairing_like_problem(body.V, body.F)
    _, direct = solve_direct(energy)
    X0 = normalization(body.V, body.F).apply(body.V)
    _, pre = minimize_lbfgs(energy.value_and_gradient, X0, preconditioner=factorize(operator))
    assert pre.converged and pre.evaluations < 100
    assert abs(pre.energy - direct.energy) < 1e-8 * direct.energy


@pytest.mark.parametrize("method", METHODS)
def test_exactly_preconditioned_quadratic_needs_no_solve_per_evaluation(method, fairing):
    energy, operator, X0 = fairing
    X_d, direct = solve_direct(energy)
    factor = factorize(energy.A, method=method)
    assert factor.A is energy.A                             # the very matrix: the closed form applies
    X, info = minimize_lbfgs(energy, X0, preconditioner=factor, stage="fitting")
    # the Hessian in Z = sqrt(2) R X is I: the first step, -gradient, lands on the minimum
    assert info.converged and info.evaluations == 2
    assert abs(energy.value(X) - direct.energy) < 1e-9 * abs(direct.energy)
    assert abs(info.energy - direct.energy) < 1e-7 * abs(direct.energy)   # the closed form's constant
    assert np.abs(X - X_d).max() < 1e-6 * np.ptp(X_d)
    # restarting from the result reuses its Y; from a changed copy it must not
    _, again = minimize_lbfgs(energy, X, preconditioner=factor)
    assert np.isclose(again.energies[0], energy.value(X), rtol=1e-9)
    X_moved = X + 0.01
    _, moved = minimize_lbfgs(energy, X_moved, preconditioner=factor)
    assert np.isclose(moved.energies[0], energy.value(X_moved), rtol=1e-9)
    assert abs(moved.energy - direct.energy) < 1e-7 * abs(direct.energy)
    # another matrix: the energy is evaluated through the change of variables, as for a callable
    other = factorize(operator, method=method)
    _, via_object = minimize_lbfgs(energy, X0, preconditioner=other)
    _, via_callable = minimize_lbfgs(energy.value_and_gradient, X0, preconditioner=other)
    assert via_object.evaluations == via_callable.evaluations > 5
    assert via_object.energy == via_callable.energy
    with pytest.raises(WorkbenchError, match="X0 of shape"):
        minimize_lbfgs(energy, X0[:, :2], preconditioner=factor)


@pytest.mark.parametrize("method", METHODS)
def test_a_remembered_image_spares_the_change_of_variables(method, fairing, monkeypatch):
    energy, _, X0 = fairing
    factor = factorize(energy.A, method=method)
    X, _ = minimize_lbfgs(energy, X0, preconditioner=factor)
    Y = factor.image_of(X)                                  # the solve's own result: known
    assert Y is not None and np.allclose(Y, factor.apply_R(X), rtol=1e-9, atol=1e-12 * np.abs(Y).max())
    assert factor.image_of(X + 1.0) is None
    X2 = 0.5 * (X + X0)                                     # a combination: its image is the same one of the images
    factor.remember(X2, 0.5 * (Y + factor.apply_R(X0)))
    calls = []
    monkeypatch.setattr(type(factor), "apply_R", lambda self, Z: calls.append(1) or Factor.apply_R(self, Z))
    _, info = minimize_lbfgs(energy, X2, preconditioner=factor)
    assert not calls                                         # started from the remembered Y
    assert np.isclose(info.energies[0], energy.value(X2), rtol=1e-9)
    with pytest.raises(WorkbenchError, match="remember"):
        factor.remember(X2, Y[:, :2])
    with pytest.raises(WorkbenchError, match="remember"):
        factor.remember(X2[:-1], Y[:-1])


def test_a_preconditioner_keeps_its_optimiser_without_keeping_the_energy(fairing):
    import gc
    import weakref

    energy, operator, X0 = fairing
    factor = factorize(operator)
    X1, first = minimize_lbfgs(energy, X0, preconditioner=factor, memory=3)
    kept = factor._nlopt
    # the kept optimiser gives what a fresh one does, with its own settings again (default storage)
    X2, second = minimize_lbfgs(energy, X0, preconditioner=factor)
    fresh = factorize(operator)
    X3, third = minimize_lbfgs(energy, X0, preconditioner=fresh)
    assert factor._nlopt is kept and kept.get_vector_storage() == 0
    assert np.array_equal(X2, X3) and second.evaluations == third.evaluations
    assert abs(first.energy - third.energy) <= 1e-9 * abs(third.energy)
    # a solve of another size makes its own optimiser
    half = QuadraticEnergy(sp.identity(len(X0), format="csr"), np.ones((len(X0), 2)), 0.0)
    Xh, _ = minimize_lbfgs(half, np.zeros((len(X0), 2)), preconditioner=factorize(sp.identity(len(X0), format="csr")))
    assert np.allclose(Xh, 1.0)
    # between solves it holds no objective: an energy handed to it is freed once dropped
    temporary = 1.0 * energy
    watch = weakref.ref(temporary)
    minimize_lbfgs(temporary.value_and_gradient, X0, preconditioner=factor)
    del temporary
    gc.collect()
    assert watch() is None


@pytest.mark.parametrize("method", METHODS)
def test_refactorized_solves_the_new_matrix(method):
    A = random_spd(300, seed=3)
    f = factorize(A, method=method)
    A2 = A.copy()
    A2.data = A2.data * np.random.default_rng(1).uniform(0.5, 2.0, A2.nnz)
    A2 = ((A2 + A2.T) * 0.5 + sp.identity(300) * 10).tocsr()        # same pattern, other values
    g = f.refactorized(A2)
    B = np.random.default_rng(2).normal(size=(300, 3))
    assert g.method == method and g.A is A2
    assert np.allclose(A2 @ g.solve(B), B, atol=1e-9)
    assert np.allclose(A @ f.solve(B), B, atol=1e-9)            # the first factor is untouched
    R = g.apply_R(np.eye(300))
    assert np.allclose(R.T @ R, A2.toarray(), atol=1e-9)
    with pytest.raises(WorkbenchError, match="not positive definite|singular"):
        f.refactorized((A2 - 100 * sp.identity(300)).tocsr())


def test_with_linear_part_keeps_the_operator_and_moves_the_targets():
    S = sp.identity(4, format="csr")
    E = QuadraticEnergy.least_squares(S, np.zeros((4, 3)), weights=np.full(4, 2.0), name="closest")
    T = np.arange(12.0).reshape(4, 3)
    fresh = QuadraticEnergy.least_squares(S, T, weights=np.full(4, 2.0), name="closest")
    moved = E.with_linear_part(fresh.B, fresh.c, terms=fresh.terms)
    assert moved.A is E.A and moved.name == "closest"
    X = np.random.default_rng(0).normal(size=(4, 3))
    assert np.isclose(moved.value(X), fresh.value(X)) and np.allclose(moved.gradient(X), fresh.gradient(X))
    with pytest.raises(WorkbenchError, match="B of shape"):
        E.with_linear_part(np.zeros((3, 3)), 0.0, terms=fresh.terms)
    with pytest.raises(WorkbenchError, match="non-finite"):
        E.with_linear_part(np.full((4, 3), np.nan), 0.0, terms=fresh.terms)
