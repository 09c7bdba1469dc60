"""Collada 1.4.1: strict reader and writer for one skinned, animated character.

Reading (:func:`read_collada`) takes, from the ``<instance_controller>`` of the
visual scene, one ``<skin>`` controller, the ``<mesh>`` it deforms, the joint
hierarchy under its ``<skeleton>`` roots and the animations that move those
joints. Writing (:func:`write_collada`) produces a complete file with lxml:
geometry, skin controller, a visual scene of ``JOINT`` nodes carrying
``<matrix sid="transform">`` and one matrix animation per joint.

Conventions and decisions
-------------------------
* Matrices are read and written as Collada lists them: row by row, acting on
  column vectors (``M.reshape(4, 4)``).
* Vertex numbering is the order of the POSITION source reached through
  ``<vertices>`` (the skin's weights index it). ``<triangles>``,
  ``<polylist>`` and ``<polygons>`` are read; polygons are fanned from their
  first corner. Faces of each ``material`` symbol form a group of
  ``Mesh.groups``. Normals and texture coordinates are not read.
* Joints are the ``JOINT`` nodes under the ``<skeleton>`` roots (all ``JOINT``
  nodes of the scene without ``<skeleton>``), plus any node the controller
  names, in pre-order. A ``Name_array`` names nodes by ``sid`` (Collada's
  rule); when a name is no node's ``sid`` it is looked up as an ``id``, then a
  ``name``. Joints the controller does not list get zero weights and the
  inverse of their rest world transform as inverse bind matrix.
* A joint's rest local transform is the product of the transforms of the
  non-joint nodes between it and its parent joint (for a root: all its
  ancestors) and its own ``<matrix>`` / ``<translate>`` / ``<rotate>`` /
  ``<scale>`` stack. The transform of the node holding ``<instance_controller>``
  is ignored, as Collada prescribes for skinned meshes.
* **Scale is refused**: a joint transform must be rigid. A node on a joint's
  path whose transform scales (singular values off 1 by more than
  :data:`SCALE_TOLERANCE`), shears or mirrors raises WorkbenchError naming the
  node. Within the tolerance the rotation is re-orthonormalised (files print
  about 7 significant digits).
* Weights of a vertex must sum to 1 within :data:`WEIGHT_SUM_TOLERANCE`; they
  are then renormalised exactly (the files' rounding, e.g. CesiumMan's sums
  are off by ~3e-7). Larger deviations are an error unless ``normalize=True``
  (a logged repair).
* Animations: every ``<channel>`` (in nested ``<animation>`` elements too)
  targeting a transform of a node on a joint's path: whole matrices
  (``node/transform``, rotation slerped and translation interpolated linearly
  between keys) or single values (``node/location.X``,
  ``node/rotationZ.ANGLE``, ``node/transform(3)``, linearly). LINEAR and STEP
  interpolation are read; BEZIER and the others raise WorkbenchError. All
  channels are resampled on one uniform grid from the first to the last key
  time; values are held before a channel's first and after its last key. The
  frame time is ``1 / fps`` if given, else the largest spacing that puts every
  key of every channel on a frame (an approximate common divisor of the key
  times, tolerant of printed-time jitter): the smallest key spacing for evenly
  keyed files such as CesiumMan, 1/24 s for RiggedSimple's keys at Blender
  frames 1, 25 and 50. Without such a spacing (down to 1/1000 of the smallest
  key spacing) the smallest key spacing is used.
* Up axis: ``up_axis="Y"`` (default) converts to Y-up by conjugating with the
  rotation ``C`` that maps the file's axes to Y-up (Z_UP: -90 degrees about
  X): ``V' = C V``, every local transform ``L' = C L C^T``, inverse bind and
  bind shape matrices likewise. ``up_axis=None`` keeps the file's axes.
* Units are kept (no rescaling); :func:`collada_unit` reports them.
"""

from __future__ import annotations

import datetime
import logging
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from lxml import etree
from scipy.spatial.transform import Rotation

from .._files import atomic_write
from ..errors import WorkbenchError
from ..model import Character, Mesh, Motion, Skeleton, Skin

__all__ = ["read_collada", "write_collada", "collada_unit", "ColladaUnit",
           "WEIGHT_SUM_TOLERANCE", "SCALE_TOLERANCE", "MAX_FRAMES"]

log = logging.getLogger(__name__)

NAMESPACE = "http://www.collada.org/2005/11/COLLADASchema"

#: Largest accepted deviation of a vertex's weight sum from 1 before it counts as an error.
WEIGHT_SUM_TOLERANCE = 1e-3
#: Largest accepted deviation of a joint transform's singular values from 1.
SCALE_TOLERANCE = 1e-4
#: Most frames a resampled animation may have (a guard against absurd key times).
MAX_FRAMES = 100_000
_DEFAULT_FRAME_TIME = 1 / 30
_MAX_SUBDIVISION = 1000

_ARRAY_TAGS = ("float_array", "Name_array", "IDREF_array", "int_array", "bool_array")
_TRANSFORM_SIZES = {"matrix": 16, "translate": 3, "rotate": 4, "scale": 3}
_UNSUPPORTED_TRANSFORMS = ("lookat", "skew")
_PRIMITIVES = ("triangles", "polylist", "polygons")
_UNSUPPORTED_PRIMITIVES = ("lines", "linestrips", "trifans", "tristrips")
_INTERPOLATIONS = ("LINEAR", "STEP")
_TARGET = re.compile(r"^(?P<id>[^/]+)/(?P<sid>[^/.()]+)"
                     r"(?:\.(?P<member>[A-Za-z]+)|\((?P<index>\d+)\))?$")
_MEMBERS = {"translate": {"X": 0, "Y": 1, "Z": 2}, "scale": {"X": 0, "Y": 1, "Z": 2},
            "rotate": {"X": 0, "Y": 1, "Z": 2, "ANGLE": 3}, "matrix": {}}
# Columns are the (right, up, in) axes of each Collada convention.
_AXIS_BASES = {
    "X": np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]]),
    "Y": np.eye(3),
    "Z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
}
_UNIT_NAMES = {1.0: "meter", 0.1: "decimeter", 0.01: "centimeter", 0.001: "millimeter",
               1000.0: "kilometer", 0.0254: "inch", 0.3048: "foot"}


class ColladaUnit(NamedTuple):
    """The ``<unit>`` of a Collada file: ``meter`` metres per file unit."""

    name: str
    meter: float


# =========================================================================== document
def _describe(el) -> str:
    """``<tag attr="...">`` (line N): how an element is named in messages."""
    attrs = [f' {k}="{el.get(k)}"' for k in ("id", "sid", "source", "url", "target", "semantic", "name")
             if el.get(k) is not None][:2]
    line = f" (line {el.sourceline})" if el.sourceline else ""
    return f"<{el.tag}{''.join(attrs)}>{line}"


