"""Timing against mesh size: the thesis' Fig. 6.9 (correspondence) and Fig. 6.20 (whole transfer).

``workbench experiments timing`` writes into ``reports/``:

- ``timing.csv``: per source size and stage, the median, min, max and
  quartiles of the seconds over the repeats (long format);
- ``timing_runs.csv``: every run (seconds per stage, solver counters, peak memory;
  ``kind`` = ``transfer`` for the timed runs, ``direct`` for the direct-solver ones);
- ``timing_solvers.csv``: nlopt L-BFGS against the direct sparse solve, per size;
- ``timing_peers.csv``: the correspondence benchmark's peers, per size;
- ``timing.md``: the tables, the fitted slopes, the machine and a measured
  account of any stage growing faster than linearly;
- ``timing_correspondence.png`` and ``timing_transfer.png``: log-log seconds
  against source vertices, per stage and in total, slopes on the plot.

The size ladder (:func:`size_ladder`) is MakeHuman's default body (13380
vertices) with the ``default`` rig, decimated (libigl ``qslim``) or subdivided
(``igl.upsample``: every edge split at its midpoint; once = 53514 vertices);
sizes between the two are a decimated body subdivided once (``qslim`` of the
already-subdivided body leaves zero-area triangles, which the pipeline
refuses). Every ladder vertex is written as its closest point on the body
(face + barycentric), and that surface point gives it its skin weights (the
body's weights blended barycentrically, all influences kept: a midpoint gets
the mean of its edge's endpoints) and its true position on the target shape
(the same surface point on the variant, which shares the body's topology). The
target is the variant remeshed the same way to ``target_fraction`` of the
source's vertex count. Landmarks are true ones (farthest-point sampled source
vertices and their true positions snapped onto the target), so that the time
does not depend on the quality of automatic landmarks; the ``landmarks`` stage
then only validates the given pairs.

Every run goes through :func:`workbench.batch.run_tasks` (one worker by
default, so that runs do not compete for the cores; ``workers=0`` runs in
process) with the stage cache off. Peak memory is the resident set's high-water
mark (``VmHWM`` of ``/proc/self/status``, reset before each run through
``/proc/self/clear_refs``) minus the resident size before the run: it counts
native allocations (CHOLMOD, libigl, BLAS) that ``tracemalloc`` misses and
costs no time, but it counts pages, not bytes, misses memory freed and re-used
within the allocator's pools, and includes pages of libraries first touched
during the run. Where ``clear_refs`` cannot be written it falls back to the
growth of ``ru_maxrss`` (a lower bound: 0 unless the run exceeds the worker's
previous peak); the ``memory_method`` column says which.
"""

from __future__ import annotations

import argparse
import functools
import io
import os
import platform
import sys
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .._files import atomic_write
from ..errors import WorkbenchError
from ..model import Character, Landmarks, Mesh
from ..threads import usable_cores
from .memory import PeakMemory, proc_kib

__all__ = [
    "SIZES", "STAGES", "CORRESPONDENCE_STAGES", "TRANSFER_STAGES", "PEERS", "TimingCase",
    "body_of_size", "size_ladder", "run_case", "fit_slope", "summarize", "slopes",
    "machine_facts", "run_timing", "add_timing_parser", "cmd_timing",
]

#: the default source sizes (vertices): decimated body, the body itself, subdivided
SIZES = (1000, 2000, 4000, 8000, 13380, 27000, 53514)
CORRESPONDENCE_STAGES = ("landmarks", "alignment", "posing", "fairing", "reference", "fitting", "final model")
TRANSFER_STAGES = ("joints", "orientation", "motion", "skin", "assemble")
STAGES = CORRESPONDENCE_STAGES + TRANSFER_STAGES
#: the correspondence benchmark's peers (:func:`workbench.experiments.correspondence.peer_correspondence`)
PEERS = ("closest", "nricp_sumner", "nricp_amberg")
_TOTALS = ("correspondence", "skeleton and skin", "total")
_BODY = 13380
_SUBDIVIDED = 53514
_MIN_SIZE = 200


# ------------------------------------------------------------------ the ladder
@dataclass(frozen=True, eq=False)
class TimingCase:
    """One rung of the size ladder: a rigged source, a target and the truth.

    Attributes
    ----------
    size : int
        The requested source size.
    source : Character
        ``n`` vertices, MakeHuman's ``default`` skeleton (``J`` joints), skin
        ``(n, J)`` with rows summing to 1, the walk as motion.
    target : Mesh
        The target shape remeshed, ``m`` vertices.
    truth : (n, 3) float64
        The true position of each source vertex on the target.
    height : float
        The target's height (for errors in %).
    landmarks : Landmarks
        True landmark pairs.
    source_how, target_how : str
        How the meshes were made.
    """

    size: int
    source: Character
    target: Mesh
    truth: np.ndarray
    height: float
    landmarks: Landmarks
    source_how: str
    target_how: str

    @property
    def pair(self):
        """The case as a :class:`~workbench.experiments.datasets.CorrespondencePair`."""
        from .datasets import CorrespondencePair
        return CorrespondencePair(f"size {self.source.mesh.n_vertices}", self.source.mesh, self.target,
                                  self.truth, self.height)


def _check_size(n, what: str = "size") -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise WorkbenchError(f"timing: {what} must be an integer number of vertices, got {n!r}")
    n = int(n)
    if not _MIN_SIZE <= n <= int(_SUBDIVIDED * 1.02):
        raise WorkbenchError(f"timing: {what} {n} is outside [{_MIN_SIZE}, {int(_SUBDIVIDED * 1.02)}] "
                             f"(the body decimated, or subdivided once)")
    return n


def _qslim_to(mesh: Mesh, n: int) -> Mesh:
    """``mesh`` (closed, genus 0: ``F = 2 (V - 2)``) decimated by qslim to about `n` vertices."""
    import igl

    out = igl.qslim(mesh.V, mesh.F, max(4, 2 * (n - 2)))
    U, G = out[-4], out[-3]                        # (success,) U, G, J, I by libigl version
    return Mesh(np.asarray(U, dtype=np.float64), np.asarray(G, dtype=np.int64))


def _subdivide(mesh: Mesh) -> Mesh:
    import igl

    U, G = igl.upsample(mesh.V, mesh.F)
    return Mesh(np.asarray(U, dtype=np.float64), np.asarray(G, dtype=np.int64))


def body_of_size(body: Mesh, n: int, *, tolerance: float = 0.03) -> tuple[Mesh, str]:
    """The body remeshed to about `n` vertices.

    Parameters
    ----------
    body : Mesh
        MakeHuman's body (13380 vertices, closed) or a shape variant of it.
    n : int
        Wanted vertex count, in ``[200, 54584]``.
    tolerance : float, keyword-only
        Accepted relative difference between `n` and the result's count.

    Returns
    -------
    Mesh
        ``n' ~ n`` vertices: the body itself (within `tolerance` of its size),
        the body subdivided once (``igl.upsample``), the body decimated by
        ``qslim`` (``n`` below the body's size) or decimated to ``(n + 6) / 4``
        and subdivided once (between the two: a closed genus-0 mesh of ``k``
        vertices subdivides to ``4 k - 6``).
    str
        How it was made.

    Raises
    ------
    WorkbenchError
        `n` out of range, or the result misses `n` by more than `tolerance`.
    """
    n = _check_size(n)
    nb = body.n_vertices
    if abs(n - nb) <= tolerance * nb:
        mesh, how = body, "the body"
    elif n > nb:
        sub_n = 4 * nb - 6
        if abs(n - sub_n) <= tolerance * sub_n:
            mesh, how = _subdivide(body), "the body subdivided once"
        else:
            k = int(round((n + 6) / 4))
            mesh, how = _subdivide(_qslim_to(body, k)), f"qslim to {k}, subdivided once"
    else:
        mesh, how = _qslim_to(body, n), "qslim"
    if abs(mesh.n_vertices - n) > tolerance * n:
        raise WorkbenchError(f"timing: asked for {n} vertices, remeshing gave {mesh.n_vertices}")
    return mesh, how


def _on_body(body: Mesh, mesh: Mesh):
    """Each vertex of `mesh` as its closest point on `body` (faces, barycentric)."""
    from ..geometry.closest import ClosestPointQuery
    return ClosestPointQuery(body.V, body.F).query(mesh.V)


