"""Joint orientation on the target (thesis Algorithm 4.1) and the transferred skeleton.

From the root down, each joint's influenced vertices on the new source are
rotated back by the parent's accumulated correction ``C_p``, the weighted
best-fit rotation ``R_j`` (Kabsch) taking the source's vertices onto them
is found, and ``C_j = C_p R_j`` is passed to the children. ``C_j`` is the
rotation of limb ``j`` from the source to the target: the target joint's
rest frame is ``C_j`` times the source's.

Because the best-fit rotation is equivariant (``kabsch(X, Q Y) = Q kabsch(X, Y)``),
``C_j`` equals the direct fit of joint ``j``'s vertices; the recursion is
kept because it is the thesis' algorithm and it gives the relative
corrections ``R_j`` per joint. Joints that influence no vertex inherit their
parent's correction (``R_j = I``).

The transferred skeleton has the source's names, hierarchy and channel
layout; its rest world rotations are ``C_j Rw_j`` (``Rw_j`` the source's),
its joints at the placed positions. A source motion's local rotations then
carry over unchanged (:mod:`workbench.stages.retarget`): each joint turns
about its own, corrected, axes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import WorkbenchError
from ..model import Mesh, Skeleton
from ..skinning import rest_world_transforms
from .base import Stage
from .joints import influence_sets, kabsch

__all__ = ["OrientationParams", "OrientationResult", "Orientation", "transferred_skeleton", "rotation_angles"]


@dataclass(frozen=True)
class OrientationParams:
    """Options of Algorithm 4.1.

    Attributes
    ----------
    mode : {"fit", "none"}
        ``fit``: the thesis' best-fit rotations; ``none``: keep the source's
        orientations (``C_j = I``), for targets in the source's pose.
    min_weight : float
        A vertex counts as influenced by a joint when its weight exceeds this.
    root_turn : {"heading", "full", "none"}
        How the motion's root translation is turned onto the target, from the
        source-to-target rotation (the landmark alignment's in
        :func:`workbench.transfer`): ``heading``, its turn about the vertical
        (bodies of other builds in the same pose tilt the alignment by a
        fraction of a degree, which sends a long walk centimetres off course);
        ``full``, the whole rotation (targets lying or leaning); ``none``, not turned.
    retarget : {"rest", "pose"}
        How the motion's rotations carry over (:func:`workbench.stages.retarget.retarget_motion`):
        ``rest`` (the thesis), unchanged, so each target limb moves as the source's
        does *from its own rest pose* (a target resting in an A-pose plays a
        T-pose source's arms 45 degrees lower); ``pose``, so that every bone points
        where the source's does, frame by frame (the target first turned into the
        source's rest pose by the inverse corrections): for sources and targets
        whose rest poses differ (CesiumMan's T-pose onto MakeHuman's A-pose).
    """

    mode: str = "fit"
    min_weight: float = 0.0
    root_turn: str = "heading"
    retarget: str = "rest"

    def __post_init__(self):
        if self.mode not in ("fit", "none"):
            raise WorkbenchError(f"OrientationParams.mode: expected 'fit' or 'none', got {self.mode!r}")
        if self.root_turn not in ("heading", "full", "none"):
            raise WorkbenchError(f"OrientationParams.root_turn: expected 'heading', 'full' or 'none', "
                                 f"got {self.root_turn!r}")
        if self.retarget not in ("rest", "pose"):
            raise WorkbenchError(f"OrientationParams.retarget: expected 'rest' or 'pose', got {self.retarget!r}")
        if not 0 <= self.min_weight < 1:
            raise WorkbenchError(f"OrientationParams.min_weight: expected a value in [0, 1), got {self.min_weight!r}")


@dataclass(frozen=True, eq=False)
class OrientationResult:
    """The corrections and the transferred skeleton.

    Attributes
    ----------
    corrections : (J, 3, 3) float64
        ``C_j``: world rotation of limb ``j`` from the source to the target.
    relative : (J, 3, 3) float64
        ``R_j = C_p^T C_j``: the correction relative to the parent's.
    angles : (J,) float64
        Rotation angle of each ``C_j`` in degrees.
    skeleton : Skeleton
        The target skeleton (source names, hierarchy, channels; placed joints, corrected rest frames).
    seconds : float
    """

    corrections: np.ndarray
    relative: np.ndarray
    angles: np.ndarray
    skeleton: Skeleton
    seconds: float = 0.0


def rotation_angles(R: np.ndarray) -> np.ndarray:
    """``(...,) float64``: the angle in degrees of each rotation matrix in `R` ``(..., 3, 3)``."""
    R = np.asarray(R, dtype=np.float64)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1) / 2
    A = R - np.swapaxes(R, -1, -2)
    s = np.sqrt((A ** 2).sum(axis=(-2, -1)) / 8)          # |sin|, precise near 0
    return np.degrees(np.arctan2(s, c))


def transferred_skeleton(skeleton: Skeleton, positions: np.ndarray, corrections: np.ndarray | None = None) -> Skeleton:
    """The source skeleton moved to new joint positions, its rest frames turned by `corrections`.

    Parameters
    ----------
    skeleton : Skeleton
        The source, ``J`` joints.
    positions : (J, 3) float64
        World positions of the target joints.
    corrections : (J, 3, 3) float64, optional
        World rotations ``C_j``; identity by default.

    Returns
    -------
    Skeleton
        Same names, parents, channels and end sites; rest world rotation
        ``C_j Rw_j`` and world position ``positions[j]`` for every joint.

    Examples
    --------
    >>> s = Skeleton(["a", "b"], [-1, 0], [[0, 0, 0], [0, 1, 0]])
    >>> t = transferred_skeleton(s, np.array([[0, 0, 0], [0, 2, 0.]]))
    >>> t.offsets[1].tolist()
    [0.0, 2.0, 0.0]
    """
    P = np.asarray(positions, dtype=np.float64)
    if P.shape != (skeleton.n_joints, 3) or not np.all(np.isfinite(P)):
        raise WorkbenchError(f"transferred skeleton: expected finite positions of shape ({skeleton.n_joints}, 3), "
                             f"got {P.shape}")
    Rw = rest_world_transforms(skeleton)[:, :3, :3]
    C = np.broadcast_to(np.eye(3), Rw.shape) if corrections is None else np.asarray(corrections, dtype=np.float64)
    Rt = C @ Rw
    local_R = np.empty_like(Rt)
    offsets = np.empty_like(P)
    for j, par in enumerate(skeleton.parents):
        if par < 0:
            local_R[j], offsets[j] = Rt[j], P[j]
        else:
            local_R[j] = Rt[par].T @ Rt[j]
            offsets[j] = Rt[par].T @ (P[j] - P[par])
    identity = np.allclose(local_R, np.eye(3), atol=1e-12)
    return dataclasses.replace(skeleton, offsets=offsets, rest_rotations=None if identity else local_R)


class Orientation(Stage):
    """``Orientation(**params).run(source_mesh, skeleton, weights, new_source, positions)`` -> :class:`OrientationResult`.

    Parameters of ``run``
    ---------------------
    source_mesh : Mesh
        The source's bind mesh, ``n`` vertices.
    skeleton : Skeleton
        The source skeleton, ``J`` joints.
    weights : (n, J) scipy.sparse matrix of float64
        The source's skin weights.
    new_source : Mesh
        Source topology, target shape.
    positions : (J, 3) float64
        The target joints (:class:`workbench.stages.joints.JointPlacement`).
    """

    name = "orientation"
    version = 2
    Params = OrientationParams

    @staticmethod
    def compute(p: OrientationParams, source_mesh: Mesh, skeleton: Skeleton, weights, new_source: Mesh,
                positions: np.ndarray) -> OrientationResult:
        n, nJ = source_mesh.n_vertices, skeleton.n_joints
        if new_source.n_vertices != n:
            raise WorkbenchError(f"orientation: the new source has {new_source.n_vertices} vertices, the source {n}")
        if not sp.issparse(weights) or weights.shape != (n, nJ):
            raise WorkbenchError(f"orientation: expected sparse weights of shape ({n}, {nJ})")
        C = np.tile(np.eye(3), (nJ, 1, 1))
        R = np.tile(np.eye(3), (nJ, 1, 1))
        if p.mode == "fit":
            sets = influence_sets(weights, min_weight=p.min_weight)
            for j, par in enumerate(skeleton.parents):          # parents first (pre-order)
                Cp = np.eye(3) if par < 0 else C[par]
                idx, w = sets[j]
                if len(idx) >= 3:
                    Y = new_source.V[idx] @ Cp                   # rows: C_p^T y
                    R[j] = kabsch(source_mesh.V[idx], Y, w)
                C[j] = Cp @ R[j]
        skel = transferred_skeleton(skeleton, positions, C)
        return OrientationResult(corrections=C, relative=R, angles=rotation_angles(C), skeleton=skel)
