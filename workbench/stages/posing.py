"""Posing: bend the aligned source into the target's pose by its landmarks, as rigidly as possible.

A similarity moves the whole body at once; it cannot raise an arm. When the
target rests in another pose than the source (a T-pose game character for
MakeHuman's A-pose body), the aligned source's arms are tens of degrees off,
their closest points land on the wrong parts, and the fit's stiff first steps
pull the fingers across one another. This stage deforms the aligned source
before fairing and fitting by as-rigid-as-possible deformation (Sorkine &
Alexa 2007; libigl's ``arap_solve``, spokes-and-rims energy), each landmark's
nearest source vertex moved by the landmark's offset to its target point.

ARAP from the rest shape converges slowly when the handles move far (an arm
raised by 50 degrees): each local/global step spreads the rotations a few rings
further. So the deformation is first solved on a coarse copy of the source
(libigl ``qslim`` to ``pose_coarse`` vertices, up to ``pose_coarse_iterations``
steps, each handle on its nearest coarse vertex), carried to the source (each
vertex at its closest coarse point's image plus its offset, turned with that
face) and, for automatic landmarks, finished there by 10 steps
(``pose_iterations``, set to ``pipeline.AUTO_POSE_ITERATIONS``), which also put
the handles exactly in place. Measured on the T-posed short thin woman (true
landmarks): the posed source 1.06 / 4.05 % of the height from its true positions
(mean / p95) after 30 steps on the source alone, 0.61 / 1.52 % after 300, and
0.54 / 1.45 % with the coarse level and 10 steps in about the time of the 30. Given landmarks keep the carried coarse pose (0 steps,
the default): as the fitting's reference it fits better without the handles'
local distortions (see ``PosingParams.pose_iterations``).

A pose that does not differ (``pose_differs``: no aligned landmark farther
from its target than 6 % of the target's diagonal, as on same-pose pairs) skips
the coarse level: its handles move little and ``pose_same_iterations`` = 3 steps
on the source itself settle it. On the benchmark's same-pose pairs with true
landmarks the fits were the same without the coarse level, and it saved about
0.5 s a pair; 1, 2, 3 or 10 steps gave the same fits there (median mean error
0.0847 / 0.0848 / 0.0848 / 0.0855 %), and 3 instead of 10 save about 0.13 s of
a pair's 2.8 s. After a coarse level automatic landmarks keep 10 steps: 3 there
cost the T-posed short thin woman 0.121 -> 0.130 % (measured with true landmarks,
which then took 10 too).

Where the pose differs, the landmarks are given or refined (not raw automatic
ones, nor any that a refit re-estimates) and the posed source is nearly isometric to the aligned one (its mean
edge strain, ``PosingResult.strain``, at most ``pose_reference_strain`` =
0.08), the posed source is also the fitting's reference, its rest frames (see
:func:`workbench.pipeline.fitting_reference`), so the stiff steps do not pull
the limbs back towards the source's pose; the last schedule entry takes the
aligned source's frames again (``FittingParams.late_entries``), since the posed
ones also carry what the handles forced into the trunk and thighs. Otherwise the fitting keeps the
aligned source's rest frames and the posed mesh is only where the fit starts:
nothing asks it to stay posed. Strain tells a change of pose from a change of
proportions that the handles force into the posed mesh: 0.017-0.048 on the
benchmark's T-posed targets (true and refined landmarks), where the posed
reference gains, and 0.151 both ways between MakeHuman and CesiumMan, where it
loses.
The handles do carry the landmarks' errors into that start, so with
``pose_threshold > 0`` the stage poses only when some aligned landmark is
farther from its target than that fraction of the target's bounding-box
diagonal: a pose difference, not landmark noise. :func:`workbench.correspond`
sets it for automatic landmarks (``AUTO_POSE_THRESHOLD``).

Measured on the correspondence benchmark's pairs (mean error, % of the
height): with true landmarks, median over the six same-pose pairs
0.0878 -> 0.0855 (tall heavy man 0.082 -> 0.070 and 0.078 -> 0.064); with
automatic landmarks posing everywhere cost the short thin woman
0.193 -> 0.209 %, while their largest aligned residual there is 2.5-4.3 % of
the height against 15.8-23.8 % on T-posed targets. On the child in a T-pose
(decimated): automatic landmarks 2.36 -> 0.24 %, true landmarks 0.60 -> 0.19 %
(0.165 % with the coarse level); ``nricp_sumner`` with the same landmarks 0.77
and 0.39 %. Over the benchmark's three T-posed targets with true landmarks the
coarse level took the median fit from 0.180 / 0.742 to 0.165 / 0.589 % (mean /
p95).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np

from ..errors import WorkbenchError
from ..model import Landmarks, Mesh
from .base import Stage

__all__ = ["PosingParams", "PosingResult", "Posing", "handle_vertices", "edge_strain"]

logger = logging.getLogger(__name__)

#: ARAP steps between convergence checks
_CHUNK = 5


@dataclass(frozen=True)
class PosingParams:
    """Parameters of the as-rigid-as-possible posing.

    Attributes
    ----------
    pose : {"arap", "none"}
        ``arap`` (default): deform as described in the module docstring;
        ``none``: the aligned source as it is (the thesis).
    pose_iterations : int
        Cap on the local/global steps of ARAP on the source itself after the
        coarse level, taken five at a time. 0 (default) leaves the carried coarse
        result, the handles only near their targets (up to 1.1 % of the height
        off on the benchmark's T-posed targets): where the posed source gives the
        fit its rest frames, steps that pin every handle exactly build the
        landmarks' differences of shape into those frames as local distortions.
        On six T-posed targets with true landmarks, 0 instead of 10 lowered the
        mean error on 5 (median 0.1262 -> 0.1185 %, p95 0.431 -> 0.403; the old
        heavy short woman 0.132 -> 0.143 %) and saved 0.16-0.23 s. Automatic
        landmarks keep 10 (:data:`workbench.pipeline.AUTO_POSE_ITERATIONS`).
    pose_same_iterations : int
        The same cap where the pose does not differ (no coarse level; see
        ``pose_differs``): 3, since the handles move little (at least 1).
    pose_coarse : int
        Vertices of the coarse level (at least 100); a source of no more than
        twice as many takes the coarse level's steps on itself instead; 0: no
        coarse level (as before 2026-12-17: ``pose_iterations`` steps on the
        source from its rest shape, so it needs ``pose_iterations >= 1``).
    pose_coarse_iterations : int
        Cap on the steps of the coarse level, with the same stopping rule.
    pose_differs : float
        The pose differs when the largest aligned landmark residual exceeds this
        fraction of the target's bounding-box diagonal (0.06, as
        :data:`~workbench.pipeline.AUTO_POSE_THRESHOLD`). Only then does the
        coarse level run; otherwise the handles move little and
        ``pose_same_iterations`` steps on the source settle it
        (``PosingResult.differs``).
    pose_reference_strain : float
        The posed source may be the fitting's reference only where its mean edge
        strain against the aligned source (``PosingResult.strain``) is at most this
        (0 keeps the aligned source's rest frames everywhere); see
        :func:`workbench.pipeline.fitting_reference`.
    pose_tol : float
        Stop when five steps moved no vertex by more than this fraction of the
        target's bounding-box diagonal.
    pose_threshold : float
        Pose only when the largest landmark residual after alignment exceeds this
        fraction of the target's bounding-box diagonal; 0 (default): always.
    """

    pose: str = "arap"
    pose_iterations: int = 0
    pose_same_iterations: int = 3
    pose_tol: float = 1e-3
    pose_threshold: float = 0.0
    pose_coarse: int = 1500
    pose_coarse_iterations: int = 100
    pose_differs: float = 0.06
    pose_reference_strain: float = 0.08

    def __post_init__(self):
        if self.pose not in ("arap", "none"):
            raise WorkbenchError(f"posing: pose must be 'arap' or 'none', got {self.pose!r}")
        if int(self.pose_iterations) < 0:
            raise WorkbenchError(f"posing: pose_iterations must be >= 0, got {self.pose_iterations}")
        if int(self.pose_same_iterations) < 1:
            raise WorkbenchError(f"posing: pose_same_iterations must be >= 1, got {self.pose_same_iterations}")
        if int(self.pose_coarse) == 0 and int(self.pose_iterations) == 0:
            raise WorkbenchError("posing: no steps (pose_coarse=0 and pose_iterations=0, its default): give "
                                 "pose_iterations >= 1 for steps on the source from its rest shape, or pose='none'")
        if int(self.pose_coarse) < 0 or (0 < int(self.pose_coarse) < 100):
            raise WorkbenchError(f"posing: pose_coarse must be 0 or >= 100 vertices, got {self.pose_coarse}")
        if int(self.pose_coarse_iterations) < 1:
            raise WorkbenchError(f"posing: pose_coarse_iterations must be >= 1, got {self.pose_coarse_iterations}")
        if not (self.pose_differs >= 0):                           # inf allowed (never coarse), NaN refused
            raise WorkbenchError(f"posing: pose_differs must be >= 0, got {self.pose_differs}")
        if not (self.pose_reference_strain >= 0):                  # inf allowed, NaN refused
            raise WorkbenchError(f"posing: pose_reference_strain must be >= 0, got {self.pose_reference_strain}")
        if not (np.isfinite(self.pose_tol) and self.pose_tol >= 0):
            raise WorkbenchError(f"posing: pose_tol must be >= 0, got {self.pose_tol}")
        if not (np.isfinite(self.pose_threshold) and self.pose_threshold >= 0):
            raise WorkbenchError(f"posing: pose_threshold must be >= 0, got {self.pose_threshold}")


@dataclass(frozen=True, eq=False)
class PosingResult:
    """The posed source.

    Attributes
    ----------
    posed : Mesh
        The source's topology, bent towards the target's pose.
    handles : (h,) int64
        The source vertices moved with the landmarks.
    residual_before, residual : (K,) float64
        Distance of each source landmark to its target landmark before and after.
    applied : bool
        Whether the source was deformed (``pose="arap"`` and the threshold exceeded).
    iterations : int
        ARAP steps taken on the source.
    moved : (k,) float64
        The largest vertex move of each five steps, as a fraction of the target's diagonal.
    seconds : float
    coarse_iterations, coarse_vertices : int
        ARAP steps on the coarse level and its vertex count (0 and 0: none).
    differs : bool
        Whether the pose differed (see ``PosingParams.pose_differs``).
    strain : float
        Mean over the source's edges of ``| |e_posed| / |e_aligned| - 1 |`` (0 when
        not applied): how far the posed source is from isometric to the aligned one.
    """

    posed: Mesh
    handles: np.ndarray
    residual_before: np.ndarray
    residual: np.ndarray
    applied: bool = True
    iterations: int = 0
    moved: np.ndarray = field(default_factory=lambda: np.zeros(0))
    seconds: float = 0.0
    coarse_iterations: int = 0
    coarse_vertices: int = 0
    differs: bool = False
    strain: float = 0.0


def handle_vertices(landmarks: Landmarks, source: Mesh, target: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Each landmark's nearest source vertex and where it goes.

    Parameters
    ----------
    landmarks : Landmarks
        ``K`` pairs on `source` and `target`.
    source, target : Mesh

    Returns
    -------
    handles : (h,) int64
        Distinct vertices (the corner with the largest barycentric weight of each
        source point; the first pair wins where two share one).
    positions : (h, 3) float64
        Each handle moved by its landmark's offset ``r_k^t - r_k^s``.

    Examples
    --------
    >>> from workbench.model import Mesh, SurfacePoint
    >>> m = Mesh(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]))
    >>> p = SurfacePoint(0, np.array([0.2, 0.7, 0.1]))
    >>> h, X = handle_vertices(Landmarks([p], [SurfacePoint(0, np.array([0.0, 1.0, 0.0]))]), m, m)
    >>> h.tolist(), np.round(X, 3).tolist()
    ([1], [[1.3, -0.1, 0.0]])
    """
    rs, rt = landmarks.positions(source, target)
    corner = np.array([source.F[p.face][int(np.argmax(p.barycentric))] for p in landmarks.source], dtype=np.int64)
    handles, first = np.unique(corner, return_index=True)
    return handles, source.V[handles] + (rt - rs)[first]


