"""Readers and writers: OBJ, BVH, Collada 1.4.1. Strict: bad input raises WorkbenchError."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import WorkbenchError
from ..model import Character, Mesh

__all__ = ["load_mesh", "save_character"]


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
