"""Procedural motions for a humanoid rig: a walk cycle, a wave and a squat.

The motions are generated from the skeleton itself, so they fit any of the
MakeHuman rigs and any other humanoid skeleton. Joints are found by their role
(left upper leg, right forearm, ...) from a table of the names used by the
MakeHuman ``default``, ``cmu_mb``, ``game_engine`` and ``mixamo`` rigs and by CMU
mocap, or, for other names, from the skeleton's hierarchy and rest pose
(:mod:`workbench.assets.roles`). The body's axes come
from the rest pose: *up* is +y, *left* points from the right hip joint to the
left one, and *forward* is ``left x up`` (a right-handed frame). Every angle
is a rotation about one of these axes, expressed in each joint's own rest
frame, so the motion also works for skeletons with rest orientations.

The curves are smooth periodic functions of the gait phase, with amplitudes
taken from textbook gait plots (hip flexion about +-25 deg, knee up to 60 deg
in swing, arm swing about +-20 deg); the stride length follows from the
hip swing and the skeleton's leg length, so the feet roughly keep pace with
the root. Generation is deterministic: no random numbers are used.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import WorkbenchError
from ..model import Motion, Skeleton
from ..skinning import rest_world_transforms
from .roles import structural_roles

logger = logging.getLogger(__name__)

__all__ = ["MOTIONS", "REQUIRED_ROLES", "generate_motion", "find_roles", "roles_by_name", "body_axes"]

MOTIONS = ("walk", "wave", "squat")

#: candidate joint names per role, first match wins (".L/.R" = MakeHuman default rig)
_ROLE_NAMES = {
    "pelvis": ["root", "Hips", "pelvis", "Root", "hips"],
    "spine_low": ["spine05", "LowerBack", "spine_01", "Spine"],
    "spine_mid": ["spine03", "Spine", "spine_02", "Spine1"],
    "spine_high": ["spine01", "Spine1", "spine_03", "Spine2"],
    "neck": ["neck01", "Neck", "neck_01"],
    "head": ["head", "Head"],
    "upper_leg.L": ["upperleg01.L", "LeftUpLeg", "thigh_l"],
    "lower_leg.L": ["lowerleg01.L", "LeftLeg", "calf_l"],
    "foot.L": ["foot.L", "LeftFoot", "foot_l"],
    "upper_arm.L": ["upperarm01.L", "LeftArm", "upperarm_l"],
    "lower_arm.L": ["lowerarm01.L", "LeftForeArm", "lowerarm_l"],
    "hand.L": ["wrist.L", "LeftHand", "hand_l"],
}
for _role in [r for r in _ROLE_NAMES if r.endswith(".L")]:
    _ROLE_NAMES[_role[:-2] + ".R"] = [n.replace(".L", ".R").replace("Left", "Right").replace("_l", "_r")
                                      for n in _ROLE_NAMES[_role]]
REQUIRED_ROLES = ("pelvis", "upper_leg.L", "upper_leg.R", "lower_leg.L", "lower_leg.R",
             "upper_arm.L", "upper_arm.R", "lower_arm.L", "lower_arm.R")


def _strip(name: str) -> str:
    return name.split(":", 1)[-1]


def roles_by_name(skeleton: Skeleton) -> dict:
    """The roles the name table gives the skeleton's joints (maybe not all that :data:`REQUIRED_ROLES` lists).

    Examples
    --------
    >>> from workbench.model import Skeleton
    >>> roles_by_name(Skeleton(["mixamorig:Hips", "Knee"], [-1, 0], [[0, 9, 0], [0, -4, 0]]))
    {'pelvis': 0}
    """
    by_name = {_strip(n): j for j, n in enumerate(skeleton.names) if not skeleton.end_sites[j]}
    roles = {}
    for role, names in _ROLE_NAMES.items():
        for n in names:
            if n in by_name and by_name[n] not in roles.values():
                roles[role] = by_name[n]
                break
    return roles


def find_roles(skeleton: Skeleton) -> dict:
    """Map body roles to joint indices: by name, else from the skeleton's shape.

    The names of the MakeHuman rigs, Mixamo, Unreal's mannequin and CMU mocap are
    known (``_ROLE_NAMES``). A rig where they do not find every role a motion needs
    (pelvis, legs, arms) is recognised from its hierarchy and rest pose instead
    (:func:`workbench.assets.roles.structural_roles`; Khronos' CesiumMan, say).

    Returns
    -------
    dict of str to int
        Role (``"pelvis"``, ``"upper_leg.L"``, ``"lower_arm.R"``, ...) to joint
        index; roles without a matching joint are absent.

    Raises
    ------
    WorkbenchError
        If a role a motion needs (pelvis, legs, arms) has no joint of that name and
        the skeleton's shape is not a recognisable humanoid either.
    """
    roles = roles_by_name(skeleton)
    missing = [r for r in REQUIRED_ROLES if r not in roles]
    if not missing:
        return roles
    try:
        found = structural_roles(skeleton)
    except WorkbenchError as exc:
        raise WorkbenchError(f"find roles: no joint for role {missing[0]!r} (looked for {_ROLE_NAMES[missing[0]]}), "
                             f"and the skeleton's shape says no more: {exc}") from None
    logger.debug("find roles: joint names unknown (no %r), body parts found from the skeleton's shape: %s",
                missing[0], ", ".join(f"{r}={skeleton.names[j]}" for r, j in found.items()))
    return found


def body_axes(skeleton: Skeleton, roles: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(left, up, forward)``, each ``(3,) float64`` unit vectors, from the rest pose."""
    roles = find_roles(skeleton) if roles is None else roles
    P = rest_world_transforms(skeleton)[:, :3, 3]
    up = np.array([0.0, 1.0, 0.0])
    left = P[roles["upper_leg.L"]] - P[roles["upper_leg.R"]]
    left -= up * (left @ up)
    if np.linalg.norm(left) < 1e-9:
        raise WorkbenchError("generate_motion: the left and right hips coincide; cannot tell left from right")
    left /= np.linalg.norm(left)
    forward = np.cross(left, up)
    return left, up, forward


class _Pose:
    """Accumulates per-joint rotations about body axes, in each joint's rest frame."""

    def __init__(self, skeleton: Skeleton, n_frames: int):
        self.W = rest_world_transforms(skeleton)[:, :3, :3]
        self.rotvec = np.zeros((n_frames, skeleton.n_joints, 3))
        self.R = np.broadcast_to(np.eye(3), (n_frames, skeleton.n_joints, 3, 3)).copy()

    def rotate(self, joint: int | None, axis: np.ndarray, degrees: np.ndarray) -> None:
        if joint is None:
            return
        local_axis = self.W[joint].T @ axis
        rv = np.radians(np.asarray(degrees, dtype=np.float64))[:, None] * local_axis
        self.R[:, joint] = self.R[:, joint] @ Rotation.from_rotvec(rv).as_matrix()


def _leg_length(skeleton: Skeleton, roles: dict) -> float:
    P = rest_world_transforms(skeleton)[:, :3, 3]
    foot = roles.get("foot.L")
    if foot is None:
        kids = skeleton.children(roles["lower_leg.L"])
        foot = int(kids[0]) if len(kids) else roles["lower_leg.L"]
    return float(P[roles["upper_leg.L"], 1] - P[foot, 1])


def generate_motion(skeleton: Skeleton, name: str = "walk", *, n_frames: int | None = None,
                    fps: float = 30.0) -> Motion:
    """A procedural motion for a humanoid skeleton.

    Parameters
    ----------
    skeleton : Skeleton
        A humanoid rig whose joints :func:`find_roles` recognises.
    name : {"walk", "wave", "squat"}
        ``walk``: two gait cycles of 1 s, walking forward; ``wave``: the right
        arm raised, waving the forearm three times; ``squat``: down to thighs
        level and back up, twice.
    n_frames : int, optional, keyword-only
        Number of frames (>= 2); default ``2 * fps`` (60 at 30 fps).
    fps : float, keyword-only
        Frames per second.

    Returns
    -------
    Motion
        ``rotations : (n_frames, J, 3, 3)``, ``translations : (n_frames, J, 3)``.

    Examples
    --------
    >>> from workbench.model import Skeleton
    >>> names = ["Hips", "LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg", "Spine",
    ...          "LeftArm", "LeftForeArm", "RightArm", "RightForeArm"]
    >>> parents = [-1, 0, 1, 0, 3, 0, 5, 6, 5, 8]
    >>> offsets = [[0, 9, 0], [1, 0, 0], [0, -4, 0], [-1, 0, 0], [0, -4, 0], [0, 4, 0],
    ...            [2, 0, 0], [2, 0, 0], [-2, 0, 0], [-2, 0, 0]]
    >>> generate_motion(Skeleton(names, parents, offsets), "walk").n_frames
    60
    """
    if name not in MOTIONS:
        raise WorkbenchError(f"generate_motion: unknown motion {name!r}, expected one of {MOTIONS}")
    if fps <= 0 or not np.isfinite(fps):
        raise WorkbenchError(f"generate_motion: fps must be positive, got {fps}")
    n = int(round(2 * fps)) if n_frames is None else int(n_frames)
    if n < 2:
        raise WorkbenchError(f"generate_motion: n_frames must be >= 2, got {n}")
    roles = find_roles(skeleton)
    left, up, forward = body_axes(skeleton, roles)
    t = np.arange(n) / fps
    pose = _Pose(skeleton, n)
    T = np.broadcast_to(skeleton.offsets, (n, skeleton.n_joints, 3)).copy()
    pelvis = roles["pelvis"]
    leg = _leg_length(skeleton, roles)
    g = roles.get

    # Arms come down from the rest A-pose (about 40 deg from vertical) for every motion.
    for side, sign in (("L", 1.0), ("R", -1.0)):
        pose.rotate(g(f"upper_arm.{side}"), forward, np.full(n, -sign * 28.0))

    if name == "walk":
        phase = 2 * np.pi * t / 1.0                        # one gait cycle per second
        for side, shift in (("L", 0.0), ("R", np.pi)):
            p = phase + shift
            pose.rotate(g(f"upper_leg.{side}"), left, -25.0 * np.sin(p))                     # hip flexion
            pose.rotate(g(f"lower_leg.{side}"), left, 5.0 + 27.5 * (1 + np.sin(p + 1.0)) ** 2 / 2)
            pose.rotate(g(f"foot.{side}"), left, -8.0 * np.sin(p + 0.5))
            pose.rotate(g(f"upper_arm.{side}"), left, 20.0 * np.sin(p))                     # arm swing
            pose.rotate(g(f"lower_arm.{side}"), left, -(15.0 + 10.0 * (1 + np.sin(p))))     # elbow flexion
        pose.rotate(g("pelvis"), up, 6.0 * np.sin(phase))
        pose.rotate(g("spine_mid"), up, -8.0 * np.sin(phase))
        pose.rotate(g("spine_low"), left, np.full(n, 4.0))
        stride = 2 * 2 * leg * np.sin(np.radians(25.0))     # two steps per cycle
        T[:, pelvis] += forward * (stride * t)[:, None]
        T[:, pelvis] += up * (0.02 * leg * np.cos(2 * phase))[:, None]
        T[:, pelvis] += left * (0.01 * leg * np.sin(phase))[:, None]
    elif name == "wave":
        raise_ = np.clip(t / 0.4, 0, 1)
        raise_ = raise_ * raise_ * (3 - 2 * raise_)           # smoothstep into the pose
        pose.rotate(g("upper_arm.R"), forward, 28.0 - 150.0 * raise_)      # abduct the right arm overhead
        pose.rotate(g("lower_arm.R"), forward, -40.0 * raise_ + 25.0 * raise_ * np.sin(2 * np.pi * 1.5 * t))
        pose.rotate(g("hand.R"), forward, 15.0 * raise_ * np.sin(2 * np.pi * 1.5 * t + 0.6))
        pose.rotate(g("head"), up, -10.0 * raise_)
        pose.rotate(g("spine_high"), forward, 4.0 * raise_)
    else:  # squat
        s = 0.5 * (1 - np.cos(2 * np.pi * t / (t[-1] + 1 / fps) * 2))   # 0 -> 1 -> 0, twice
        hip, knee = 85.0 * s, 110.0 * s
        for side in ("L", "R"):
            pose.rotate(g(f"upper_leg.{side}"), left, -hip)
            pose.rotate(g(f"lower_leg.{side}"), left, knee)
            pose.rotate(g(f"foot.{side}"), left, -(knee - hip))
            pose.rotate(g(f"upper_arm.{side}"), left, -70.0 * s)          # arms forward for balance
        pose.rotate(g("spine_low"), left, 30.0 * s)
        a = b = leg * 0.5                                   # thigh and shin lengths
        h, k = np.radians(hip), np.radians(knee - hip)      # thigh and shin angles from vertical
        T[:, pelvis] -= up * (a * (1 - np.cos(h)) + b * (1 - np.cos(k)))[:, None]      # feet stay down
        T[:, pelvis] -= forward * (a * np.sin(h) - b * np.sin(k))[:, None]             # and in place
    return Motion(1.0 / fps, pose.R, T, name=name)
