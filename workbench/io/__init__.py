"""Readers and writers: OBJ, BVH, Collada 1.4.1. Strict: bad input raises WorkbenchError."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import WorkbenchError
from ..model import Character, Mesh

__all__ = ["load_mesh", "save_character", "load_source"]


def load_mesh(path: str | os.PathLike) -> Mesh:
    """Read a triangle mesh from ``.obj`` or ``.dae`` (the skinned geometry of a Collada file).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "t.obj"
    >>> _ = p.write_text("v 0 0 0\\nv 1 0 0\\nv 0 1 0\\nf 1 2 3\\n")
    >>> load_mesh(p).n_faces
    1
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        from .obj import read_obj
        return read_obj(path)
    if suffix == ".dae":
        from .collada import read_collada
        return read_collada(path).mesh
    raise WorkbenchError(f"unknown mesh format {suffix!r}, expected .obj or .dae", path=path)


def save_character(character: Character, outdir: str | os.PathLike, *, stem: str = "character") -> dict:
    """Write `character` as ``stem.dae`` (mesh, skin, joints, animation), ``stem.bvh`` and ``stem.obj``.

    The BVH holds the skeleton and motion (rest orientations baked, as BVH has
    none); it is skipped when the character has no motion. Every file is
    written atomically.

    Returns
    -------
    dict of str to Path
        ``{"dae": ..., "bvh": ..., "obj": ...}``.
    """
    from ..skinning import bake_rest_rotations
    from .bvh import channels_for_motion, write_bvh
    from .collada import write_collada
    from .obj import write_obj

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    paths = {"dae": outdir / f"{stem}.dae", "obj": outdir / f"{stem}.obj"}
    write_collada(paths["dae"], character)
    write_obj(paths["obj"], character.mesh)
    if character.motion is not None:
        skeleton, motion = bake_rest_rotations(character.skeleton, character.motion)
        skeleton = channels_for_motion(skeleton, motion)     # positions where the motion moves a joint
        paths["bvh"] = outdir / f"{stem}.bvh"
        write_bvh(paths["bvh"], skeleton, motion)
    return paths


def _match_names(wanted, available) -> list:
    """Index in `available` of every name of `wanted` (exact, else Collada-sanitised); None if absent."""
    from ..stages.retarget import sanitized_name

    exact = {n: i for i, n in enumerate(available)}
    loose = {sanitized_name(n): i for i, n in enumerate(available)}
    return [exact.get(n, loose.get(sanitized_name(n))) for n in wanted]


def _rests_alike(c: Character, sk_m, idx) -> bool:
    """Whether every matched joint of the motion's skeleton rests where the source's does (1e-3 of its size)."""
    import numpy as np

    from ..skinning import joint_positions

    P, P_m = joint_positions(c.skeleton), joint_positions(sk_m)
    size = float(np.ptp(c.mesh.V, axis=0).max()) or 1.0
    pairs = [(j, i) for j, i in enumerate(idx) if i is not None]
    return all(np.linalg.norm(P[j] - P_m[i]) <= 1e-3 * size for j, i in pairs)


def _adapted(c: Character, sk_m, mo, path: Path, names: dict | None):
    """The motion of another skeleton, played by the source's by bone directions."""
    import dataclasses

    from ..stages.retarget import adapt_motion

    try:
        out = adapt_motion(c.skeleton, sk_m, dataclasses.replace(mo, name=path.stem), names_map=names)
    except WorkbenchError as exc:
        raise WorkbenchError(exc.message, path=path) from None
    return out


