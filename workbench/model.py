"""The data model: plain, validated, immutable dataclasses.

Every class checks its arrays on construction (shapes, dtypes, finiteness,
index ranges) and raises :class:`~workbench.errors.WorkbenchError` with a short
message; arrays are stored as read-only copies, so a result can be shared
between stages without being mutated.

Conventions (DESIGN.md): vertices ``V : (n, 3) float64``, faces
``F : (m, 3) int64``; joints are in topological order (a parent comes before
its children); rotations are 3x3 matrices acting on column vectors.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import scipy.sparse as sp

from .errors import WorkbenchError

__all__ = [
    "Mesh", "Skeleton", "Motion", "Skin", "Character", "SurfacePoint", "Landmarks",
    "ROTATION_CHANNELS", "POSITION_CHANNELS",
]

ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
_ALL_CHANNELS = frozenset(ROTATION_CHANNELS + POSITION_CHANNELS)


TIE_DIGITS = 12
"""Skin weights within ``10**-TIE_DIGITS`` of their vertex's largest of each other tie when the largest
are kept (:meth:`Skin.limited`, :func:`workbench.stages.skin.limit_influences`)."""


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


def _float_array(value, shape: tuple, what: str) -> np.ndarray:
    """Coerce to float64 and check shape (``-1`` = any) and finiteness."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise WorkbenchError(f"{what}: expected numbers, got {type(value).__name__}") from exc
    if a.ndim != len(shape) or any(s != -1 and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + ")"
        raise WorkbenchError(f"{what}: expected shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise WorkbenchError(f"{what}: non-finite value at index {tuple(int(i) for i in bad)}")
    return _frozen(a)


def _index_array(value, shape: tuple, what: str) -> np.ndarray:
    a = np.asarray(value)
    if a.size == 0:
        a = a.astype(np.int64)
    if not np.issubdtype(a.dtype, np.integer):
        if np.issubdtype(a.dtype, np.floating) and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
            a = a.astype(np.int64)
        else:
            raise WorkbenchError(f"{what}: expected integers, got dtype {a.dtype}")
    a = a.astype(np.int64)
    if a.ndim != len(shape) or any(s != -1 and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + ")"
        raise WorkbenchError(f"{what}: expected shape {want}, got {a.shape}")
    return _frozen(a)


# --------------------------------------------------------------------------- Mesh
@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles, indices into `V`, counter-clockwise seen from outside.
    name : str
        A label for reports.
    groups : dict of str to (k,) int64, optional
        Named face groups (e.g. OBJ ``g`` groups), indices into `F`.
    vertex_map : (n,) int64, optional
        For each vertex, its index in the file or mesh it was taken from
        (e.g. the MakeHuman base mesh numbering).

    Examples
    --------
    >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> m.n_vertices, m.n_faces
    (3, 1)
    """

    V: np.ndarray
    F: np.ndarray
    name: str = ""
    groups: dict = field(default_factory=dict)
    vertex_map: np.ndarray | None = None

    def __post_init__(self):
        V = _float_array(self.V, (-1, 3), "Mesh.V")
        F = _index_array(self.F, (-1, 3), "Mesh.F")
        if len(F) == 0:
            raise WorkbenchError("Mesh.F: a mesh needs at least one face")
        if F.min() < 0 or F.max() >= len(V):
            bad = int(np.argwhere((F < 0) | (F >= len(V)))[0][0])
            raise WorkbenchError(f"Mesh.F: face {bad} refers to vertex {F[bad].tolist()}, "
                                 f"expected indices in [0, {len(V)})")
        groups = {}
        for key, idx in dict(self.groups).items():
            g = _index_array(idx, (-1,), f"Mesh.groups[{key!r}]")
            if len(g) and (g.min() < 0 or g.max() >= len(F)):
                raise WorkbenchError(f"Mesh.groups[{key!r}]: face index out of range [0, {len(F)})")
            groups[str(key)] = g
        object.__setattr__(self, "V", V)
        object.__setattr__(self, "F", F)
        object.__setattr__(self, "groups", groups)
        if self.vertex_map is not None:
            vm = _index_array(self.vertex_map, (len(V),), "Mesh.vertex_map")
            object.__setattr__(self, "vertex_map", vm)

    @property
    def n_vertices(self) -> int:
        return len(self.V)

    @property
    def n_faces(self) -> int:
        return len(self.F)

    def with_vertices(self, V) -> "Mesh":
        """The same topology with new vertex positions ``V : (n, 3)``."""
        V = np.asarray(V, dtype=np.float64)
        if V.shape != self.V.shape:
            raise WorkbenchError(f"Mesh.with_vertices: expected shape {self.V.shape}, got {V.shape}")
        return dataclasses.replace(self, V=V)

    def bounds(self) -> np.ndarray:
        """``(2, 3)`` float: the axis-aligned bounding box (min row, max row)."""
        return np.stack([self.V.min(axis=0), self.V.max(axis=0)])

    def __repr__(self) -> str:
        return f"Mesh(name={self.name!r}, n_vertices={self.n_vertices}, n_faces={self.n_faces})"


# ----------------------------------------------------------------------- Skeleton
def _default_channels(parents: np.ndarray, end_sites: np.ndarray) -> tuple:
    out = []
    for p, e in zip(parents, end_sites):
        if e:
            out.append(())
        elif p < 0:
            out.append(POSITION_CHANNELS + ("Zrotation", "Xrotation", "Yrotation"))
        else:
            out.append(("Zrotation", "Xrotation", "Yrotation"))
    return tuple(out)


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy in its rest pose.

    The rest local transform of joint ``j`` is ``[rest_rotations[j] | offsets[j]]``
    in its parent's frame (the world for a root). BVH skeletons have identity
    rest rotations; Collada joints may carry an orientation.

    Parameters
    ----------
    names : sequence of str
        Unique joint names.
    parents : (J,) int64
        Parent index of each joint, ``-1`` for a root; ``parents[j] < j``.
    offsets : (J, 3) float64
        Rest translation of each joint in its parent's frame.
    rest_rotations : (J, 3, 3) float64, optional
        Rest orientation of each joint relative to its parent; identity by default.
    channels : sequence of sequence of str, optional
        The BVH channel layout per joint (names from ``Xposition ... Zrotation``,
        in file order), kept for round trips. Default: six channels on roots
        (positions, then ZXY rotations), ZXY rotations elsewhere, none on end sites.
    end_sites : (J,) bool, optional
        True for BVH ``End Site`` entries (leaves without channels).

    Examples
    --------
    >>> s = Skeleton(["hip", "knee"], [-1, 0], [[0, 1, 0], [0, -0.5, 0]])
    >>> s.n_joints, s.index("knee"), s.channels[1]
    (2, 1, ('Zrotation', 'Xrotation', 'Yrotation'))
    """

    names: tuple
    parents: np.ndarray
    offsets: np.ndarray
    rest_rotations: np.ndarray | None = None
    channels: tuple | None = None
    end_sites: np.ndarray | None = None

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        J = len(names)
        if J == 0:
            raise WorkbenchError("Skeleton: needs at least one joint")
        if len(set(names)) != J:
            seen, dup = set(), None
            for n in names:
                if n in seen:
                    dup = n
                    break
                seen.add(n)
            raise WorkbenchError(f"Skeleton.names: joint name {dup!r} appears twice")
        parents = _index_array(self.parents, (J,), "Skeleton.parents")
        for j, p in enumerate(parents):
            if p < -1 or p >= j:
                raise WorkbenchError(f"Skeleton.parents: joint {j} ({names[j]!r}) has parent {int(p)}, "
                                     f"expected -1 or an earlier joint (< {j})")
        offsets = _float_array(self.offsets, (J, 3), "Skeleton.offsets")
        if self.rest_rotations is None:
            rest = np.broadcast_to(np.eye(3), (J, 3, 3))
        else:
            rest = self.rest_rotations
        rest = _float_array(rest, (J, 3, 3), "Skeleton.rest_rotations")
        _check_rotations(rest, "Skeleton.rest_rotations")
        if self.end_sites is None:
            end = np.zeros(J, dtype=bool)
        else:
            end = np.asarray(self.end_sites, dtype=bool)
            if end.shape != (J,):
                raise WorkbenchError(f"Skeleton.end_sites: expected shape ({J},), got {end.shape}")
        end = _frozen(end)
        for j in np.flatnonzero(end):
            if np.any(parents == j):
                raise WorkbenchError(f"Skeleton.end_sites: joint {j} ({names[j]!r}) is an end site "
                                     "but has children")
            if parents[j] < 0:
                raise WorkbenchError(f"Skeleton.end_sites: joint {j} ({names[j]!r}) is an end site without parent")
        channels = _default_channels(parents, end) if self.channels is None else tuple(
            tuple(str(c) for c in ch) for ch in self.channels)
        if len(channels) != J:
            raise WorkbenchError(f"Skeleton.channels: expected {J} channel lists, got {len(channels)}")
        for j, ch in enumerate(channels):
            unknown = [c for c in ch if c not in _ALL_CHANNELS]
            if unknown:
                raise WorkbenchError(f"Skeleton.channels: joint {names[j]!r} has unknown channel {unknown[0]!r}, "
                                     f"expected one of {sorted(_ALL_CHANNELS)}")
            if len(set(ch)) != len(ch):
                raise WorkbenchError(f"Skeleton.channels: joint {names[j]!r} repeats a channel: {ch}")
            if end[j] and ch:
                raise WorkbenchError(f"Skeleton.channels: end site {names[j]!r} cannot have channels")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "rest_rotations", rest)
        object.__setattr__(self, "channels", channels)
        object.__setattr__(self, "end_sites", end)

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def roots(self) -> np.ndarray:
        """``(r,) int64``: indices of the root joints."""
        return np.flatnonzero(self.parents < 0)

    def index(self, name: str) -> int:
        """Index of the joint called `name` (WorkbenchError if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise WorkbenchError(f"Skeleton: no joint named {name!r}") from None

    def children(self, j: int) -> np.ndarray:
        """``(k,) int64``: the direct children of joint `j`."""
        return np.flatnonzero(self.parents == j)

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    def __repr__(self) -> str:
        return (f"Skeleton(n_joints={self.n_joints}, roots={[self.names[r] for r in self.roots]}, "
                f"end_sites={int(self.end_sites.sum())})")


def _check_rotations(R: np.ndarray, what: str, tol: float = 1e-6) -> None:
    flat = R.reshape(-1, 3, 3)
    err = np.abs(np.einsum("nij,nkj->nik", flat, flat) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(flat)
    bad = np.flatnonzero((err > tol) | (det < 0))
    if len(bad):
        idx = np.unravel_index(bad[0], R.shape[:-2])
        raise WorkbenchError(f"{what}: matrix at index {tuple(int(i) for i in idx)} is not a rotation "
                             f"(|R R^T - I| = {err[bad[0]]:.2e}, det = {det[bad[0]]:.3f})")


# ------------------------------------------------------------------------- Motion
@dataclass(frozen=True, eq=False)
class Motion:
    """Local joint transforms over time.

    At frame ``f`` the local transform of joint ``j`` is
    ``[rest_rotations[j] @ rotations[f, j] | translations[f, j]]``
    (see :func:`workbench.forward_kinematics`). Joints without position
    channels keep their rest offset as translation.

    Parameters
    ----------
    frame_time : float
        Seconds per frame (> 0).
    rotations : (frames, J, 3, 3) float64
        Local rotation of each joint, relative to its rest orientation.
    translations : (frames, J, 3) float64
        Local translation of each joint in its parent's frame.
    name : str
        A label.

    Examples
    --------
    >>> s = Skeleton(["hip"], [-1], [[0, 1, 0]])
    >>> m = Motion.rest(s, n_frames=4)
    >>> m.n_frames, m.root_translation.shape
    (4, (4, 3))
    """

    frame_time: float
    rotations: np.ndarray
    translations: np.ndarray
    name: str = ""

    def __post_init__(self):
        try:
            ft = float(self.frame_time)
        except (TypeError, ValueError):
            raise WorkbenchError(f"Motion.frame_time: expected a number, got {self.frame_time!r}") from None
        if not np.isfinite(ft) or ft <= 0:
            raise WorkbenchError(f"Motion.frame_time: expected a positive number of seconds, got {ft}")
        R = _float_array(self.rotations, (-1, -1, 3, 3), "Motion.rotations")
        if R.shape[0] == 0:
            raise WorkbenchError("Motion.rotations: a motion needs at least one frame")
        T = _float_array(self.translations, (R.shape[0], R.shape[1], 3), "Motion.translations")
        _check_rotations(R, "Motion.rotations", tol=1e-5)
        object.__setattr__(self, "frame_time", ft)
        object.__setattr__(self, "rotations", R)
        object.__setattr__(self, "translations", T)

    @property
    def n_frames(self) -> int:
        return self.rotations.shape[0]

    @property
    def n_joints(self) -> int:
        return self.rotations.shape[1]

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def root_translation(self) -> np.ndarray:
        """``(frames, 3)``: the local translation of joint 0 (the first root)."""
        return self.translations[:, 0]

    @classmethod
    def rest(cls, skeleton: Skeleton, *, n_frames: int = 1, frame_time: float = 1 / 30) -> "Motion":
        """The skeleton standing still in its rest pose for `n_frames` frames."""
        R = np.broadcast_to(np.eye(3), (n_frames, skeleton.n_joints, 3, 3))
        T = np.broadcast_to(skeleton.offsets, (n_frames, skeleton.n_joints, 3))
        return cls(frame_time, R, T, name="rest")

    def frames(self, index) -> "Motion":
        """A motion made of the selected frames (an int, slice or index array)."""
        idx = np.atleast_1d(np.arange(self.n_frames)[index])
        return dataclasses.replace(self, rotations=self.rotations[idx], translations=self.translations[idx])

    def check_skeleton(self, skeleton: Skeleton) -> None:
        """Raise WorkbenchError unless this motion has one entry per joint of `skeleton`."""
        if self.n_joints != skeleton.n_joints:
            raise WorkbenchError(f"Motion {self.name!r} has {self.n_joints} joints, "
                                 f"the skeleton has {skeleton.n_joints}")

    def __repr__(self) -> str:
        return f"Motion(name={self.name!r}, n_frames={self.n_frames}, n_joints={self.n_joints}, fps={self.fps:g})"


# --------------------------------------------------------------------------- Skin
@dataclass(frozen=True, eq=False)
class Skin:
    """Linear-blend skinning weights and bind matrices.

    A rest vertex ``v`` of the bind mesh moves to
    ``sum_j W[i, j] * G_j @ inverse_bind[j] @ bind_shape @ v`` where ``G_j`` is
    joint ``j``'s world transform (Collada's skinning equation).

    Parameters
    ----------
    weights : (n, J) scipy.sparse matrix, float64
        Non-negative; every row sums to 1 and has at most `max_influences` non-zeros.
    inverse_bind : (J, 4, 4) float64
        The inverse of each joint's world transform at bind time.
    bind_shape : (4, 4) float64, optional
        Collada's bind shape matrix, identity by default.
    max_influences : int, optional
        The most joints one vertex may depend on (default 4).

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> s = Skin(sp.csr_matrix(np.array([[1.0, 0], [0.5, 0.5]])), np.tile(np.eye(4), (2, 1, 1)))
    >>> s.n_vertices, s.n_joints, s.influences().tolist()
    (2, 2, [1, 2])
    """

    weights: sp.csr_matrix
    inverse_bind: np.ndarray
    bind_shape: np.ndarray | None = None
    max_influences: int = 4

    def __post_init__(self):
        W = self.weights
        if not sp.issparse(W):
            W = sp.csr_matrix(_float_array(W, (-1, -1), "Skin.weights"))
        W = sp.csr_matrix(W, dtype=np.float64, copy=True)
        W.eliminate_zeros()
        W.sum_duplicates()
        W.sort_indices()
        if not np.all(np.isfinite(W.data)):
            raise WorkbenchError("Skin.weights: non-finite weight")
        if W.nnz and W.data.min() < 0:
            row = int(np.searchsorted(W.indptr, np.argmin(W.data), side="right") - 1)
            raise WorkbenchError(f"Skin.weights: vertex {row} has a negative weight")
        sums = np.asarray(W.sum(axis=1)).ravel()
        bad = np.flatnonzero(np.abs(sums - 1.0) > 1e-6)
        if len(bad):
            raise WorkbenchError(f"Skin.weights: weights of vertex {int(bad[0])} sum to {sums[bad[0]]:.6g}, "
                                 f"expected 1 ({len(bad)} vertices are off)")
        k = int(self.max_influences)
        if k < 1:
            raise WorkbenchError(f"Skin.max_influences: expected >= 1, got {k}")
        nnz = np.diff(W.indptr)
        if len(nnz) and nnz.max() > k:
            v = int(np.argmax(nnz))
            raise WorkbenchError(f"Skin.weights: vertex {v} has {int(nnz[v])} influences, at most {k} allowed "
                                 "(use Skin.limited to prune)")
        J = W.shape[1]
        IB = _float_array(self.inverse_bind, (J, 4, 4), "Skin.inverse_bind")
        BS = _float_array(np.eye(4) if self.bind_shape is None else self.bind_shape, (4, 4), "Skin.bind_shape")
        for a in (W.data, W.indices, W.indptr):
            a.setflags(write=False)
        object.__setattr__(self, "weights", W)
        object.__setattr__(self, "inverse_bind", IB)
        object.__setattr__(self, "bind_shape", BS)
        object.__setattr__(self, "max_influences", k)

    @property
    def n_vertices(self) -> int:
        return self.weights.shape[0]

    @property
    def n_joints(self) -> int:
        return self.weights.shape[1]

    def influences(self) -> np.ndarray:
        """``(n,) int64``: the number of joints each vertex depends on."""
        return np.diff(self.weights.indptr).astype(np.int64)

    def dense(self) -> np.ndarray:
        """``(n, J) float64``: the weights as a dense array."""
        return self.weights.toarray()

    def limited(self, k: int) -> "Skin":
        """A new skin keeping each vertex's `k` largest weights, renormalised to sum 1 (weights within
        1e-12 of the vertex's largest of each other tie, and ties keep the lower joint index, as in
        :func:`workbench.stages.skin.limit_influences`)."""
        W = self.weights.tocsr()
        rows, cols, vals = [], [], []
        for i in range(W.shape[0]):
            lo, hi = W.indptr[i], W.indptr[i + 1]
            c, v = W.indices[lo:hi], W.data[lo:hi]
            if len(v) > k:
                keep = np.argsort(-np.round(v / v.max(), TIE_DIGITS), kind="stable")[:k]
                c, v = c[keep], v[keep]
            rows.append(np.full(len(c), i))
            cols.append(c)
            vals.append(v / v.sum())
        Wk = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=W.shape)
        return dataclasses.replace(self, weights=Wk, max_influences=k)

    def __repr__(self) -> str:
        return (f"Skin(n_vertices={self.n_vertices}, n_joints={self.n_joints}, "
                f"max_influences={self.max_influences})")


# ---------------------------------------------------------------------- Character
@dataclass(frozen=True, eq=False)
class Character:
    """A rigged character: mesh + skeleton + skin (+ motion).

    Parameters
    ----------
    mesh : Mesh
        The bind-pose mesh, ``n`` vertices.
    skeleton : Skeleton
        ``J`` joints.
    skin : Skin
        ``(n, J)`` weights.
    motion : Motion, optional
        ``J`` joints per frame.
    name : str
    """

    mesh: Mesh
    skeleton: Skeleton
    skin: Skin
    motion: Motion | None = None
    name: str = ""

    def __post_init__(self):
        if not isinstance(self.mesh, Mesh):
            raise WorkbenchError(f"Character.mesh: expected a Mesh, got {type(self.mesh).__name__}")
        if not isinstance(self.skeleton, Skeleton):
            raise WorkbenchError(f"Character.skeleton: expected a Skeleton, got {type(self.skeleton).__name__}")
        if not isinstance(self.skin, Skin):
            raise WorkbenchError(f"Character.skin: expected a Skin, got {type(self.skin).__name__}")
        if self.skin.n_vertices != self.mesh.n_vertices:
            raise WorkbenchError(f"Character: skin has {self.skin.n_vertices} vertices, "
                                 f"mesh has {self.mesh.n_vertices}")
        if self.skin.n_joints != self.skeleton.n_joints:
            raise WorkbenchError(f"Character: skin has {self.skin.n_joints} joints, "
                                 f"skeleton has {self.skeleton.n_joints}")
        if self.motion is not None:
            if not isinstance(self.motion, Motion):
                raise WorkbenchError(f"Character.motion: expected a Motion, got {type(self.motion).__name__}")
            self.motion.check_skeleton(self.skeleton)

    def with_motion(self, motion: Motion | None) -> "Character":
        """The same character with another motion."""
        return dataclasses.replace(self, motion=motion)

    def __repr__(self) -> str:
        return (f"Character(name={self.name!r}, {self.mesh!r}, {self.skeleton!r}, "
                f"motion={self.motion!r})")


# ------------------------------------------------------------------ SurfacePoint
@dataclass(frozen=True, eq=False)
class SurfacePoint:
    """A point on a triangle: ``a*V[F[face,0]] + b*V[F[face,1]] + c*V[F[face,2]]``.

    Parameters
    ----------
    face : int
        Face index (>= 0).
    barycentric : (3,) float64
        Non-negative (to 1e-9), summing to 1 (to 1e-6).

    Examples
    --------
    >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> SurfacePoint(0, [0.5, 0.5, 0]).position(m).tolist()
    [0.5, 0.0, 0.0]
    """

    face: int
    barycentric: np.ndarray

    def __post_init__(self):
        try:
            f = int(self.face)
        except (TypeError, ValueError):
            raise WorkbenchError(f"SurfacePoint.face: expected an integer, got {self.face!r}") from None
        if f != self.face or f < 0:
            raise WorkbenchError(f"SurfacePoint.face: expected a non-negative integer, got {self.face!r}")
        b = _float_array(self.barycentric, (3,), "SurfacePoint.barycentric")
        if b.min() < -1e-9:
            raise WorkbenchError(f"SurfacePoint.barycentric: expected values >= 0, got {b.tolist()}")
        if abs(b.sum() - 1) > 1e-6:
            raise WorkbenchError(f"SurfacePoint.barycentric: expected values summing to 1, got {b.tolist()}")
        object.__setattr__(self, "face", f)
        object.__setattr__(self, "barycentric", b)

    @classmethod
    def at_vertex(cls, mesh: Mesh, vertex: int) -> "SurfacePoint":
        """The surface point sitting exactly on `vertex` of `mesh` (first face that uses it)."""
        if not 0 <= int(vertex) < mesh.n_vertices:
            raise WorkbenchError(f"SurfacePoint.at_vertex: vertex {vertex} out of range [0, {mesh.n_vertices})")
        hits = np.argwhere(mesh.F == int(vertex))
        if len(hits) == 0:
            raise WorkbenchError(f"SurfacePoint.at_vertex: vertex {vertex} is on no face")
        f, k = hits[0]
        b = np.zeros(3)
        b[k] = 1.0
        return cls(int(f), b)

    def check_on(self, mesh: Mesh, what: str = "SurfacePoint") -> None:
        """Raise WorkbenchError unless `face` is a face of `mesh`."""
        if self.face >= mesh.n_faces:
            raise WorkbenchError(f"{what}: face {self.face} out of range, the mesh has {mesh.n_faces} faces")

    def position(self, mesh: Mesh) -> np.ndarray:
        """``(3,) float64``: the point on `mesh`."""
        self.check_on(mesh)
        return self.barycentric @ mesh.V[mesh.F[self.face]]


# --------------------------------------------------------------------- Landmarks
@dataclass(frozen=True, eq=False)
class Landmarks:
    """Corresponding pairs of surface points on a source and a target mesh.

    Parameters
    ----------
    source, target : sequence of SurfacePoint
        Pair ``k`` is ``(source[k], target[k])``; both sequences have the same length.
    weights : (K,) array_like of float, optional
        How much each pair counts, relative to the others (positive, finite;
        ``None``: all 1). Every landmark term scales pair ``k`` by ``weights[k]``:
        the alignment's least squares, the fairing's landmark gap and stability
        and the fitting's landmark attraction; a term's own weight (``lambda2``,
        ``mu3``) is still divided by the number of pairs ``K``.

    Examples
    --------
    >>> p, q = SurfacePoint(0, [1, 0, 0]), SurfacePoint(0, [0, 1, 0])
    >>> lm = Landmarks([p, q], [p, q], weights=[1.0, 10.0])
    >>> len(lm), lm.pair_weights().tolist(), lm.take([1]).pair_weights().tolist()
    (2, [1.0, 10.0], [10.0])
    """

    source: tuple
    target: tuple
    weights: np.ndarray | None = None

    def __post_init__(self):
        src, tgt = tuple(self.source), tuple(self.target)
        if len(src) != len(tgt):
            raise WorkbenchError(f"Landmarks: {len(src)} source points but {len(tgt)} target points")
        for k, (a, b) in enumerate(zip(src, tgt)):
            if not isinstance(a, SurfacePoint) or not isinstance(b, SurfacePoint):
                raise WorkbenchError(f"Landmarks: pair {k}: expected two SurfacePoints")
        object.__setattr__(self, "source", src)
        object.__setattr__(self, "target", tgt)
        if self.weights is not None:
            try:
                w = np.array(self.weights, dtype=np.float64)
            except (TypeError, ValueError):
                raise WorkbenchError("Landmarks: weights must be numbers") from None
            if w.shape != (len(src),):
                raise WorkbenchError(f"Landmarks: weights must have shape ({len(src)},) (one per pair), "
                                     f"got {w.shape}")
            bad = np.flatnonzero(~(np.isfinite(w) & (w > 0)))
            if len(bad):
                raise WorkbenchError(f"Landmarks: pair {int(bad[0])}: weight must be a positive finite number, "
                                     f"got {w[bad[0]]}")
            w.setflags(write=False)
            object.__setattr__(self, "weights", w)

    def __len__(self) -> int:
        return len(self.source)

    def pair_weights(self) -> np.ndarray:
        """``(K,) float64``: each pair's weight (ones when none were given)."""
        return np.ones(len(self.source)) if self.weights is None else self.weights.copy()

    def take(self, indices) -> "Landmarks":
        """The pairs at `indices` (in that order), with their weights."""
        idx = [int(i) for i in indices]
        for i in idx:
            if not 0 <= i < len(self.source):
                raise WorkbenchError(f"Landmarks.take: pair {i} out of range [0, {len(self.source)})")
        w = None if self.weights is None else self.weights[idx]
        return Landmarks([self.source[i] for i in idx], [self.target[i] for i in idx], weights=w)

    def check_on(self, source_mesh: Mesh, target_mesh: Mesh) -> None:
        """Raise WorkbenchError (naming the pair) unless every point lies on its mesh."""
        for k, (a, b) in enumerate(zip(self.source, self.target)):
            a.check_on(source_mesh, f"Landmarks: pair {k}: source")
            b.check_on(target_mesh, f"Landmarks: pair {k}: target")

    def positions(self, source_mesh: Mesh, target_mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
        """``((K, 3), (K, 3)) float64``: the landmark positions on both meshes."""
        self.check_on(source_mesh, target_mesh)

        def pos(points: Sequence[SurfacePoint], mesh: Mesh) -> np.ndarray:
            if not points:
                return np.zeros((0, 3))
            f = np.array([p.face for p in points])
            b = np.array([p.barycentric for p in points])
            return np.einsum("ki,kij->kj", b, mesh.V[mesh.F[f]])

        return pos(self.source, source_mesh), pos(self.target, target_mesh)
