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
import logging

import numpy as np

from ..assets.motions import REQUIRED_ROLES, find_roles, roles_by_name
from ..assets.roles import upright_turn
from ..errors import WorkbenchError
from ..model import Motion, Skeleton
from ..skinning import joint_positions, rest_world_transforms, turned_motion

logger = logging.getLogger(__name__)

__all__ = ["leg_length", "root_scale", "heading_of", "heading_rotation", "retarget_motion", "match_joints",
           "parse_names_map", "adapt_motion"]


def leg_length(skeleton: Skeleton) -> float:
    """Mean hip -> knee -> ankle length of both legs (or the total bone length if no legs are recognised)."""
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


# ------------------------------------------------------------------ a motion of another skeleton
def sanitized_name(name: str) -> str:
    """A joint name as Collada writes it: every character other than letters, digits, ``.`` and ``-`` as ``_``."""
    import re

    return re.sub(r"[^0-9A-Za-z.\-]", "_", name)


def _name_keys(name: str) -> tuple[str, str, str]:
    """Looser and looser keys of a joint name: :func:`sanitized_name`; that without a ``prefix:`` (Mixamo's
    ``mixamorig:``); that in lower case."""
    bare = sanitized_name(name.split(":", 1)[-1])
    return sanitized_name(name), bare, bare.lower()


def match_joints(names, motion_names, *, names_map: dict | None = None) -> np.ndarray:
    """``(J,) int64``: the motion joint playing each joint of `names`, ``-1`` where none does.

    `names_map` (``{joint name: motion joint name}``) comes first and must name joints
    that exist. Then, level by level, names match exactly, sanitised, without a
    ``prefix:``, ignoring case (:func:`_name_keys`): a motion joint is taken at the
    first level where one key alone names it and one joint alone claims it, so a
    looser level never takes what a stricter one matched.

    Examples
    --------
    >>> match_joints(["Hips", "Head_end", "LeftHandFinger1"], ["mixamorig:Hips", "Head_End", "LFingers"],
    ...              names_map={"LeftHandFinger1": "LFingers"}).tolist()
    [0, 1, 2]
    """
    names, motion_names = list(names), list(motion_names)
    exact = {n: i for i, n in enumerate(motion_names)}
    levels: list = [{}, {}, {}]
    for i, n in enumerate(motion_names):
        for level, key in zip(levels, _name_keys(n)):
            level.setdefault(key, []).append(i)
    names_map = dict(names_map or {})
    unknown = sorted(set(names_map) - set(names))
    if unknown:
        raise WorkbenchError(f"motion joint names: {unknown[0]!r} is not a joint of the skeleton")
    out = np.full(len(names), -1, dtype=np.int64)
    for j, n in enumerate(names):
        if n in names_map:
            if names_map[n] not in exact:
                raise WorkbenchError(f"motion joint names: the motion has no joint {names_map[n]!r} (for {n!r})")
            out[j] = exact[names_map[n]]
    taken = out[out >= 0]
    if len(np.unique(taken)) != len(taken):
        dup = int(np.flatnonzero(np.bincount(taken) > 1)[0])
        raise WorkbenchError(f"motion joint names: names_map gives the motion's joint {motion_names[dup]!r} "
                             "to several joints")
    # level by level, so that a looser key never takes a joint a stricter one matches ("Root" and "root")
    taken = set(taken.tolist())
    keys = [(n,) + _name_keys(n) for n in names]
    for level, index in enumerate([{n: [i] for n, i in exact.items()}] + levels):
        claims: dict = {}
        for j in np.flatnonzero(out < 0):
            hit = index.get(keys[j][level], ())
            if len(hit) == 1 and hit[0] not in taken:
                claims.setdefault(hit[0], []).append(j)
        for i, js in claims.items():
            if len(js) == 1:                         # one joint alone claims it at this level
                out[js[0]] = i
                taken.add(i)
    return out


def parse_names_map(text: str | None) -> dict | None:
    """A `names_map` written ``"a=b,c=d"`` (``--motion-names``) as ``{"a": "b", "c": "d"}`` (None for None).

    Examples
    --------
    >>> parse_names_map("LeftHandFinger1=LFingers, RightHandFinger1=RFingers")
    {'LeftHandFinger1': 'LFingers', 'RightHandFinger1': 'RFingers'}
    """
    if text is None:
        return None
    pairs = {}
    for item in text.split(","):
        name, sep, other = item.partition("=")
        if not sep or not name.strip() or not other.strip():
            raise WorkbenchError(f"motion joint names: expected SOURCE_JOINT=MOTION_JOINT pairs separated by commas, "
                                 f"got {item!r}")
        pairs[name.strip()] = other.strip()
    return pairs