def size_ladder(sizes=SIZES, *, target_shape: str = "tall_heavy_man", target_fraction: float = 0.4,
                n_landmarks: int = 60, seed: int = 0, motion: str | None = "walk",
                tolerance: float = 0.03) -> list[TimingCase]:
    """Source/target pairs of the given source sizes, with skins, truth and true landmarks.

    Parameters
    ----------
    sizes : sequence of int
        Source vertex counts, each in ``[200, 54584]`` (see :func:`body_of_size`).
    target_shape : str, keyword-only
        A key of :data:`~workbench.experiments.datasets.TARGET_SHAPES`, a preset or a
        ``Shape.parse`` string.
    target_fraction : float, keyword-only
        Target vertex count as a fraction of the source's, in ``(0, 1]``.
    n_landmarks : int, keyword-only
        True landmark pairs per case (>= 3).
    seed : int, keyword-only
        Seed of the farthest-point sampling.
    motion : str or None, keyword-only
        A generated motion of the skeleton (:func:`workbench.assets.motions.generate_motion`).
    tolerance : float, keyword-only
        Accepted relative miss of each size.

    Returns
    -------
    list of TimingCase
        In the order of `sizes`.
    """
    import scipy.sparse as sp

    from ..assets import makehuman as mh
    from ..geometry.closest import evaluate
    from ..geometry.checks import check_mesh
    from ..model import Skin
    from ..stages.skin import barycentric_matrix
    from .correspondence import truth_landmarks
    from .datasets import TARGET_SHAPES, CorrespondencePair

    sizes = _check_sizes(sizes)
    target_fraction = _check_fraction(target_fraction)
    if isinstance(n_landmarks, bool) or not isinstance(n_landmarks, (int, np.integer)) or n_landmarks < 3:
        raise WorkbenchError(f"timing: n_landmarks must be an integer >= 3, got {n_landmarks!r}")
    spec = TARGET_SHAPES.get(target_shape, target_shape)
    try:
        variant = mh.load_body_mesh(mh.Shape.parse(spec))
    except WorkbenchError as exc:
        raise WorkbenchError(f"timing: target shape {target_shape!r}: {exc}") from None
    character = mh.load_character("default", shape=mh.Shape())
    body = character.mesh
    walk = None
    if motion is not None:
        from ..assets.motions import generate_motion
        walk = generate_motion(character.skeleton, motion)
    W = character.skin.weights
    cases = []
    for n in sizes:
        src, src_how = body_of_size(body, n, tolerance=tolerance)
        m = max(_MIN_SIZE, int(round(target_fraction * src.n_vertices)))
        tgt, tgt_how = body_of_size(variant, m, tolerance=tolerance)
        check_mesh(src, what=f"timing source ({n})")
        check_mesh(tgt, what=f"timing target ({m})")
        if n_landmarks > src.n_vertices:
            raise WorkbenchError(f"timing: {n_landmarks} landmarks for a {src.n_vertices}-vertex source")
        cp = _on_body(body, src)
        B = barycentric_matrix(cp.faces, cp.barycentric, body.F, body.n_vertices)
        Wn = sp.csr_matrix(B @ W)
        Wn.eliminate_zeros()
        Wn = sp.csr_matrix(sp.diags_array(1.0 / np.asarray(Wn.sum(axis=1)).ravel()) @ Wn)
        k = int(np.diff(Wn.indptr).max())
        skin = Skin(Wn, character.skin.inverse_bind, character.skin.bind_shape, max_influences=max(k, 1))
        name = f"makehuman-default[{src.n_vertices}]"
        source = Character(Mesh(src.V, src.F, name=name), character.skeleton, skin, motion=walk, name=name)
        truth = evaluate(variant, cp.faces, cp.barycentric)
        target = Mesh(tgt.V, tgt.F, name=f"{target_shape}[{tgt.n_vertices}]")
        height = float(np.ptp(target.V[:, 1]))
        pair = CorrespondencePair(name, source.mesh, target, truth, height)
        lm, _ = truth_landmarks(pair, int(n_landmarks), seed=seed)
        cases.append(TimingCase(int(n), source, target, truth, height, lm, src_how, tgt_how))
    return cases


def _check_sizes(sizes) -> tuple:
    if isinstance(sizes, (str, bytes)) or not hasattr(sizes, "__iter__"):
        raise WorkbenchError(f"timing: sizes must be a sequence of vertex counts, got {sizes!r}")
    sizes = tuple(_check_size(n) for n in sizes)
    if not sizes:
        raise WorkbenchError("timing: no sizes given")
    if len(set(sizes)) != len(sizes):
        raise WorkbenchError(f"timing: sizes repeat: {list(sizes)}")
    return sizes


def _check_fraction(f) -> float:
    try:
        f = float(f)
    except (TypeError, ValueError):
        raise WorkbenchError(f"timing: target_fraction must be a number in (0, 1], got {f!r}") from None
    if not 0 < f <= 1:
        raise WorkbenchError(f"timing: target_fraction must be in (0, 1], got {f}")
    return f


@functools.lru_cache(maxsize=16)
def _cached_case(size: int, target_shape: str, target_fraction: float, n_landmarks: int, seed: int) -> TimingCase:
    """One case, built once per process (the worker keeps it between runs)."""
    return size_ladder((size,), target_shape=target_shape, target_fraction=target_fraction,
                       n_landmarks=n_landmarks, seed=seed)[0]


# ------------------------------------------------------------------ measuring
class _Probe:
    """Counts and times factorisations and closest-point queries, by the module that called them.

    Wraps ``workbench.solvers.factorize``, ``Factor.refactorized`` and
    ``ClosestPointQuery.__init__``/``query``/``nearest`` for the duration of a run
    (restored on exit); the wrappers add microseconds per call. Keeps the fitting's last factor so that its fill-in can be read after the
    run (other stages' factors are freed with their stage: their ``nnz_L`` is 0).
    """

    def __enter__(self):
        from .. import solvers
        from ..geometry import closest

        self.factor_s, self.factor_n, self.factor_last = {}, {}, {}
        self.closest_s, self.closest_n, self.tree_s = {}, {}, {}
        self._solvers, self._closest = solvers, closest
        self._factorize = solvers.factorize
        self._init = closest.ClosestPointQuery.__init__
        self._queries = {name: getattr(closest.ClosestPointQuery, name) for name in ("query", "nearest")}
        self._refactorized = {cls: cls.__dict__["refactorized"] for cls in (solvers.Factor, solvers._CholmodFactor)
                              if "refactorized" in cls.__dict__}
        probe = self

        def caller() -> str:
            return sys._getframe(2).f_globals.get("__name__", "?").rsplit(".", 1)[-1]

        probe._inside_refactorized = False

        def count_factor(who, A, f):
            probe.factor_s[who] = probe.factor_s.get(who, 0.0) + f.seconds
            probe.factor_n[who] = probe.factor_n.get(who, 0) + 1
            # keep the fitting's last factor (it lives to the stage's end anyway, and the stages after it
            # need far less memory); others only by weak reference, so the peak is not inflated
            # nnz of A's lower triangle: (nnz + n) / 2 for a symmetric matrix with a full diagonal (SPD)
            tril = (int(A.nnz) + int(A.shape[0])) // 2 if hasattr(A, "nnz") else 0
            probe.factor_last[who] = (f if who == "fitting" else weakref.ref(f), tril)

        def factorize(A, *args, **kwargs):
            if probe._inside_refactorized:                  # counted by refactorized, for its caller
                return probe._factorize(A, *args, **kwargs)
            who = caller()
            f = probe._factorize(A, *args, **kwargs)
            count_factor(who, A, f)
            return f

        def init(self_, V, F):
            who = caller()
            t0 = time.perf_counter()
            probe._init(self_, V, F)
            probe.tree_s[who] = probe.tree_s.get(who, 0.0) + time.perf_counter() - t0

        def timed_query(method):
            def query(self_, P):
                who = caller()
                t0 = time.perf_counter()
                out = method(self_, P)
                probe.closest_s[who] = probe.closest_s.get(who, 0.0) + time.perf_counter() - t0
                probe.closest_n[who] = probe.closest_n.get(who, 0) + 1
                return out
            return query

        def timed_refactorized(method):
            # a factor of a new matrix on the old analysis: counted as a factorisation of its caller
            def refactorized(self_, A):
                who = caller()
                probe._inside_refactorized = True
                try:
                    f = method(self_, A)
                finally:
                    probe._inside_refactorized = False
                if f is not self_:
                    count_factor(who, A, f)
                return f
            return refactorized

        solvers.factorize = factorize
        closest.ClosestPointQuery.__init__ = init
        for name, method in self._queries.items():
            setattr(closest.ClosestPointQuery, name, timed_query(method))
        for cls, method in self._refactorized.items():
            cls.refactorized = timed_refactorized(method)
        return self

    def __exit__(self, *exc):
        self._solvers.factorize = self._factorize
        self._closest.ClosestPointQuery.__init__ = self._init
        for name, method in self._queries.items():
            setattr(self._closest.ClosestPointQuery, name, method)
        for cls, method in self._refactorized.items():
            cls.refactorized = method
        return False

    def fill(self, who: str) -> tuple[int, int, int]:
        """``(n, nnz(tril A), nnz(L))`` of the last factor made by `who` (0 where unknown)."""
        if who not in self.factor_last:
            return 0, 0, 0
        f, nnz_a = self.factor_last[who]
        if isinstance(f, weakref.ref):
            f = f()
            if f is None:                                  # freed with its stage: its fill is not known
                return 0, nnz_a, 0
        nnz_l = 0
        try:
            if hasattr(f, "_cholmod"):
                nnz_l = int(f._cholmod.L_D()[0].nnz)
            elif hasattr(f, "_L"):
                nnz_l = int(f._L.nnz)
        except Exception:                                  # diagnostics only
            nnz_l = 0
        return int(f.n), nnz_a, nnz_l

    def triangular_seconds(self, who: str, repeats: int = 3) -> float:
        """Best-of-`repeats` seconds of one ``solve_R`` + ``solve_Rt`` (what each preconditioned
        L-BFGS evaluation adds) with the last factor of `who` on a ``(n, 3)`` right-hand side;
        0 when the factor is not kept. Measured after the run, outside its time."""
        f = self.factor_last.get(who, (None,))[0]
        if isinstance(f, weakref.ref):
            f = f()
        if f is None or not hasattr(f, "solve_R"):
            return 0.0
        Y = np.random.default_rng(0).normal(size=(f.n, 3))
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            f.solve_Rt(f.solve_R(Y))
            best = min(best, time.perf_counter() - t0)
        return best