class _Document:
    """A parsed Collada file with id lookup and error helpers (namespace stripped)."""

    def __init__(self, path: Path, root):
        self.path = path
        self.root = root
        self.ids: dict[str, object] = {}
        self.duplicate_ids: set[str] = set()
        for el in root.iter(etree.Element):
            i = el.get("id")
            if i is not None:
                if i in self.ids:
                    self.duplicate_ids.add(i)
                else:
                    self.ids[i] = el
        self._sources: dict = {}

    def error(self, message: str, el=None) -> WorkbenchError:
        return WorkbenchError(message, path=self.path, where=None if el is None else _describe(el))

    # ---------------------------------------------------------------- structure
    def children(self, el, tag: str) -> list:
        return [c for c in el.iterchildren(etree.Element) if c.tag == tag]

    def child(self, el, tag: str, *, required: bool = True):
        found = self.children(el, tag)
        if not found:
            if required:
                raise self.error(f"expected a <{tag}> element inside", el)
            return None
        return found[0]

    def resolve(self, url: str | None, el, tags: tuple, *, what: str = "reference"):
        """The element a ``#id`` URL names; it must be one of `tags`."""
        if url is None:
            raise self.error(f"missing {what} (expected '#id')", el)
        url = url.strip()
        if not url.startswith("#") or len(url) < 2:
            raise self.error(f"{what} {url!r}: expected a local reference '#id' "
                             "(external files are not supported)", el)
        target = url[1:]
        found = self.ids.get(target)
        if found is None:
            raise self.error(f"missing element: {what} {url!r} names no element with id {target!r}", el)
        if target in self.duplicate_ids:
            raise self.error(f"{what} {url!r} is ambiguous: id {target!r} is used by several elements", el)
        if found.tag not in tags:
            want = " or ".join(f"<{t}>" for t in tags)
            raise self.error(f"{what} {url!r} names {_describe(found)}, expected {want}", el)
        return found

    def int_attr(self, el, name: str, *, default: int | None = None, minimum: int = 0) -> int:
        raw = el.get(name)
        if raw is None:
            if default is None:
                raise self.error(f"missing attribute {name}=", el)
            return default
        try:
            value = int(raw.strip())
        except ValueError:
            raise self.error(f"attribute {name}={raw!r}: expected an integer", el) from None
        if value < minimum:
            raise self.error(f"attribute {name}={value}: expected an integer >= {minimum}", el)
        return value

    def inputs(self, el, semantic: str, *, required: bool = True) -> list:
        found = [i for i in self.children(el, "input") if i.get("semantic") == semantic]
        if required and not found:
            raise self.error(f'expected an <input semantic="{semantic}"> inside', el)
        if len(found) > 1:
            raise self.error(f'expected one <input semantic="{semantic}">, found {len(found)}', el)
        return found

    # ------------------------------------------------------------------ numbers
    def tokens(self, el) -> list[str]:
        return (el.text or "").split()

    def floats(self, el, *, count: int | None = None) -> np.ndarray:
        """``(k,) float64``: the numbers in `el`'s text (finite, `count` of them if given)."""
        tokens = self.tokens(el)
        try:
            values = np.array(tokens, dtype=np.float64)
        except ValueError:
            bad = next(i for i, t in enumerate(tokens) if not _is_float(t))
            raise self.error(f"value {bad}: expected a number, got {tokens[bad][:40]!r}", el) from None
        if not np.all(np.isfinite(values)):
            bad = int(np.flatnonzero(~np.isfinite(values))[0])
            raise self.error(f"value {bad}: expected a finite number, got {tokens[bad]!r}", el)
        if count is not None and len(values) != count:
            raise self.error(f"expected {count} numbers, got {len(values)}", el)
        return values

    def ints(self, el, *, count: int | None = None) -> np.ndarray:
        """``(k,) int64``: the integers in `el`'s text."""
        tokens = self.tokens(el)
        try:
            values = np.array(tokens, dtype=np.int64)
        except (ValueError, OverflowError):
            bad = next(i for i, t in enumerate(tokens) if not _is_int(t))
            raise self.error(f"value {bad}: expected an integer, got {tokens[bad][:40]!r}", el) from None
        values = values.reshape(-1)
        if count is not None and len(values) != count:
            raise self.error(f"expected {count} integers, got {len(values)}", el)
        return values

    def matrix(self, el) -> np.ndarray:
        """``(4, 4) float64``: 16 numbers row by row."""
        return self.floats(el, count=16).reshape(4, 4)

    # ------------------------------------------------------------------ sources
    def source(self, el) -> "_Source":
        """Read a ``<source>`` through its accessor (cached)."""
        key = id(el)
        if key not in self._sources:
            self._sources[key] = self._read_source(el)
        return self._sources[key]

    def input_source(self, input_el) -> "_Source":
        return self.source(self.resolve(input_el.get("source"), input_el, ("source",), what="source"))

    def _read_source(self, el) -> "_Source":
        technique = self.child(el, "technique_common")
        accessor = self.child(technique, "accessor")
        array = self.resolve(accessor.get("source"), accessor, _ARRAY_TAGS, what="accessor source")
        if array.tag in ("float_array", "int_array"):
            values = self.floats(array)
        elif array.tag == "bool_array":
            raise self.error("a <bool_array> cannot hold skin or animation data", array)
        else:
            values = np.array(self.tokens(array), dtype=object)
        declared = array.get("count")
        if declared is not None and self.int_attr(array, "count") != len(values):
            raise self.error(f"count={declared} but the array holds {len(values)} values", array)
        count = self.int_attr(accessor, "count")
        stride = self.int_attr(accessor, "stride", default=1, minimum=1)
        offset = self.int_attr(accessor, "offset", default=0)
        params = [(p.get("name"), p.get("type")) for p in self.children(accessor, "param")]
        if len(params) > stride:
            raise self.error(f"{len(params)} <param> elements but stride={stride}", accessor)
        if offset + count * stride > len(values):
            raise self.error(f"count={count}, stride={stride}, offset={offset} needs "
                             f"{offset + count * stride} values, {_describe(array)} has {len(values)}",
                             accessor)
        table = values[offset:offset + count * stride].reshape(count, stride)
        return _Source(el, array, array.tag, table, params)


@dataclass
class _Source:
    el: object
    array_el: object
    array_tag: str
    table: np.ndarray          # (count, stride), float64 or object (strings)
    params: list


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _is_int(token: str) -> bool:
    try:
        return -2**63 <= int(token) < 2**63
    except ValueError:
        return False


