"""Motion retargeting: the source's motion played by the transferred skeleton.

The transferred skeleton's rest frames already hold the orientation
correction (:mod:`workbench.stages.orientation`), so the local rotations of
the source's motion carry over unchanged: joint ``j`` turns about its own
corrected axes, and the target limb's motion is the source's conjugated by
``C_j``. Translations are changes from the rest pose, scaled by the
leg-length ratio: ``t_t = o_t + s (t_s - o_s)`` in the parent's frame (``o``
the rest offsets); for a root, whose frame is the world, the change is also
turned by the source-to-target rotation (by default only its turn about the
vertical, :func:`heading_of`), so a target facing another way walks along its
own forward axis.

With ``mode="pose"`` the rotations are changed instead so that every bone
points where the source's does: with ``Rw_j`` the source's rest world
rotations and ``C_j`` the corrections, joint ``j`` (parent ``p``) plays
``Rw_j^T C_j^T C_p Rw_j R_j(t)`` and a root ``(C_r Rw_r)^T H Rw_r R_r(t)`` (``H`` the
frame rotation), which makes the target's world rotations ``H G_j(t)``, the
source's turned by ``H``: the target limbs leave their own rest pose for the
source's (an A-pose target of a T-pose motion lifts its arms). Where source
and target rest alike (``C_p^T C_j = I``) both modes agree.

The scale ``s`` is the ratio of leg lengths (hip -> knee -> ankle, the mean
of both sides) of the target and source skeletons when the joints can be
recognised (:func:`workbench.assets.motions.find_roles`), else the ratio of
the skeletons' total bone lengths.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import WorkbenchError
from ..model import Motion, Skeleton
from ..skinning import joint_positions, rest_world_transforms

__all__ = ["leg_length", "root_scale", "heading_of", "heading_rotation", "retarget_motion"]


def leg_length(skeleton: Skeleton) -> float:
    """Mean hip -> knee -> ankle length of both legs (or the total bone length if no legs are recognised)."""
    from ..assets.motions import find_roles

    P = joint_positions(skeleton)
    try:
        roles = find_roles(skeleton)
    except WorkbenchError:
        roles = {}
    lengths = []
    for side in ("L", "R"):
        hip, knee = roles.get(f"upper_leg.{side}"), roles.get(f"lower_leg.{side}")
        foot = roles.get(f"foot.{side}")
        if hip is None or knee is None:
            continue
        if foot is None:
            kids = skeleton.children(knee)
            if not len(kids):
                continue
            foot = int(kids[0])
        lengths.append(np.linalg.norm(P[knee] - P[hip]) + np.linalg.norm(P[foot] - P[knee]))
    if lengths and min(lengths) > 0:
        return float(np.mean(lengths))
    par = skeleton.parents
    bones = [np.linalg.norm(P[j] - P[par[j]]) for j in range(skeleton.n_joints) if par[j] >= 0]
    total = float(np.sum(bones)) if bones else 0.0
    if total <= 0:
        raise WorkbenchError("retarget: the skeleton has no bone of non-zero length; cannot scale the motion")
    return total


def heading_of(R, *, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """The turn about `up` closest to rotation `R` (maximising ``trace(H^T R)``).

    Parameters
    ----------
    R : (3, 3) float64
        A rotation.
    up : (3,) float, keyword-only
        The vertical (+y, the workbench's convention).

    Returns
    -------
    (3, 3) float64
        A rotation about `up`.

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> R = Rotation.from_euler("yxz", [40, 5, -3], degrees=True).as_matrix()
    >>> round(float(Rotation.from_matrix(heading_of(R)).as_euler("yxz", degrees=True)[0]), 1)
    39.9
    """
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64)
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    A = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    c = np.trace(R) - u @ R @ u            # trace(H(a)^T R) = c cos a + s sin a + u.R.u
    s = -np.trace(A @ R)
    return Rotation.from_rotvec(np.arctan2(s, c) * u).as_matrix()


def heading_rotation(source_joints: np.ndarray, target_joints: np.ndarray, *, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """``(3, 3) float64``: the turn about `up` of the best rigid fit (Kabsch) of two joint sets ``(J, 3)``.

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> P = np.random.default_rng(0).normal(size=(8, 3))
    >>> R = Rotation.from_euler("y", 40, degrees=True).as_matrix()
    >>> np.allclose(heading_rotation(P, P @ R.T), R)
    True
    """
    from .joints import kabsch

    return heading_of(kabsch(np.asarray(source_joints, dtype=np.float64),
                             np.asarray(target_joints, dtype=np.float64)), up=up)


def root_scale(source: Skeleton, target: Skeleton) -> float:
    """The translation scale ``leg_length(target) / leg_length(source)``."""
    return leg_length(target) / leg_length(source)


def retarget_motion(source: Skeleton, motion: Motion, target: Skeleton, *, frame_rotation=None,
                    scale: float | None = None, mode: str = "rest", corrections=None) -> Motion:
    """Express a source motion on the transferred skeleton.

    Parameters
    ----------
    source : Skeleton
        ``J`` joints, the skeleton `motion` animates.
    motion : Motion
        ``(frames, J)`` local rotations and translations.
    target : Skeleton
        The transferred skeleton (same joints, in the same order).
    frame_rotation : (3, 3) float64, keyword-only, optional
        Rotation from the source's world frame to the target's; by default the
        :func:`heading_rotation` of the two skeletons' rest joints.
    scale : float, keyword-only, optional
        Translation scale; :func:`root_scale` by default.
    mode : {"rest", "pose"}, keyword-only
        ``rest``: rotations unchanged (the thesis); ``pose``: turned so that every
        bone points where the source's does (see the module docstring).
    corrections : (J, 3, 3) float64, keyword-only
        The orientation stage's ``C_j`` (needed by ``mode="pose"``).

    Returns
    -------
    Motion
        Same frames and frame time; translations rescaled; rotations unchanged
        (``rest``) or turned (``pose``).

    Examples
    --------
    >>> s = Skeleton(["a", "b"], [-1, 0], [[0, 1, 0], [0, 1, 0]])
    >>> t = Skeleton(["a", "b"], [-1, 0], [[0, 2, 0], [0, 2, 0]])
    >>> m = Motion(1 / 30, np.tile(np.eye(3), (1, 2, 1, 1)), np.array([[[1, 1, 0], [0, 1, 0]]], float))
    >>> retarget_motion(s, m, t, scale=2.0).translations[0].tolist()
    [[2.0, 2.0, 0.0], [0.0, 2.0, 0.0]]
    """
    motion.check_skeleton(source)
    if target.n_joints != source.n_joints or tuple(target.names) != tuple(source.names):
        raise WorkbenchError("retarget: the target skeleton must have the source's joints, in the same order")
    if not np.array_equal(target.parents, source.parents):
        raise WorkbenchError("retarget: the target skeleton must have the source's hierarchy")
    s = root_scale(source, target) if scale is None else float(scale)
    if not np.isfinite(s) or s <= 0:
        raise WorkbenchError(f"retarget: expected a positive finite scale, got {s}")
    Q = heading_rotation(joint_positions(source), joint_positions(target)) if frame_rotation is None \
        else np.asarray(frame_rotation, dtype=np.float64)
    if Q.shape != (3, 3) or not np.allclose(Q @ Q.T, np.eye(3), atol=1e-6):
        raise WorkbenchError("retarget: frame_rotation must be a (3, 3) rotation")
    d = motion.translations - source.offsets[None]          # (F, J, 3) changes from the rest pose
    roots = source.parents < 0
    d[:, roots] = d[:, roots] @ Q.T
    T = target.offsets[None] + s * d
    if not np.all(np.isfinite(T)):
        raise WorkbenchError("retarget: non-finite translations")
    if mode == "rest":
        return dataclasses.replace(motion, translations=T, name=motion.name)
    if mode != "pose":
        raise WorkbenchError(f"retarget: mode must be 'rest' or 'pose', got {mode!r}")
    if corrections is None:
        raise WorkbenchError("retarget: mode 'pose' needs the orientation corrections")
    C = np.asarray(corrections, dtype=np.float64)
    if C.shape != (source.n_joints, 3, 3) or not np.all(np.isfinite(C)):
        raise WorkbenchError(f"retarget: expected corrections of shape ({source.n_joints}, 3, 3), got {C.shape}")
    Rw = rest_world_transforms(source)[:, :3, :3]
    K = np.empty_like(C)
    for j, par in enumerate(source.parents):
        left = Q if par < 0 else C[par]                 # the root's frame is the world's
        K[j] = Rw[j].T @ C[j].T @ left @ Rw[j]
    R = np.einsum("jab,fjbc->fjac", K, motion.rotations)
    return dataclasses.replace(motion, rotations=R, translations=T, name=motion.name)