class Posing(Stage):
    """``Posing(**params).run(aligned_source, target, landmarks)`` -> :class:`PosingResult`."""

    name = "posing"
    version = 7
    Params = PosingParams

    @staticmethod
    def compute(p: PosingParams, source: Mesh, target: Mesh, landmarks: Landmarks) -> PosingResult:
        if len(landmarks) < 3:
            raise WorkbenchError(f"posing: needs at least 3 landmark pairs, got {len(landmarks)}")
        landmarks.check_on(source, target)
        rs, rt = landmarks.positions(source, target)
        before = np.linalg.norm(rs - rt, axis=1)
        handles, positions = handle_vertices(landmarks, source, target)
        diagonal = float(np.linalg.norm(np.ptp(target.V, axis=0)))
        differs = bool(before.max() > p.pose_differs * diagonal)
        if p.pose == "none" or before.max() <= p.pose_threshold * diagonal:
            return PosingResult(posed=source, handles=handles, residual_before=before, residual=before, applied=False,
                                differs=differs)
        V = np.ascontiguousarray(source.V, dtype=np.float64)
        F = np.ascontiguousarray(source.F, dtype=np.int64)
        big = p.pose_coarse and len(V) > 2 * p.pose_coarse
        coarse = _coarse_mesh(V, F, int(p.pose_coarse)) if big and differs else None
        coarse_steps, fine_cap = 0, int(p.pose_iterations if differs else p.pose_same_iterations)
        if coarse is None:
            X = V.copy()
            if p.pose_coarse and (differs or not big):  # a small source, or qslim failed: its own steps instead
                fine_cap += int(p.pose_coarse_iterations)
        else:
            U, G = coarse
            ch, cpos = _coarse_handles(V, handles, positions, U)
            Uc, coarse_steps, _ = _arap(U, G, ch, cpos, U.copy(), int(p.pose_coarse_iterations), p.pose_tol, diagonal)
            X = _prolong(V, U, G, Uc)
        if fine_cap:
            X, steps, moves = _arap(V, F, handles, positions, X, fine_cap, p.pose_tol, diagonal)
        else:
            steps, moves = 0, []
        if not np.all(np.isfinite(X)):
            raise WorkbenchError(f"posing: as-rigid-as-possible deformation of {source.name or 'the source'} "
                                 "gave non-finite positions (degenerate triangles?)")
        posed = dataclasses.replace(source.with_vertices(X), name=f"posed({source.name})")
        rp, _ = landmarks.positions(posed, target)
        return PosingResult(posed=posed, handles=handles, residual_before=before,
                            residual=np.linalg.norm(rp - rt, axis=1), iterations=steps, moved=np.array(moves),
                            coarse_iterations=coarse_steps, coarse_vertices=0 if coarse is None else len(coarse[0]),
                            differs=differs, strain=edge_strain(source.V, X, source.F))