def _parse(path: Path) -> _Document:
    """Parse and check the root; namespaces are stripped so tags are plain names."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise WorkbenchError("no such file", path=path) from None
    except IsADirectoryError:
        raise WorkbenchError("expected a file, got a directory", path=path) from None
    parser = etree.XMLParser(resolve_entities=False, no_network=True, huge_tree=True,
                             remove_comments=True, remove_pis=True, load_dtd=False)
    try:
        root = etree.fromstring(data, parser)
    except etree.XMLSyntaxError as exc:
        line, column = exc.position if getattr(exc, "position", None) else (None, None)
        msg = re.sub(r",? line \d+, column \d+$", "", exc.msg if getattr(exc, "msg", None) else str(exc))
        raise WorkbenchError(f"malformed XML: {msg}", path=path,
                             where=None if not line else f"line {line}, column {column}") from None
    except ValueError as exc:    # e.g. an encoding declaration lxml refuses
        raise WorkbenchError(f"malformed XML: {exc}", path=path) from None
    for el in root.iter(etree.Element):
        el.tag = etree.QName(el).localname
    if root.tag != "COLLADA":
        raise WorkbenchError(f"expected a <COLLADA> root element, got <{root.tag}>", path=path,
                             where=_describe(root))
    return _Document(path, root)


# ======================================================================= asset
def _read_unit(doc: _Document) -> ColladaUnit:
    asset = doc.child(doc.root, "asset", required=False)
    unit = None if asset is None else doc.child(asset, "unit", required=False)
    if unit is None:
        return ColladaUnit("meter", 1.0)
    raw = unit.get("meter", "1.0")
    try:
        meter = float(raw)
    except ValueError:
        raise doc.error(f"meter={raw!r}: expected a number", unit) from None
    if not (math.isfinite(meter) and meter > 0):
        raise doc.error(f"meter={raw!r}: expected a positive number", unit)
    return ColladaUnit(unit.get("name", "meter"), meter)


def _read_up_axis(doc: _Document) -> str:
    asset = doc.child(doc.root, "asset", required=False)
    el = None if asset is None else doc.child(asset, "up_axis", required=False)
    if el is None:
        return "Y"
    text = (el.text or "").strip()
    if text not in ("X_UP", "Y_UP", "Z_UP"):
        raise doc.error(f"expected X_UP, Y_UP or Z_UP, got {text!r}", el)
    return text[0]


def collada_unit(path: str | os.PathLike) -> ColladaUnit:
    """The length unit of a Collada file (``<asset><unit>``; metres if absent).

    Returns
    -------
    ColladaUnit
        ``name`` (e.g. ``"meter"``) and ``meter``, the metres per file unit.
    """
    return _read_unit(_parse(Path(path)))


def axis_conversion(file_axis: str, target_axis: str) -> np.ndarray:
    """``(3, 3) float64``: the rotation taking coordinates in `file_axis`-up to `target_axis`-up.

    Axes are ``"X"``, ``"Y"`` or ``"Z"`` (Collada's X_UP, Y_UP, Z_UP
    conventions). Z to Y is -90 degrees about X: ``(x, y, z) -> (x, z, -y)``.

    Examples
    --------
    >>> (axis_conversion("Z", "Y") @ [0, 0, 1]).tolist()
    [0.0, 1.0, 0.0]
    """
    return _AXIS_BASES[target_axis] @ _AXIS_BASES[file_axis].T


# ======================================================================= geometry
def _positions(doc: _Document, mesh_el) -> tuple[object, np.ndarray]:
    """The ``<vertices>`` element and its POSITION source as ``(n, 3) float64``."""
    vertices = doc.child(mesh_el, "vertices")
    (position,) = doc.inputs(vertices, "POSITION")
    src = doc.input_source(position)
    if src.table.dtype == object:
        raise doc.error("positions must be a <float_array>", src.el)
    names = [n for n, _ in src.params]
    if all(a in names for a in "XYZ"):
        cols = [names.index(a) for a in "XYZ"]
    elif src.table.shape[1] >= 3:
        cols = [0, 1, 2]
    else:
        raise doc.error(f"positions need 3 values per vertex, the accessor has stride {src.table.shape[1]}",
                        src.el)
    return vertices, np.ascontiguousarray(src.table[:, cols], dtype=np.float64)


def _fan(corners: np.ndarray, vcount: np.ndarray) -> np.ndarray:
    """``(m, 3) int64``: polygons of `vcount` corners (>= 3) fanned from their first corner."""
    starts = np.concatenate([[0], np.cumsum(vcount)[:-1]]).astype(np.int64)
    n_tri = vcount - 2
    poly = np.repeat(np.arange(len(vcount)), n_tri)
    k = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    first = starts[poly]
    return np.stack([corners[first], corners[first + k + 1], corners[first + k + 2]], axis=1)


def _primitive_triangles(doc: _Document, prim, vertices_el, n_positions: int) -> np.ndarray:
    """``(m, 3) int64``: the triangles of one ``<triangles>``, ``<polylist>`` or ``<polygons>``."""
    inputs = doc.children(prim, "input")
    (vertex_in,) = doc.inputs(prim, "VERTEX")
    target = doc.resolve(vertex_in.get("source"), vertex_in, ("vertices",), what="source")
    if target is not vertices_el:
        raise doc.error(f"VERTEX input names {_describe(target)}, expected the mesh's {_describe(vertices_el)}",
                        vertex_in)
    offsets = [doc.int_attr(i, "offset") for i in inputs]
    stride = max(offsets) + 1
    voff = doc.int_attr(vertex_in, "offset")
    count = doc.int_attr(prim, "count")
    if prim.tag == "polygons":
        if doc.children(prim, "ph"):
            raise doc.error("polygons with holes (<ph>) are not supported", prim)
        ps = doc.children(prim, "p")
        if len(ps) != count:
            raise doc.error(f"count={count} but there are {len(ps)} <p> elements", prim)
        parts, vcount = [], []
        for p in ps:
            idx = doc.ints(p)
            if len(idx) % stride or len(idx) // stride < 3:
                raise doc.error(f"expected a multiple of {stride} indices for at least 3 corners, "
                                f"got {len(idx)}", p)
            parts.append(idx)
            vcount.append(len(idx) // stride)
        idx = np.concatenate(parts) if parts else np.zeros(0, np.int64)
        vcount = np.array(vcount, dtype=np.int64)
        p_el = ps[0] if ps else prim
    else:
        p_el = doc.child(prim, "p", required=count > 0)
        if prim.tag == "triangles":
            vcount = np.full(count, 3, dtype=np.int64)
        else:
            vc_el = doc.child(prim, "vcount", required=count > 0)
            vcount = np.zeros(0, np.int64) if vc_el is None else doc.ints(vc_el)
            if len(vcount) != count:
                raise doc.error(f"expected {count} polygon sizes (count={count}), got {len(vcount)}",
                                vc_el if vc_el is not None else prim)
            if len(vcount) and vcount.min() < 3:
                bad = int(np.argmax(vcount < 3))
                raise doc.error(f"polygon {bad} has {int(vcount[bad])} corners, expected at least 3", vc_el)
        if p_el is None:
            return np.zeros((0, 3), np.int64)
        idx = doc.ints(p_el)
        want = int(vcount.sum()) * stride
        if len(idx) != want:
            raise doc.error(f"expected {want} indices ({int(vcount.sum())} corners x {stride} inputs), "
                            f"got {len(idx)}", p_el)
    corners = idx.reshape(-1, stride)[:, voff] if len(idx) else np.zeros(0, np.int64)
    bad = np.flatnonzero((corners < 0) | (corners >= n_positions))
    if len(bad):
        raise doc.error(f"corner {int(bad[0])} refers to vertex {int(corners[bad[0]])}, "
                        f"expected an index in [0, {n_positions})", p_el)
    return _fan(corners, vcount) if len(vcount) else np.zeros((0, 3), np.int64)


def _read_mesh(doc: _Document, geometry) -> Mesh:
    """The triangle mesh of a ``<geometry>`` (position order kept; groups per material)."""
    mesh_el = doc.child(geometry, "mesh", required=False)
    if mesh_el is None:
        raise doc.error("expected a <mesh> inside (convex meshes and splines are not supported)", geometry)
    vertices, V = _positions(doc, mesh_el)
    blocks, groups, start = [], {}, 0
    for prim in mesh_el.iterchildren(etree.Element):
        if prim.tag in _UNSUPPORTED_PRIMITIVES:
            raise doc.error(f"<{prim.tag}> is not supported (expected triangles, polylist or polygons)", prim)
        if prim.tag not in _PRIMITIVES:
            continue
        tris = _primitive_triangles(doc, prim, vertices, len(V))
        material = prim.get("material")
        if material is not None and len(tris):
            groups.setdefault(material, []).append(np.arange(start, start + len(tris)))
        blocks.append(tris)
        start += len(tris)
    if start == 0:
        raise doc.error("the mesh has no faces (expected <triangles>, <polylist> or <polygons>)", mesh_el)
    F = np.concatenate(blocks)
    groups = {k: np.concatenate(v) for k, v in groups.items()}
    return _model(doc, geometry, Mesh, V, F, name=geometry.get("name") or geometry.get("id") or "",
                  groups=groups)


def _model(doc: _Document, el, cls, *args, **kwargs):
    """Build a model object; its WorkbenchError gains the file and element."""
    try:
        return cls(*args, **kwargs)
    except WorkbenchError as exc:
        if exc.path is not None:
            raise
        raise WorkbenchError(exc.message, path=doc.path, where=_describe(el)) from None


# =========================================================================== skin
@dataclass
class _FileSkin:
    """A ``<skin>`` as the file gives it: controller joint order."""

    el: object
    names_el: object
    names: list                 # (Jc,) joint names as listed
    by_id: bool                 # IDREF_array (ids) rather than Name_array (sids)
    inverse_bind: np.ndarray    # (Jc, 4, 4)
    bind_shape: np.ndarray      # (4, 4)
    rows: np.ndarray            # (k,) int64 vertex of each influence
    cols: np.ndarray            # (k,) int64 controller joint of each influence
    vals: np.ndarray            # (k,) float64 weight
    max_influences: int


def _joint_names(doc: _Document, src: _Source) -> list[str]:
    if src.array_tag not in ("Name_array", "IDREF_array"):
        raise doc.error(f"joint names must be a <Name_array> or <IDREF_array>, got <{src.array_tag}>", src.el)
    return [str(n) for n in src.table[:, 0]]


def _read_skin(doc: _Document, skin, n_positions: int, *, normalize: bool) -> _FileSkin:
    bsm = doc.child(skin, "bind_shape_matrix", required=False)
    bind_shape = np.eye(4) if bsm is None else doc.matrix(bsm)
    joints_el = doc.child(skin, "joints")
    (joint_in,) = doc.inputs(joints_el, "JOINT")
    (ib_in,) = doc.inputs(joints_el, "INV_BIND_MATRIX")
    joint_src = doc.input_source(joint_in)
    names = _joint_names(doc, joint_src)
    if len(names) == 0:
        raise doc.error("the skin lists no joints", joint_src.el)
    dup = [n for i, n in enumerate(names) if n in names[:i]]
    if dup:
        raise doc.error(f"joint {dup[0]!r} is listed twice", joint_src.array_el)
    ib_src = doc.input_source(ib_in)
    if ib_src.table.dtype == object or ib_src.table.shape[1] != 16:
        raise doc.error("inverse bind matrices: expected float4x4 values (stride 16)", ib_src.el)
    if len(ib_src.table) != len(names):
        raise doc.error(f"{len(ib_src.table)} inverse bind matrices for {len(names)} joints", ib_src.el)
    inverse_bind = ib_src.table.reshape(-1, 4, 4).astype(np.float64)
    rows, cols, vals, max_inf = _read_vertex_weights(doc, skin, joint_src, names, n_positions,
                                                     normalize=normalize)
    return _FileSkin(skin, joint_src.array_el, names, joint_src.array_tag == "IDREF_array", inverse_bind,
                     bind_shape, rows, cols, vals, max_inf)


def _read_vertex_weights(doc: _Document, skin, joint_src: _Source, names: list, n_positions: int,
                         *, normalize: bool):
    vw = doc.child(skin, "vertex_weights")
    count = doc.int_attr(vw, "count")
    if count != n_positions:
        raise doc.error(f"count={count}, expected one entry per vertex of the mesh ({n_positions})", vw)
    (j_in,) = doc.inputs(vw, "JOINT")
    (w_in,) = doc.inputs(vw, "WEIGHT")
    stride = max(doc.int_attr(i, "offset") for i in doc.children(vw, "input")) + 1
    joff, woff = doc.int_attr(j_in, "offset"), doc.int_attr(w_in, "offset")
    vc_el = doc.child(vw, "vcount", required=count > 0)
    vcount = np.zeros(0, np.int64) if vc_el is None else doc.ints(vc_el)
    if len(vcount) != count:
        raise doc.error(f"expected {count} entries (one per vertex), got {len(vcount)}", vc_el)
    if len(vcount) and vcount.min() < 0:
        raise doc.error(f"vertex {int(np.argmin(vcount))} has a negative influence count", vc_el)
    v_el = doc.child(vw, "v", required=count > 0)
    v = np.zeros(0, np.int64) if v_el is None else doc.ints(v_el)
    want = int(vcount.sum()) * stride
    if len(v) != want:
        raise doc.error(f"expected {want} indices ({int(vcount.sum())} influences x {stride} inputs), "
                        f"got {len(v)}", v_el)
    pairs = v.reshape(-1, stride)
    rows = np.repeat(np.arange(count, dtype=np.int64), vcount)
    cols = _weight_joint_indices(doc, j_in, joint_src, names, pairs[:, joff], rows, v_el)
    w_src = doc.input_source(w_in)
    if w_src.table.dtype == object:
        raise doc.error("weights must be a <float_array>", w_src.el)
    weights = w_src.table[:, 0]
    widx = pairs[:, woff]
    bad = np.flatnonzero((widx < 0) | (widx >= len(weights)))
    if len(bad):
        k = int(bad[0])
        raise doc.error(f"entry {k} (vertex {int(rows[k])}) refers to weight {int(widx[k])}, "
                        f"the weight source has {len(weights)}", v_el)
    vals = np.asarray(weights[widx], dtype=np.float64)
    if len(vals) and vals.min() < 0:
        k = int(np.argmin(vals))
        raise doc.error(f"vertex {int(rows[k])} has a negative weight {vals[k]:g}", v_el)
    vals = _normalised_weights(doc, rows, vals, count, vw, normalize=normalize)
    return rows, cols, vals, max(1, int(vcount.max()) if len(vcount) else 1)


def _weight_joint_indices(doc, j_in, joint_src, names, j, rows, v_el) -> np.ndarray:
    """Controller joint index of every influence (checked)."""
    src = doc.input_source(j_in)
    if src is not joint_src:            # a second name list: map through names
        own = _joint_names(doc, src)
        lookup = {n: i for i, n in enumerate(names)}
        missing = [n for n in own if n not in lookup]
        if missing:
            raise doc.error(f"joint {missing[0]!r} is not among the <joints> of the skin", src.el)
        mapping = np.array([lookup[n] for n in own], dtype=np.int64)
    else:
        mapping = np.arange(len(names), dtype=np.int64)
    if np.any(j == -1):
        k = int(np.flatnonzero(j == -1)[0])
        raise doc.error(f"entry {k} (vertex {int(rows[k])}) binds to the bind shape (joint index -1), "
                        "which is not supported", v_el)
    bad = np.flatnonzero((j < 0) | (j >= len(mapping)))
    if len(bad):
        k = int(bad[0])
        raise doc.error(f"weights for a joint that does not exist: entry {k} (vertex {int(rows[k])}) "
                        f"refers to joint {int(j[k])}, the skin lists {len(mapping)} joints", v_el)
    return mapping[j]


def _normalised_weights(doc, rows, vals, n, vw, *, normalize: bool) -> np.ndarray:
    """Weights divided by their vertex's sum, after checking the sums are 1."""
    sums = np.bincount(rows, weights=vals, minlength=n)
    empty = np.flatnonzero(sums <= 0)
    if len(empty):
        raise doc.error(f"weights of vertex {int(empty[0])} sum to 0, expected 1 "
                        f"({len(empty)} vertices have no weight)", vw)
    off = np.flatnonzero(np.abs(sums - 1) > WEIGHT_SUM_TOLERANCE)
    if len(off):
        if not normalize:
            raise doc.error(f"weights of vertex {int(off[0])} sum to {sums[off[0]]:.6g}, expected 1 "
                            f"(to {WEIGHT_SUM_TOLERANCE:g}; {len(off)} vertices are off; "
                            "normalize=True rescales them)", vw)
        log.warning("%s: normalising the weights of %d vertices that do not sum to 1 (worst: %.6g)",
                    doc.path, len(off), sums[off[np.argmax(np.abs(sums[off] - 1))]])
    return vals / sums[rows]


