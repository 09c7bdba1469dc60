"""Posing: bend the aligned source into the target's pose by its landmarks, as rigidly as possible.

A similarity moves the whole body at once; it cannot raise an arm. When the
target rests in another pose than the source (a T-pose game character for
MakeHuman's A-pose body), the aligned source's arms are tens of degrees off,
their closest points land on the wrong parts, and the fit's stiff first steps
pull the fingers across one another. This stage deforms the aligned source
before fairing and fitting by as-rigid-as-possible deformation (Sorkine &
Alexa 2007; libigl's ``arap_solve``, spokes-and-rims energy), each landmark's
nearest source vertex moved by the landmark's offset to its target point.

The fitting keeps its rest frames from the aligned source (the reference), so
the posed mesh is only where the fit starts: nothing asks it to stay posed.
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
(decimated): automatic landmarks 2.36 -> 0.24 %, true landmarks 0.60 -> 0.19 %;
``nricp_sumner`` with the same landmarks 0.77 and 0.39 %.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..errors import WorkbenchError
from ..model import Landmarks, Mesh
from .base import Stage

__all__ = ["PosingParams", "PosingResult", "Posing", "handle_vertices"]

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
        Cap on the local/global steps of ARAP (at least 1), taken five at a time.
    pose_tol : float
        Stop when five steps moved no vertex by more than this fraction of the
        target's bounding-box diagonal.
    pose_threshold : float
        Pose only when the largest landmark residual after alignment exceeds this
        fraction of the target's bounding-box diagonal; 0 (default): always.
    """

    pose: str = "arap"
    pose_iterations: int = 30
    pose_tol: float = 1e-3
    pose_threshold: float = 0.0

    def __post_init__(self):
        if self.pose not in ("arap", "none"):
            raise WorkbenchError(f"posing: pose must be 'arap' or 'none', got {self.pose!r}")
        if int(self.pose_iterations) < 1:
            raise WorkbenchError(f"posing: pose_iterations must be >= 1, got {self.pose_iterations}")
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
        ARAP steps taken.
    moved : (k,) float64
        The largest vertex move of each five steps, as a fraction of the target's diagonal.
    seconds : float
    """

    posed: Mesh
    handles: np.ndarray
    residual_before: np.ndarray
    residual: np.ndarray
    applied: bool = True
    iterations: int = 0
    moved: np.ndarray = field(default_factory=lambda: np.zeros(0))
    seconds: float = 0.0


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
    version = 3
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
        if p.pose == "none" or before.max() <= p.pose_threshold * diagonal:
            return PosingResult(posed=source, handles=handles, residual_before=before, residual=before, applied=False)
        import igl

        V = np.ascontiguousarray(source.V, dtype=np.float64)
        F = np.ascontiguousarray(source.F, dtype=np.int64)
        data = igl.ARAPData()
        data.max_iter = _CHUNK
        igl.arap_precomputation(V, F, 3, handles.astype(np.int32), data)
        bc = np.ascontiguousarray(positions)
        X, steps, moves = V.copy(), 0, []
        while steps < int(p.pose_iterations):
            data.max_iter = min(_CHUNK, int(p.pose_iterations) - steps)
            X_new = igl.arap_solve(bc, data, X.copy())
            steps += data.max_iter
            moves.append(float(np.linalg.norm(X_new - X, axis=1).max()) / diagonal)
            X = X_new
            if steps > _CHUNK and moves[-1] < p.pose_tol:       # the first chunk moves to the handles
                break
        if not np.all(np.isfinite(X)):
            raise WorkbenchError(f"posing: as-rigid-as-possible deformation of {source.name or 'the source'} "
                                 "gave non-finite positions (degenerate triangles?)")
        posed = dataclasses.replace(source.with_vertices(X), name=f"posed({source.name})")
        rp, _ = landmarks.positions(posed, target)
        return PosingResult(posed=posed, handles=handles, residual_before=before,
                            residual=np.linalg.norm(rp - rt, axis=1), iterations=steps, moved=np.array(moves))