def _rotation_between(U: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``(3, 3)``: the rotation taking unit directions ``U (k, 3)`` best onto ``V (k, 3)`` (no centring); the
    shortest arc for one direction or for directions along one line."""
    from scipy.spatial.transform import Rotation

    if len(U) > 1 and np.linalg.matrix_rank(U, tol=1e-3) > 1 and np.linalg.matrix_rank(V, tol=1e-3) > 1:
        R, _ = Rotation.align_vectors(V, U)
        return R.as_matrix()
    u = U.sum(axis=0) if len(U) > 1 and np.linalg.norm(U.sum(axis=0)) > 1e-6 else U[0]
    v = V.sum(axis=0) if len(V) > 1 and np.linalg.norm(V.sum(axis=0)) > 1e-6 else V[0]
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(u @ v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(u, [1.0, 0, 0] if abs(u[0]) < 0.9 else [0, 1.0, 0])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def _by_shape(skeleton: Skeleton) -> bool:
    """Whether :func:`find_roles` reads this skeleton's parts from its shape (its names do not give them all)."""
    named = roles_by_name(skeleton)
    return not all(r in named for r in REQUIRED_ROLES)


def _roles(skeleton: Skeleton) -> dict:
    """:func:`workbench.assets.motions.find_roles`, or ``{}`` for a skeleton whose parts neither names nor shape show."""
    try:
        return find_roles(skeleton)
    except WorkbenchError:
        return {}


def adapt_motion(skeleton: Skeleton, motion_skeleton: Skeleton, motion: Motion, *, names_map: dict | None = None,
                 up=(0.0, 1.0, 0.0)) -> Motion:
    """A motion of another skeleton (its own joints, names, proportions and rest pose), played by `skeleton`.

    Mocap clips come on their performer's skeleton: a CMU clip rests in a T-pose with
    splayed legs, in its own units, where a rigged character rests in its bind pose.
    Taking its local rotations as they are would add the difference of the two rests
    to every frame. Here every bone points where the clip's bone points:

    * a clip whose skeleton does not stand along +y (MakeHuman 1.0's BVH files stand along
      +z) is first turned to (:func:`workbench.assets.roles.upright_turn`, by the line from
      its feet to its head where its names give the parts, else by where its shape shows a
      body; :func:`workbench.skinning.turned_motion`), where `up` is +y;
    * joints are matched by name (:func:`match_joints`), then by body part where both rigs'
      parts are found (:func:`workbench.assets.motions.find_roles`, by name or from the
      rig's shape: MakeHuman's ``upperleg01.L`` plays CMU's ``LeftUpLeg``, and so does
      CesiumMan's ``leg_joint_L_1``); the root must be matched, or be a floor
      joint above a single chain to a matched joint (a game rig's ``Root``), and so must
      every body part found, or at least half of the joints with children;
    * each matched joint ``j`` gets the rotation ``A_j`` taking its rest directions to
      its matched child joints onto the clip's (the shortest arc for one child, a
      least-squares fit for several; a joint without matched children keeps its
      parent's); the matched joint nearest a root keeps its own rest orientation, turned
      by ``H``, the turn about `up` from this skeleton's rest joints to the clip's
      (:func:`heading_rotation`);
    * world rotations ``W_j(t) = H^T D_m(t) A_j Rw_j``, with ``D_m(t)`` the clip joint's
      world rotation relative to its rest and ``Rw_j`` the joint's rest world rotation;
      unmatched joints keep their rest pose relative to their parent;
    * across the floor that joint moves by its clip joint's displacement scaled by the
      leg-length ratio ``s`` (:func:`root_scale`) and turned by ``H^T``; up and down,
      so that in every frame this skeleton's lowest joint is ``s`` times as high above
      its floor (its lowest rest joint) as the clip's lowest joint is above the clip's
      floor (the 5th percentile of that joint's height over the frames, not the
      minimum: mocap toes dip through the floor on landings). Feet that stand in the
      clip stand here, whatever the two skeletons' leg proportions.

    Parameters
    ----------
    skeleton : Skeleton
        ``J`` joints, the one to play the motion.
    motion_skeleton : Skeleton
        The skeleton `motion` was recorded on.
    motion : Motion
        ``(frames, Jm)`` for `motion_skeleton`.
    names_map : dict of str to str, keyword-only, optional
        ``{joint of skeleton: joint of motion_skeleton}`` where the names differ.
    up : (3,) float, keyword-only
        The vertical of both skeletons (+y).

    Returns
    -------
    Motion
        ``(frames, J)`` with the clip's frame time and name.

    Raises
    ------
    WorkbenchError
        The root unmatched, too few joints or body parts matched, a matched joint whose nearest
        matched ancestor is not an ancestor of its motion joint, a motion that does
        not fit its skeleton, or non-finite results.

    Examples
    --------
    >>> s = Skeleton(["hip", "knee", "foot"], [-1, 0, 1], [[0, 2.0, 0], [0, -1, 0], [0, -1, 0]])
    >>> m = Skeleton(["hip", "knee", "foot"], [-1, 0, 1], [[0, 4.0, 0], [0, -2, 0], [2, 0, 0]])
    >>> a = adapt_motion(s, m, Motion.rest(m))   # the clip rests with a bent knee: so does this leg, foot down
    >>> np.round(joint_positions(s, a)[0], 6).tolist()
    [[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    """
    from .. import skinning

    motion.check_skeleton(motion_skeleton)
    named_m = roles_by_name(motion_skeleton)
    clip_by_shape = not all(r in named_m for r in REQUIRED_ROLES)       # find_roles reads its parts from its shape
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    if np.allclose(up, [0.0, 1.0, 0.0]):
        # a clip recorded standing along another axis (MakeHuman 1.0's BVH files: +z) is stood up first
        try:
            axis, Q = upright_turn(motion_skeleton, roles=None if clip_by_shape else named_m)
        except WorkbenchError:
            axis = "+y"                              # no axis shows a body: the names alone decide below
        if axis != "+y":
            logger.info("motion %r: its skeleton stands along %s; turned to stand along +y", motion.name, axis)
            motion_skeleton, motion = turned_motion(motion_skeleton, motion, Q)
    J = skeleton.n_joints
    match = match_joints(skeleton.names, motion_skeleton.names, names_map=names_map)
    roles, roles_m = _roles(skeleton), _roles(motion_skeleton)
    if _by_shape(skeleton) or clip_by_shape:
        # parts read from a rig's shape beat a name that happens to match: MakeHuman 1.0's "Hips" carries
        # only the legs (its "Root" the body), and its "Spine1" is CMU's "LowerBack"; what names_map pairs stays
        given = {skeleton.names.index(n) for n in (names_map or {})}
        for role, j in roles.items():
            k = roles_m.get(role)
            if k is not None and j not in given and match[j] != k and k not in match[list(given)]:
                match[match == k] = -1
                match[j] = k
    for role, j in roles.items():                    # names first; then the body parts both rigs have
        k = roles_m.get(role)
        if k is not None and match[j] < 0 and k not in match:
            match[j] = k
    have = match >= 0
    anc = np.full(J, -1, dtype=np.int64)             # the nearest matched ancestor of every joint
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            anc[j] = p if have[p] else anc[p]
    for r in np.flatnonzero(skeleton.parents < 0):   # an unmatched root must be a floor joint above one chain
        j = r
        while not have[j] and len(skeleton.children(j)) == 1:
            j = int(skeleton.children(j)[0])
        if not have[j]:
            raise WorkbenchError(f"adapt motion: the motion has no joint named {skeleton.names[r]!r} (the root); "
                                 "name its joint in names_map (--motion-names on the command line)")
    inner = np.array([len(skeleton.children(j)) > 0 for j in range(J)])
    unmatched = [skeleton.names[j] for j in np.flatnonzero(inner & ~have)]
    listed = ", ".join(unmatched[:12]) + (f" ... ({len(unmatched)})" if len(unmatched) > 12 else "")
    logger.info("motion %r: another skeleton (%d joints), played by bone directions; %d of the %d joints "
                "matched%s", motion.name, motion_skeleton.n_joints, int(have.sum()), J,
                f"; at rest relative to their parents: {listed}" if unmatched else "")
    parts = bool(roles) and all(have[roles[r]] for r in REQUIRED_ROLES)
    if not parts and have[inner].sum() * 2 < inner.sum():
        raise WorkbenchError(f"adapt motion: the motion has no joint named as {len(unmatched)} of the skeleton's "
                             f"{int(inner.sum())} joints with children ({', '.join(unmatched[:5])}"
                             f"{' ...' if len(unmatched) > 5 else ''}), nor one for each of its body parts "
                             "(pelvis, legs, arms); give names_map (--motion-names on the command line)")
    mpar = motion_skeleton.parents
    for j in np.flatnonzero(have):
        a = anc[j]
        if a < 0:
            continue
        k = mpar[match[j]]
        while k >= 0 and k != match[a]:
            k = mpar[k]
        if k < 0:
            raise WorkbenchError(f"adapt motion: joint {skeleton.names[j]!r} hangs below "
                                 f"{skeleton.names[a]!r}, but its motion joint "
                                 f"{motion_skeleton.names[match[j]]!r} does not hang below "
                                 f"{motion_skeleton.names[match[a]]!r}")
    top = np.flatnonzero(have & (anc < 0))           # the matched joints nearest the roots: they carry the path
    Ps, Pm = skinning.joint_positions(skeleton), skinning.joint_positions(motion_skeleton)
    size = max(float(np.ptp(Ps, axis=0).max()), 1e-12)
    size_m = max(float(np.ptp(Pm, axis=0).max()), 1e-12)
    H = heading_rotation(Ps[have], Pm[match[have]], up=up)
    A = np.tile(H, (J, 1, 1))                        # a top joint: its own rest, turned (unmatched: never read)
    for j in np.flatnonzero(have & (anc >= 0)):      # parents first, so A[anc[j]] is set
        kids = np.flatnonzero(have & (anc == j))
        U, V = Ps[kids] - Ps[j], Pm[match[kids]] - Pm[match[j]]
        ok = (np.linalg.norm(U, axis=1) > 1e-6 * size) & (np.linalg.norm(V, axis=1) > 1e-6 * size_m)
        if not ok.any():
            A[j] = A[anc[j]]
            continue
        U = U[ok] / np.linalg.norm(U[ok], axis=1, keepdims=True)
        V = V[ok] / np.linalg.norm(V[ok], axis=1, keepdims=True)
        A[j] = _rotation_between(U, V)
    Gm = skinning.forward_kinematics(motion_skeleton, motion)
    Rwm = skinning.rest_world_transforms(motion_skeleton)[:, :3, :3]
    Rws = skinning.rest_world_transforms(skeleton)[:, :3, :3]
    F = motion.n_frames
    W = np.empty((F, J, 3, 3))
    R = np.empty((F, J, 3, 3))
    for j, p in enumerate(skeleton.parents):
        Wp = np.broadcast_to(np.eye(3), (F, 3, 3)) if p < 0 else W[:, p]
        if have[j]:
            D = Gm[:, match[j], :3, :3] @ Rwm[match[j]].T
            W[:, j] = H.T @ D @ (A[j] @ Rws[j])
            R[:, j] = skeleton.rest_rotations[j].T @ np.swapaxes(Wp, 1, 2) @ W[:, j]
        else:
            R[:, j] = np.eye(3)
            W[:, j] = Wp @ skeleton.rest_rotations[j]
    T = np.broadcast_to(skeleton.offsets, (F, J, 3)).copy()
    s = root_scale(motion_skeleton, skeleton)
    # in the parent's frame (at rest above a top joint: the world's turned by Rws[p]), as row vectors
    frame = [np.eye(3) if skeleton.parents[t] < 0 else Rws[skeleton.parents[t]] for t in top]
    for t, Rp in zip(top, frame):                     # across the floor: the clip's path, scaled and turned
        d = (Gm[:, match[t], :3, 3] - Pm[match[t]]) @ H
        T[:, t] += s * (d - np.outer(d @ up, up)) @ Rp
    # up: the lowest joint as high above this skeleton's floor (its lowest rest joint) as the clip's lowest
    # joint is above the clip's floor (the 5th percentile of its lowest joint over the frames), scaled
    lowest_m = (Gm[:, :, :3, 3] @ up).min(axis=1)
    body = have | (anc >= 0)                          # not the floor joints above the top ones
    G = skinning.forward_kinematics(skeleton, Motion(motion.frame_time, R, T))[..., :3, 3]
    lowest = (G[:, body] @ up).min(axis=1)
    lift = float((Ps[body] @ up).min()) + s * (lowest_m - np.percentile(lowest_m, 5)) - lowest
    for t, Rp in zip(top, frame):
        T[:, t] += np.outer(lift, up @ Rp)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(T))):
        raise WorkbenchError("adapt motion: non-finite rotations or translations")
    return Motion(motion.frame_time, R, T, name=motion.name)