# ========================================================================== scene
@dataclass
class _Transform:
    kind: str                   # matrix, translate, rotate, scale
    sid: str | None
    values: np.ndarray          # (d,) float64
    el: object


@dataclass(eq=False)
class _Node:
    el: object
    parent: "_Node | None"
    transforms: list
    children: list = field(default_factory=list)

    @property
    def id(self):
        return self.el.get("id")

    @property
    def sid(self):
        return self.el.get("sid")

    @property
    def name(self):
        return self.el.get("name")

    @property
    def is_joint(self) -> bool:
        return self.el.get("type") == "JOINT"

    def ancestors(self) -> list:
        out, n = [], self.parent
        while n is not None:
            out.append(n)
            n = n.parent
        return out


def _read_transforms(doc: _Document, node_el) -> list[_Transform]:
    out = []
    for el in node_el.iterchildren(etree.Element):
        if el.tag in _UNSUPPORTED_TRANSFORMS:
            raise doc.error(f"<{el.tag}> transforms are not supported on a skeleton path", el)
        if el.tag in _TRANSFORM_SIZES:
            out.append(_Transform(el.tag, el.get("sid"), doc.floats(el, count=_TRANSFORM_SIZES[el.tag]), el))
    return out


def _read_nodes(doc: _Document, vscene) -> list[_Node]:
    """The node trees of a visual scene (top-level nodes), transforms parsed lazily."""
    def build(el, parent):
        node = _Node(el, parent, [])
        for c in doc.children(el, "node"):
            node.children.append(build(c, node))
        return node
    return [build(el, None) for el in doc.children(vscene, "node")]


def _preorder(roots: list) -> list:
    out, stack = [], list(reversed(roots))
    while stack:
        n = stack.pop()
        out.append(n)
        stack.extend(reversed(n.children))
    return out


def _element_matrices(doc: _Document, tr: _Transform, values: np.ndarray, node: _Node) -> np.ndarray:
    """``(F, 4, 4)``: one transform element evaluated at `values` ``(F, d)``."""
    F = len(values)
    M = np.tile(np.eye(4), (F, 1, 1))
    if tr.kind == "matrix":
        M[:] = values.reshape(F, 4, 4)
    elif tr.kind == "translate":
        M[:, :3, 3] = values
    elif tr.kind == "scale":
        M[:, 0, 0], M[:, 1, 1], M[:, 2, 2] = values.T
    else:
        axis, angle = values[:, :3], np.radians(values[:, 3])
        norm = np.linalg.norm(axis, axis=1)
        bad = (norm < 1e-12) & (angle != 0)
        if np.any(bad):
            raise doc.error("rotation about a zero axis", tr.el)
        unit = axis / np.where(norm < 1e-12, 1.0, norm)[:, None]
        M[:, :3, :3] = Rotation.from_rotvec(unit * angle[:, None]).as_matrix()
    return M


def _rigid(doc: _Document, M: np.ndarray, el, what: str) -> np.ndarray:
    """``(F, 4, 4)``: `M` with an exactly orthonormal rotation; WorkbenchError unless rigid."""
    if np.abs(M[:, 3] - [0, 0, 0, 1]).max(initial=0) > 1e-6:
        raise doc.error(f"{what} has a projective last row, expected [0 0 0 1]", el)
    U, s, Vt = np.linalg.svd(M[:, :3, :3])
    dev = np.abs(s - 1).max(axis=1)
    if np.any(dev > SCALE_TOLERANCE):
        f = int(np.argmax(dev))
        raise doc.error(f"{what} scales by {np.round(s[f], 6).tolist()}: a joint transform must be rigid "
                        "(rotation and translation only; scale is not supported)", el)
    R = U @ Vt
    if np.any(np.linalg.det(R) < 0):
        raise doc.error(f"{what} mirrors (negative determinant): a joint transform must be a rotation", el)
    out = M.copy()
    out[:, :3, :3] = R
    out[:, 3] = [0, 0, 0, 1]
    return out


@dataclass
class _Rig:
    """The joints found in the scene, in pre-order."""

    nodes: list                 # (J,) _Node
    names: list                 # (J,) str
    parents: np.ndarray         # (J,) int64
    chains: list                # (J,) list of _Node, top-down, composing the joint's local transform
    columns: np.ndarray         # (Jc,) skeleton index of each controller joint


