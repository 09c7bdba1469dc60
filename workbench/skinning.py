"""Forward kinematics and linear blend skinning.

Forward kinematics composes local joint transforms from the root down,
vectorised over frames; linear blend skinning (Magnenat-Thalmann et al. 1988;
Collada 1.4.1 spec, "skin" element) moves each vertex by the weighted sum of
its joints' skinning matrices ``G_j @ inverse_bind_j @ bind_shape``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .errors import WorkbenchError
from .model import Character, Motion, Skeleton, Skin

__all__ = [
    "forward_kinematics", "rest_world_transforms", "rest_inverse_bind", "skinning_matrices",
    "linear_blend_skinning", "pose_mesh", "joint_positions", "bake_rest_rotations",
    "bind_pose_character", "turned_motion",
]


def _local_transforms(skeleton: Skeleton, rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    F, J = rotations.shape[:2]
    L = np.zeros((F, J, 4, 4))
    L[..., :3, :3] = np.einsum("jab,fjbc->fjac", skeleton.rest_rotations, rotations)
    L[..., :3, 3] = translations
    L[..., 3, 3] = 1.0
    return L


def _compose(skeleton: Skeleton, L: np.ndarray) -> np.ndarray:
    G = np.empty_like(L)
    for j, p in enumerate(skeleton.parents):
        G[:, j] = L[:, j] if p < 0 else G[:, p] @ L[:, j]
    return G


def forward_kinematics(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """World transform of every joint at every frame.

    ``G[f, j] = G[f, parent(j)] @ [rest_rotations[j] @ R[f, j] | t[f, j]]``.

    Parameters
    ----------
    skeleton : Skeleton
        ``J`` joints.
    motion : Motion
        ``frames`` frames of ``J`` joints.

    Returns
    -------
    G : (frames, J, 4, 4) float64
        World transforms; ``G[f, j, :3, 3]`` is joint ``j``'s world position.

    Examples
    --------
    >>> from workbench.model import Skeleton, Motion
    >>> s = Skeleton(["a", "b"], [-1, 0], [[0, 0, 0], [1, 0, 0]])
    >>> forward_kinematics(s, Motion.rest(s))[0, 1, :3, 3].tolist()
    [1.0, 0.0, 0.0]
    """
    motion.check_skeleton(skeleton)
    return _compose(skeleton, _local_transforms(skeleton, motion.rotations, motion.translations))


def rest_world_transforms(skeleton: Skeleton) -> np.ndarray:
    """``(J, 4, 4) float64``: each joint's world transform in the rest pose."""
    R = np.broadcast_to(np.eye(3), (1, skeleton.n_joints, 3, 3))
    return _compose(skeleton, _local_transforms(skeleton, R, skeleton.offsets[None]))[0]


def rest_inverse_bind(skeleton: Skeleton) -> np.ndarray:
    """``(J, 4, 4) float64``: inverse bind matrices binding the mesh in the rest pose."""
    return np.linalg.inv(rest_world_transforms(skeleton))


def joint_positions(skeleton: Skeleton, motion: Motion | None = None) -> np.ndarray:
    """World joint positions: ``(frames, J, 3)``, or ``(J, 3)`` in the rest pose if `motion` is None."""
    if motion is None:
        return rest_world_transforms(skeleton)[:, :3, 3]
    return forward_kinematics(skeleton, motion)[..., :3, 3]


def skinning_matrices(skin: Skin, G: np.ndarray) -> np.ndarray:
    """``(frames, J, 4, 4)``: ``G @ inverse_bind @ bind_shape`` for world transforms ``G``."""
    G = np.asarray(G, dtype=np.float64)
    if G.ndim != 4 or G.shape[1:] != (skin.n_joints, 4, 4):
        raise WorkbenchError(f"skinning_matrices: expected G of shape (frames, {skin.n_joints}, 4, 4), "
                             f"got {G.shape}")
    return G @ (skin.inverse_bind @ skin.bind_shape)


