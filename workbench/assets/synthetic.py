"""A tiny synthetic character for fast tests: a closed tube bent by a 4-bone chain.

It is generated, not loaded, so it is always there; it is deterministic.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from ..model import Character, Mesh, Motion, Skeleton, Skin
from ..skinning import rest_inverse_bind

__all__ = ["synthetic_character", "tube_mesh"]


def tube_mesh(*, rings: int = 17, segments: int = 16, height: float = 4.0, radius: float = 0.4) -> Mesh:
    """A closed tube along +y: ``rings * segments + 2`` vertices, capped at both ends.

    Returns
    -------
    Mesh
        ``V : (rings*segments + 2, 3)``, ``F`` counter-clockwise from outside.
    """
    y = np.linspace(0.0, height, rings)
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(a), np.zeros_like(a), -radius * np.sin(a)], axis=1)
    V = np.concatenate([ring + [0, yy, 0] for yy in y] + [[[0, 0, 0]], [[0, height, 0]]])
    F = []
    for r in range(rings - 1):
        for s in range(segments):
            a0, a1 = r * segments + s, r * segments + (s + 1) % segments
            b0, b1 = a0 + segments, a1 + segments
            F += [[a0, a1, b1], [a0, b1, b0]]
    bottom, top = rings * segments, rings * segments + 1
    last = (rings - 1) * segments
    for s in range(segments):
        F.append([bottom, (s + 1) % segments, s])
        F.append([top, last + s, last + (s + 1) % segments])
    return Mesh(V, np.array(F), name="tube")


def synthetic_character(*, n_frames: int = 30, rings: int = 17, segments: int = 16) -> Character:
    """A tube of ``rings*segments + 2`` vertices (274 by default) rigged with 5 joints.

    Joints: ``root`` (at the base, six channels), ``lower``, ``middle``,
    ``upper`` along the tube, and an end site ``upper_end`` at the top. Each
    vertex depends on at most two joints (linear falloff along the height).
    The motion bends the chain sideways and forwards and lifts the root.

    Examples
    --------
    >>> c = synthetic_character()
    >>> c.mesh.n_vertices, c.skeleton.n_joints, c.motion.n_frames
    (274, 5, 30)
    """
    height = 4.0
    mesh = tube_mesh(rings=rings, segments=segments, height=height)
    names = ["root", "lower", "middle", "upper", "upper_end"]
    parents = [-1, 0, 1, 2, 3]
    offsets = [[0, 0, 0], [0, 0.5, 0], [0, 1.2, 0], [0, 1.2, 0], [0, 1.1, 0]]
    channels = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
                ("Zrotation", "Xrotation", "Yrotation"), ("Xrotation", "Yrotation", "Zrotation"),
                ("Yrotation", "Zrotation", "Xrotation"), ()]
    skeleton = Skeleton(names, parents, offsets, channels=channels, end_sites=[0, 0, 0, 0, 1])
    heights = np.cumsum(np.array(offsets)[:4, 1])          # joint heights 0, .5, 1.7, 2.9
    y = mesh.V[:, 1]
    rows, cols, vals = [], [], []
    for i, yy in enumerate(y):
        k = int(np.clip(np.searchsorted(heights, yy, side="right") - 1, 0, 3))
        if k == 3:
            rows.append(i), cols.append(3), vals.append(1.0)
            continue
        t = (yy - heights[k]) / (heights[k + 1] - heights[k])
        for j, w in ((k, 1 - t), (k + 1, t)):
            if w > 0:
                rows.append(i), cols.append(j), vals.append(w)
    W = sp.csr_matrix((vals, (rows, cols)), shape=(len(y), len(names)))
    skin = Skin(W, rest_inverse_bind(skeleton), max_influences=4)
    t = np.arange(n_frames) / n_frames * 2 * np.pi
    angles = np.zeros((n_frames, len(names), 3))
    angles[:, 1, 0] = 25 * np.sin(t)          # lower: bend about z
    angles[:, 2, 1] = 30 * np.sin(2 * t)      # middle: bend about x
    angles[:, 3, 0] = 20 * np.cos(t)          # upper: about z
    angles[:, 3, 2] = 15 * np.sin(t)          # upper: twist about y
    R = Rotation.from_euler("zxy", angles.reshape(-1, 3), degrees=True).as_matrix()
    R = R.reshape(n_frames, len(names), 3, 3)
    T = np.broadcast_to(skeleton.offsets, (n_frames, len(names), 3)).copy()
    T[:, 0, 1] += 0.2 * np.sin(t) ** 2
    T[:, 0, 0] += 0.3 * np.sin(t)
    motion = Motion(1 / 30, R, T, name="bend")
    return Character(mesh, skeleton, skin, motion, name="synthetic tube")