def _skeleton_roots(doc: _Document, instance, tops: list, by_el: dict) -> list:
    roots = []
    for s in ([] if instance is None else doc.children(instance, "skeleton")):
        target = doc.resolve(s.text, s, ("node",), what="skeleton root")
        node = by_el.get(target)
        if node is None:
            raise doc.error(f"skeleton root {s.text.strip()!r} is not a node of the visual scene", s)
        roots.append(node)
    roots = [r for r in dict.fromkeys(roots) if not any(a in roots for a in r.ancestors())]
    return roots or tops


def _resolve_joints(doc: _Document, fskin: _FileSkin, scope: list, roots: list) -> tuple[list, str]:
    """The node of each controller joint, and the attribute that named most of them."""
    keys = ("id",) if fskin.by_id else ("sid", "id", "name")
    lookup = {k: {} for k in keys}
    for n in scope:
        for k in keys:
            v = n.el.get(k)
            if v is not None:
                lookup[k].setdefault(v, n)
    nodes, kinds = [], []
    for name in fskin.names:
        for k in keys:
            if name in lookup[k]:
                nodes.append(lookup[k][name])
                kinds.append(k)
                break
        else:
            where = ", ".join("#" + (r.id or "?") for r in roots)
            raise doc.error(f"controller joint {name!r} is not a node under the skeleton roots ({where})",
                            fskin.names_el)
    seen = {}
    for name, n in zip(fskin.names, nodes):
        if n in seen:
            raise doc.error(f"controller joints {seen[n]!r} and {name!r} name the same node", fskin.names_el)
        seen[n] = name
    kind = max(keys, key=kinds.count)
    return nodes, kind


def _read_rig(doc: _Document, fskin: _FileSkin, instance, tops: list) -> _Rig:
    by_el = {n.el: n for n in _preorder(tops)}
    roots = _skeleton_roots(doc, instance, tops, by_el)
    scope = _preorder(roots)
    listed, kind = _resolve_joints(doc, fskin, scope, roots)
    listed_name = {n: name for n, name in zip(listed, fskin.names)}
    selected = set(listed) | {n for n in scope if n.is_joint}
    nodes = [n for n in scope if n in selected]
    index = {n: j for j, n in enumerate(nodes)}
    parents, chains, names = [], [], []
    for j, n in enumerate(nodes):
        chain = [n]
        p = n.parent
        while p is not None and p not in index:
            chain.append(p)
            p = p.parent
        parents.append(-1 if p is None else index[p])
        chains.append(chain[::-1])
        names.append(listed_name.get(n) or _unlisted_name(n, kind, j))
    dup = [x for i, x in enumerate(names) if x in names[:i]]
    if dup:
        clash = [n for n, x in zip(nodes, names) if x == dup[0]]
        raise doc.error(f"two joints are named {dup[0]!r}", clash[-1].el)
    columns = np.array([index[n] for n in listed], dtype=np.int64)
    return _Rig(nodes, names, np.array(parents, dtype=np.int64), chains, columns)


def _unlisted_name(node: _Node, kind: str, j: int) -> str:
    for k in (kind, "sid", "id", "name"):
        v = node.el.get(k)
        if v:
            return v
    return f"joint{j}"


# ====================================================================== animation
@dataclass
class _Channel:
    el: object
    node: _Node
    index: int                  # transform element of the node
    components: np.ndarray | None   # value indices, None = the whole element
    times: np.ndarray           # (K,) non-decreasing
    values: np.ndarray          # (K, d)
    interpolation: np.ndarray   # (K,) str


def _read_channels(doc: _Document, relevant: set, by_el: dict) -> list[_Channel]:
    """The channels animating transforms of the `relevant` nodes."""
    out = []
    for lib in doc.children(doc.root, "library_animations"):
        for ch in lib.iter("channel"):
            c = _read_channel(doc, ch, relevant, by_el)
            if c is not None:
                out.append(c)
    seen = {}
    for c in out:
        key = (c.node, c.index)
        comps = set(range(_TRANSFORM_SIZES[c.node.transforms[c.index].kind])) if c.components is None \
            else set(c.components.tolist())
        if seen.get(key, set()) & comps:
            raise doc.error("this value is animated by two channels", c.el)
        seen[key] = seen.get(key, set()) | comps
    return out


def _read_channel(doc: _Document, ch, relevant: set, by_el: dict) -> _Channel | None:
    target = ch.get("target")
    if target is None:
        raise doc.error("missing attribute target=", ch)
    m = _TARGET.match(target.strip())
    if m is None:
        raise doc.error(f"target {target!r}: expected 'node-id/sid', 'node-id/sid.MEMBER' or "
                        "'node-id/sid(index)'", ch)
    el = doc.ids.get(m["id"])
    if el is None:
        raise doc.error(f"target {target!r}: no element with id {m['id']!r}", ch)
    node = by_el.get(el)
    if node is None or node not in relevant:
        log.debug("%s: ignoring channel %r (not on a joint's path)", doc.path, target)
        return None
    sids = [k for k, t in enumerate(node.transforms) if t.sid == m["sid"]]
    if not sids:
        raise doc.error(f"target {target!r}: node {_describe(node.el)} has no transform with "
                        f"sid {m['sid']!r}", ch)
    tr = node.transforms[sids[0]]
    size = _TRANSFORM_SIZES[tr.kind]
    if m["member"] is not None:
        member = _MEMBERS[tr.kind].get(m["member"])
        if member is None:
            raise doc.error(f"target {target!r}: <{tr.kind}> has no member {m['member']!r}", ch)
        components = np.array([member])
    elif m["index"] is not None:
        if int(m["index"]) >= size:
            raise doc.error(f"target {target!r}: index {m['index']} out of range for <{tr.kind}> "
                            f"({size} values)", ch)
        components = np.array([int(m["index"])])
    else:
        components = None
    times, values, interp = _read_sampler(doc, ch, size if components is None else 1)
    return _Channel(ch, node, sids[0], components, times, values, interp)


def _read_sampler(doc: _Document, ch, width: int):
    sampler = doc.resolve(ch.get("source"), ch, ("sampler",), what="source")
    (inp,) = doc.inputs(sampler, "INPUT")
    (outp,) = doc.inputs(sampler, "OUTPUT")
    interp_in = doc.inputs(sampler, "INTERPOLATION", required=False)
    t_src = doc.input_source(inp)
    if t_src.table.dtype == object or t_src.table.shape[1] != 1:
        raise doc.error("key times: expected one float per key", t_src.el)
    times = t_src.table[:, 0].astype(np.float64)
    if len(times) == 0:
        raise doc.error("an animation needs at least one key", t_src.el)
    if np.any(np.diff(times) < 0):
        k = int(np.flatnonzero(np.diff(times) < 0)[0]) + 1
        raise doc.error(f"key times must not decrease (key {k}: {times[k]:g} after {times[k - 1]:g})", t_src.el)
    o_src = doc.input_source(outp)
    if o_src.table.dtype == object or o_src.table.shape[1] != width:
        raise doc.error(f"key values: expected {width} float(s) per key, the accessor has stride "
                        f"{o_src.table.shape[1]}", o_src.el)
    if len(o_src.table) != len(times):
        raise doc.error(f"{len(o_src.table)} key values for {len(times)} key times", o_src.el)
    if interp_in:
        i_src = doc.input_source(interp_in[0])
        interp = np.array([str(x) for x in i_src.table[:, 0]], dtype=object)
        if len(interp) != len(times):
            raise doc.error(f"{len(interp)} interpolations for {len(times)} keys", i_src.el)
        bad = [x for x in interp if x not in _INTERPOLATIONS]
        if bad:
            raise doc.error(f"interpolation {bad[0]!r} is not supported (expected LINEAR or STEP)",
                            i_src.array_el)
    else:
        interp = np.full(len(times), "LINEAR", dtype=object)
    return times, o_src.table.astype(np.float64), interp


def _key_spacing(offsets: np.ndarray, d_min: float) -> int | None:
    """The number of frame intervals over ``offsets[-1]`` putting every key on a frame, or None.

    Tries the frame times ``d_min / k`` for ``k = 1, 2, ...`` (an approximate
    greatest common divisor of the key times, tolerant of the ~1e-7 jitter of
    printed times) and returns the first that fits every key within 1e-3 frames.
    """
    span = offsets[-1]
    for k in range(1, _MAX_SUBDIVISION + 1):
        ft = d_min / k
        if span / ft + 1 > MAX_FRAMES:
            return None
        steps = np.round(offsets / ft)
        ft = float(steps @ offsets / (steps @ steps))      # least squares: printed times jitter
        if np.abs(offsets / ft - steps).max() < 1e-3:
            return max(1, int(steps[-1]))
    return None