def linear_blend_skinning(V: np.ndarray, skin: Skin, G: np.ndarray) -> np.ndarray:
    """Pose bind-pose vertices by linear blend skinning.

    ``V'_i = sum_j W[i, j] * M_j @ [V_i, 1]`` with ``M_j = G_j @ IB_j @ BS``.

    Parameters
    ----------
    V : (n, 3) float64
        Bind-pose vertices.
    skin : Skin
        ``(n, J)`` weights and bind matrices.
    G : (frames, J, 4, 4) float64
        Joint world transforms (from :func:`forward_kinematics`).

    Returns
    -------
    (frames, n, 3) float64
        Posed vertices.
    """
    V = np.asarray(V, dtype=np.float64)
    if V.shape != (skin.n_vertices, 3):
        raise WorkbenchError(f"linear_blend_skinning: expected V of shape ({skin.n_vertices}, 3), got {V.shape}")
    M = skinning_matrices(skin, G)[..., :3, :]                   # (F, J, 3, 4)
    F, J = M.shape[:2]
    blended = skin.weights @ M.transpose(1, 0, 2, 3).reshape(J, F * 12)   # (n, F*12)
    blended = np.asarray(blended).reshape(len(V), F, 3, 4)
    out = np.einsum("nfab,nb->fna", blended[..., :3], V) + blended[..., 3].transpose(1, 0, 2)
    return out


def pose_mesh(character: Character, frames=None, *, motion: Motion | None = None) -> np.ndarray:
    """Pose a character's mesh over its motion.

    Parameters
    ----------
    character : Character
        Mesh, skeleton, skin and (unless `motion` is given) a motion.
    frames : int, slice or (k,) int, optional
        The frames to pose; all by default.
    motion : Motion, optional, keyword-only
        A motion to use instead of ``character.motion``.

    Returns
    -------
    (frames, n, 3) float64
        Posed vertex positions.

    Examples
    --------
    >>> from workbench.assets.synthetic import synthetic_character
    >>> c = synthetic_character()
    >>> pose_mesh(c, frames=[0, 1]).shape[0]
    2
    """
    motion = character.motion if motion is None else motion
    if motion is None:
        raise WorkbenchError(f"pose_mesh: character {character.name!r} has no motion")
    if frames is not None:
        motion = motion.frames(frames)
    G = forward_kinematics(character.skeleton, motion)
    return linear_blend_skinning(character.mesh.V, character.skin, G)


def bake_rest_rotations(skeleton: Skeleton, motion: Motion | None = None):
    """Re-express a skeleton (and motion) with identity rest rotations, as BVH needs.

    World joint positions are unchanged at every frame, and so is each joint's
    world rotation relative to its rest world rotation, which is what skinning
    with rest-pose inverse bind matrices depends on.

    Returns
    -------
    (Skeleton, Motion or None)
    """
    W = rest_world_transforms(skeleton)
    Rw = W[:, :3, :3]
    offsets = np.array(skeleton.offsets)
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            offsets[j] = Rw[p] @ skeleton.offsets[j]
    baked = dataclasses.replace(skeleton, offsets=offsets, rest_rotations=None)
    if motion is None:
        return baked, None
    G = forward_kinematics(skeleton, motion)
    Gr = G[..., :3, :3] @ np.swapaxes(Rw, -1, -2)[None]      # world rotation relative to rest
    R = np.empty_like(Gr)
    T = np.empty_like(motion.translations)
    for j, p in enumerate(skeleton.parents):
        if p < 0:
            R[:, j] = Gr[:, j]
            T[:, j] = G[:, j, :3, 3]
        else:
            R[:, j] = np.swapaxes(Gr[:, p], -1, -2) @ Gr[:, j]
            T[:, j] = np.einsum("fba,fb->fa", Gr[:, p], G[:, j, :3, 3] - G[:, p, :3, 3])
    return baked, dataclasses.replace(motion, rotations=R, translations=T)