def edge_strain(V, X, F) -> float:
    """Mean relative change of edge length from `V` to `X`.

    Parameters
    ----------
    V, X : (n, 3) float
        Rest and deformed positions of the same mesh.
    F : (m, 3) int

    Returns
    -------
    float
        ``mean_e | |X_i - X_j| / |V_i - V_j| - 1 |`` over the unique edges (zero-length
        rest edges skipped); 0 for an isometry.

    Examples
    --------
    >>> import numpy as np
    >>> V = np.eye(3); F = np.array([[0, 1, 2]])
    >>> R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])               # a quarter turn
    >>> round(edge_strain(V, 2 * V, F), 6), round(edge_strain(V, V @ R.T + 5, F), 6)
    (1.0, 0.0)
    """
    import igl

    E = igl.edges(np.ascontiguousarray(F, dtype=np.int64))   # 6 ms at 13k vertices; np.unique(axis=0) took 68
    rest = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    ok = rest > 0
    now = np.linalg.norm(X[E[ok, 0]] - X[E[ok, 1]], axis=1)
    return float(np.abs(now / rest[ok] - 1.0).mean()) if ok.any() else 0.0


def _arap(V, F, handles, positions, X, cap: int, tol: float, diagonal: float):
    """Up to `cap` ARAP steps from `X`, five at a time, stopping once five moved no vertex by ``tol * diagonal``."""
    import igl

    data = igl.ARAPData()
    data.max_iter = _CHUNK
    igl.arap_precomputation(V, F, 3, handles.astype(np.int32), data)
    bc = np.ascontiguousarray(positions, dtype=np.float64)
    X = np.ascontiguousarray(X, dtype=np.float64)
    steps, moves = 0, []
    while steps < cap:
        data.max_iter = min(_CHUNK, cap - steps)
        X_new = igl.arap_solve(bc, data, X.copy())
        steps += data.max_iter
        moves.append(float(np.linalg.norm(X_new - X, axis=1).max()) / diagonal)
        X = X_new
        if steps > _CHUNK and moves[-1] < tol:       # the first chunk moves to the handles
            break
    return X, steps, moves