def _frame_grid(doc: _Document, channels: list, fps: float | None) -> tuple[float, np.ndarray]:
    """Frame time and ``(F,)`` frame times covering every key, uniformly.

    Without `fps` the frame time is the largest that puts every key time on a
    frame (at most the smallest key spacing, which it is for evenly spaced
    keys); if no such spacing exists within 1/:data:`_MAX_SUBDIVISION` of the
    smallest key spacing, the span is cut into intervals no longer than it.
    """
    start = min(float(c.times[0]) for c in channels)
    end = max(float(c.times[-1]) for c in channels)
    span = end - start
    if fps is not None:
        ft = 1.0 / fps
        n = int(math.floor(span / ft + 1e-9)) + 1
        if (n - 1) * ft < span * (1 - 1e-12):
            n += 1                           # one more frame holds the end values
    else:
        tiny = 1e-9 * max(1.0, abs(start), abs(end))
        offsets = np.unique(np.concatenate([c.times for c in channels])) - start
        d = np.diff(offsets)
        d = d[d > tiny]
        if len(d) == 0:
            return _DEFAULT_FRAME_TIME, np.array([start])
        intervals = _key_spacing(offsets, float(d.min()))
        if intervals is None:
            intervals = math.ceil(span / d.min() - 1e-6)
        if intervals + 1 > MAX_FRAMES:
            raise doc.error(f"resampling the animation would need {intervals + 1} frames "
                            f"(keys from {start:g} s to {end:g} s, {d.min():g} s apart); pass fps=")
        ft = span / intervals
        n = intervals + 1
    if n > MAX_FRAMES:
        raise doc.error(f"resampling the animation would need {n} frames (keys from {start:g} s to "
                        f"{end:g} s at {1 / ft:g} fps)")
    return ft, start + np.arange(n) * ft


def _segments(times: np.ndarray, interp: np.ndarray, t: np.ndarray):
    """Key pair ``(k, k + 1)`` and fraction ``u`` in [0, 1] for each of the times `t` (held at the ends)."""
    K = len(times)
    if K == 1:
        z = np.zeros(len(t), dtype=np.int64)
        return z, z, np.zeros(len(t))
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, K - 2)
    k1 = k + 1
    dt = times[k1] - times[k]
    u = np.where(dt > 0, (t - times[k]) / np.where(dt > 0, dt, 1.0), 1.0)
    u = np.clip(u, 0.0, 1.0)
    step = (interp[k] == "STEP") & (t < times[k1])
    return k, k1, np.where(step, 0.0, u)


def _sample_values(c: _Channel, t: np.ndarray) -> np.ndarray:
    """``(F, d)``: a channel's values interpolated linearly (or held) at times `t`."""
    k, k1, u = _segments(c.times, c.interpolation, t)
    return c.values[k] + u[:, None] * (c.values[k1] - c.values[k])


def _sample_matrices(doc: _Document, c: _Channel, t: np.ndarray) -> np.ndarray:
    """``(F, 4, 4)``: a matrix channel with slerped rotation and linear translation."""
    keys = _rigid(doc, c.values.reshape(-1, 4, 4), c.el, "an animated matrix")
    rot = Rotation.from_matrix(keys[:, :3, :3])
    k, k1, u = _segments(c.times, c.interpolation, t)
    rel = (rot[k].inv() * rot[k1]).as_rotvec()
    R = (rot[k] * Rotation.from_rotvec(u[:, None] * rel)).as_matrix()
    M = np.tile(np.eye(4), (len(t), 1, 1))
    M[:, :3, :3] = R
    M[:, :3, 3] = keys[k, :3, 3] + u[:, None] * (keys[k1, :3, 3] - keys[k, :3, 3])
    return M


def _node_matrices(doc: _Document, node: _Node, channels: list, t: np.ndarray | None) -> np.ndarray:
    """``(F, 4, 4)``: a node's rigid local transform at times `t` (``F = 1`` at rest if `t` is None)."""
    F = 1 if t is None else len(t)
    M = np.tile(np.eye(4), (F, 1, 1))
    for k, tr in enumerate(node.transforms):
        mine = [c for c in channels if c.index == k]
        whole = [c for c in mine if c.components is None]
        if whole and tr.kind == "matrix":
            E = _sample_matrices(doc, whole[0], t)
        else:
            values = np.tile(tr.values, (F, 1))
            for c in mine:
                cols = slice(None) if c.components is None else c.components
                values[:, cols] = _sample_values(c, t)
            E = _element_matrices(doc, tr, values, node)
        M = M @ E
    return _rigid(doc, M, node.el, "the node's transform")


def _joint_locals(doc: _Document, rig: _Rig, channels: list, t: np.ndarray | None) -> np.ndarray:
    """``(F, J, 4, 4)``: each joint's local transform (its chain of nodes composed)."""
    per_node = {}
    by_node = {}
    for c in channels:
        by_node.setdefault(c.node, []).append(c)
    F = 1 if t is None else len(t)
    L = np.empty((F, len(rig.nodes), 4, 4))
    for j, chain in enumerate(rig.chains):
        M = np.tile(np.eye(4), (F, 1, 1))
        for n in chain:
            if n not in per_node:
                if n not in by_node or t is None:
                    per_node[n] = _node_matrices(doc, n, [], None)
                else:
                    per_node[n] = _node_matrices(doc, n, by_node[n], t)
            M = M @ per_node[n]
        L[:, j] = M
    return L


# ======================================================================== reader
def _visual_scene(doc: _Document):
    scene = doc.child(doc.root, "scene", required=False)
    ivs = None if scene is None else doc.child(scene, "instance_visual_scene", required=False)
    if ivs is not None:
        return doc.resolve(ivs.get("url"), ivs, ("visual_scene",), what="url")
    for lib in doc.children(doc.root, "library_visual_scenes"):
        found = doc.children(lib, "visual_scene")
        if found:
            return found[0]
    raise doc.error("no <visual_scene>: expected a scene holding the skeleton")


def _skin_of(doc: _Document, controller):
    return doc.child(controller, "skin", required=False)


def _choose_controller(doc: _Document, tops: list, wanted: str | None):
    """The ``(<controller>, <instance_controller> or None)`` to read."""
    instances = []
    for n in _preorder(tops):
        for inst in doc.children(n.el, "instance_controller"):
            ctrl = doc.resolve(inst.get("url"), inst, ("controller",), what="url")
            if _skin_of(doc, ctrl) is not None:
                instances.append((ctrl, inst))
    if not instances:
        for lib in doc.children(doc.root, "library_controllers"):
            for ctrl in doc.children(lib, "controller"):
                if _skin_of(doc, ctrl) is not None:
                    instances.append((ctrl, None))
    if wanted is not None:
        instances = [(c, i) for c, i in instances if c.get("id") == wanted]
        if not instances:
            raise doc.error(f"no skin controller with id {wanted!r}")
    if not instances:
        raise doc.error("no skin controller: expected a rigged character (a <controller> with a <skin>)")
    if len(instances) > 1:
        ids = [c.get("id") for c, _ in instances]
        raise doc.error(f"{len(instances)} skinned meshes ({', '.join(map(str, ids))}); "
                        "pick one with controller=")
    return instances[0]