def bind_pose_character(character: Character, *, tol: float = 1e-5) -> Character:
    """The same character with its skeleton's rest pose moved to the bind pose.

    Skeleton transfer places joints where they are when the mesh is bound,
    i.e. at ``inverse(inverse_bind)``; Collada files may store joints in
    another rest pose. This returns a character whose mesh is the bind-shape
    mesh (``bind_shape`` applied), whose skeleton's rest world transforms are
    the bind transforms, whose skin has rest-pose inverse bind matrices and an
    identity bind shape, and whose motion has its local rotations re-expressed
    so that every frame's world transforms (and so every posed vertex) are unchanged.
    A character already in its bind pose (to `tol` of its size) is returned as is.

    Raises
    ------
    WorkbenchError
        If a bind matrix is not a rigid transform (scale or shear).
    """
    skel, skin = character.skeleton, character.skin
    G_rest = rest_world_transforms(skel)
    G_bind = np.linalg.inv(skin.inverse_bind)
    size = float(np.ptp(character.mesh.V, axis=0).max()) or 1.0
    if (np.abs(G_rest - G_bind).max() <= tol * size and np.allclose(skin.bind_shape, np.eye(4), atol=1e-12)):
        return character
    R = G_bind[:, :3, :3]
    if not np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-5):
        bad = int(np.argmax(np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max(axis=(1, 2))))
        raise WorkbenchError(f"bind pose: the bind matrix of joint {skel.names[bad]!r} is not rigid "
                             "(scale or shear); cannot move the skeleton to it")
    local = np.empty_like(G_bind)
    for j, p in enumerate(skel.parents):
        local[j] = G_bind[j] if p < 0 else np.linalg.inv(G_bind[p]) @ G_bind[j]
    U, _, Vt = np.linalg.svd(local[:, :3, :3])
    rest_R = U @ Vt
    new_skel = dataclasses.replace(skel, offsets=local[:, :3, 3], rest_rotations=rest_R)
    V = character.mesh.V @ skin.bind_shape[:3, :3].T + skin.bind_shape[:3, 3]
    new_skin = dataclasses.replace(skin, inverse_bind=rest_inverse_bind(new_skel), bind_shape=np.eye(4))
    motion = character.motion
    if motion is not None:
        full = np.einsum("jab,fjbc->fjac", skel.rest_rotations, motion.rotations)
        Rn = np.einsum("jba,fjbc->fjac", rest_R, full)
        motion = dataclasses.replace(motion, rotations=Rn)
    return dataclasses.replace(character, mesh=character.mesh.with_vertices(V), skeleton=new_skel,
                               skin=new_skin, motion=motion)


def turned_motion(skeleton: Skeleton, motion: Motion, Q) -> tuple[Skeleton, Motion]:
    """A skeleton and its motion turned as a whole by the rotation `Q`.

    Offsets and translations are turned (``o Q^T``), rest and motion rotations
    conjugated (``Q R Q^T``), so that every joint's position in every frame is
    ``Q`` times the original's and every world rotation ``Q W Q^T``.

    Parameters
    ----------
    skeleton : Skeleton
    motion : Motion
        ``(frames, J)`` of `skeleton`.
    Q : (3, 3) float
        A rotation.

    Returns
    -------
    (Skeleton, Motion)
        New objects; the inputs are unchanged.

    Examples
    --------
    >>> s = Skeleton(["hip", "knee"], [-1, 0], [[0.0, 0, 1], [0, 0, -0.5]])
    >>> Q = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])           # +z onto +y
    >>> s2, m2 = turned_motion(s, Motion.rest(s), Q)
    >>> joint_positions(s2, m2)[0].round(6).tolist()
    [[0.0, 1.0, 0.0], [0.0, 0.5, 0.0]]
    """
    Q = np.asarray(Q, dtype=np.float64)
    if Q.shape != (3, 3) or not np.allclose(Q @ Q.T, np.eye(3), atol=1e-9) or np.linalg.det(Q) < 0:
        raise WorkbenchError(f"turned_motion: Q must be a (3, 3) rotation, got {Q.tolist()}")
    motion.check_skeleton(skeleton)
    turned = dataclasses.replace(skeleton, offsets=skeleton.offsets @ Q.T,
                                 rest_rotations=Q @ skeleton.rest_rotations @ Q.T)
    return turned, dataclasses.replace(motion, rotations=Q @ motion.rotations @ Q.T,
                                       translations=motion.translations @ Q.T)