def _solver_counts(result, prefix: str) -> dict:
    infos = list(result.solver_info)
    return {
        f"{prefix}_outer": int(result.iterations),
        f"{prefix}_evaluations": int(sum(i.evaluations for i in infos)),
        f"{prefix}_iterations": int(sum(i.iterations for i in infos)),
        f"{prefix}_solve_s": float(sum(i.seconds for i in infos)),
        f"{prefix}_energy": float(result.energy[-1]) if len(result.energy) else float("nan"),
        f"{prefix}_first_energy": float(infos[0].energy) if infos else float("nan"),
        f"{prefix}_method": infos[0].method if infos else "",
    }


def run_case(case: TimingCase, *, solver: str = "lbfgs", what: str = "transfer") -> dict:
    """Time one run on `case` with the stage cache off.

    Parameters
    ----------
    case : TimingCase
    solver : {"lbfgs", "direct"}, keyword-only
        The solver of fairing and fitting.
    what : {"transfer", "correspondence"}, keyword-only
        The whole transfer (correspondence, joints, orientation, motion, skin)
        or the correspondence alone.

    Returns
    -------
    dict
        ``source_vertices``, ``target_vertices``, ``s_<stage>`` for every stage run
        (``s_final_model`` for "final model"), ``s_correspondence``,
        ``s_skeleton_and_skin``, ``s_total`` (sums of the stages) and ``wall_s``;
        per solving stage (``fairing_``, ``fitting_``): ``outer``, ``evaluations``,
        ``iterations``, ``solve_s``, ``energy`` (last of the history),
        ``first_energy`` (of the first solve), ``factor_s``, ``factorizations``,
        ``unknowns``, ``nnz_A`` (lower triangle), ``nnz_L`` (of the last factor);
        ``fitting_triangular_s_each`` (one ``solve_R`` + ``solve_Rt`` with the fitting's last factor,
        timed after the run) and ``fitting_triangular_s`` (that times the outer iterations); closest-point seconds and counts per
        caller (``closest_s_<module>``, ``closest_n_<module>``, ``tree_s_<module>``);
        ``mean_error_%`` (against the truth, % of height); ``peak_MiB``,
        ``rss_before_MiB``, ``memory_method``; ``load1`` (1-minute load average at
        the start), ``pid``, ``threads`` (OMP/OPENBLAS/MKL_NUM_THREADS).
    """
    from ..metrics import correspondence_errors
    from ..pipeline import Pipeline, stage_seconds
    from ..transfer import TransferPipeline

    if solver not in ("lbfgs", "direct"):
        raise WorkbenchError(f"timing: solver must be 'lbfgs' or 'direct', got {solver!r}")
    if what not in ("transfer", "correspondence"):
        raise WorkbenchError(f"timing: what must be 'transfer' or 'correspondence', got {what!r}")
    params = {"fairing": {"solver": solver}, "fitting": {"solver": solver}}
    load1 = os.getloadavg()[0]
    with PeakMemory() as peak, _Probe() as probe:
        t0 = time.perf_counter()
        if what == "transfer":
            res = TransferPipeline(cache=False, **params).run(case.source, case.target, case.landmarks)
            corr = res.correspondence
        else:
            res = corr = Pipeline(cache=False, **params).run(case.source.mesh, case.target, case.landmarks)
        wall = time.perf_counter() - t0
    row = {"source_vertices": case.source.mesh.n_vertices, "target_vertices": case.target.n_vertices,
           "what": what, "solver": solver}
    seconds = stage_seconds(res.timings)                       # a refit's seconds add to its stage's
    for stage, s in seconds.items():
        row[f"s_{_col(stage)}"] = s
    row["s_correspondence"] = sum(seconds.get(s, 0.0) for s in CORRESPONDENCE_STAGES)
    if what == "transfer":
        row["s_skeleton_and_skin"] = sum(seconds.get(s, 0.0) for s in TRANSFER_STAGES)
    row["s_total"] = sum(seconds.values())
    row["wall_s"] = wall
    row.update(_solver_counts(corr.fairing, "fairing"))
    row.update(_solver_counts(corr.fitting, "fitting"))
    for stage in ("fairing", "fitting"):
        n, nnz_a, nnz_l = probe.fill(stage)
        row.update({f"{stage}_factor_s": probe.factor_s.get(stage, 0.0),
                    f"{stage}_factorizations": probe.factor_n.get(stage, 0),
                    f"{stage}_unknowns": n, f"{stage}_nnz_A": nnz_a, f"{stage}_nnz_L": nnz_l})
    tri = probe.triangular_seconds("fitting")
    row["fitting_triangular_s_each"] = tri
    # estimated: one pair per outer iteration (R^-T B, then R^-1 Y back; the evaluations need none)
    row["fitting_triangular_s"] = tri * row["fitting_outer"]
    for who in sorted(set(probe.closest_s) | set(probe.tree_s)):
        row[f"closest_s_{who}"] = probe.closest_s.get(who, 0.0)
        row[f"closest_n_{who}"] = probe.closest_n.get(who, 0)
        row[f"tree_s_{who}"] = probe.tree_s.get(who, 0.0)
    row["mean_error_%"] = correspondence_errors(corr.new_source.V, case.truth, case.height)["mean"]
    row.update(peak_MiB=peak.peak_kib / 1024, rss_before_MiB=peak.rss_before_kib / 1024,
               memory_method=peak.method, load1=load1, pid=os.getpid(),
               threads=",".join(f"{k}={os.environ.get(k, '-')}" for k in
                                ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")))
    return row


def _col(stage: str) -> str:
    return stage.replace(" ", "_")


def _run_peer(spec: tuple, peer: str) -> dict:
    """One peer on one case: seconds (the peer alone, after the shared alignment), error, peak memory."""
    from ..metrics import correspondence_errors
    from ..stages.alignment import Alignment
    from .correspondence import peer_correspondence

    case = _cached_case(*spec)
    pair = case.pair
    aligned = Alignment(cache=False).run(pair.source, pair.target, case.landmarks).aligned
    with PeakMemory() as peak:
        t0 = time.perf_counter()
        X = peer_correspondence(peer, pair.target, pair.height, case.landmarks, aligned)
        seconds = time.perf_counter() - t0
    return {"size": spec[0], "source_vertices": case.source.mesh.n_vertices,
            "target_vertices": case.target.n_vertices, "method": peer, "status": "ran", "seconds": seconds,
            "mean_error_%": correspondence_errors(X, pair.truth, pair.height)["mean"],
            "peak_MiB": peak.peak_kib / 1024, "memory_method": peak.method}


def _task(item: dict):
    """Run one item of the sweep (executed in the worker); module level so that Dask can pickle it."""
    kind = item["kind"]
    if kind == "peer":
        return _run_peer(item["spec"], item["peer"])
    case = _cached_case(*item["spec"])
    row = run_case(case, solver=item.get("solver", "lbfgs"), what=item.get("what", "transfer"))
    return {"kind": kind, "size": item["spec"][0], "repeat": item.get("repeat", 0),
            "source_how": case.source_how, "target_how": case.target_how,
            "source_faces": case.source.mesh.n_faces, "max_influences": case.source.skin.max_influences,
            "n_landmarks": len(case.landmarks), **row}


# ------------------------------------------------------------------ analysis
def fit_slope(n, t) -> tuple[float, float]:
    """Least-squares fit of ``t = c n^a`` on log-log axes.

    Parameters
    ----------
    n : (k,) array_like of float
        Sizes (positive).
    t : (k,) array_like of float
        Times (or any positive quantity); non-positive or non-finite entries are left out.

    Returns
    -------
    a : float
        The exponent (the slope on log-log axes).
    c : float
        The factor.

    Raises
    ------
    WorkbenchError
        Fewer than two usable points at distinct sizes, or mismatched lengths.

    Examples
    --------
    >>> a, c = fit_slope([1e3, 1e4, 1e5], [2e-3, 2e-2, 2e-1])
    >>> round(a, 6), round(c, 9)
    (1.0, 2e-06)
    """
    n = np.asarray(n, dtype=np.float64).ravel()
    t = np.asarray(t, dtype=np.float64).ravel()
    if n.shape != t.shape:
        raise WorkbenchError(f"fit_slope: {len(n)} sizes and {len(t)} times")
    ok = np.isfinite(n) & np.isfinite(t) & (n > 0) & (t > 0)
    if len(np.unique(n[ok])) < 2:
        raise WorkbenchError("fit_slope: needs positive values at two or more distinct sizes")
    a, b = np.polyfit(np.log(n[ok]), np.log(t[ok]), 1)
    return float(a), float(np.exp(b))


def _quantities(runs: pd.DataFrame) -> list:
    """The seconds columns in report order: stages, then totals."""
    cols = [f"s_{_col(s)}" for s in STAGES] + ["s_correspondence", "s_skeleton_and_skin", "s_total"]
    return [c for c in cols if c in runs.columns]


def _label(col: str) -> str:
    return col[2:].replace("_", " ")


def summarize(runs: pd.DataFrame) -> pd.DataFrame:
    """Per source size and stage: median, min, max, quartiles of the seconds over the repeats.

    Parameters
    ----------
    runs : pandas.DataFrame
        One row per run (:func:`run_case` rows with ``size``).

    Returns
    -------
    pandas.DataFrame
        Columns ``size, source_vertices, target_vertices, stage, median_s, min_s, q25_s,
        q75_s, max_s, runs`` (long format; ``stage`` includes the totals
        ``correspondence``, ``skeleton and skin`` and ``total``).
    """
    if runs.empty:
        raise WorkbenchError("timing: no successful runs to summarise")
    rows = []
    for size, g in runs.groupby("size", sort=True):
        for col in _quantities(g):
            s = g[col].dropna()
            if s.empty:
                continue
            rows.append({"size": int(size), "source_vertices": int(g.source_vertices.iloc[0]),
                         "target_vertices": int(g.target_vertices.iloc[0]), "stage": _label(col),
                         "median_s": float(s.median()), "min_s": float(s.min()),
                         "q25_s": float(s.quantile(0.25)), "q75_s": float(s.quantile(0.75)),
                         "max_s": float(s.max()), "runs": int(len(s))})
    return pd.DataFrame(rows)


_DIAGNOSTICS = {
    # name: (column or function of the runs frame, what it is)
    "fairing evaluations": ("fairing_evaluations", "L-BFGS evaluations of the fairing (all outer iterations)"),
    "fairing outer iterations": ("fairing_outer", "outer iterations of the fairing"),
    "fairing factorisation s": ("fairing_factor_s", "CHOLMOD factorisation time of the fairing"),
    "fairing solve s": ("fairing_solve_s", "time inside the fairing's solves (L-BFGS, factor excluded)"),
    "fitting evaluations": ("fitting_evaluations", "L-BFGS evaluations of the fitting (all outer iterations)"),
    "fitting outer iterations": ("fitting_outer", "outer iterations of the fitting (closest points recomputed each)"),
    "fitting factorisation s": ("fitting_factor_s", "factorisation time of the fitting (one per stiffness)"),
    "fitting solve s": ("fitting_solve_s", "time inside the fitting's solves (L-BFGS, factor excluded)"),
    "fitting triangular solves s": ("fitting_triangular_s", "estimated part of the fitting's solve time in the "
                                    "factor's triangular solves: one pair per outer iteration (the energy in Y = R X "
                                    "is evaluated in closed form), timed after the run with the last factor"),
    "fitting closest-point s": ("closest_s_fitting", "the fitting's closest-point queries"),
    "fitting other s": (None, "the fitting's remaining time: operators, energies, bookkeeping"),
    "fitting s per evaluation": (None, "fitting solve seconds / evaluations"),
    "fitting s per outer iteration": (None, "fitting seconds / outer iterations"),
    "fitting fill ratio": (None, "nnz(L) / nnz(lower triangle of A) of the fitting's last factor"),
    "fitting nnz L": ("fitting_nnz_L", "non-zeros of the fitting's factor"),
    "peak MiB": ("peak_MiB", "peak resident memory growth of the run"),
}


def _diagnostic_frame(runs: pd.DataFrame) -> pd.DataFrame:
    """Per run, the counters of :data:`_DIAGNOSTICS` (derived ones computed)."""
    d = pd.DataFrame({"size": runs["size"], "source_vertices": runs["source_vertices"]})
    for name, (col, _) in _DIAGNOSTICS.items():
        if col is not None and col in runs.columns:
            d[name] = runs[col].astype(float)
    if {"s_fitting", "fitting_factor_s", "fitting_solve_s"} <= set(runs.columns):
        cl = runs["closest_s_fitting"] if "closest_s_fitting" in runs.columns else 0.0
        d["fitting other s"] = runs["s_fitting"] - runs["fitting_factor_s"] - runs["fitting_solve_s"] - cl
        d["fitting s per evaluation"] = runs["fitting_solve_s"] / runs["fitting_evaluations"].clip(lower=1)
        d["fitting s per outer iteration"] = runs["s_fitting"] / runs["fitting_outer"].clip(lower=1)
    if {"fitting_nnz_L", "fitting_nnz_A"} <= set(runs.columns):
        d["fitting fill ratio"] = runs["fitting_nnz_L"] / runs["fitting_nnz_A"].replace(0, np.nan)
    return d


def slopes(runs: pd.DataFrame) -> pd.DataFrame:
    """Fitted log-log slopes (:func:`fit_slope` on the per-size medians) of every stage, total and counter.

    Returns
    -------
    pandas.DataFrame
        Columns ``quantity, kind`` ("seconds" or "counter"), ``slope``, ``factor``,
        ``smallest``, ``largest`` (the medians at the smallest and largest size),
        ``share_at_largest`` (seconds: the fraction of the total at the largest size).
    """
    med = runs.groupby("size").median(numeric_only=True).sort_values("source_vertices")
    n = med["source_vertices"].to_numpy(float)
    rows = []

    def add(name, kind, values, share=np.nan):
        values = np.asarray(values, dtype=float)
        try:
            a, c = fit_slope(n, values)
        except WorkbenchError:
            a, c = np.nan, np.nan
        rows.append({"quantity": name, "kind": kind, "slope": a, "factor": c, "smallest": values[0],
                     "largest": values[-1], "share_at_largest": share})
    total = med["s_total"].to_numpy(float)
    for col in _quantities(runs):
        add(_label(col), "seconds", med[col], med[col].iloc[-1] / total[-1] if total[-1] > 0 else np.nan)
    dmed = _diagnostic_frame(runs).groupby("size").median(numeric_only=True).sort_values("source_vertices")
    for name in _DIAGNOSTICS:
        if name in dmed.columns:
            add(name, "counter", dmed[name])
    return pd.DataFrame(rows)


def _diagnosis(sl: pd.DataFrame, runs: pd.DataFrame) -> str:
    """A measured account of where super-linear growth comes from."""
    get = lambda q: sl.loc[sl.quantity == q].iloc[0] if (sl.quantity == q).any() else None
    total = get("total")
    if total is None or not np.isfinite(total.slope):
        return "Too few sizes to fit a slope.\n"
    lines = [f"The total grows with slope **{total.slope:.2f}** (t ~ n^a, least squares on the log-log medians)."]
    secs = sl[(sl.kind == "seconds") & ~sl.quantity.isin(_TOTALS)].sort_values("share_at_largest", ascending=False)
    big = secs[secs.share_at_largest > 0.02]
    lines.append("At the largest size the time goes to " + ", ".join(
        f"{r.quantity} {100 * r.share_at_largest:.0f} % (slope {r.slope:.2f})" for r in big.itertuples()) + ".")
    steep = big[big.slope > 1.1]
    if total.slope <= 1.1:
        lines.append(("Within 0.1 of linear, as the thesis reports" if total.slope >= 0.9 else
                      "Below linear: costs that do not grow with the mesh (the skeleton's 212 joints, the walk's "
                      "frames, per-solve overheads) still weigh at these sizes")
                     + (f"; steeper stages ({', '.join(f'{r.quantity} {r.slope:.2f}' for r in steep.itertuples())}) "
                        "do not dominate." if len(steep) else "."))
    else:
        lines.append("Above 1.1: " + (", ".join(f"{r.quantity} ({r.slope:.2f})" for r in steep.itertuples())
                                      if len(steep) else "no single stage; the mix shifts towards the steeper ones")
                     + ".")
    comps = ["fitting closest-point s", "fitting factorisation s", "fitting solve s", "fitting triangular solves s",
             "fitting other s",
             "fitting evaluations", "fitting outer iterations", "fitting s per evaluation",
             "fitting s per outer iteration", "fitting fill ratio",
             "fairing factorisation s", "fairing solve s", "fairing evaluations", "fairing outer iterations"]
    parts = []
    for q in comps:
        r = get(q)
        if r is not None and np.isfinite(r.slope):
            parts.append(f"{q}: {r.smallest:.3g} -> {r.largest:.3g} (slope {r.slope:.2f})")
    if parts:
        lines.append("Inside the solving stages, smallest -> largest size (medians):\n\n" +
                     "".join(f"- {p}\n" for p in parts))
    # counterfactuals: the total's slope with parts of the time taken out, run by run
    cf = []
    n = runs.groupby("size")["source_vertices"].median()
    factor = runs.get("fitting_factor_s", 0.0) + runs.get("fairing_factor_s", 0.0)
    for label, t in (("without the factorisations (fairing + fitting)", runs["s_total"] - factor),
                     ("without the factorisations and the fitting's L-BFGS solves",
                      runs["s_total"] - factor - runs.get("fitting_solve_s", 0.0)),
                     ("without the fitting's closest-point queries",
                      runs["s_total"] - runs.get("closest_s_fitting", 0.0))):
        med = t.groupby(runs["size"]).median()
        try:
            cf.append(f"{label}: {fit_slope(n.loc[med.index], med)[0]:.2f}")
        except WorkbenchError:
            pass
    if cf:
        lines.append("The total's slope with parts of the time taken out (run by run, then medians): "
                     + "; ".join(cf) + ".")
    comp = [(q, get(q)) for q in ("fitting factorisation s", "fitting solve s", "fitting closest-point s",
                                  "fitting other s")]
    comp = [(q, r) for q, r in comp if r is not None and np.isfinite(r.slope)]
    if comp:
        fit = get("fitting")
        heavy = [(q, r) for q, r in comp if fit is not None and r.largest > 0.1 * fit.largest]
        if heavy:
            q, r = max(heavy, key=lambda qr: qr[1].slope)
            lines.append(f"The steepest part that weighs (> 10 % of the fitting at the largest size) is {q} "
                         f"(slope {r.slope:.2f}, {r.largest:.3g} s of {fit.largest:.3g} s).")
    return "\n".join(lines) + "\n"


def _wide(summary: pd.DataFrame) -> pd.DataFrame:
    """Rows per size, a column per stage: ``median [min-max]``."""
    out = {}
    for (size, sv, tv), g in summary.groupby(["size", "source_vertices", "target_vertices"], sort=True):
        row = {"source": int(sv), "target": int(tv), "runs": int(g.runs.max())}
        for r in g.itertuples():
            row[r.stage] = f"{r.median_s:.3g} [{r.min_s:.3g}-{r.max_s:.3g}]"
        out[size] = row
    return pd.DataFrame(list(out.values()))


# ------------------------------------------------------------------ the machine
def machine_facts() -> dict:
    """CPU model, cores, RAM, Python and library versions, as strings."""
    import importlib.metadata as md

    facts = {"cpu": "?", "cores": str(os.cpu_count())}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    facts["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        facts["cpu"] = platform.processor() or "?"
    if hasattr(os, "sched_getaffinity"):
        facts["cores usable"] = str(usable_cores())
    kib = _meminfo_kib("MemTotal")
    facts["RAM"] = f"{kib / 2**20:.1f} GiB" if kib else "?"
    facts["python"] = platform.python_version()
    facts["platform"] = platform.platform()
    for name in ("numpy", "scipy", "nlopt", "libigl", "scikit-sparse", "pandas", "trimesh", "dask", "distributed"):
        try:
            facts[name] = md.version(name)
        except md.PackageNotFoundError:
            facts[name] = "not installed"
    try:
        from ..solvers import _have_cholmod
        facts["factorisation"] = "CHOLMOD (scikit-sparse, simplicial LDL^T, AMD)" if _have_cholmod() \
            else "SuperLU (scipy splu)"
    except Exception:                                      # facts only
        pass
    return facts


def machine_line(keys=("cpu", "cores", "RAM", "python", "numpy", "scipy", "nlopt", "libigl")) -> str:
    """One line of :func:`machine_facts` for a report's header: ``"cpu ..., cores 2, ..."``.

    Examples
    --------
    >>> machine_line(("cores",)).startswith("cores ")
    True
    """
    f = machine_facts()
    return ", ".join(f"{k} {f[k]}" for k in keys if k in f)


# ------------------------------------------------------------------ plots
def _plot(runs: pd.DataFrame, columns: list, title: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = runs.groupby("size")
    med = g.median(numeric_only=True).sort_values("source_vertices")
    lo = g.min(numeric_only=True).loc[med.index]
    hi = g.max(numeric_only=True).loc[med.index]
    n = med["source_vertices"].to_numpy(float)
    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    for col in columns:
        if col not in med.columns:
            continue
        y = med[col].to_numpy(float)
        ok = y > 0
        if not ok.any():
            continue
        try:
            a, c = fit_slope(n, y)
            label = f"{_label(col)} (slope {a:.2f})"
        except WorkbenchError:
            a, label = None, _label(col)
        total = col in ("s_total", "s_correspondence") and col == columns[-1]
        yerr = np.vstack([y - lo[col].to_numpy(float), hi[col].to_numpy(float) - y])[:, ok]
        line = ax.errorbar(n[ok], y[ok], yerr=yerr, marker="o", ms=4, capsize=2,
                           lw=2.5 if total else 1.2, color="black" if total else None, label=label)
        if a is not None:                                  # the fitted power law, dotted
            ax.plot(n[ok], c * n[ok] ** a, ls=":", lw=0.8, color=line[0].get_color())
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("source vertices")
    ax.set_ylabel("seconds (median, bars min-max)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="best", title="curve (fitted slope a: t ~ n^a)", title_fontsize=7)
    from .tables import save_figure
    save_figure(fig, path)


# ------------------------------------------------------------------ the experiment
def _check_int(v, what: str, low: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
        raise WorkbenchError(f"timing: {what} must be an integer >= {low}, got {v!r}")
    return int(v)


def run_timing(*, sizes=SIZES, repeats: int = 3, largest_repeats: int | None = None, workers: int = 1,
               out: str | os.PathLike = "reports", target_shape: str = "tall_heavy_man",
               target_fraction: float = 0.4, n_landmarks: int = 60, seed: int = 0, solvers: bool = True,
               solver_repeats: int = 1, peers=PEERS, peer_cap: float = 120.0, peer_budget: float = 600.0,
               warmup: bool = True, progress: bool = True) -> dict:
    """Run the timing experiment and write its tables and plots into `out`.

    Parameters
    ----------
    sizes : sequence of int, keyword-only
        Source vertex counts (two or more; see :func:`size_ladder`).
    repeats : int, keyword-only
        Timed runs of the whole transfer per size (>= 1).
    largest_repeats : int, keyword-only, optional
        Runs at the largest size, if fewer are wanted there (default `repeats`).
    workers : int, keyword-only
        ``run_tasks`` workers: 1 (default) runs one job at a time in a worker
        process; 0 runs in this process.
    out : path, keyword-only
        The report folder.
    target_shape, target_fraction, n_landmarks, seed : keyword-only
        The ladder (:func:`size_ladder`).
    solvers : bool, keyword-only
        Also run the correspondence with ``solver="direct"`` per size.
    solver_repeats : int, keyword-only
        Runs of the direct solver per size.
    peers : sequence of str, keyword-only
        Peers of :data:`PEERS` to time (empty: none).
    peer_cap : float, keyword-only
        A peer is skipped at the larger sizes once it took more than this (seconds).
    peer_budget : float, keyword-only
        ... or once its next size is predicted to take more than this (seconds; from the
        local log-log slope of its last two sizes, at least linear), or more than half of
        the memory available.
    warmup : bool, keyword-only
        One untimed run at the smallest size first (imports, first-touch costs).
    progress : bool, keyword-only

    Returns
    -------
    dict
        ``runs`` (every timed run), ``summary`` (:func:`summarize`), ``slopes``,
        ``solvers``, ``peers`` (DataFrames), ``failures`` (list of str),
        ``machine`` (dict), ``load`` (load averages at start and end), ``seconds``, ``paths``.

    Notes
    -----
    The transfer and direct-solver runs go through one :func:`~workbench.batch.run_tasks`
    call; the reports are written when they are done, and again after each size of
    the peers (one ``run_tasks`` call per size, since whether a peer runs at a size
    depends on the smaller ones).

    Raises
    ------
    WorkbenchError
        Bad arguments, or no run succeeded.
    """
    from ..batch import run_tasks

    sizes = _check_sizes(sizes)
    if len(sizes) < 2:
        raise WorkbenchError("timing: needs at least two sizes to fit a slope")
    repeats = _check_int(repeats, "repeats", 1)
    largest_repeats = repeats if largest_repeats is None else _check_int(largest_repeats, "largest_repeats", 1)
    workers = _check_int(workers, "workers", 0)
    solver_repeats = _check_int(solver_repeats, "solver_repeats", 1)
    target_fraction = _check_fraction(target_fraction)
    n_landmarks = _check_int(n_landmarks, "n_landmarks", 3)
    if isinstance(peers, str):
        peers = (peers,)
    peers = tuple(peers)
    bad = [p for p in peers if p not in PEERS]
    if bad:
        raise WorkbenchError(f"timing: unknown peers {bad}, expected some of {PEERS}")
    try:
        peer_cap = float(peer_cap)
    except (TypeError, ValueError):
        raise WorkbenchError(f"timing: peer_cap must be a number of seconds, got {peer_cap!r}") from None
    if not peer_cap > 0:
        raise WorkbenchError(f"timing: peer_cap must be positive, got {peer_cap}")
    try:
        peer_budget = float(peer_budget)
    except (TypeError, ValueError):
        raise WorkbenchError(f"timing: peer_budget must be a number of seconds, got {peer_budget!r}") from None
    if not peer_budget > 0:
        raise WorkbenchError(f"timing: peer_budget must be positive, got {peer_budget}")
    from .datasets import TARGET_SHAPES
    if not isinstance(target_shape, str) or not target_shape:
        raise WorkbenchError(f"timing: target_shape must be a shape name, got {target_shape!r}")
    out = Path(out)
    load_start = os.getloadavg()
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    t_start = time.perf_counter()
    ordered = sorted(sizes)
    specs = {n: (n, target_shape, target_fraction, n_landmarks, seed) for n in ordered}
    from ..assets import makehuman as mh
    try:                                          # a bad shape fails here, before any worker starts
        mh.Shape.parse(TARGET_SHAPES.get(target_shape, target_shape))
    except WorkbenchError as exc:
        raise WorkbenchError(f"timing: target shape {target_shape!r}: {exc}") from None
    items, labels = [], []
    if warmup:
        items.append({"kind": "warmup", "spec": specs[ordered[0]]})
        labels.append(f"warm-up {ordered[0]}")
    for rep in range(max(repeats, largest_repeats)):                 # interleaved: drift hits every size
        for n in ordered:
            if rep < (largest_repeats if n == ordered[-1] else repeats):
                items.append({"kind": "transfer", "spec": specs[n], "repeat": rep})
                labels.append(f"transfer {n} #{rep}")
    if solvers:
        for rep in range(solver_repeats):
            for n in ordered:
                items.append({"kind": "direct", "spec": specs[n], "repeat": rep, "solver": "direct",
                              "what": "correspondence"})
                labels.append(f"direct {n} #{rep}")
    outcomes = run_tasks(_task, items, labels=labels, n_workers=workers, progress=progress, desc="timing")
    failures = [f"{o.label}: {o.error}" for o in outcomes if not o.ok]
    rows = [{**o.value, "worker": o.worker} for o in outcomes if o.ok and isinstance(o.value, dict)]
    runs = pd.DataFrame([r for r in rows if r["kind"] == "transfer"])
    if runs.empty:
        raise WorkbenchError("timing: every run failed:\n" + "\n".join(failures))
    direct = pd.DataFrame([r for r in rows if r["kind"] == "direct"])
    settings = dict(sizes=list(sizes), repeats=repeats, largest_repeats=largest_repeats, workers=workers,
                    target_shape=target_shape, target_fraction=target_fraction, n_landmarks=n_landmarks,
                    seed=seed, solver_repeats=solver_repeats if solvers else 0, peers=list(peers),
                    peer_cap=peer_cap, peer_budget=peer_budget)
    report = _Report(out, runs, direct, failures, settings, started, load_start, t_start)
    report.write([], pending=peers)            # the timing is on disk before the (slow) peers start
    peer_rows = _peer_sweep([specs[n] for n in ordered], peers, cap=peer_cap, budget=peer_budget,
                            workers=workers, progress=progress, failures=failures,
                            on_size=lambda rows, pending: report.write(rows, pending=pending))
    return report.write(peer_rows, pending=())


class _Report:
    """Writes the tables, plots and markdown; called again as the peers' results come in."""

    def __init__(self, out, runs, direct, failures, settings, started, load_start, t_start):
        self.out = Path(out)
        self.runs, self.direct, self.failures, self.settings = runs, direct, failures, settings
        self.started, self.load_start, self.t_start = started, load_start, t_start
        self.summary = summarize(runs)
        self.slopes = slopes(runs)
        self.solver_table = _solver_table(runs, direct)
        self.facts = machine_facts()
        self.paths = {k: self.out / f for k, f in (
            ("csv", "timing.csv"), ("runs", "timing_runs.csv"), ("solvers", "timing_solvers.csv"),
            ("peers", "timing_peers.csv"), ("md", "timing.md"), ("correspondence_png", "timing_correspondence.png"),
            ("transfer_png", "timing_transfer.png"))}
        self.out.mkdir(parents=True, exist_ok=True)
        every = pd.concat([runs, direct], ignore_index=True) if not direct.empty else runs
        for key, df in (("csv", self.summary), ("runs", every), ("solvers", self.solver_table)):
            with atomic_write(self.paths[key]) as fh:
                df.to_csv(fh, index=False)
        _plot(runs, [f"s_{_col(s)}" for s in CORRESPONDENCE_STAGES] + ["s_correspondence"],
              "Geometric correspondence against source size (thesis Fig. 6.9)", self.paths["correspondence_png"])
        _plot(runs, ["s_correspondence"] + [f"s_{_col(s)}" for s in TRANSFER_STAGES] + ["s_total"],
              "Whole transfer against source size (thesis Fig. 6.20)", self.paths["transfer_png"])

    def write(self, peer_rows: list, *, pending=()) -> dict:
        peer_table = _peer_table(self.runs, pd.DataFrame(peer_rows))
        with atomic_write(self.paths["peers"]) as fh:
            peer_table.to_csv(fh, index=False)
        load_end = os.getloadavg()
        elapsed = time.perf_counter() - self.t_start
        md = _markdown(self.runs, self.summary, self.slopes, self.solver_table, peer_table, self.failures,
                       self.facts, self.settings, (self.started, self.load_start, load_end, elapsed),
                       pending=tuple(pending))
        with atomic_write(self.paths["md"]) as fh:
            fh.write(md)
        return {"runs": self.runs, "summary": self.summary, "slopes": self.slopes, "solvers": self.solver_table,
                "peers": peer_table, "failures": list(self.failures), "machine": self.facts,
                "load": {"start": self.load_start, "end": load_end}, "seconds": elapsed, "paths": self.paths}


def _meminfo_kib(key: str) -> int | None:
    """A ``/proc/meminfo`` field in KiB (``"MemTotal"``, ``"MemAvailable"``), None where there is none."""
    return proc_kib(key, "/proc/meminfo")


def _mem_available_mib() -> float:
    kib = _meminfo_kib("MemAvailable")
    return kib / 1024 if kib else float("inf")


def _predict(done: list, n_next: int, key: str) -> float:
    """The next size's value of `key` from the peer's last two sizes (local log-log slope, at least 1)."""
    ran = [r for r in done if r["status"] == "ran" and r.get(key, 0) > 0]
    if not ran:
        return 0.0
    last = ran[-1]
    a = 1.0
    if len(ran) >= 2:
        prev = ran[-2]
        a = max(1.0, np.log(last[key] / prev[key]) / np.log(last["source_vertices"] / prev["source_vertices"]))
    return float(last[key] * (n_next / last["source_vertices"]) ** a)


def _peer_sweep(specs: list, peers: tuple, *, cap: float, budget: float, workers: int, progress: bool,
                failures: list, on_size) -> list:
    """The peers size by size, smallest first, each size through ``run_tasks``.

    A peer stops (the larger sizes are marked skipped) once a size took more than
    `cap` seconds, or when its next size is predicted (local log-log slope of its
    last two sizes, at least linear) to take more than `budget` seconds or more than
    half the memory available now.
    """
    from ..batch import run_tasks

    rows, done, stopped = [], {p: [] for p in peers}, {}
    if not peers:
        return rows
    for spec in specs:
        n = spec[0]
        active = [p for p in peers if p not in stopped]
        if active:
            items = [{"kind": "peer", "spec": spec, "peer": p} for p in active]
            outcomes = run_tasks(_task, items, labels=[f"peer {p} {n}" for p in active], n_workers=workers,
                                 progress=progress, desc=f"peers at {n}")
            for p, o in zip(active, outcomes):
                if o.ok:
                    r = o.value
                else:
                    failures.append(f"{o.label}: {o.error}")
                    r = {"size": n, "method": p, "status": f"failed: {(o.error or '').splitlines()[0][:150]}",
                         "seconds": float("nan"), "mean_error_%": float("nan"), "peak_MiB": float("nan")}
                    stopped[p] = "failed before"
                rows.append(r)
                done[p].append(r)
        for p in peers:
            if p in stopped and not any(r["size"] == n and r["method"] == p for r in rows):
                rows.append({"size": n, "method": p, "status": f"skipped: {stopped[p]}", "seconds": float("nan"),
                             "mean_error_%": float("nan"), "peak_MiB": float("nan")})
        k = specs.index(spec)
        for p in active:
            if p in stopped:
                continue
            r = done[p][-1]
            if r["status"] != "ran":
                stopped[p] = "failed at a smaller size"
            elif r["seconds"] > cap:
                stopped[p] = f"took {r['seconds']:.0f} s > {cap:g} s at {r['source_vertices']} vertices"
            elif k + 1 < len(specs):
                n_next = specs[k + 1][0]
                t_next = _predict(done[p], n_next, "seconds")
                m_next = _predict(done[p], n_next, "peak_MiB")
                avail = _mem_available_mib()
                if t_next > budget:
                    stopped[p] = f"predicted {t_next:.0f} s > {budget:g} s at {n_next} (from the smaller sizes)"
                elif m_next > 0.5 * avail:
                    stopped[p] = (f"predicted {m_next:.0f} MiB > half the available {avail:.0f} MiB "
                                  f"at {n_next} (from the smaller sizes)")
        on_size(rows, tuple(p for p in peers if p not in stopped) if k + 1 < len(specs) else ())
    return rows


def _solver_table(runs: pd.DataFrame, direct: pd.DataFrame) -> pd.DataFrame:
    """Per size, fairing and fitting: L-BFGS (medians of the timed runs) against the direct solve."""
    cols = ["size", "source_vertices", "target_vertices"]
    if direct.empty:
        return pd.DataFrame(columns=cols)
    lb = runs.groupby("size").median(numeric_only=True)
    di = direct.groupby("size").median(numeric_only=True)
    rows = []
    for size in sorted(set(lb.index) & set(di.index)):
        a, b = lb.loc[size], di.loc[size]
        row = {"size": int(size), "source_vertices": int(a.source_vertices), "target_vertices": int(a.target_vertices)}
        for st in ("fairing", "fitting"):
            row.update({
                f"{st}_lbfgs_s": a[f"s_{st}"], f"{st}_direct_s": b[f"s_{st}"],
                f"{st}_lbfgs_energy": a[f"{st}_energy"], f"{st}_direct_energy": b[f"{st}_energy"],
                f"{st}_energy_rel_diff": (a[f"{st}_energy"] - b[f"{st}_energy"]) / abs(b[f"{st}_energy"]),
                f"{st}_first_solve_rel_gap": (a[f"{st}_first_energy"] - b[f"{st}_first_energy"])
                / abs(b[f"{st}_first_energy"]),
                f"{st}_lbfgs_outer": a[f"{st}_outer"], f"{st}_direct_outer": b[f"{st}_outer"],
                f"{st}_lbfgs_evaluations": a[f"{st}_evaluations"],
            })
        row["lbfgs_mean_error_%"] = a["mean_error_%"]
        row["direct_mean_error_%"] = b["mean_error_%"]
        row["lbfgs_correspondence_s"] = a["s_correspondence"]
        row["direct_correspondence_s"] = b["s_correspondence"]
        rows.append(row)
    return pd.DataFrame(rows)


def _peer_table(runs: pd.DataFrame, peers: pd.DataFrame) -> pd.DataFrame:
    """The peers' rows, with ours (correspondence seconds, median of the timed runs) for comparison."""
    med = runs.groupby("size").median(numeric_only=True)
    ours = pd.DataFrame({"size": med.index.astype(int), "source_vertices": med.source_vertices.astype(int),
                         "target_vertices": med.target_vertices.astype(int), "method": "workbench",
                         "status": "ran", "seconds": med.s_correspondence, "mean_error_%": med["mean_error_%"],
                         "peak_MiB": med.peak_MiB}).reset_index(drop=True)
    if not peers.empty:
        for col in ("source_vertices", "target_vertices"):
            known = peers[col] if col in peers.columns else pd.Series(np.nan, index=peers.index)
            peers = peers.assign(**{col: known.fillna(peers["size"].map(med[col])).astype(int)})
    df = pd.concat([ours, peers], ignore_index=True) if not peers.empty else ours
    return df.sort_values(["method", "size"], kind="stable").reset_index(drop=True)


def _markdown(runs, summary, sl, solver_table, peer_table, failures, facts, settings, when, *,
              pending=()) -> str:
    from .tables import markdown_table

    started, load_start, load_end, elapsed = when
    mm = ", ".join(sorted(set(runs.memory_method)))
    threads = ", ".join(sorted(set(runs.threads)))
    ladder = runs.groupby("size").first().reset_index()[
        ["size", "source_vertices", "source_faces", "source_how", "target_vertices", "target_how",
         "max_influences", "n_landmarks"]]
    s = io.StringIO()
    w = s.write
    w("# Timing against mesh size\n\n")
    w("The thesis' Fig. 6.9 (geometric correspondence) and Fig. 6.20 (whole transfer): seconds per stage "
      "against the source's vertex count. Command: `workbench experiments timing`"
      f" (sizes {settings['sizes']}, repeats={settings['repeats']}"
      + (f", {settings['largest_repeats']} at the largest size (to keep the run short)" if settings["largest_repeats"] != settings["repeats"]
         else "") + f", workers={settings['workers']}).\n\n")
    w(f"Started {started}; took {elapsed / 60:.1f} min. Load average (1, 5, 15 min) at the start "
      f"{tuple(round(x, 2) for x in load_start)}, at the end {tuple(round(x, 2) for x in load_end)}; "
      f"the 1-minute load at the start of each run ranged {runs.load1.min():.2f}-{runs.load1.max():.2f}.\n\n")
    w("## Set-up\n\n")
    w("- Source: MakeHuman's default body with the `default` rig (212 joints) and a generated walk, remeshed "
      "(below). Each source vertex is written as its closest point on the body; its skin weights are the body's "
      "blended barycentrically there (all influences kept, rows sum to 1; a midpoint gets the mean of its edge's "
      "endpoints) and its true target position is the same surface point on the target shape.\n")
    w(f"- Target: `{settings['target_shape']}` remeshed the same way to {settings['target_fraction']:g} of the "
      "source's vertex count (not moved).\n")
    w(f"- Landmarks: {settings['n_landmarks']} **true** pairs (farthest-point sampled source vertices and their "
      "true positions snapped onto the target), so the timing does not depend on the quality of automatic "
      "landmarks; the `landmarks` stage therefore only validates given pairs (automatic landmarks are not timed).\n")
    w("- Every run is a whole `TransferPipeline` run (correspondence, joints, orientation, motion, skin, assemble) "
      "with the stage cache off, through `workbench.batch.run_tasks` "
      + ("in this process (`workers=0`)" if settings["workers"] == 0 else
         f"with {settings['workers']} worker process(es), one job at a time")
      + "; the repeats are interleaved over the sizes (one pass over all sizes per repeat) and a warm-up run at the "
        "smallest size is discarded. Default stage parameters (fairing: implicit flow, L-BFGS preconditioned by a "
        "CHOLMOD factor; fitting: deformation-gradient smoothness, 4-step stiffness schedule, symmetric closest points).\n")
    w(f"- Threads in the runs: {threads} (Dask's nanny sets these to 1 in its workers); the timed runs ran in "
      f"{runs.pid.nunique()} process(es) (pid {', '.join(map(str, sorted(runs.pid.unique())))}).\n")
    w(f"- Peak memory (`peak_MiB`): {mm}. VmHWM = the resident high-water mark of `/proc/self/status`, reset "
      "through `/proc/self/clear_refs` before each run, minus the resident size before the run (taken after a "
      "garbage collection and glibc's `malloc_trim(0)`, so that freed heap is not silently re-used): it counts native "
      "allocations (CHOLMOD, libigl, BLAS) that tracemalloc misses and costs no time, but counts pages, not bytes, "
      "misses memory re-used inside the allocator and includes library pages first touched in the run. "
      "(ru_maxrss, the fallback, is a lower bound: 0 unless a run exceeds the worker's earlier peak.)\n")
    w("- Factorisation and closest-point times are measured by wrapping `workbench.solvers.factorize` and "
      "`ClosestPointQuery.query` during each run (microseconds per call); solve times and evaluation counts are "
      "the stages' own `solver_info`.\n\n")
    w("Machine: " + "; ".join(f"{k}: {v}" for k, v in facts.items()) + ".\n\n")
    w("### The ladder\n\n")
    w(markdown_table(ladder))
    w("\n## Seconds per stage: median [min-max]\n\n")
    w(markdown_table(_wide(summary)))
    w("\nLong format with quartiles: `timing.csv`; every run: `timing_runs.csv`.\n\n")
    w("![correspondence](timing_correspondence.png)\n![transfer](timing_transfer.png)\n\n")
    w("## Slopes (t ~ c n^a, least squares on log-log medians)\n\n")
    w(markdown_table(sl[sl.kind == "seconds"][["quantity", "slope", "smallest", "largest", "share_at_largest"]]))
    w("\nCounters (medians per size, same fit):\n\n")
    w(markdown_table(sl[sl.kind == "counter"][["quantity", "slope", "smallest", "largest"]]))
    w("\n" + "".join(f"- {k}: {v[1]}\n" for k, v in _DIAGNOSTICS.items()))
    dmed = _diagnostic_frame(runs).groupby("size").median(numeric_only=True).reset_index()
    dmed = dmed[["size", "source_vertices"] + [k for k in _DIAGNOSTICS if k in dmed.columns]]
    w("\n### Counters per size (medians)\n\n")
    extra = runs.groupby("size").median(numeric_only=True).reset_index()[["size", "mean_error_%"]]
    w(markdown_table(dmed.merge(extra, on="size"), digits=4))
    w("\n## Where the time grows\n\n")
    w(_diagnosis(sl, runs))
    w("\n## Solvers: nlopt L-BFGS against the direct sparse solve\n\n")
    if solver_table.empty:
        w("Not run.\n")
    else:
        w("L-BFGS: medians of the timed runs above; direct: `solver=\"direct\"` for fairing and fitting, "
          f"{settings['solver_repeats']} run(s) of the correspondence per size. Energies are the stages' histories' "
          "last values (normalised frame); `first_solve_rel_gap` compares the first solve of each stage, which "
          "starts from the same point on both paths, while later outer iterations follow slightly different "
          "paths (closest points recomputed from different iterates).\n\n")
        for st in ("fairing", "fitting"):
            cols = ["source_vertices"] + [c for c in solver_table.columns if c.startswith(st + "_")]
            w(f"**{st}**\n\n")
            w(markdown_table(solver_table[cols], digits=4))
            w("\n")
        w(markdown_table(solver_table[["source_vertices", "lbfgs_correspondence_s", "direct_correspondence_s",
                                       "lbfgs_mean_error_%", "direct_mean_error_%"]], digits=4))
    w("\n## Peers of the correspondence benchmark\n\n")
    if pending:
        w(f"**Still running** ({', '.join(pending)}): this file is rewritten after each size.\n\n")
    if set(peer_table.method) == {"workbench"}:
        w("Not run.\n" if not pending else "")
    else:
        w(f"Started from the same similarity alignment with the same true landmarks (see "
          f"`workbench.experiments.correspondence`), one run per size (seconds: the peer alone). A peer is "
          f"skipped at the larger sizes once it took more than {settings['peer_cap']:g} s at a size, or when its "
          f"next size is predicted (local log-log slope of its last two sizes, at least linear) to take more than "
          f"{settings['peer_budget']:g} s or more than half of the memory available then. `workbench` is our "
          "correspondence (median of the timed runs). Error: mean distance to the true positions, % of the "
          "target's height. Peak memory as above (VmHWM growth).\n\n")
        w(markdown_table(peer_table[["method", "source_vertices", "target_vertices", "status", "seconds",
                                     "mean_error_%", "peak_MiB"]]))
        skipped = peer_table[peer_table.status.str.startswith("skipped")]
        if len(skipped):
            w("\nSkipped: " + "; ".join(f"{r.method} at {r.source_vertices}" for r in skipped.itertuples()) + ".\n")
    if failures:
        w("\n## Failures\n\n" + "".join(f"- {f}\n" for f in failures))
    return s.getvalue()


# ------------------------------------------------------------------ command line
def add_timing_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``timing`` to the ``workbench experiments`` subparsers; ``set_defaults(func=cmd_timing)``."""
    p = subparsers.add_parser("timing", help="seconds per stage against mesh size (thesis Fig. 6.9 and 6.20)")
    p.add_argument("--out", default="reports", help="report folder (default: reports)")
    p.add_argument("--sizes", nargs="+", type=int, default=list(SIZES),
                   help=f"source vertex counts (default: {' '.join(map(str, SIZES))})")
    p.add_argument("--repeats", type=int, default=3, help="runs per size (default 3)")
    p.add_argument("--largest-repeats", type=int, default=None, help="runs at the largest size (default: --repeats)")
    p.add_argument("--workers", type=int, default=1,
                   help="run_tasks worker processes (default 1: one run at a time; 0: in this process)")
    p.add_argument("--target-shape", default="tall_heavy_man")
    p.add_argument("--target-fraction", type=float, default=0.4, help="target size / source size (default 0.4)")
    p.add_argument("--n-landmarks", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-solvers", action="store_true", help="skip the direct-solver comparison")
    p.add_argument("--solver-repeats", type=int, default=1, help="direct-solver runs per size (default 1)")
    p.add_argument("--peers", nargs="*", default=list(PEERS), choices=list(PEERS),
                   help="peers to time (default all; none: --peers)")
    p.add_argument("--peer-cap", type=float, default=120.0,
                   help="skip a peer at larger sizes once it took more than this many seconds (default 120)")
    p.add_argument("--peer-budget", type=float, default=600.0,
                   help="skip a peer at a size it is predicted to need more seconds than this for (default 600)")
    p.add_argument("--no-warmup", action="store_true", help="no discarded warm-up run")
    p.set_defaults(func=cmd_timing)
    return p


def cmd_timing(args) -> int:
    """Run :func:`run_timing` from parsed arguments, print the medians and slopes; returns 0."""
    res = run_timing(sizes=tuple(args.sizes), repeats=args.repeats, largest_repeats=args.largest_repeats,
                     workers=args.workers, out=args.out, target_shape=args.target_shape,
                     target_fraction=args.target_fraction, n_landmarks=args.n_landmarks, seed=args.seed,
                     solvers=not args.no_solvers, solver_repeats=args.solver_repeats, peers=tuple(args.peers),
                     peer_cap=args.peer_cap, peer_budget=args.peer_budget, warmup=not args.no_warmup)
    med = res["summary"].pivot(index="source_vertices", columns="stage", values="median_s")
    order = [s for s in STAGES + _TOTALS if s in med.columns]
    print(med[order].to_string(float_format=lambda v: f"{v:.3g}"))
    sl = res["slopes"]
    print(sl[sl.kind == "seconds"][["quantity", "slope"]].to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    for f in res["failures"]:
        print(f"failed: {f}")
    print(f"wrote {', '.join(str(p) for p in res['paths'].values())}")
    return 0