def read_collada(path: str | os.PathLike, *, up_axis: str | None = "Y", fps: float | None = None,
                 normalize: bool = False, controller: str | None = None) -> Character:
    """Read a skinned (and animated) character from a Collada 1.4.1 file.

    Parameters
    ----------
    path : str or PathLike
        The ``.dae`` file; it is only read.
    up_axis : {"Y", "Z", "X", None}, optional, keyword-only
        Convert to this up axis (default Y-up); None keeps the file's axes.
    fps : float, optional, keyword-only
        Resample the animation at this rate; by default on the coarsest uniform
        grid holding every key time (see the module notes).
    normalize : bool, optional, keyword-only
        Rescale weights that do not sum to 1 (a logged repair) instead of raising.
    controller : str, optional, keyword-only
        The id of the skin ``<controller>`` to read when the scene has several.

    Returns
    -------
    Character
        ``mesh`` (``V : (n, 3) float64`` in the order of the position source,
        ``F : (m, 3) int64``, groups per material), ``skeleton`` (J joints in
        pre-order, rest local transforms ``[rest_rotations | offsets]``),
        ``skin`` (``weights : (n, J)``, ``inverse_bind : (J, 4, 4)``,
        ``bind_shape : (4, 4)``), ``motion`` (``(frames, J, ...)`` or None when
        no animation moves a joint); ``name`` is the file's stem.

    Raises
    ------
    WorkbenchError
        Naming the file and the element for anything malformed or unsupported.
    """
    if up_axis is not None and up_axis not in _AXIS_BASES:
        raise WorkbenchError(f"read_collada: up_axis must be 'X', 'Y', 'Z' or None, got {up_axis!r}")
    if fps is not None and not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise WorkbenchError(f"read_collada: fps must be a positive number, got {fps!r}")
    path = Path(path)
    doc = _parse(path)
    vscene = _visual_scene(doc)
    tops = _read_nodes(doc, vscene)
    ctrl, instance = _choose_controller(doc, tops, controller)
    skin_el = _skin_of(doc, ctrl)
    geometry = doc.resolve(skin_el.get("source"), skin_el, ("geometry",), what="source")
    mesh = _read_mesh(doc, geometry)
    fskin = _read_skin(doc, skin_el, mesh.n_vertices, normalize=normalize)
    rig = _read_rig(doc, fskin, instance, tops)
    for n in {n for chain in rig.chains for n in chain}:
        n.transforms = _read_transforms(doc, n.el)
    rest = _joint_locals(doc, rig, [], None)[0]                    # (J, 4, 4)
    motion = _read_motion(doc, rig, rest, fps)
    C = np.eye(3) if up_axis is None else axis_conversion(_read_up_axis(doc), up_axis)
    return _assemble(doc, path, mesh, fskin, rig, rest, motion, C)


def _read_motion(doc: _Document, rig: _Rig, rest: np.ndarray, fps: float | None):
    """``(frame_time, (F, J, 4, 4) local transforms)`` or None without animation."""
    relevant = {n for chain in rig.chains for n in chain}
    by_el = {n.el: n for n in relevant}
    channels = _read_channels(doc, relevant, by_el)
    if not channels:
        return None
    ft, t = _frame_grid(doc, channels, fps)
    return ft, _joint_locals(doc, rig, channels, t)


def _assemble(doc, path, mesh, fskin, rig, rest, motion, C) -> Character:
    """Build the Character in skeleton joint order, converted by the axis rotation `C`."""
    J = len(rig.nodes)
    C4 = np.eye(4)
    C4[:3, :3] = C
    conj = lambda M: C4 @ M @ C4.T           # noqa: E731 - conjugation by the axis change
    W = sp.csr_matrix((fskin.vals, (fskin.rows, rig.columns[fskin.cols])), shape=(mesh.n_vertices, J))
    world = np.empty((J, 4, 4))
    for j, p in enumerate(rig.parents):
        world[j] = rest[j] if p < 0 else world[p] @ rest[j]
    IB = np.linalg.inv(world)                 # rigid, always invertible
    IB[rig.columns] = fskin.inverse_bind
    rest_c = conj(rest)
    skeleton = _model(doc, fskin.names_el, Skeleton, rig.names, rig.parents, rest_c[:, :3, 3],
                      rest_rotations=rest_c[:, :3, :3])
    skin = _model(doc, fskin.el, Skin, W, conj(IB), bind_shape=conj(fskin.bind_shape),
                  max_influences=fskin.max_influences)
    V = mesh.V @ C.T
    mesh_c = _model(doc, fskin.el, Mesh, V, mesh.F, name=mesh.name, groups=mesh.groups)
    anim = None
    if motion is not None:
        ft, L = motion
        L = conj(L)
        R = np.einsum("jba,fjbc->fjac", rest_c[:, :3, :3], L[..., :3, :3])
        anim = _model(doc, doc.root, Motion, ft, R, L[..., :3, 3], name=path.stem)
    return _model(doc, doc.root, Character, mesh_c, skeleton, skin, anim, name=path.stem)


# ========================================================================= writer
_NCNAME_BAD = re.compile(r"[^A-Za-z0-9_.\-]")


class _Ids:
    """Unique, valid XML NCName ids."""

    def __init__(self):
        self.used: set[str] = set()

    def make(self, text: str) -> str:
        base = _NCNAME_BAD.sub("_", str(text)) or "_"
        if not (base[0].isalpha() or base[0] == "_"):
            base = "_" + base
        out, k = base, 2
        while out in self.used:
            out, k = f"{base}_{k}", k + 1
        self.used.add(out)
        return out


def _numbers(values, precision: int | None) -> str:
    flat = np.asarray(values, dtype=np.float64).ravel().tolist()
    if precision is None:
        return " ".join(map(repr, flat))
    return " ".join(f"{x:.{precision}g}" for x in flat)


def _integers(values) -> str:
    return " ".join(map(str, np.asarray(values, dtype=np.int64).ravel().tolist()))


def _sub(parent, tag: str, text: str | None = None, **attrs):
    el = etree.SubElement(parent, f"{{{NAMESPACE}}}{tag}",
                          {k.rstrip("_"): str(v) for k, v in attrs.items() if v is not None})
    if text is not None:
        el.text = text
    return el


def _float_source(parent, sid: str, values: np.ndarray, params: list, *, precision, param_type="float",
                  stride: int | None = None):
    """A ``<source>`` of a float_array; `values` is ``(count, stride)``."""
    values = np.asarray(values, dtype=np.float64)
    count = len(values)
    stride = stride or (values.shape[1] if values.ndim > 1 else 1)
    src = _sub(parent, "source", id=sid)
    _sub(src, "float_array", _numbers(values, precision), id=f"{sid}-array", count=count * stride)
    acc = _sub(_sub(src, "technique_common"), "accessor", source=f"#{sid}-array", count=count, stride=stride)
    for name in params:
        _sub(acc, "param", name=name, type=param_type)
    return src


def _name_source(parent, sid: str, names: list, param: str):
    src = _sub(parent, "source", id=sid)
    _sub(src, "Name_array", " ".join(names), id=f"{sid}-array", count=len(names))
    acc = _sub(_sub(src, "technique_common"), "accessor", source=f"#{sid}-array", count=len(names), stride=1)
    _sub(acc, "param", name=param, type="name")
    return src


def _vertex_normals(mesh: Mesh) -> np.ndarray:
    """``(n, 3) float64``: area-weighted vertex normals (zero for unused vertices)."""
    V, F = mesh.V, mesh.F
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N = np.zeros_like(V)
    for k in range(3):
        np.add.at(N, F[:, k], fn)
    norm = np.linalg.norm(N, axis=1, keepdims=True)
    return np.divide(N, norm, out=np.zeros_like(N), where=norm > 0)


def _ordered_groups(mesh: Mesh) -> list | None:
    """``[(name, start, stop)]`` when the groups split the faces into consecutive runs, else None."""
    runs = []
    for name, idx in mesh.groups.items():
        if len(idx) == 0 or np.any(np.diff(idx) != 1):
            return None
        runs.append((int(idx[0]), int(idx[-1]) + 1, name))
    runs.sort()
    if not runs or runs[0][0] != 0 or runs[-1][1] != mesh.n_faces:
        return None
    if any(a[1] != b[0] for a, b in zip(runs, runs[1:])):
        return None
    return [(name, a, b) for a, b, name in runs]


def _write_geometry(root, ids: _Ids, mesh: Mesh, base: str, *, normals: bool, precision) -> str:
    geom_id = ids.make(f"{base}-mesh")
    geom = _sub(_sub(root, "library_geometries"), "geometry", id=geom_id, name=_Ids().make(mesh.name or base))
    m = _sub(geom, "mesh")
    pos_id = ids.make(f"{geom_id}-positions")
    _float_source(m, pos_id, mesh.V, ["X", "Y", "Z"], precision=precision)
    if normals:
        nrm_id = ids.make(f"{geom_id}-normals")
        _float_source(m, nrm_id, _vertex_normals(mesh), ["X", "Y", "Z"], precision=precision)
    vert_id = ids.make(f"{geom_id}-vertices")
    _sub(_sub(m, "vertices", id=vert_id), "input", semantic="POSITION", source=f"#{pos_id}")
    runs = _ordered_groups(mesh) or [(None, 0, mesh.n_faces)]
    symbols = _Ids()
    for name, a, b in runs:
        tri = _sub(m, "triangles", count=b - a, material=None if name is None else symbols.make(name))
        _sub(tri, "input", semantic="VERTEX", source=f"#{vert_id}", offset=0)
        if normals:
            _sub(tri, "input", semantic="NORMAL", source=f"#{nrm_id}", offset=0)
        _sub(tri, "p", _integers(mesh.F[a:b]))
    return geom_id


