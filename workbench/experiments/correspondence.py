"""The correspondence benchmark: our pipeline and its peers on pairs with known answers.

``workbench experiments correspondence`` writes ``reports/correspondence.csv``,
``reports/correspondence.md`` and ``reports/correspondence_cumulative.png``.

For every pair of :func:`~workbench.experiments.datasets.correspondence_pairs`
(MakeHuman's default body -> a shape variant, decimated or re-topologised,
moved by a similarity) and for two kinds of landmarks (``truth``: source
vertices by farthest-point sampling with their true target positions;
``auto``: found without input), it runs:

- ``workbench``: :func:`workbench.correspond`;
- ``workbench_fast``: the same with :func:`~workbench.pipeline.fast_params` (no
  landmark-shaped rest frames, the refit of automatic landmarks only where the pose differs);
- ``closest``: similarity alignment + closest point on the target;
- ``nricp_amberg`` and ``nricp_sumner``: trimesh's non-rigid ICPs, started from
  the same alignment with the same landmarks (scaled so the target is 1.75
  units tall, where their default thresholds make sense).

A second table (``correspondence_posed.csv`` and a section of the Markdown)
runs the same on targets in a T-pose (:func:`~workbench.experiments.datasets.posed_variant`:
the arms raised 50 deg out of MakeHuman's A-pose, decimated), where the source's
pose is not the target's: ``workbench``, ``workbench_unposed`` (the same without
the posing stage, ``pose="none"``), ``workbench_fast``, ``closest`` and ``nricp_sumner``.

Errors are distances of every source vertex's new position to its true
position on the target, in % of the target's height; ``heldout`` is the mean
error at landmarks left out of the fit; ``flipped`` counts triangles whose
orientation differs from the truth's; ``lr_swap`` is the % of lateral
vertices that landed nearer their mirror image. ``seconds`` is the method's wall
time; ``peak_MiB`` its peak resident memory growth, read from the kernel's
high-water mark (:class:`~workbench.experiments.memory.PeakMemory`), which costs
no time: ``tracemalloc``, used before 2026-12-19, hooked every Python allocation
and made our pipeline about 30 % slower (and saw no native memory).

``correspondence_parts.csv`` splits every method's errors by the source vertex's
body part (:func:`source_parts`: the part with the largest skin weight of
MakeHuman's ``cmu_mb`` rig, as in the characters table), and the Markdown's
last section shows where our method's errors lie with true and with automatic
landmarks, which parts the difference between the two comes from, and how far
each shape's truth is from keeping relative levels along the legs
(:func:`level_departure`), which automatic landmarks and a smooth fit assume.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from .._files import atomic_write
from ..errors import WorkbenchError
from ..metrics import correspondence_errors, cumulative_curve, errors_by_label, flipped_triangles, left_right_swaps
from ..model import Landmarks, Mesh, SurfacePoint
from .datasets import CorrespondencePair, correspondence_pairs
from .memory import PeakMemory
from .timing import machine_line

__all__ = ["truth_landmarks", "benchmark_landmarks", "peer_correspondence", "source_parts", "level_departure", "run_pair", "run_benchmark",
           "target_check", "METHODS", "POSED_METHODS", "PAIRED", "REGIONS", "PEERS"]

METHODS = ("workbench", "workbench_fast", "closest", "nricp_amberg", "nricp_sumner")
#: our configurations whose seconds the other methods' are paired with, and the column of that ratio
PAIRED = {"workbench": "x_ours", "workbench_fast": "x_fast"}
#: the methods of the posed-target table (``workbench_unposed``: our pipeline with ``pose="none"``)
POSED_METHODS = ("workbench", "workbench_unposed", "workbench_fast", "closest", "nricp_sumner")
THRESHOLDS = np.linspace(0.0, 5.0, 101)
#: the Markdown's body regions: fine body parts (:data:`~workbench.experiments.characters.PARTS`) merged
REGIONS = {"head": ("head",), "trunk": ("trunk",), "arms": ("upper arm", "forearm"), "hands": ("hand",),
           "legs": ("thigh", "shin"), "feet": ("foot",)}


def source_parts(source: Mesh) -> np.ndarray | None:
    """The body part of every source vertex, or None when the source is not MakeHuman's body topology.

    Parameters
    ----------
    source : Mesh
        ``n`` vertices; MakeHuman's 13380-vertex body in any shape.

    Returns
    -------
    (n,) int64 or None
        An index into :data:`~workbench.experiments.characters.PARTS`: the part
        whose joints carry most of the vertex's skin weight in MakeHuman's ``cmu_mb``
        rig (the weights are per base-mesh vertex, so any shape of the body has them).
    """
    from ..assets import makehuman as mh
    from .characters import RIG_PARTS, part_weights

    character = mh.load_character("cmu_mb")
    if source.n_vertices != character.mesh.n_vertices or not np.array_equal(source.F, character.mesh.F):
        return None
    return part_weights(character, RIG_PARTS["makehuman_cmu_mb"]).argmax(axis=1)


def level_departure(pair: CorrespondencePair, labels: np.ndarray, *, bins: int = 10) -> np.ndarray:
    """How far the true correspondence is from a map that keeps relative levels along the legs.

    Each leg vertex of the source (thigh, shin or foot, both sides) has a fraction
    ``f_s`` of the way from the legs' highest vertex to their lowest, along the
    source's up axis (+Y, MakeHuman's), and its true position on the target a fraction
    ``f_t`` of the same way along the target's up (the source's up turned by the best
    similarity from the source to the truth, :func:`~workbench.geometry.similarity.similarity`).
    A landmark rule that places points at relative levels, or a smooth stretch, makes
    ``f_t = f_s``.

    Parameters
    ----------
    pair : CorrespondencePair
        A pair whose source is MakeHuman's body.
    labels : (n,) int64
        The source's body parts (:func:`source_parts`).
    bins : int, keyword-only
        How many equal bins of ``f_s``.

    Returns
    -------
    (bins,) float64
        Per bin, the mean of ``f_t - f_s`` times the legs' extent on the target, in %
        of the target's height: how much lower (+) or higher (-) the truth puts those
        vertices than the same fraction of the way.
    """
    from ..geometry.similarity import similarity
    from .characters import PARTS

    legs = np.isin(labels, [PARTS.index(f"{side} {kind}") for side in "LR" for kind in ("thigh", "shin", "foot")])
    if not legs.any():
        raise WorkbenchError(f"level_departure: no leg vertices in the labels of {pair.name}")
    up = similarity(pair.source.V, pair.truth).R @ np.array([0.0, 1.0, 0.0])
    hs, ht = pair.source.V[legs, 1], pair.truth[legs] @ up
    fs, ft = (hs.max() - hs) / np.ptp(hs), (ht.max() - ht) / np.ptp(ht)
    which = np.minimum((fs * bins).astype(int), bins - 1)
    out = np.array([(ft - fs)[which == k].mean() for k in range(bins)])
    return 100.0 * out * np.ptp(ht) / pair.height


def _fps(V: np.ndarray, k: int, seed: int) -> np.ndarray:
    """Farthest-point sampling of `k` vertex indices (Euclidean), deterministic for a seed."""
    rng = np.random.default_rng(seed)
    idx = [int(rng.integers(len(V)))]
    d = np.linalg.norm(V - V[idx[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        idx.append(i)
        d = np.minimum(d, np.linalg.norm(V - V[i], axis=1))
    return np.array(idx)


def _snap(mesh: Mesh, P: np.ndarray) -> list:
    from ..geometry.closest import ClosestPointQuery
    cp = ClosestPointQuery(mesh.V, mesh.F).query(P)
    return [SurfacePoint(int(f), b) for f, b in zip(cp.faces, cp.barycentric)]


def truth_landmarks(pair: CorrespondencePair, k: int, *, seed: int = 0) -> tuple[Landmarks, np.ndarray]:
    """`k` source vertices (farthest-point sampled) and their true positions snapped onto the target."""
    idx = _fps(pair.source.V, k, seed)
    src = [SurfacePoint.at_vertex(pair.source, int(i)) for i in idx]
    return Landmarks(src, _snap(pair.target, pair.truth[idx])), idx


def _split(lm: Landmarks, every: int) -> tuple[Landmarks, Landmarks]:
    keep = [k for k in range(len(lm)) if k % every != every - 1]
    held = [k for k in range(len(lm)) if k % every == every - 1]
    return lm.take(keep), lm.take(held)


def benchmark_landmarks(pair: CorrespondencePair, landmarks: str, *, n_landmarks: int = 60, held_every: int = 6,
                        seed: int = 0) -> tuple[Landmarks, Landmarks, float]:
    """The benchmark's landmarks of one pair: ``(fitted, held_out, seconds to find them)``.

    ``n_landmarks * held_every / (held_every - 1)`` pairs are made (72 for 60 and 6), true
    (:func:`truth_landmarks`) or automatic (:func:`~workbench.stages.landmarks.auto_landmarks`),
    and every `held_every`-th is held out of the fit.
    """
    n_total = int(round(n_landmarks * held_every / (held_every - 1)))
    t0 = time.perf_counter()
    if landmarks == "truth":
        lm_all, _ = truth_landmarks(pair, n_total, seed=seed)
    else:
        from ..stages.landmarks import auto_landmarks
        lm_all = auto_landmarks(pair.source, pair.target, n=n_total, seed=seed)
    seconds = time.perf_counter() - t0
    return (*_split(lm_all, held_every), seconds)


def peer_correspondence(method: str, target: Mesh, height: float, lm: Landmarks, aligned: Mesh) -> np.ndarray:
    """A peer's new source positions ``(n, 3)`` on `target`, started from the `aligned` source.

    ``closest``: closest point; ``nricp_amberg`` / ``nricp_sumner``: trimesh's
    non-rigid ICPs with the landmarks `lm`, run with the target scaled to 1.75
    units tall (`height` is the target's), where their default thresholds make sense.
    """
    from ..geometry.closest import ClosestPointQuery
    if method == "closest":
        return ClosestPointQuery(target.V, target.F).query(aligned.V).points
    if method not in ("nricp_amberg", "nricp_sumner"):
        raise WorkbenchError(f"peer_correspondence: unknown method {method!r}, expected one of {PEERS}")
    import trimesh
    from trimesh import registration
    c = target.V.mean(axis=0)
    s = 1.75 / height
    src = trimesh.Trimesh((aligned.V - c) * s, aligned.F, process=False)
    tgt = trimesh.Trimesh((target.V - c) * s, target.F, process=False)
    faces = np.array([p.face for p in lm.source])
    bary = np.array([p.barycentric for p in lm.source])
    rt = np.array([p.position(target) for p in lm.target])
    fn = registration.nricp_amberg if method == "nricp_amberg" else registration.nricp_sumner
    out = fn(src, tgt, source_landmarks=(faces, bary), target_positions=(rt - c) * s)
    return np.asarray(out) / s + c


def _check_repeats(repeats) -> int:
    if isinstance(repeats, bool) or not isinstance(repeats, (int, np.integer)) or repeats < 1:
        raise WorkbenchError(f"correspondence benchmark: repeats must be a positive integer, got {repeats!r}")
    return int(repeats)


def _run_method(method: str, pair: CorrespondencePair, landmarks: str, lm: Landmarks, aligned: Mesh,
                cache: bool) -> tuple[np.ndarray, float, dict, PeakMemory]:
    """One timed run of `method`: new source positions, wall seconds, our stages' seconds, memory."""
    from ..pipeline import automatic_params, correspond, fast_params, stage_seconds

    per_stage = {}
    with PeakMemory() as peak:
        t1 = time.perf_counter()
        if method in ("workbench", "workbench_unposed", "workbench_fast"):
            # as correspond(.., "auto"): a weak first fit, then one refit with refined pairs,
            # each posed only where the pose differs clearly
            weight = automatic_params() if landmarks == "auto" else {}
            if method == "workbench_unposed":
                weight["pose"] = "none"
            if method == "workbench_fast":
                weight.update(fast_params())
            res = correspond(pair.source, pair.target, lm, cache=cache, **weight)
            X = res.new_source.V
            per_stage = {f"s_{k.split(' ')[0]}": v for k, v in stage_seconds(res.timings).items()}
        else:
            X = peer_correspondence(method, pair.target, pair.height, lm, aligned)
        seconds = time.perf_counter() - t1
    return X, seconds, per_stage, peak


def run_pair(pair: CorrespondencePair, landmarks: str, methods=METHODS, *, n_landmarks: int = 60,
             held_every: int = 6, seed: int = 0, cache: bool = False, repeats: int = 1) -> tuple[list, dict, list]:
    """Run every method on one pair; returns table rows, the cumulative error curve per method and
    the rows of the per-body-part table (empty when the source is not MakeHuman's body, see
    :func:`source_parts`).

    With ``repeats > 1`` the methods run that many times, interleaved (every method once,
    then again), so that a slow spell of a shared machine falls on all of them alike;
    ``seconds`` (and our stages' ``s_*``) are the medians, ``seconds_min`` /
    ``seconds_max`` the spread, ``peak_MiB`` the largest. Every method is deterministic,
    so the errors are those of the first run; a repeat that gives other positions is an error.
    """
    from ..stages.alignment import Alignment

    repeats = _check_repeats(repeats)
    lm, held, t_landmarks = benchmark_landmarks(pair, landmarks, n_landmarks=n_landmarks, held_every=held_every,
                                                seed=seed)
    held_f = np.array([p.face for p in held.source])
    held_b = np.array([p.barycentric for p in held.source])

    def at_held(V):                                          # the held-out source points, evaluated on V
        return np.einsum("ki,kij->kj", held_b, V[pair.source.F[held_f]])
    from .characters import PARTS

    rows, curves, part_rows = [], {}, []
    labels = source_parts(pair.source)
    lateral = pair.source.V[:, 0] - np.median(pair.source.V[:, 0])
    aligned = Alignment(cache=False).run(pair.source, pair.target, lm).aligned
    runs = {m: [] for m in methods}
    for _ in range(repeats):
        for method in methods:
            runs[method].append(_run_method(method, pair, landmarks, lm, aligned, cache))
    # each repeat runs every method in turn, so a method's time over ours in the same repeat is a
    # paired ratio: a slow or fast moment of the shared machine scales both
    paired = {col: np.array([r[1] for r in runs[m]]) for m, col in PAIRED.items() if m in runs}
    for method in methods:
        X = runs[method][0][0]
        for k, (Xk, *_rest) in enumerate(runs[method][1:], start=2):
            if not np.allclose(Xk, X, rtol=0.0, atol=1e-9 * pair.height):
                raise WorkbenchError(f"correspondence benchmark: {method} on {pair.name} gave other positions "
                                     f"in run {k} of {repeats} (largest change {np.abs(Xk - X).max():.3g})")
        seconds = np.array([r[1] for r in runs[method]])
        per_stage = {k: float(np.median([r[2][k] for r in runs[method]])) for k in runs[method][0][2]}
        peak = max((r[3] for r in runs[method]), key=lambda q: q.peak_kib)
        err = correspondence_errors(X, pair.truth, pair.height)
        held_err = 100 * np.linalg.norm(at_held(X) - at_held(pair.truth), axis=1).mean() / pair.height
        rows.append({
            "pair": pair.name, "landmarks": landmarks, "method": method,
            "source_vertices": pair.source.n_vertices, "target_vertices": pair.target.n_vertices,
            "n_landmarks": len(lm), "seconds": float(np.median(seconds)), "seconds_min": float(seconds.min()),
            "seconds_max": float(seconds.max()),
            **{col: float(np.median(seconds / paired[col])) if col in paired else float("nan")
               for col in PAIRED.values()},
            "repeats": int(repeats), "s_landmarks_found": t_landmarks, **per_stage,
            "peak_MiB": peak.peak_kib / 1024, "memory_method": peak.method, "mean_%": err["mean"], "p95_%": err["p95"],
            "max_%": err["max"], "heldout_%": held_err, "flipped": flipped_triangles(pair.truth, X, pair.source.F),
            "lr_swap_%": left_right_swaps(X, pair.truth, lateral),
        })
        curves[method] = cumulative_curve(err["per_vertex"], THRESHOLDS)
        if labels is not None:
            for k, st in errors_by_label(err["per_vertex"], labels).items():
                part_rows.append({"pair": pair.name, "landmarks": landmarks, "method": method, "part": PARTS[k],
                                  "vertices": st["vertices"], "mean_%": st["mean"], "p95_%": st["p95"],
                                  "sum_%": st["sum"]})
    return rows, curves, part_rows


def _runs_text(repeats: int) -> str:
    if repeats == 1:
        return "one run"
    return (f"median of {repeats} runs, the methods interleaved; the spread is in the CSV's "
            "`seconds_min` and `seconds_max`")


def _markdown(df: pd.DataFrame) -> str:
    cols = ["pair", "landmarks", "method", "target_vertices", "seconds", "x_ours", "mean_%", "p95_%", "max_%",
            "heldout_%", "flipped", "lr_swap_%", "peak_MiB"]
    from .tables import markdown_table
    return markdown_table(df, cols)


def _region(part: str) -> str:
    kind = part.split(" ", 1)[1] if part[:2] in ("L ", "R ") else part
    return next(r for r, kinds in REGIONS.items() if kind in kinds)


def _where_table(parts: pd.DataFrame, method: str = "workbench") -> str:
    """Markdown: per pair, `method`'s mean error per body region with true / automatic landmarks,
    and each region's share of the difference (auto minus truth, summed over vertices)."""
    from .tables import markdown_table

    ours = parts[parts.method == method].assign(region=lambda d: d.part.map(_region))
    rows = []
    for pair, g in ours.groupby("pair", sort=False):
        if set(g.landmarks) != {"truth", "auto"}:
            continue
        agg = g.groupby(["region", "landmarks"])[["sum_%", "vertices"]].sum()
        excess = g[g.landmarks == "auto"]["sum_%"].sum() - g[g.landmarks == "truth"]["sum_%"].sum()
        row = {"pair": pair}
        for region in REGIONS:
            t, a = (agg.loc[(region, m)] for m in ("truth", "auto"))
            row[f"{region} truth / auto"] = f"{t['sum_%'] / t.vertices:.3f} / {a['sum_%'] / a.vertices:.3f}"
        for region in REGIONS:
            d = agg.loc[(region, "auto"), "sum_%"] - agg.loc[(region, "truth"), "sum_%"]
            row[f"{region} share"] = f"{100 * d / excess:.0f} %" if excess > 0 else "-"
        rows.append(row)
    if not rows:
        return ""
    df = pd.DataFrame(rows)
    return markdown_table(df, list(df.columns))


_SPEED_TARGET_VERTICES = 6000
#: the peers the targets compare with (``workbench_unposed`` is ours without a stage, not a peer)
PEERS = ("closest", "nricp_amberg", "nricp_sumner")


def target_check(df: pd.DataFrame, *, ours: str = "workbench") -> pd.DataFrame:
    """Per pair and kind of landmarks, our errors and time against the issue's targets.

    Parameters
    ----------
    df : pandas.DataFrame
        The benchmark's table (``pair``, ``landmarks``, ``method``, ``seconds``,
        ``x_ours``, ``mean_%``, ``p95_%``), one row per pair, landmarks and method.
    ours : str, keyword-only
        The method judged, a key of :data:`PAIRED` (``workbench`` or ``workbench_fast``):
        its speed-ups are read from that key's column (``x_ours`` or ``x_fast``).

    Returns
    -------
    pandas.DataFrame
        A row per pair and kind of landmarks with our ``mean_%`` / ``p95_%``, the
        best peer's (the lowest of :data:`PEERS` with the same landmarks, per column:
        the strictest reading of "the best peer"), ``mean_ratio`` / ``p95_ratio`` (ours
        over it; the target is <= 0.5), ``auto_over_truth`` (our mean with automatic
        landmarks over ours with true ones on that pair, on the ``auto`` rows; the
        target is <= 1.5), ``seconds`` (<= 10 on a 13380 -> ~5000 pair) and
        ``x_nricp``, the paired speed-up over the faster of the non-rigid ICP peers
        (>= 3). No peer reaches our error, so the target's "fastest peer of equal or
        better error" is read as the fastest peer that is more than a closest point.

    Examples
    --------
    >>> rows = [dict(pair="p", landmarks=lm, method=m, seconds=s, x_ours=x, **{"mean_%": e, "p95_%": 2 * e})
    ...         for lm, k in (("truth", 1.0), ("auto", 2.0))
    ...         for m, s, x, e in (("workbench", 3.0, 1.0, 0.1 * k), ("nricp_sumner", 12.0, 4.0, 0.25),
    ...                            ("nricp_amberg", 24.0, 8.0, 0.5), ("closest", 0.1, 0.03, 1.0))]
    >>> t = target_check(pd.DataFrame(rows))
    >>> t[["landmarks", "mean_ratio", "p95_ratio", "auto_over_truth", "x_nricp"]].values.tolist()
    [['truth', 0.4, 0.4, nan, 4.0], ['auto', 0.8, 0.8, 2.0, 4.0]]
    """
    if ours not in PAIRED:
        raise WorkbenchError(f"target_check: ours must be one of {list(PAIRED)}, got {ours!r}")
    need = {"pair", "landmarks", "method", "seconds", PAIRED[ours], "mean_%", "p95_%"}
    if not need <= set(df.columns):
        raise WorkbenchError(f"target_check: the table lacks the columns {sorted(need - set(df.columns))}")
    key = ["pair", "landmarks"]
    mine = df[df.method == ours].set_index(key)
    peers = df[df.method.isin(PEERS)].groupby(key)
    rows = []
    for (pair, mode), r in mine.iterrows():
        if (pair, mode) not in peers.groups:
            continue
        g = peers.get_group((pair, mode))
        nricp = g[g.method.str.startswith("nricp")]
        truth = mine["mean_%"].get((pair, "truth"), np.nan) if mode == "auto" else np.nan
        best_mean, best_p95 = g["mean_%"].min(), g["p95_%"].min()
        rows.append({"pair": pair, "landmarks": mode, "target_vertices": r.get("target_vertices", np.nan),
                     "mean_%": r["mean_%"], "peer_mean_%": best_mean, "mean_ratio": r["mean_%"] / best_mean,
                     "p95_%": r["p95_%"], "peer_p95_%": best_p95, "p95_ratio": r["p95_%"] / best_p95,
                     "auto_over_truth": r["mean_%"] / truth, "seconds": r["seconds"],
                     "x_nricp": nricp[PAIRED[ours]].min() if len(nricp) else np.nan})
    return pd.DataFrame(rows, columns=["pair", "landmarks", "target_vertices", "mean_%", "peer_mean_%", "mean_ratio",
                                       "p95_%", "peer_p95_%", "p95_ratio", "auto_over_truth", "seconds", "x_nricp"])


_REMESH_TEXT = (
    "Remeshings: `decimate-0.4`, libigl's qslim to 40 % of the faces (about half of its vertices stay where "
    "a body vertex was); `topology-notoes`, MPFB2's body without toes, whose 12272 vertices are all body "
    "vertices (so every target vertex sits at a true source position, which a fit can lock onto); "
    "`resample-notoes`, the same faces with every vertex moved along the surface off the body's vertices "
    "(`datasets.resample_topology`; 0.11-0.12 % of the height away, median), moved like the `topology` "
    "pair.\n")

_TARGETS_INTRO = (
    "\n## Against the issue's targets\n\nPer pair: our mean and p95 error against the best peer's with the "
    "same landmarks (the lowest of the peers per column; target: ratio <= 0.5), our mean with automatic "
    "landmarks over ours with true ones (target <= 1.5), our seconds (target <= 10) and the paired speed-up "
    "over the faster of the two non-rigid ICP peers (`x_nricp`, target >= 3; no peer reaches our error, and "
    "the closest-point baseline, ten times worse, is not counted). The time targets name 13380 -> ~5000 vertex "
    "pairs, so the summary counts them on the targets of at most 6000 vertices only.\n\n")


_FAST_INTRO = (
    "The same for `workbench_fast`, our pipeline with `fast_params()`: the aligned source's rest frames "
    "for given landmarks (no landmark-shaped frames), and for automatic ones a refit only where the "
    "target's pose differs from the source's (none on a same-pose pair; one, as by default, on a T-posed "
    "target). Its speed-up is paired "
    "with its own seconds (`x_fast` in the CSV); automatic over true landmarks compares its own two "
    "rows.\n\n")


def _targets_text(check: pd.DataFrame) -> str:
    """Markdown: the target table and, per target, on how many of its rows it holds."""
    from .tables import markdown_table

    def held(mask, rows):
        rows = rows[rows.notna()]
        return f"{int((mask[rows.index]).sum())} of {len(rows)}"

    lines = []
    for mode, g in check.groupby("landmarks", sort=False):
        small = g[g.target_vertices <= _SPEED_TARGET_VERTICES]       # the time targets name ~5000-vertex targets
        lines.append(f"- {mode} landmarks: mean <= half the best peer's on {held(g.mean_ratio <= 0.5, g.mean_ratio)}, "
                     f"p95 on {held(g.p95_ratio <= 0.5, g.p95_ratio)}; on the targets of at most "
                     f"{_SPEED_TARGET_VERTICES} vertices, <= 10 s on {held(small.seconds <= 10, small.seconds)} and "
                     f">= 3x the faster non-rigid ICP peer on {held(small.x_nricp >= 3, small.x_nricp)}"
                     + (f"; automatic within 1.5x of true landmarks on "
                        f"{held(g.auto_over_truth <= 1.5, g.auto_over_truth)}" if mode == "auto" else "") + ".")
    return markdown_table(check, list(check.columns)) + "\n" + "\n".join(lines) + "\n"


def _medians(df: pd.DataFrame) -> pd.DataFrame:
    return df.groupby(["landmarks", "method"])[["seconds", "x_ours", "mean_%", "p95_%", "max_%"]].median().reset_index()


def _table_section(df: pd.DataFrame, heading: str, targets_intro: str) -> str:
    """Markdown: every run, the medians over pairs under `heading`, and the targets' table after
    `targets_intro` (when the table has what :func:`target_check` needs), then the same for the
    fast preset where it ran."""
    out = _markdown(df) + f"\n{heading} Medians over pairs\n\n" + _markdown(_medians(df))
    intros = {"workbench": targets_intro,
              "workbench_fast": f"\n{heading} The fast preset against the targets\n\n" + _FAST_INTRO}
    for ours, intro in intros.items():
        check = target_check(df, ours=ours) if ours in set(df.method) else ()
        if len(check):
            out += intro + _targets_text(check)
    return out


def run_benchmark(*, out: str | Path = "reports", methods=METHODS, landmark_modes=("truth", "auto"),
                  shapes=None, remeshes=("decimate", "topology", "resample"), n_landmarks: int = 60, seed: int = 0,
                  poses=("tpose",), posed_methods=POSED_METHODS, progress: bool = True,
                  repeats: int = 1) -> pd.DataFrame:
    """Run the benchmark and write ``correspondence.{csv,md}`` and the cumulative-error plot into `out`.

    `poses` (default ``("tpose",)``; empty for none) adds the posed-target table
    ``correspondence_posed.csv``: every shape, decimated, in each pose, with `posed_methods`.
    `repeats` (default 1) times every method that many times on each pair, interleaved
    (:func:`run_pair`), and reports the median seconds. The Markdown ends each table with
    :func:`target_check`'s verdict on the issue's targets. Returns the main table.
    """
    from tqdm import tqdm

    from .datasets import check_poses, posed_pairs as posed_targets
    from .tables import markdown_table

    check_poses(poses, who="correspondence benchmark")
    repeats = _check_repeats(repeats)
    kw = {} if shapes is None else {"shapes": shapes}
    pairs = correspondence_pairs(remeshes=remeshes, seed=seed, **kw)
    posed_pairs = [p for p, _ in posed_targets(pairs, poses, seed=seed)]
    rows, posed_rows, part_rows, curves = [], [], [], {}
    started, t_start, load_start = time.strftime("%Y-%m-%d %H:%M:%S"), time.perf_counter(), os.getloadavg()
    jobs = [(p, m, methods, rows) for p in pairs for m in landmark_modes]
    jobs += [(p, m, posed_methods, posed_rows) for p in posed_pairs for m in landmark_modes]
    for pair, mode, which, into in tqdm(jobs, desc="correspondence benchmark", disable=not progress):
        r, c, parts = run_pair(pair, mode, which, n_landmarks=n_landmarks, seed=seed, repeats=repeats)
        into += r
        part_rows += parts
        if into is rows:
            curves[(pair.name, mode)] = c
    elapsed, load_end = time.perf_counter() - t_start, os.getloadavg()
    df = pd.DataFrame(rows)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / "correspondence.csv") as fh:
        df.to_csv(fh, index=False)
    parts = pd.DataFrame(part_rows)
    if len(parts):
        with atomic_write(out / "correspondence_parts.csv") as fh:
            parts.to_csv(fh, index=False)
    posed = pd.DataFrame(posed_rows)
    if len(posed):
        with atomic_write(out / "correspondence_posed.csv") as fh:
            posed.to_csv(fh, index=False)
    with atomic_write(out / "correspondence.md") as fh:
        fh.write("# Correspondence benchmark\n\nMakeHuman default body (13380 vertices) -> shape variants, "
                 "remeshed and moved; errors in % of the target's height against the true positions.\n"
                 f"{_REMESH_TEXT}\n"
                 f"Command: `workbench experiments correspondence{f' --repeats {repeats}' if repeats > 1 else ''}`.\n\n"
                 f"Started {started}; took {elapsed / 60:.1f} min. Load average (1, 5, 15 min) at the start "
                 f"({', '.join(f'{x:.2f}' for x in load_start)}), at the end ({', '.join(f'{x:.2f}' for x in load_end)}). "
                 f"Machine: {machine_line()}. "
                 f"`seconds`: the method's wall time alone, the stage cache off ({_runs_text(repeats)}); `x_ours`: its "
                 "seconds over ours in the same repeat (paired, so a slow hour of the shared machine cancels), "
                 "the median over repeats (`x_fast` in the CSV: over `workbench_fast`'s); `peak_MiB`: its "
                 "peak resident memory growth (the kernel's high-water mark, `memory_method` in the CSV), "
                 "which costs no time, unlike tracemalloc.\n\n## Every run\n\n")
        fh.write(_table_section(df, "##", _TARGETS_INTRO))
        if len(posed):
            fh.write("\n## Targets in another pose\n\nThe source rests in MakeHuman's A-pose; each target is "
                     "the variant in a T-pose (upper arms raised to horizontal by its own rig's skin), "
                     "decimated to 40 % and moved. `workbench_unposed` is our pipeline without the posing "
                     "stage (`pose=\"none\"`), `workbench_fast` the fast preset. Also in `correspondence_posed.csv`.\n\n")
            fh.write(_table_section(posed, "###", "\n### Against the issue's targets\n\n"
                                                     "As above, on the targets in another pose.\n\n"))
        where = _where_table(parts) if len(parts) else ""
        if where:
            fh.write("\n## Where the error lies\n\nOur method's mean error per body region (each source vertex "
                     "in the part whose `cmu_mb` joints carry most of its skin weight; arms = upper arms and "
                     "forearms, legs = thighs and shins), with true / automatic landmarks, and each region's "
                     "share of the difference between the two (summed over vertices; targets in the rest "
                     "pose and in a T-pose). Every method and part is in `correspondence_parts.csv`.\n\n")
            fh.write(where)
            shapes = {p.name.split("/")[0]: p for p in pairs}        # the truth is the shape's, whatever the remeshing
            labels = source_parts(pairs[0].source) if pairs else None
            if labels is not None:
                fh.write("\nThe truth itself does not keep relative levels along the legs: per tenth of the way "
                         "from the hip to the sole on the source, how much lower (+) the true positions lie than "
                         "the same fraction of the way on the target, in % of its height "
                         "(`level_departure`). Landmarks at relative levels and a smooth stretch both assume 0.\n\n")
                dep = pd.DataFrame([{"shape": name, **{f"{k / 10:.1f}-{(k + 1) / 10:.1f}": f"{v:+.2f}"
                                                       for k, v in enumerate(level_departure(p, labels))}}
                                    for name, p in shapes.items()])
                fh.write(markdown_table(dep, list(dep.columns)))
    _plot_curves(curves, out / "correspondence_cumulative.png")
    return df


def _plot_curves(curves: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(curves)
    ncols = min(4, len(keys))
    nrows = -(-len(keys) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.2 * ncols, 3.0 * nrows), sharey=True, squeeze=False)
    for ax in axes.ravel()[len(keys):]:
        ax.set_visible(False)
    for ax, key in zip(axes.ravel(), keys):
        for method, curve in curves[key].items():
            ax.plot(THRESHOLDS, curve, label=method)
        ax.set_title(f"{key[0]}\n{key[1]} landmarks", fontsize=8)
        ax.set_xlabel("error (% of height)")
        ax.grid(alpha=0.3)
    for row in axes:
        row[0].set_ylabel("% of vertices below")
    axes.ravel()[len(keys) - 1].legend(fontsize=7)
    from .tables import save_figure
    save_figure(fig, path)
