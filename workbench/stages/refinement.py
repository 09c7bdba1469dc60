"""Landmark refinement: re-estimate estimated landmarks from a finished fit, for a second fit.

Automatic landmarks are estimates (about 0.7-1.1 % of the body height off on
the benchmark's pairs), so the first fit trusts them little (``mu3 = 0.1``)
and lets the surface decide the detail; its result is then closer to the
truth than the landmarks were. :func:`refined_landmarks` takes that result as
the new estimate: every source landmark point, plus `points` more source
vertices spread by farthest-point sampling, is paired with its image on the
first result, snapped onto the target's surface. A second fit from scratch
(alignment, fairing, fitting) with these pairs at a stronger weight
(``refine_mu3 = 1``) starts its stiff steps from a surface-consistent
estimate instead of the raw one.

Measured with automatic landmarks (mean error in % of the height, one refit,
200 extra points, ``refine_mu3 = 1``): the benchmark's six pairs 0.118 / 0.123 /
0.199 / 0.209 / 0.173 / 0.208 -> 0.112 / 0.122 / 0.192 / 0.198 / 0.161 / 0.178
(median 0.186 -> 0.169), six other shapes 0.160 -> 0.150 (median; one pair
+0.002). Refining the raw 60 pairs only (no extra points) helped the benchmark as
much but not the other shapes (0.160 -> 0.165 at ``mu3 = 0.1``); a second refit
changed the medians by less than 0.005 and 500 extra points did as well as 200.
The refined pairs' targets were 0.25-0.61 % of the height off (the raw ones
0.74-1.18 %).

Given landmarks (a file, or pairs in memory) are not refined unless asked
(``refine_passes``): true landmarks are better than any fit's images of them.

``refine_where="posed"`` (the fast preset's) keeps the refits only for a target whose
pose differs from the source's (``PosingResult.differs``): there they pay the most
(the benchmark's T-posed targets, automatic landmarks: 0.36 -> 0.22 % mean, median),
on a target in the source's pose the least (0.187 -> 0.171 % for twice the time).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..errors import WorkbenchError
from ..geometry.closest import ClosestPointQuery, evaluate
from ..model import Landmarks, Mesh, SurfacePoint
from .base import Stage

__all__ = ["RefinementParams", "RefinementResult", "Refinement", "refined_landmarks", "spread_vertices"]

#: two points closer than this fraction of the mesh's bounding-box diagonal are the same point
_SAME = 1e-6


def spread_vertices(V: np.ndarray, k: int, *, start: np.ndarray | None = None) -> np.ndarray:
    """`k` vertex indices spread over `V` by farthest-point sampling (Euclidean).

    Parameters
    ----------
    V : (n, 3) float64
    k : int
        How many vertices (at most ``n``).
    start : (s, 3) float64, optional, keyword-only
        Points already chosen: the first vertex is the one farthest from them
        (without `start`, the one farthest from the centroid). Deterministic.

    Returns
    -------
    (k,) int64
        Distinct indices into `V`, each the farthest from all earlier ones.

    Examples
    --------
    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [0.1, 0, 0], [0.5, 0, 0]])
    >>> spread_vertices(V, 2).tolist()
    [1, 0]
    >>> spread_vertices(V, 2, start=np.array([[1.0, 0, 0]])).tolist()
    [0, 3]
    """
    V = np.asarray(V, dtype=np.float64)
    k = int(k)
    if V.ndim != 2 or V.shape[1] != 3:
        raise WorkbenchError(f"spread_vertices: V must be (n, 3), got {V.shape}")
    if not 0 <= k <= len(V):
        raise WorkbenchError(f"spread_vertices: k must be in [0, {len(V)}], got {k}")
    free = start is None or len(start) == 0
    d = np.linalg.norm(V - V.mean(axis=0), axis=1) if free else cKDTree(np.asarray(start, np.float64)).query(V)[0]
    out = np.empty(k, dtype=np.int64)
    for t in range(k):
        i = int(np.argmax(d))
        if free and t == 0:
            d = np.full(len(V), np.inf)               # from now on: the distance to the chosen vertices
        out[t] = i
        d = np.minimum(d, np.linalg.norm(V - V[i], axis=1))
        d[i] = -1.0                                   # never chosen twice, even where points coincide
    return out


def refined_landmarks(landmarks: Landmarks, source: Mesh, new_source: Mesh, target: Mesh, *,
                      points: int = 200) -> Landmarks:
    """Landmark pairs re-estimated from a fit's result (see the module docstring).

    Parameters
    ----------
    landmarks : Landmarks
        The pairs the fit used (their source points are kept; their weights too).
    source : Mesh
        The source mesh the landmarks lie on.
    new_source : Mesh
        The fit's result: the source's topology on the target (``n`` vertices, the source's faces).
    target : Mesh
    points : int, keyword-only
        Source vertices added as pairs of weight 1, spread by farthest-point
        sampling away from the landmarks.

    Returns
    -------
    Landmarks
        ``len(landmarks) + points`` pairs (fewer if two images fall on one target point:
        the later pair is dropped). Pair ``k < len(landmarks)`` has landmark ``k``'s
        source point and weight; its target is that point's image on `new_source`,
        snapped onto `target`.

    Examples
    --------
    >>> from workbench.model import Mesh, Landmarks, SurfacePoint
    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> m = Mesh(V, F)
    >>> lm = Landmarks(tuple(SurfacePoint.at_vertex(m, i) for i in (0, 1, 2)),
    ...                tuple(SurfacePoint.at_vertex(m, i) for i in (0, 1, 2)))
    >>> r = refined_landmarks(lm, m, m.with_vertices(V), m, points=1)
    >>> len(r), r.positions(m, m)[1][3].tolist()
    (4, [0.0, 0.0, 1.0])
    """
    if not isinstance(landmarks, Landmarks):
        raise WorkbenchError(f"refined landmarks: expected Landmarks, got {type(landmarks).__name__}")
    for what, m in (("source", source), ("new source", new_source), ("target", target)):
        if not isinstance(m, Mesh):
            raise WorkbenchError(f"refined landmarks: {what} must be a Mesh, got {type(m).__name__}")
    if new_source.n_vertices != source.n_vertices or not np.array_equal(new_source.F, source.F):
        raise WorkbenchError("refined landmarks: the new source must have the source's topology "
                             f"({new_source.n_vertices} vs {source.n_vertices} vertices)")
    if not np.all(np.isfinite(new_source.V)):
        raise WorkbenchError("refined landmarks: the new source has non-finite vertices")
    if int(points) != points or points < 0:
        raise WorkbenchError(f"refined landmarks: points must be a non-negative integer, got {points!r}")
    landmarks.check_on(source, target)
    src_pos = landmarks.positions(source, target)[0]
    extra = spread_vertices(source.V, min(int(points), source.n_vertices), start=src_pos)
    src = tuple(landmarks.source) + tuple(SurfacePoint.at_vertex(source, int(v)) for v in extra)
    weights = np.r_[landmarks.pair_weights(), np.ones(len(extra))]
    # each source point's image on the fit's result, snapped onto the target's surface
    faces = np.array([p.face for p in src])
    bary = np.array([p.barycentric for p in src])
    images = evaluate(new_source, faces, bary)
    cp = ClosestPointQuery(target.V, target.F).query(images)
    b = np.clip(cp.barycentric, 0.0, None)
    b /= b.sum(axis=1, keepdims=True)
    # drop a pair whose source or target point repeats an earlier one (validation refuses duplicates)
    keep = np.ones(len(src), dtype=bool)
    for P, mesh in ((np.r_[src_pos, source.V[extra]], source), (cp.points, target)):
        diag = float(np.linalg.norm(np.ptp(mesh.V, axis=0))) or 1.0
        for i, j in cKDTree(P).query_pairs(_SAME * diag, output_type="ndarray"):
            keep[max(i, j)] = False
    tgt = tuple(SurfacePoint(int(f), bb) for f, bb in zip(cp.faces, b))
    idx = np.flatnonzero(keep)
    return Landmarks(tuple(src[i] for i in idx), tuple(tgt[i] for i in idx), weights=weights[idx])


@dataclass(frozen=True)
class RefinementParams:
    """When and how estimated landmarks are refined (see the module docstring).

    Attributes
    ----------
    refine_passes : int or None
        How many refits follow the first fit; ``None`` (default): 1 for automatic
        landmarks, 0 for given ones.
    refine_where : {"always", "posed"}
        ``"always"`` (default): the refits run on every target; ``"posed"``: only on a
        target whose pose differs from the source's (``PosingResult.differs`` of the first
        fit), none on one in the source's pose.
    refine_points : int
        Source vertices added to the refined pairs (200).
    refine_mu3 : float
        The refits' landmark weight (1; the first fit's automatic landmarks get 0.1).
    """

    refine_passes: int | None = None
    refine_where: str = "always"
    refine_points: int = 200
    refine_mu3: float = 1.0

    def __post_init__(self):
        for name in ("refine_passes", "refine_points"):
            v = getattr(self, name)
            if v is None and name == "refine_passes":
                continue
            if isinstance(v, bool) or int(v) != v or v < 0:
                raise WorkbenchError(f"RefinementParams.{name}: expected a non-negative integer, got {v!r}")
        if self.refine_where not in ("always", "posed"):
            raise WorkbenchError(f"RefinementParams.refine_where: expected 'always' or 'posed', got {self.refine_where!r}")
        if not (np.isfinite(self.refine_mu3) and self.refine_mu3 > 0):
            raise WorkbenchError(f"RefinementParams.refine_mu3: expected a positive number, got {self.refine_mu3}")

    def passes(self, automatic: bool, *, differs: bool = True) -> int:
        """The number of refits for automatic (``True``) or given landmarks, on a target whose
        pose differs from the source's (``differs``, the default) or not.

        >>> p = RefinementParams(refine_where="posed")
        >>> p.passes(True), p.passes(True, differs=False), p.passes(False)
        (1, 0, 0)
        """
        if self.refine_where == "posed" and not differs:
            return 0
        if self.refine_passes is None:
            return 1 if automatic else 0
        return int(self.refine_passes)


@dataclass(frozen=True, eq=False)
class RefinementResult:
    """``landmarks``: the refined pairs; ``seconds``: what computing them took."""

    landmarks: Landmarks
    seconds: float = 0.0


class Refinement(Stage):
    """``Refinement(refine_points=200).run(landmarks, source, new_source, target)`` -> :class:`RefinementResult`."""

    name = "refinement"
    version = 1
    Params = RefinementParams

    @staticmethod
    def compute(p: RefinementParams, landmarks: Landmarks, source: Mesh, new_source: Mesh,
                target: Mesh) -> RefinementResult:
        return RefinementResult(refined_landmarks(landmarks, source, new_source, target, points=p.refine_points))