def _write_controller(root, ids: _Ids, character: Character, geom_id: str, base: str, sids: list,
                      *, precision) -> str:
    skin_model = character.skin
    ctrl_id = ids.make(f"{base}-skin")
    ctrl = _sub(_sub(root, "library_controllers"), "controller", id=ctrl_id, name=base)
    skin = _sub(ctrl, "skin", source=f"#{geom_id}")
    _sub(skin, "bind_shape_matrix", _numbers(skin_model.bind_shape, precision))
    j_id, ib_id, w_id = (ids.make(f"{ctrl_id}-{s}") for s in ("joints", "bind_poses", "weights"))
    _name_source(skin, j_id, sids, "JOINT")
    _float_source(skin, ib_id, skin_model.inverse_bind.reshape(-1, 16), ["TRANSFORM"], precision=precision,
                  param_type="float4x4", stride=16)
    W = skin_model.weights.tocsr()
    _float_source(skin, w_id, W.data[:, None], ["WEIGHT"], precision=precision)
    joints = _sub(skin, "joints")
    _sub(joints, "input", semantic="JOINT", source=f"#{j_id}")
    _sub(joints, "input", semantic="INV_BIND_MATRIX", source=f"#{ib_id}")
    vw = _sub(skin, "vertex_weights", count=W.shape[0])
    _sub(vw, "input", semantic="JOINT", source=f"#{j_id}", offset=0)
    _sub(vw, "input", semantic="WEIGHT", source=f"#{w_id}", offset=1)
    _sub(vw, "vcount", _integers(np.diff(W.indptr)))
    _sub(vw, "v", _integers(np.stack([W.indices, np.arange(W.nnz)], axis=1)))
    return ctrl_id


def _local_matrices(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """``(F, J, 4, 4)``: each joint's animated local transform ``[rest_rot @ rot | t]``."""
    F, J = motion.n_frames, skeleton.n_joints
    L = np.tile(np.eye(4), (F, J, 1, 1))
    L[..., :3, :3] = np.einsum("jab,fjbc->fjac", skeleton.rest_rotations, motion.rotations)
    L[..., :3, 3] = motion.translations
    return L


def _write_animations(root, ids: _Ids, character: Character, joint_ids: list, *, precision) -> None:
    skeleton, motion = character.skeleton, character.motion
    L = _local_matrices(skeleton, motion)
    times = np.arange(motion.n_frames) * motion.frame_time
    lib = _sub(root, "library_animations")
    for j, jid in enumerate(joint_ids):
        anim_id = ids.make(f"{jid}-anim")
        anim = _sub(lib, "animation", id=anim_id)
        t_id, o_id, i_id, s_id = (ids.make(f"{anim_id}-{s}") for s in ("input", "output", "interpolation",
                                                                         "sampler"))
        _float_source(anim, t_id, times[:, None], ["TIME"], precision=None)
        _float_source(anim, o_id, L[:, j].reshape(-1, 16), ["TRANSFORM"], precision=precision,
                      param_type="float4x4", stride=16)
        _name_source(anim, i_id, ["LINEAR"] * motion.n_frames, "INTERPOLATION")
        sampler = _sub(anim, "sampler", id=s_id)
        for sem, src in (("INPUT", t_id), ("OUTPUT", o_id), ("INTERPOLATION", i_id)):
            _sub(sampler, "input", semantic=sem, source=f"#{src}")
        _sub(anim, "channel", source=f"#{s_id}", target=f"{jid}/transform")


def _write_scene(root, ids: _Ids, character: Character, joint_ids: list, ctrl_id: str, base: str,
                 *, precision) -> None:
    skeleton = character.skeleton
    scene_id = ids.make("Scene")
    vs = _sub(_sub(root, "library_visual_scenes"), "visual_scene", id=scene_id, name="Scene")
    elements = {}
    for j, (name, p) in enumerate(zip(skeleton.names, skeleton.parents)):
        parent = vs if p < 0 else elements[p]
        node = _sub(parent, "node", id=joint_ids[j], name=name, sid=joint_ids[j], type="JOINT")
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = skeleton.rest_rotations[j], skeleton.offsets[j]
        _sub(node, "matrix", _numbers(M, precision), sid="transform")
        elements[j] = node
    holder = _sub(vs, "node", id=ids.make(f"{base}-node"), name=base, type="NODE")
    inst = _sub(holder, "instance_controller", url=f"#{ctrl_id}")
    for r in skeleton.roots:
        _sub(inst, "skeleton", f"#{joint_ids[r]}")
    _sub(_sub(root, "scene"), "instance_visual_scene", url=f"#{scene_id}")


def _write_asset(root, *, meter: float, unit_name: str, up_axis: str) -> None:
    from .. import __version__
    now = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()
    asset = _sub(root, "asset")
    _sub(_sub(asset, "contributor"), "authoring_tool", f"workbench {__version__}")
    _sub(asset, "created", now)
    _sub(asset, "modified", now)
    _sub(asset, "unit", name=unit_name, meter=repr(float(meter)))
    _sub(asset, "up_axis", f"{up_axis}_UP")


def _document(character: Character, *, up_axis: str, meter: float, unit_name: str, normals: bool,
              precision: int | None):
    """The lxml tree of a complete Collada document for `character`."""
    root = etree.Element(f"{{{NAMESPACE}}}COLLADA", nsmap={None: NAMESPACE}, version="1.4.1")
    _write_asset(root, meter=meter, unit_name=unit_name, up_axis=up_axis)
    ids = _Ids()
    base = ids.make(character.name or character.mesh.name or "character")
    joint_ids = [ids.make(n) for n in character.skeleton.names]
    geom_id = _write_geometry(root, ids, character.mesh, base, normals=normals, precision=precision)
    ctrl_id = _write_controller(root, ids, character, geom_id, base, joint_ids, precision=precision)
    if character.motion is not None:
        _write_animations(root, ids, character, joint_ids, precision=precision)
    _write_scene(root, ids, character, joint_ids, ctrl_id, base, precision=precision)
    return root


def write_collada(path: str | os.PathLike, character: Character, *, up_axis: str = "Y", meter: float = 0.1,
                  unit_name: str | None = None, normals: bool = True, precision: int | None = None) -> None:
    """Write a skinned, animated character as one Collada 1.4.1 file (atomically).

    The file holds the geometry (positions, optional normals, triangles), a
    skin controller (bind shape, joints by sid, inverse bind matrices,
    weights), a visual scene of ``JOINT`` nodes with their rest local
    ``<matrix sid="transform">`` plus a node instancing the controller, and,
    if the character has a motion, one animation per joint sampling its local
    matrix ``[rest_rot @ rot | t]`` at every frame (LINEAR).

    Parameters
    ----------
    path : str or PathLike
        Output file; written through a temporary file and renamed.
    character : Character
        ``mesh`` ``(n, 3)``, ``skeleton`` of ``J`` joints, ``skin`` ``(n, J)``,
        optional ``motion``.
    up_axis : {"Y", "Z", "X"}, optional, keyword-only
        The up axis the character's coordinates use (written as ``<up_axis>``;
        nothing is rotated).
    meter : float, optional, keyword-only
        Metres per unit of the character (MakeHuman: decimetres, 0.1).
    unit_name : str, optional, keyword-only
        The unit's name; derived from `meter` by default (``"decimeter"``).
    normals : bool, optional, keyword-only
        Also write area-weighted vertex normals.
    precision : int, optional, keyword-only
        Significant digits of the numbers; by default exact (shortest repr).

    Notes
    -----
    Ids and sids are the joint names made into XML NCNames (other characters
    become ``_``, duplicates get a suffix); ``name=`` keeps the original name.
    Collada 1.4.1 types ``name`` as NCName too, so a strict schema check
    rejects names with spaces or colons; pycollada and assimp accept them.
    """
    if not isinstance(character, Character):
        raise WorkbenchError(f"write_collada: expected a Character, got {type(character).__name__}")
    if up_axis not in _AXIS_BASES:
        raise WorkbenchError(f"write_collada: up_axis must be 'X', 'Y' or 'Z', got {up_axis!r}")
    if not (isinstance(meter, (int, float)) and math.isfinite(meter) and meter > 0):
        raise WorkbenchError(f"write_collada: meter must be a positive number, got {meter!r}")
    if precision is not None and (not isinstance(precision, int) or precision < 1):
        raise WorkbenchError(f"write_collada: precision must be a positive integer, got {precision!r}")
    if unit_name is None:
        unit_name = next((n for m, n in _UNIT_NAMES.items() if math.isclose(m, meter, rel_tol=1e-12)), "unit")
    with atomic_write(path, "wb") as fh:
        root = _document(character, up_axis=up_axis, meter=float(meter), unit_name=unit_name,
                         normals=normals, precision=precision)
        fh.write(etree.tostring(root, xml_declaration=True, encoding="utf-8", pretty_print=True))
