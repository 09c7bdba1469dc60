"""Wavefront OBJ: strict reader (groups kept, polygons triangulated) and writer.

Only geometry is read: ``v`` positions and ``f`` faces (``v``, ``v/vt``,
``v//vn``, ``v/vt/vn``, negative indices relative to the end as the format
allows); ``g`` sets the current group. Texture coordinates, normals,
materials and smoothing groups are recognised and skipped. A polygon with
``k > 3`` corners becomes ``k - 2`` triangles fanned from its first corner,
so the vertex order of the file is kept.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .._files import atomic_write
from ..errors import WorkbenchError
from ..model import Mesh

__all__ = ["read_obj", "parse_obj", "write_obj", "format_obj"]

_SKIPPED = frozenset({"vt", "vn", "vp", "s", "o", "usemtl", "mtllib", "l", "p", "cstype", "deg",
                      "curv", "curv2", "surf", "parm", "trim", "hole", "end", "bmat", "step",
                      "con", "mg", "lod", "maplib", "usemap", "shadow_obj", "trace_obj", "ctech",
                      "stech", "bevel", "c_interp", "d_interp"})


def read_obj(path: str | os.PathLike, *, group: str | None = None) -> Mesh:
    """Read an OBJ file as a triangle mesh.

    Parameters
    ----------
    path : str or PathLike
        The ``.obj`` file.
    group : str, optional, keyword-only
        Keep only the faces of this ``g`` group; the vertices they use are
        kept in file order and ``Mesh.vertex_map`` gives their file index.

    Returns
    -------
    Mesh
        ``V : (n, 3) float64``, ``F : (m, 3) int64``, ``groups`` (group name ->
        face indices) and ``vertex_map : (n,) int64`` (index in the file).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "quad.obj"
    >>> _ = p.write_text("v 0 0 0\\nv 1 0 0\\nv 1 1 0\\nv 0 1 0\\nf 1 2 3 4\\n")
    >>> read_obj(p).F.tolist()
    [[0, 1, 2], [0, 2, 3]]
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise WorkbenchError("no such file", path=path) from None
    except UnicodeDecodeError as exc:
        raise WorkbenchError(f"not a text file (byte {exc.start} is not UTF-8)", path=path) from None
    return parse_obj(text, path=path, group=group, name=path.stem)


def _index(token: str, n_vertices: int, path, lineno: int) -> int:
    head = token.split("/", 1)[0]
    try:
        i = int(head)
    except ValueError:
        raise WorkbenchError(f"expected a vertex index in face corner {token!r}",
                             path=path, where=f"line {lineno}") from None
    if i > 0:
        i -= 1
    elif i < 0:
        i += n_vertices
    else:
        raise WorkbenchError("vertex index 0 (OBJ indices start at 1)", path=path, where=f"line {lineno}")
    if not 0 <= i < n_vertices:
        raise WorkbenchError(f"face refers to vertex {head}, but only {n_vertices} vertices are defined "
                             "before this line", path=path, where=f"line {lineno}")
    return i


def parse_obj(text: str, *, path=None, group: str | None = None, name: str = "") -> Mesh:
    """Parse OBJ text (see :func:`read_obj`); `path` only names the source in errors."""
    V: list = []
    F: list = []
    face_group: list = []
    group_names: list = []
    group_index = {"": 0}
    group_names.append("")
    current = 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        hash_at = line.find("#")
        if hash_at >= 0:
            line = line[:hash_at]
        parts = line.split()
        if not parts:
            continue
        key = parts[0]
        if key == "v":
            if len(parts) not in (4, 5, 7):
                raise WorkbenchError(f"expected 'v x y z', got {len(parts) - 1} numbers",
                                     path=path, where=f"line {lineno}")
            try:
                xyz = [float(p) for p in parts[1:4]]
            except ValueError:
                raise WorkbenchError(f"expected three numbers after 'v', got {' '.join(parts[1:4])!r}",
                                     path=path, where=f"line {lineno}") from None
            if not all(np.isfinite(xyz)):
                raise WorkbenchError("vertex coordinate is not finite", path=path, where=f"line {lineno}")
            V.append(xyz)
        elif key == "f":
            if len(parts) < 4:
                raise WorkbenchError(f"a face needs at least 3 corners, got {len(parts) - 1}",
                                     path=path, where=f"line {lineno}")
            idx = [_index(t, len(V), path, lineno) for t in parts[1:]]
            if len(set(idx)) != len(idx):
                raise WorkbenchError(f"face uses a vertex twice: {parts[1:]}", path=path, where=f"line {lineno}")
            for k in range(1, len(idx) - 1):
                F.append((idx[0], idx[k], idx[k + 1]))
                face_group.append(current)
        elif key == "g":
            gname = " ".join(parts[1:]) if len(parts) > 1 else ""
            if gname not in group_index:
                group_index[gname] = len(group_names)
                group_names.append(gname)
            current = group_index[gname]
        elif key in _SKIPPED:
            continue
        else:
            raise WorkbenchError(f"unknown OBJ statement {key!r}", path=path, where=f"line {lineno}")
    if not V:
        raise WorkbenchError("no vertices ('v' lines)", path=path)
    if not F:
        raise WorkbenchError("no faces ('f' lines)", path=path)
    V = np.array(V, dtype=np.float64)
    F = np.array(F, dtype=np.int64)
    face_group = np.array(face_group, dtype=np.int64)
    if group is not None:
        if group not in group_index:
            known = ", ".join(repr(g) for g in group_names if g) or "none"
            raise WorkbenchError(f"no group {group!r} (groups: {known})", path=path)
        keep = face_group == group_index[group]
        F = F[keep]
        used = np.unique(F)
        remap = np.full(len(V), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        return Mesh(V[used], remap[F], name=name or group, groups={group: np.arange(len(F))},
                    vertex_map=used)
    groups = {g: np.flatnonzero(face_group == i) for g, i in group_index.items()
              if g and np.any(face_group == i)}
    return Mesh(V, F, name=name, groups=groups, vertex_map=np.arange(len(V)))


def format_obj(mesh: Mesh, *, precision: int | None = None) -> str:
    """OBJ text for `mesh`: positions (exact with ``precision=None``), faces by group."""
    fmt = "%.17g" if precision is None else f"%.{int(precision)}f"
    out = [f"# written by workbench: {mesh.n_vertices} vertices, {mesh.n_faces} triangles"]
    out.append("\n".join("v " + " ".join(fmt % c for c in row) for row in mesh.V))
    F1 = mesh.F + 1
    names = [""] + list(mesh.groups)
    label = np.zeros(mesh.n_faces, dtype=np.int64)
    for k in range(len(names) - 1, 0, -1):          # the first group listed wins
        label[mesh.groups[names[k]]] = k
    cuts = np.flatnonzero(np.diff(label)) + 1
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, mesh.n_faces]):
        out.append(f"g {names[label[lo]]}" if label[lo] else "g")
        out.append("\n".join(f"f {a} {b} {c}" for a, b, c in F1[lo:hi]))
    return "\n".join(out) + "\n"


def write_obj(path: str | os.PathLike, mesh: Mesh, *, precision: int | None = None) -> None:
    """Write `mesh` as OBJ, atomically (temporary file, then rename).

    Parameters
    ----------
    path : str or PathLike
    mesh : Mesh
    precision : int, optional, keyword-only
        Decimals per coordinate; ``None`` writes each float exactly (``%.17g``).
    """
    with atomic_write(path) as fh:
        fh.write(format_obj(mesh, precision=precision))