def _coarse_mesh(V, F, n: int):
    """libigl qslim to about `n` vertices, or None where it fails or leaves degenerate faces."""
    import igl

    try:
        U, G, _, _ = igl.qslim(np.asfortranarray(V), np.asfortranarray(F, dtype=np.int32), 2 * n)
    except Exception as exc:                            # qslim refuses some non-manifold input
        logger.warning("posing: qslim failed (%s); posing on the source alone", exc)
        return None
    U, G = np.ascontiguousarray(U, dtype=np.float64), np.ascontiguousarray(G, dtype=np.int64)
    area = np.linalg.norm(np.cross(U[G[:, 1]] - U[G[:, 0]], U[G[:, 2]] - U[G[:, 0]]), axis=1)
    if len(G) < 4 or not np.all(np.isfinite(U)) or np.any(area <= 1e-12 * area.max()):
        logger.warning("posing: the coarse copy has degenerate faces; posing on the source alone")
        return None
    return U, G


def _coarse_handles(V, handles, positions, U):
    """Each handle's nearest coarse vertex (the first handle wins), moved by that handle's offset."""
    from scipy.spatial import cKDTree

    _, nearest = cKDTree(U).query(V[handles])
    coarse, first = np.unique(nearest, return_index=True)
    return coarse.astype(np.int64), U[coarse] + (positions - V[handles])[first]


def _frames(X, F):
    """``(m, 3, 3)``: per face, the orthonormal frame (first edge, in-plane normal to it, normal) as columns."""
    a, b, c = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
    e1 = b - a
    nrm = np.cross(b - a, c - a)
    tiny = np.finfo(float).tiny
    e1 = e1 / np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), tiny)
    nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), tiny)
    return np.stack([e1, np.cross(nrm, e1), nrm], axis=2)


def _prolong(V, U, G, Uc):
    """The source posed as its coarse mesh: each vertex at its closest point's image plus its offset, turned
    with that face."""
    from ..geometry.closest import ClosestPointQuery

    cp = ClosestPointQuery(U, G).query(V)
    faces = cp.faces
    offset = np.einsum("nji,nj->ni", _frames(U, G)[faces], V - cp.points)        # in the rest face's frame
    on = np.einsum("nk,nkj->nj", cp.barycentric, Uc[G[faces]])
    return on + np.einsum("nij,nj->ni", _frames(Uc, G)[faces], offset)
