"""Source/target pairs with known answers, built from MakeHuman's shape variants.

A shape variant shares the base mesh's topology, so the true position of
every source vertex on the target is known: it is the same vertex on the
variant. Remeshing the variant (quadric decimation, or another MPFB2
topology carried onto the variant's shape) and moving it by a similarity
gives a realistic target whose answer is still known.

MPFB2's full-resolution topologies reuse the body's vertices (``notoes`` is the
body without its toes: each of its 12272 vertices is a body vertex), and quadric
decimation keeps about half of them in place, so on those targets many target
vertices sit exactly at true source positions, which a method matching vertices
to vertices can lock onto. :func:`resample_topology` moves every vertex of such
a topology off the body's vertices, along the surface, so that no target vertex
is a source vertex.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import WorkbenchError
from ..model import Mesh

__all__ = ["CorrespondencePair", "TARGET_SHAPES", "POSES", "correspondence_pair", "correspondence_pairs",
           "decimate", "carry_topology", "resample_topology", "posed_variant", "check_poses", "posed_pairs",
           "add_pair_arguments"]

#: the benchmark's target shapes (MakeHuman macro parameters)
TARGET_SHAPES = {
    "tall_heavy_man": "tall_heavy_man",
    "short_thin_woman": "gender=0,weight=0.15,muscle=0.3,height=0.2",
    "child": "child",
}


@dataclass(frozen=True, eq=False)
class CorrespondencePair:
    """A source mesh, a target mesh and the truth.

    Attributes
    ----------
    name : str
    source : Mesh
        ``n`` vertices.
    target : Mesh
        Any topology.
    truth : (n, 3) float64
        The true position of each source vertex on the target (in the target's frame).
    height : float
        The target body's height (its extent along its own up axis), for errors in %.
    target_true_source_vertex : (m,) int64 or None
        For same-topology targets, the source vertex each target vertex came from.
    """

    name: str
    source: Mesh
    target: Mesh
    truth: np.ndarray
    height: float
    target_true_source_vertex: np.ndarray | None = None


#: target poses: MakeHuman's rest (an A-pose, upper arms about 50 deg below horizontal) or a T-pose
POSES = ("rest", "tpose")


def posed_variant(shape, pose: str = "tpose") -> Mesh:
    """A shape variant's body in another pose, by its own rig's skin (MakeHuman ``default``).

    Parameters
    ----------
    shape : Shape or str
        The variant (a ``Shape.parse`` string or preset name).
    pose : {"rest", "tpose"}
        ``tpose``: both upper arms raised about the body's front axis until the
        shoulder -> elbow bone is horizontal (50 deg on MakeHuman's default body),
        the rest of each arm following; linear blend skinning with the artists' weights.

    Returns
    -------
    Mesh
        13380 vertices, the base topology: vertex ``i`` is the variant's vertex ``i`` posed,
        so the truth stays known.
    """
    from ..assets import makehuman as mh
    from ..assets.motions import _Pose, body_axes, find_roles
    from ..model import Motion
    from ..skinning import pose_mesh, rest_world_transforms

    if pose not in POSES:
        raise WorkbenchError(f"posed_variant: pose must be one of {POSES}, got {pose!r}")
    ch = mh.load_character("default", shape=shape)
    if pose == "rest":
        return ch.mesh
    sk = ch.skeleton
    roles = find_roles(sk)
    _, up, forward = body_axes(sk, roles)
    P = rest_world_transforms(sk)[:, :3, 3]
    moves = _Pose(sk, 1)
    for side, sign in (("L", 1.0), ("R", -1.0)):
        shoulder, elbow = roles[f"upper_arm.{side}"], roles[f"lower_arm.{side}"]
        d = P[elbow] - P[shoulder]
        below = np.degrees(np.arcsin(-(d @ up) / np.linalg.norm(d)))       # angle below horizontal
        moves.rotate(shoulder, forward, np.array([sign * below]))
    T = np.broadcast_to(sk.offsets, (1, sk.n_joints, 3)).copy()
    posed = dataclasses.replace(ch, motion=Motion(1.0, moves.R, T, name=pose))
    return ch.mesh.with_vertices(pose_mesh(posed)[0])


def decimate(mesh: Mesh, fraction: float) -> tuple[Mesh, np.ndarray]:
    """Quadric-error decimation (libigl ``qslim``) to about ``fraction`` of the faces.

    Returns
    -------
    Mesh
        The decimated mesh.
    (m,) int64
        For each kept vertex, the vertex of `mesh` it came from (qslim moves
        vertices, so positions differ slightly).
    """
    import igl

    if not 0 < fraction <= 1:
        raise WorkbenchError(f"decimate: fraction must be in (0, 1], got {fraction}")
    out = igl.qslim(mesh.V, mesh.F, max(4, int(round(fraction * mesh.n_faces))))
    U, G, J, I = out[-4:]
    return Mesh(U, G, name=f"{mesh.name}-qslim{fraction:g}"), np.asarray(I, dtype=np.int64)


def carry_topology(topology: Mesh, base: Mesh, variant: Mesh) -> Mesh:
    """Carry another topology onto a shape variant.

    Each vertex of `topology` (a mesh of the same body as `base`) is written
    as a surface point of `base` (closest point: face + barycentric) and that
    point is evaluated on `variant` (same topology as `base`).
    """
    from ..geometry.closest import ClosestPointQuery, evaluate

    cp = ClosestPointQuery(base.V, base.F).query(topology.V)
    V = evaluate(variant, cp.faces, cp.barycentric)
    return Mesh(V, topology.F, name=f"{topology.name}-on-{variant.name}")


def resample_topology(topology: Mesh, base: Mesh, variant: Mesh, *, amount: float = 0.6,
                      seed: int = 0) -> Mesh:
    """Carry another topology onto a shape variant with its vertices moved off the base's vertices.

    As :func:`carry_topology`, but each vertex of `topology` is first moved along
    the surface of `base`: a vertex on a base vertex into one of that vertex's
    faces (chosen at random), any other within its face, a random fraction in
    ``[amount / 2, amount]`` of the way to the face's centroid. Where that turns a
    face over or shrinks it below a tenth of its area on `variant` (against
    :func:`carry_topology`'s), its vertices' moves are halved (up to 8 times, then
    dropped), so the result is as valid a mesh as the carried topology.

    Parameters
    ----------
    topology : Mesh
        A mesh of the same body as `base` (``k`` vertices).
    base : Mesh
        The body (``n`` vertices) `topology` was made on.
    variant : Mesh
        A shape of `base` (the same faces).
    amount : float, keyword-only
        The largest move, as a fraction of the way to a face's centroid, in ``(0, 1]``.
    seed : int, keyword-only
        Seed of the random faces and fractions.

    Returns
    -------
    Mesh
        ``k`` vertices on `variant`'s surface with `topology`'s faces.

    Examples
    --------
    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]); F = np.array([[0, 1, 2], [1, 3, 2]])
    >>> m = Mesh(V, F)
    >>> R = resample_topology(m, m, m.with_vertices(2 * V), seed=1)
    >>> bool(np.all(np.linalg.norm(R.V[:, None] - 2 * V[None], axis=2).min(axis=1) > 0.1))
    True
    """
    from ..geometry.closest import ClosestPointQuery, evaluate

    if not (0.0 < float(amount) <= 1.0):
        raise WorkbenchError(f"resample_topology: amount must be in (0, 1], got {amount}")
    rng = np.random.default_rng(seed)
    cp = ClosestPointQuery(base.V, base.F).query(topology.V)
    faces, bary = cp.faces.copy(), cp.barycentric.copy()
    corner = np.argmax(bary, axis=1)
    on_vertex = bary[np.arange(len(bary)), corner] > 1.0 - 1e-9
    # a random face of each base vertex that a topology vertex sits on
    vertex = base.F[faces, corner]
    flat = base.F.ravel()
    order = np.argsort(flat, kind="stable")
    incident = order // 3                                               # faces grouped by vertex
    start = np.searchsorted(flat[order], vertex)
    degree = np.bincount(flat, minlength=base.n_vertices)[vertex]
    pick = incident[start + (rng.random(len(vertex)) * degree).astype(np.int64)]
    faces = np.where(on_vertex, pick, faces)
    home = np.where(on_vertex[:, None], (base.F[faces] == vertex[:, None]).astype(np.float64), bary)
    fraction = rng.uniform(0.5 * amount, amount, size=len(faces))

    def normals(P):
        T = P[topology.F]
        return np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])

    reference = normals(evaluate(variant, cp.faces, cp.barycentric))       # the carried topology's faces
    for attempt in range(20):
        moved = (1.0 - fraction)[:, None] * home + (fraction / 3.0)[:, None]
        now = normals(evaluate(variant, faces, moved))
        bad = np.einsum("ij,ij->i", now, reference) <= 0.1 * np.einsum("ij,ij->i", reference, reference)
        if not bad.any():
            break
        touched = np.unique(topology.F[bad])
        fraction[touched] = 0.0 if attempt >= 8 else 0.5 * fraction[touched]
    else:
        raise WorkbenchError(f"resample_topology: {int(bad.sum())} faces of {topology.name} stay turned over "
                             "or degenerate even unmoved")
    return Mesh(evaluate(variant, faces, moved), topology.F, name=f"{topology.name}-resampled-on-{variant.name}")


def _move(V: np.ndarray, seed: int) -> tuple[float, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    R = Rotation.from_euler("yxz", [rng.uniform(-60, 60), rng.uniform(-10, 10), rng.uniform(-10, 10)],
                            degrees=True).as_matrix()
    s = float(rng.uniform(0.8, 1.25))
    t = rng.uniform(-3, 3, size=3)
    return s, R, t


def correspondence_pair(shape: str, *, remesh: str = "decimate", fraction: float = 0.4,
                        topology: str = "notoes", move: bool = True, seed: int = 0,
                        pose: str = "rest") -> CorrespondencePair:
    """One benchmark pair: MakeHuman's default body -> a remeshed, moved shape variant.

    Parameters
    ----------
    shape : str
        A key of :data:`TARGET_SHAPES`, a preset name or a ``Shape.parse`` string.
    remesh : {"decimate", "topology", "resample", "none"}, keyword-only
        ``decimate``: the variant decimated to `fraction` of its faces;
        ``topology``: the MPFB2 topology `topology` carried onto the variant;
        ``resample``: the same with every vertex moved off the body's vertices
        (:func:`resample_topology`, seeded by `seed`);
        ``none``: the variant itself (same topology as the source).
    move : bool, keyword-only
        Apply a random similarity (rotation about up of +-60 deg, tilt +-10 deg,
        scale 0.8-1.25, a translation) to the target and the truth.
    pose : {"rest", "tpose"}, keyword-only
        The target's pose (:func:`posed_variant`); the source stays at rest.
    """
    from ..assets import makehuman as mh

    spec = TARGET_SHAPES.get(shape, shape)
    source = mh.load_body_mesh(mh.Shape())
    variant = mh.load_body_mesh(mh.Shape.parse(spec))
    if pose != "rest":
        variant = variant.with_vertices(posed_variant(mh.Shape.parse(spec), pose).V)
    truth = np.array(variant.V)
    came_from = None
    if remesh == "decimate":
        target, came_from = decimate(variant, fraction)
    elif remesh == "topology":
        target = carry_topology(mh.load_topology(topology), mh.load_body_mesh(None), variant)
    elif remesh == "resample":
        target = resample_topology(mh.load_topology(topology), mh.load_body_mesh(None), variant, seed=seed)
    elif remesh == "none":
        target, came_from = variant, np.arange(variant.n_vertices)
    else:
        raise WorkbenchError("correspondence_pair: remesh must be decimate, topology, resample or none, "
                             f"got {remesh!r}")
    height = float(np.ptp(target.V[:, 1]))         # raised arms do not change it
    if move:
        s, R, t = _move(target.V, seed)
        target = target.with_vertices(s * target.V @ R.T + t)
        truth = s * truth @ R.T + t
        height *= s
    name = f"{shape}/{remesh}" + (f"-{fraction:g}" if remesh == "decimate"
                                  else f"-{topology}" if remesh in ("topology", "resample") else "")
    name += "" if pose == "rest" else f"/{pose}"
    target = dataclasses.replace(target, name=name)
    return CorrespondencePair(name, source, target, truth, height, came_from)


def correspondence_pairs(*, shapes=tuple(TARGET_SHAPES), remeshes=("decimate", "topology"), fraction: float = 0.4,
                         topology: str = "notoes", seed: int = 0) -> list[CorrespondencePair]:
    """The benchmark's pairs: every shape with every remeshing.

    Pair ``k`` of the shapes times the remeshings gets ``seed + k`` (its move), except that
    a ``resample`` pair takes the seed its shape's ``topology`` pair has (or would have in its
    place): the two targets are moved alike and differ only by the resampling, and adding
    ``resample`` leaves the other pairs as they were.
    """
    slots = list(dict.fromkeys("topology" if r == "resample" else r for r in remeshes))
    seeds = {(s, r): seed + k for k, (s, r) in enumerate((s, r) for s in shapes for r in slots)}
    return [correspondence_pair(s, remesh=r, fraction=fraction, topology=topology,
                                seed=seeds[s, "topology" if r == "resample" else r])
            for s in shapes for r in remeshes]


def check_poses(poses, *, who: str) -> None:
    """Raise a WorkbenchError (prefixed with `who`) unless every pose is one of :data:`POSES` other than ``rest``."""
    for pose in poses:
        if pose not in POSES or pose == "rest":
            raise WorkbenchError(f"{who}: poses must be among {POSES[1:]}, got {pose!r}")


def posed_pairs(pairs, poses, *, seed: int = 0) -> list[tuple[CorrespondencePair, str]]:
    """``[(pair, pose), ...]``: the shape of every decimated pair of `pairs`, decimated again in each pose.

    The ``k``-th decimated pair's shape gets ``seed + k`` (its move), as the correspondence
    benchmark's T-posed table has it; `poses` as :func:`check_poses` accepts them.
    """
    decimated = [p for p in pairs if "/decimate" in p.name]
    return [(correspondence_pair(p.name.split("/")[0], remesh="decimate", seed=seed + k, pose=pose), pose)
            for pose in poses for k, p in enumerate(decimated)]


def add_pair_arguments(parser) -> None:
    """Add the options that choose :func:`correspondence_pairs` and their landmarks to an argparse parser.

    ``--shapes`` (default: :data:`TARGET_SHAPES`), ``--remesh`` (decimate, topology, resample),
    ``--poses`` (the decimated targets also in these poses; ``tpose`` by default, none with a
    bare ``--poses``), ``--n-landmarks`` (60) and ``--seed`` (0), as the correspondence benchmark
    and the ablation take them.

    Examples
    --------
    >>> import argparse
    >>> p = argparse.ArgumentParser(); add_pair_arguments(p)
    >>> a = p.parse_args(["--shapes", "child", "--poses"])
    >>> a.shapes, a.remesh, a.poses, a.n_landmarks
    (['child'], ['decimate', 'topology', 'resample'], [], 60)
    """
    parser.add_argument("--shapes", nargs="+", default=None, help="target shapes (default: the benchmark's three)")
    parser.add_argument("--remesh", nargs="+", default=["decimate", "topology", "resample"],
                        choices=["decimate", "topology", "resample", "none"])
    parser.add_argument("--poses", nargs="*", default=["tpose"], choices=["tpose"],
                        help="also the decimated targets in these poses (default: tpose; none with a bare --poses)")
    parser.add_argument("--n-landmarks", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