def load_source(path: str | os.PathLike, *, skeleton: str | os.PathLike | None = None,
                motion: str | os.PathLike | None = None, motion_names: dict | None = None) -> Character:
    """A rigged source character from files: Collada skin (+ BVH skeleton) (+ BVH motion).

    Parameters
    ----------
    path : str or PathLike
        A skinned Collada file: mesh, joints, weights (and maybe an animation).
    skeleton : str or PathLike, keyword-only, optional
        A BVH giving the hierarchy, offsets and motion; its joints are matched
        to the Collada skin's by name (exactly, or with Collada's sanitising of
        characters such as ``:``), its rest pose must be the skin's bind pose
        (to 1e-3 of the model's size), and every weighted joint must be in it.
    motion : str or PathLike, keyword-only, optional
        A BVH motion. Of the same skeleton (every joint there by name, resting
        where the source's rests, to 1e-3 of the model's size): its offsets are
        replaced by the source's and its rotations taken as local rotations.
        Of another skeleton (a mocap clip on its performer's: other rest pose,
        units, some names): played by bone directions
        (:func:`workbench.stages.retarget.adapt_motion`), every matched bone
        pointing where the clip's does, the root's path scaled by the leg
        lengths, the lowest joint kept as far above the floor as the clip's;
        unmatched joints keep their rest pose relative to their parent (logged).
    motion_names : dict of str to str, keyword-only, optional
        ``{source joint: motion joint}`` for names that differ (another skeleton only).

    Returns
    -------
    Character
        In its bind pose (see :func:`workbench.skinning.bind_pose_character`).

    Raises
    ------
    WorkbenchError
        Naming the file and the joints that do not match.
    """
    import dataclasses

    import numpy as np
    import scipy.sparse as sp

    from ..model import Skin
    from ..skinning import bind_pose_character, joint_positions, rest_inverse_bind
    from .bvh import read_bvh
    from .collada import read_collada

    path = Path(path)
    c = bind_pose_character(read_collada(path))
    if skeleton is not None:
        skeleton = Path(skeleton)
        sk, mo = read_bvh(skeleton)
        idx = _match_names(sk.names, c.skeleton.names)
        W = c.skin.weights.tocsc()
        weighted = {c.skeleton.names[j] for j in range(W.shape[1]) if W.indptr[j + 1] > W.indptr[j]}
        missing = sorted(weighted - {c.skeleton.names[i] for i in idx if i is not None})
        if missing:
            raise WorkbenchError(f"the BVH skeleton has no joint for the weighted Collada joints {missing[:5]}"
                                 f"{' ...' if len(missing) > 5 else ''} ({len(missing)} missing)", path=skeleton)
        P_bvh = joint_positions(sk)
        P_bind = np.linalg.inv(c.skin.inverse_bind)[:, :3, 3]
        size = float(np.ptp(c.mesh.V, axis=0).max()) or 1.0
        for b, i in enumerate(idx):
            if i is not None and np.linalg.norm(P_bvh[b] - P_bind[i]) > 1e-3 * size:
                raise WorkbenchError(f"joint {sk.names[b]!r}: the BVH rest pose puts it "
                                     f"{np.linalg.norm(P_bvh[b] - P_bind[i]):.4g} units from its bind position in "
                                     f"{path.name}; the skeleton must rest in the skin's bind pose", path=skeleton)
        cols = np.zeros((W.shape[0], sk.n_joints))
        Wd = W.toarray()
        for b, i in enumerate(idx):
            if i is not None:
                cols[:, b] = Wd[:, i]
        skin = Skin(sp.csr_matrix(cols), rest_inverse_bind(sk), max_influences=c.skin.max_influences)
        c = Character(c.mesh, sk, skin, motion=mo, name=c.name)
    if motion is not None:
        motion = Path(motion)
        sk_m, mo = read_bvh(motion)
        idx = _match_names(c.skeleton.names, sk_m.names)
        Wc = c.skin.weights.tocsc()
        leaf = np.array([len(c.skeleton.children(j)) == 0 for j in range(c.skeleton.n_joints)])
        ends = c.skeleton.end_sites | (leaf & (np.diff(Wc.indptr) == 0))    # BVH End Sites have no names
        missing = [n for n, i, e in zip(c.skeleton.names, idx, ends) if i is None and not e]
        if motion_names or missing or not _rests_alike(c, sk_m, idx):
            return c.with_motion(_adapted(c, sk_m, mo, motion, motion_names))
        for j, p in enumerate(c.skeleton.parents):
            if p >= 0 and idx[j] is not None and sk_m.parents[idx[j]] != idx[p]:
                raise WorkbenchError(f"joint {c.skeleton.names[j]!r}: its parent in the motion differs from the "
                                     "source skeleton's", path=motion)
        F, J = mo.n_frames, c.skeleton.n_joints
        R = np.tile(np.eye(3), (F, J, 1, 1))            # end sites (BVH does not name them) stay at rest
        T = np.tile(c.skeleton.offsets, (F, 1, 1))
        have = np.array([i is not None for i in idx])
        src = np.array([i for i in idx if i is not None], dtype=np.int64)
        R[:, have] = np.einsum("jba,fjbc->fjac", c.skeleton.rest_rotations[have], mo.rotations[:, src])
        has_pos = np.array([any(ch.endswith("position") for ch in sk_m.channels[i]) for i in src], dtype=bool)
        rows = np.flatnonzero(have)[has_pos]
        T[:, rows] = mo.translations[:, src[has_pos]]
        c = c.with_motion(dataclasses.replace(mo, rotations=R, translations=T, name=motion.stem))
    return c
