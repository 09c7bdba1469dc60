"""Collada reader and writer: real files, round trips through three readers, strict errors."""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from lxml import etree
from scipy.spatial.transform import Rotation

from workbench.assets.synthetic import synthetic_character
from workbench.errors import WorkbenchError
from workbench.io import collada as collada_io
from workbench.io.collada import axis_conversion, collada_unit, read_collada, write_collada
from workbench.model import Character, Mesh, Motion, Skeleton
from workbench.skinning import forward_kinematics, pose_mesh, rest_world_transforms

TESTDATA = Path(__file__).resolve().parents[2] / "shared" / "testdata"
CESIUM = TESTDATA / "CesiumMan.dae"
RIGGED = TESTDATA / "RiggedSimple.dae"
Z_TO_Y = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])     # -90 degrees about X


def _needs(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"third-party test file {path.name} not found in {TESTDATA} "
                    "(the shared testdata folder is only present on CI)")
    return path


def _size(V: np.ndarray) -> float:
    return float(np.ptp(V, axis=0).max())


# ------------------------------------------------------------------------ assimp
# pyassimp 5.2.5 declares aiBone without the mArmature/mNode pointers that the
# system libassimp 5.2 is built with, so `pyassimp.load` fails on any skinned
# file ("NULL pointer access"). We call the same library through pyassimp's
# loader and read the scene with a corrected aiBone layout.
_AI_BONE = {}


def _assimp():
    """pyassimp's loader and an aiBone type matching the installed library (skip if unavailable)."""
    try:
        import pyassimp
        from pyassimp import core, structs
    except Exception as exc:             # the package or the shared library is missing
        pytest.skip(f"pyassimp unavailable: {exc}")
    if not _AI_BONE:
        class AiBone(ctypes.Structure):
            _fields_ = [("mName", structs.String), ("mNumWeights", ctypes.c_uint),
                        ("mArmature", ctypes.c_void_p), ("mNode", ctypes.c_void_p),
                        ("mWeights", ctypes.POINTER(structs.VertexWeight)),
                        ("mOffsetMatrix", structs.Matrix4x4)]
        _AI_BONE["type"] = AiBone
    return pyassimp, core, _AI_BONE["type"]


def _ai_matrix(m) -> np.ndarray:
    return np.array([getattr(m, f"{r}{c}") for r in "abcd" for c in "1234"], dtype=np.float64).reshape(4, 4)


def _ai_name(s) -> str:
    return bytes(s.data[:s.length]).decode("utf-8", "replace")


def _ai_keys(keys, n, quaternion=False) -> np.ndarray:
    if quaternion:       # stored w, x, y, z; returned as time, x, y, z, w (scipy order)
        return np.array([[keys[k].mTime, keys[k].mValue.x, keys[k].mValue.y, keys[k].mValue.z,
                          keys[k].mValue.w] for k in range(n)])
    return np.array([[keys[k].mTime, keys[k].mValue.x, keys[k].mValue.y, keys[k].mValue.z] for k in range(n)])


def assimp_scene(path: Path) -> dict:
    """What assimp reads from `path`, as numpy: meshes (vertices, bones), nodes, animations."""
    pyassimp, core, ai_bone = _assimp()
    ptr = core._assimp_lib.load(str(path).encode(), pyassimp.postprocess.aiProcess_Triangulate)
    if not ptr:
        raise AssertionError(f"assimp could not import {path}")
    try:
        s = ptr.contents
        meshes = []
        for i in range(s.mNumMeshes):
            m = s.mMeshes[i].contents
            V = np.array([[m.mVertices[k].x, m.mVertices[k].y, m.mVertices[k].z] for k in range(m.mNumVertices)])
            bones = []
            ptrs = ctypes.cast(m.mBones, ctypes.POINTER(ctypes.POINTER(ai_bone)))
            for b in range(m.mNumBones):
                bone = ptrs[b].contents
                w = [(bone.mWeights[k].mVertexId, bone.mWeights[k].mWeight) for k in range(bone.mNumWeights)]
                bones.append({"name": _ai_name(bone.mName), "offset": _ai_matrix(bone.mOffsetMatrix),
                              "ids": np.array([a for a, _ in w], dtype=np.int64),
                              "weights": np.array([x for _, x in w], dtype=np.float64)})
            meshes.append({"V": V, "n_faces": m.mNumFaces, "bones": bones})
        nodes = []

        def walk(node, parent):
            nodes.append({"name": _ai_name(node.mName), "parent": parent,
                          "T": _ai_matrix(node.mTransformation)})
            k = len(nodes) - 1
            for c in range(node.mNumChildren):
                walk(node.mChildren[c].contents, k)

        walk(s.mRootNode.contents, -1)
        animations = []
        for a in range(s.mNumAnimations):
            an = s.mAnimations[a].contents
            channels = []
            for c in range(an.mNumChannels):
                ch = an.mChannels[c].contents
                channels.append({"node": _ai_name(ch.mNodeName),
                                 "pos": _ai_keys(ch.mPositionKeys, ch.mNumPositionKeys),
                                 "rot": _ai_keys(ch.mRotationKeys, ch.mNumRotationKeys, quaternion=True),
                                 "scale": _ai_keys(ch.mScalingKeys, ch.mNumScalingKeys)})
            animations.append({"ticks_per_second": an.mTicksPerSecond, "channels": channels})
        return {"meshes": meshes, "nodes": nodes, "animations": animations}
    finally:
        core._assimp_lib.release(ptr)


def _assimp_key_matrix(channel: dict, k: int) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = Rotation.from_quat(channel["rot"][k, 1:]).as_matrix() * channel["scale"][k, 1:][None, :]
    M[:3, 3] = channel["pos"][k, 1:]
    return M


def assimp_pose(scene: dict, key: int | None = None) -> np.ndarray:
    """``(corners, 3)``: assimp's skinned vertices: node transforms (``key=None``) or animation key `key`."""
    nodes = scene["nodes"]
    index = {n["name"]: i for i, n in enumerate(nodes)}
    local = [n["T"] for n in nodes]
    if key is not None:
        for an in scene["animations"]:
            for ch in an["channels"]:
                local[index[ch["node"]]] = _assimp_key_matrix(ch, key)
    world = []
    for i, n in enumerate(nodes):
        world.append(local[i] if n["parent"] < 0 else world[n["parent"]] @ local[i])
    mesh = scene["meshes"][0]
    Vh = np.c_[mesh["V"], np.ones(len(mesh["V"]))]
    out = np.zeros((len(Vh), 3))
    for b in mesh["bones"]:
        M = world[index[b["name"]]] @ b["offset"]
        out[b["ids"]] += b["weights"][:, None] * (Vh[b["ids"]] @ M.T)[:, :3]
    return out


# ---------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def cesium() -> Character:
    return read_collada(_needs(CESIUM))


@pytest.fixture(scope="module")
def rigged() -> Character:
    return read_collada(_needs(RIGGED))


@pytest.fixture(scope="module")
def synthetic() -> Character:
    return synthetic_character()


@pytest.fixture(scope="module")
def written(tmp_path_factory, synthetic) -> Path:
    path = tmp_path_factory.mktemp("collada") / "synthetic.dae"
    write_collada(path, synthetic)
    return path


@pytest.fixture(scope="module")
def transferred() -> Character:
    """The tube's rig and motion transferred onto a tapered, bent copy: rest orientations, 4 influences."""
    from workbench.model import Landmarks, SurfacePoint
    from workbench.transfer import transfer

    src = synthetic_character()
    V = src.mesh.V.copy()
    y = (V[:, 1] - V[:, 1].min()) / np.ptp(V[:, 1])
    V[:, [0, 2]] *= (1.4 - 0.6 * y)[:, None]
    V[:, 0] += 0.3 * y ** 2 * np.ptp(V[:, 1])
    tgt = src.mesh.with_vertices(V)
    idx = np.linspace(0, src.mesh.n_vertices - 1, 50).astype(int)
    lm = Landmarks([SurfacePoint.at_vertex(src.mesh, int(i)) for i in idx],
                   [SurfacePoint.at_vertex(tgt, int(i)) for i in idx])
    c = transfer(src, tgt, lm, cache=False).character
    assert c.skeleton.rest_rotations is not None and not np.allclose(c.skeleton.rest_rotations, np.eye(3))
    return c


@pytest.fixture(scope="module")
def written_transferred(tmp_path_factory, transferred) -> Path:
    path = tmp_path_factory.mktemp("collada") / "transferred.dae"
    write_collada(path, transferred)
    return path


_WRITTEN = {"synthetic": "written", "cesium": "written_cesium", "transferred": "written_transferred"}


@pytest.fixture(scope="module")
def written_cesium(tmp_path_factory, cesium) -> Path:
    path = tmp_path_factory.mktemp("collada") / "cesium.dae"
    write_collada(path, cesium, meter=collada_unit(CESIUM).meter)
    return path


def _edit(src: Path, dst: Path, old: str, new: str, *, regex: bool = False, count: int = 1) -> Path:
    text = src.read_text()
    edited = re.sub(old, new, text, count=count) if regex else text.replace(old, new, count)
    assert edited != text, f"edit {old!r} matched nothing"
    dst.write_text(edited)
    return dst


def _raises(path: Path, *needles: str, **kwargs) -> WorkbenchError:
    with pytest.raises(WorkbenchError) as info:
        read_collada(path, **kwargs)
    msg = str(info.value)
    assert str(path) in msg
    for n in needles:
        assert n in msg, f"{n!r} not in {msg!r}"
    return info.value


# ============================================================== 1. real files
def test_cesiumman_counts_and_layout(cesium):
    assert cesium.mesh.n_vertices == 2338
    assert cesium.mesh.n_faces == 4672
    assert cesium.skeleton.n_joints == 19
    assert cesium.skin.n_joints == 19 and cesium.skin.max_influences == 8
    assert cesium.skeleton.names[0] == "Skeleton_torso_joint_1"
    assert list(cesium.skeleton.roots) == [0]
    assert {k: len(v) for k, v in cesium.mesh.groups.items()} == {"Cesium_Man-material": 4672}
    assert cesium.motion.n_frames == 49 and cesium.motion.fps == pytest.approx(24)
    # the controller lists the joints in another order than the hierarchy's pre-order
    names = re.search(r'<Name_array id="Armature_Cesium_Man-skin-joints-array"[^>]*>([^<]*)<',
                      CESIUM.read_text()).group(1).split()
    assert sorted(names) == sorted(cesium.skeleton.names) and names != list(cesium.skeleton.names)
    # 19 animations, one per joint: every joint moves
    L = np.einsum("jab,fjbc->fjac", cesium.skeleton.rest_rotations, cesium.motion.rotations)
    assert np.all(np.ptp(L, axis=0).max(axis=(1, 2)) > 1e-3)


def test_riggedsimple_counts(rigged):
    assert rigged.mesh.n_vertices == 96
    assert rigged.skeleton.names == ("Bone", "Bone_001")
    assert list(rigged.skeleton.parents) == [-1, 0]
    # keys at Blender frames 1, 25 and 50 (24 fps): resampled on every frame, keys included
    assert rigged.motion.n_frames == 50 and rigged.motion.fps == pytest.approx(24, rel=1e-6)


def test_z_up_files_become_y_up(cesium):
    height = np.ptp(cesium.mesh.V, axis=0)
    assert np.argmax(height) == 1 and height[1] == pytest.approx(1.50655, rel=1e-6)
    raw = read_collada(CESIUM, up_axis=None)
    assert np.argmax(np.ptp(raw.mesh.V, axis=0)) == 2
    np.testing.assert_allclose(raw.mesh.V @ Z_TO_Y.T, cesium.mesh.V, atol=1e-12)
    np.testing.assert_allclose(pose_mesh(raw) @ Z_TO_Y.T, pose_mesh(cesium), atol=1e-12)
    np.testing.assert_allclose(axis_conversion("Z", "Y"), Z_TO_Y)


@pytest.mark.parametrize("path", [CESIUM, RIGGED], ids=["CesiumMan", "RiggedSimple"])
def test_real_weights_sum_to_one(path):
    c = read_collada(_needs(path))
    np.testing.assert_allclose(np.asarray(c.skin.weights.sum(axis=1)).ravel(), 1.0, atol=1e-12)


@pytest.mark.parametrize("path", [CESIUM, RIGGED], ids=["CesiumMan", "RiggedSimple"])
def test_real_rest_pose_is_bind_pose_and_frame_zero_is_sensible(path):
    c = read_collada(_needs(path))
    size = _size(c.mesh.V)
    rest = pose_mesh(c, motion=Motion.rest(c.skeleton))[0]
    assert np.abs(rest - c.mesh.V).max() < 1e-5 * size
    posed = pose_mesh(c, frames=0)[0]
    diag = np.linalg.norm(np.ptp(posed, axis=0)) / np.linalg.norm(np.ptp(c.mesh.V, axis=0))
    assert 0.7 < diag < 1.3
    assert np.linalg.norm(posed.mean(0) - c.mesh.V.mean(0)) < 0.2 * size


def test_riggedsimple_first_key_is_rest(rigged):
    size = _size(rigged.mesh.V)
    assert np.abs(pose_mesh(rigged, frames=0)[0] - rigged.mesh.V).max() < 1e-5 * size
    assert np.abs(pose_mesh(rigged, frames=24)[0] - rigged.mesh.V).max() > 0.1 * size


@pytest.mark.parametrize("path, frames_keys", [(CESIUM, [(0, 0), (7, 7), (20, 20), (33, 33)]),
                                               (RIGGED, [(0, 0), (24, 1), (49, 2)])],
                         ids=["CesiumMan", "RiggedSimple"])
def test_real_poses_match_assimp(path, frames_keys):
    c = read_collada(_needs(path))
    scene = assimp_scene(path)
    corners = c.mesh.F.ravel()                 # assimp keeps one vertex per face corner
    size = _size(c.mesh.V)
    assert len(scene["meshes"]) == 1
    np.testing.assert_allclose(scene["meshes"][0]["V"] @ Z_TO_Y.T, c.mesh.V[corners], atol=1e-6 * size)
    assert np.abs(assimp_pose(scene) - c.mesh.V[corners]).max() < 1e-5 * size
    posed = pose_mesh(c, frames=[f for f, _ in frames_keys])
    for (f, key), ours in zip(frames_keys, posed):
        assert np.abs(assimp_pose(scene, key) - ours[corners]).max() < 1e-5 * size, f"frame {f}"


# ============================================================== 2. round trips
def _assert_same_character(a: Character, b: Character, rel: float = 1e-9):
    size = _size(a.mesh.V)
    np.testing.assert_allclose(b.mesh.V, a.mesh.V, rtol=0, atol=rel * size)
    np.testing.assert_array_equal(b.mesh.F, a.mesh.F)
    assert b.skeleton.names == a.skeleton.names
    np.testing.assert_array_equal(b.skeleton.parents, a.skeleton.parents)
    np.testing.assert_allclose(b.skeleton.offsets, a.skeleton.offsets, atol=rel * size)
    np.testing.assert_allclose(b.skeleton.rest_rotations, a.skeleton.rest_rotations, atol=rel)
    assert abs(b.skin.weights - a.skin.weights).max() < rel
    np.testing.assert_allclose(b.skin.inverse_bind, a.skin.inverse_bind, atol=rel * max(1, size))
    assert b.motion.n_frames == a.motion.n_frames
    assert b.motion.frame_time == pytest.approx(a.motion.frame_time, rel=1e-12)
    assert np.abs(pose_mesh(b) - pose_mesh(a)).max() < rel * size


def test_round_trip_synthetic(written, synthetic):
    _assert_same_character(synthetic, read_collada(written))


def test_round_trip_cesiumman(written_cesium, cesium):
    _assert_same_character(cesium, read_collada(written_cesium))


def test_written_asset_unit_and_up_axis(written, written_cesium):
    root = etree.parse(str(written)).getroot()
    ns = {"c": collada_io.NAMESPACE}
    unit = root.find("c:asset/c:unit", ns)
    assert (unit.get("name"), unit.get("meter")) == ("decimeter", "0.1")
    assert root.find("c:asset/c:up_axis", ns).text == "Y_UP"
    assert collada_unit(written) == ("decimeter", 0.1)
    assert collada_unit(written_cesium) == ("meter", 1.0)


def test_written_files_validate_against_the_collada_schema(written, written_cesium, written_transferred):
    schema = pytest.importorskip("collada.schema")
    validator = schema.ColladaValidator()
    for path in (written, written_cesium, written_transferred):
        ok = validator.validate(etree.parse(str(path)))
        assert ok, validator.COLLADA_SCHEMA_1_4_1_INSTANCE.error_log.last_error


@pytest.mark.parametrize("which", ["synthetic", "cesium", "transferred"])
def test_pycollada_reads_written_file(which, request):
    collada = pytest.importorskip("collada")
    path = request.getfixturevalue(_WRITTEN[which])
    character = request.getfixturevalue(which)
    doc = collada.Collada(str(path))
    assert len(doc.geometries) == 1
    assert doc.geometries[0].primitives[0].vertex.shape == (character.mesh.n_vertices, 3)
    assert sum(len(p) for p in doc.geometries[0].primitives) == character.mesh.n_faces
    (ctrl,) = doc.controllers
    assert len(ctrl.joint_matrices) == character.skeleton.n_joints
    assert len(ctrl.weights) == character.skin.weights.nnz
    assert len(doc.animations) == character.skeleton.n_joints


@pytest.mark.parametrize("which", ["synthetic", "cesium", "transferred"])
def test_assimp_reads_written_file_and_poses_it_like_us(which, request):
    path = request.getfixturevalue(_WRITTEN[which])
    c = request.getfixturevalue(which)
    scene = assimp_scene(path)
    mesh = scene["meshes"][0]
    corners = c.mesh.F.ravel()
    assert len(mesh["V"]) == len(corners) and mesh["n_faces"] == c.mesh.n_faces
    weighted = {c.skeleton.names[j] for j in np.unique(c.skin.weights.indices)}
    assert {b["name"] for b in mesh["bones"]} == weighted
    sums = np.zeros(len(mesh["V"]))
    for b in mesh["bones"]:
        np.add.at(sums, b["ids"], b["weights"])
    np.testing.assert_allclose(sums, 1.0, atol=1e-6)
    (anim,) = scene["animations"]
    assert sorted(ch["node"] for ch in anim["channels"]) == sorted(c.skeleton.names)
    assert all(len(ch["rot"]) == c.motion.n_frames for ch in anim["channels"])
    # assimp scales the scene to metres through its root node
    meter = collada_unit(path).meter
    np.testing.assert_allclose(scene["nodes"][0]["T"], np.diag([meter, meter, meter, 1.0]), atol=1e-7)
    size = _size(c.mesh.V)
    posed = pose_mesh(c)
    worst = max(np.abs(assimp_pose(scene, f) / meter - posed[f][corners]).max() for f in range(c.motion.n_frames))
    assert worst < 1e-6 * size


def test_round_trip_without_motion_and_with_awkward_names(tmp_path, synthetic):
    names = ["hip joint", "1st:spine", "a/b", "x y", "end"]
    sk = synthetic.skeleton
    odd = Skeleton(names, sk.parents, sk.offsets, end_sites=sk.end_sites, channels=sk.channels)
    c = Character(synthetic.mesh, odd, synthetic.skin, None, name="odd one")
    path = tmp_path / "odd.dae"
    write_collada(path, c, meter=1.0, normals=False)
    text = path.read_text()
    assert "<library_animations" not in text and "NORMAL" not in text
    assert 'name="hip joint"' in text and 'id="hip_joint"' in text and 'sid="_1st_spine"' in text
    back = read_collada(path)
    assert back.motion is None
    assert back.skeleton.names == ("hip_joint", "_1st_spine", "a_b", "x_y", "end")   # sids, Collada's rule
    motion = synthetic.motion
    assert np.abs(pose_mesh(back, motion=motion) - pose_mesh(synthetic)).max() < 1e-12


def test_written_groups_and_precision_option(tmp_path, synthetic):
    n = synthetic.mesh.n_faces
    mesh = Mesh(synthetic.mesh.V, synthetic.mesh.F,
                                groups={"side": np.arange(0, n - 32), "caps": np.arange(n - 32, n)})
    c = Character(mesh, synthetic.skeleton, synthetic.skin, synthetic.motion)
    path = tmp_path / "groups.dae"
    write_collada(path, c, precision=6)
    back = read_collada(path)
    assert {k: v.tolist() for k, v in back.mesh.groups.items()} == {k: v.tolist() for k, v in mesh.groups.items()}
    assert np.abs(pose_mesh(back) - pose_mesh(c)).max() < 1e-5 * _size(mesh.V)


# ================================================= hand-made files: features
def _fmt(M) -> str:
    return " ".join(repr(float(x)) for x in np.ravel(M))


def _T(x, y, z):
    M = np.eye(4)
    M[:3, 3] = [x, y, z]
    return M


def _Rz(deg):
    M = np.eye(4)
    M[:3, :3] = Rotation.from_euler("z", deg, degrees=True).as_matrix()
    return M


ARMATURE = _T(0, 0, 0.5) @ _Rz(90)
HIP_REST = _T(0, 0, 1)
SPINE_REST = _T(0, 0, 1)
TIP_REST = _T(0, 0, 1)
BIND_SHAPE = _T(0, 0, 0.25)


def _handmade(ib_order=("spine", "hip")) -> str:
    """Two weighted joints (listed spine, hip), an unlisted tip, TRS channels, mixed polygons."""
    world = {"hip": ARMATURE @ HIP_REST}
    world["spine"] = world["hip"] @ SPINE_REST
    ib = " ".join(_fmt(np.linalg.inv(world[j])) for j in ib_order)
    return f"""<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="centimeter" meter="0.01"/><up_axis>Z_UP</up_axis></asset>
  <library_geometries>
    <geometry id="g" name="strip"><mesh>
      <source id="pos"><float_array id="pos-a" count="18">0 0 1.5 1 0 1.5 1 0 2 0 0 2 0 0 3 1 0 3</float_array>
        <technique_common><accessor source="#pos-a" count="6" stride="3">
          <param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/>
        </accessor></technique_common></source>
      <vertices id="verts"><input semantic="POSITION" source="#pos"/></vertices>
      <polylist material="cloth" count="1"><input semantic="VERTEX" source="#verts" offset="0"/>
        <vcount>4</vcount><p>0 1 2 3</p></polylist>
      <polygons material="skin" count="1"><input semantic="VERTEX" source="#verts" offset="0"/>
        <p>3 2 5 4</p></polygons>
      <triangles count="1"><input semantic="VERTEX" source="#verts" offset="0"/>
        <input semantic="NORMAL" source="#pos" offset="1"/><p>3 0 5 2 4 1</p></triangles>
    </mesh></geometry>
  </library_geometries>
  <library_controllers>
    <controller id="ctrl"><skin source="#g">
      <bind_shape_matrix>{_fmt(BIND_SHAPE)}</bind_shape_matrix>
      <source id="joints"><Name_array id="joints-a" count="2">{" ".join(ib_order)}</Name_array>
        <technique_common><accessor source="#joints-a" count="2" stride="1"><param name="JOINT" type="name"/>
        </accessor></technique_common></source>
      <source id="ib"><float_array id="ib-a" count="32">{ib}</float_array>
        <technique_common><accessor source="#ib-a" count="2" stride="16"><param name="TRANSFORM" type="float4x4"/>
        </accessor></technique_common></source>
      <source id="w"><float_array id="w-a" count="4">1 0.5 0.25 0.75</float_array>
        <technique_common><accessor source="#w-a" count="4" stride="1"><param name="WEIGHT" type="float"/>
        </accessor></technique_common></source>
      <joints><input semantic="JOINT" source="#joints"/><input semantic="INV_BIND_MATRIX" source="#ib"/></joints>
      <vertex_weights count="6">
        <input semantic="JOINT" source="#joints" offset="0"/><input semantic="WEIGHT" source="#w" offset="1"/>
        <vcount>1 1 2 2 1 1</vcount>
        <v>1 0 1 0 1 1 0 1 1 2 0 3 0 0 0 0</v>
      </vertex_weights>
    </skin></controller>
  </library_controllers>
  <library_animations>
    <animation id="action">
      <animation id="a1">
        <source id="a1-in"><float_array id="a1-in-a" count="3">0 1 1.5</float_array>
          <technique_common><accessor source="#a1-in-a" count="3"><param name="TIME" type="float"/></accessor>
          </technique_common></source>
        <source id="a1-out"><float_array id="a1-out-a" count="3">0 90 45</float_array>
          <technique_common><accessor source="#a1-out-a" count="3"><param name="ANGLE" type="float"/></accessor>
          </technique_common></source>
        <source id="a1-int"><Name_array id="a1-int-a" count="3">LINEAR LINEAR LINEAR</Name_array>
          <technique_common><accessor source="#a1-int-a" count="3"><param name="INTERPOLATION" type="name"/>
          </accessor></technique_common></source>
        <sampler id="a1-s"><input semantic="INPUT" source="#a1-in"/><input semantic="OUTPUT" source="#a1-out"/>
          <input semantic="INTERPOLATION" source="#a1-int"/></sampler>
        <channel source="#a1-s" target="Armature_hip/rotationZ.ANGLE"/>
      </animation>
      <animation id="a2">
        <source id="a2-in"><float_array id="a2-in-a" count="2">0 1.5</float_array>
          <technique_common><accessor source="#a2-in-a" count="2"><param name="TIME" type="float"/></accessor>
          </technique_common></source>
        <source id="a2-out"><float_array id="a2-out-a" count="2">0 3</float_array>
          <technique_common><accessor source="#a2-out-a" count="2"><param name="X" type="float"/></accessor>
          </technique_common></source>
        <source id="a2-int"><Name_array id="a2-int-a" count="2">STEP STEP</Name_array>
          <technique_common><accessor source="#a2-int-a" count="2"><param name="INTERPOLATION" type="name"/>
          </accessor></technique_common></source>
        <sampler id="a2-s"><input semantic="INPUT" source="#a2-in"/><input semantic="OUTPUT" source="#a2-out"/>
          <input semantic="INTERPOLATION" source="#a2-int"/></sampler>
        <channel source="#a2-s" target="Armature_hip/location.X"/>
      </animation>
    </animation>
  </library_animations>
  <library_visual_scenes>
    <visual_scene id="Scene">
      <node id="Armature" name="Armature" type="NODE">
        <translate sid="location">0 0 0.5</translate><rotate sid="rotationZ">0 0 1 90</rotate>
        <scale sid="scale">1 1 1</scale>
        <node id="Armature_hip" name="hip" sid="hip" type="JOINT">
          <translate sid="location">0 0 1</translate>
          <rotate sid="rotationZ">0 0 1 0</rotate><rotate sid="rotationX">1 0 0 0</rotate>
          <node id="Armature_spine" name="spine" sid="spine" type="JOINT">
            <matrix sid="transform">{_fmt(SPINE_REST)}</matrix>
            <node id="Armature_tip" name="tip" sid="tip" type="JOINT"><translate>0 0 1</translate></node>
          </node>
        </node>
      </node>
      <node id="holder" type="NODE"><translate>5 5 5</translate>
        <instance_controller url="#ctrl"><skeleton>#Armature_hip</skeleton></instance_controller>
      </node>
    </visual_scene>
  </library_visual_scenes>
  <scene><instance_visual_scene url="#Scene"/></scene>
</COLLADA>
"""


@pytest.fixture()
def handmade(tmp_path) -> Path:
    path = tmp_path / "handmade.dae"
    path.write_text(_handmade())
    return path


def _expected_handmade_worlds(angle, x):
    """``(F, 3, 4, 4)``: hip, spine, tip world transforms computed by hand (file axes)."""
    out = []
    for a, dx in zip(angle, x):
        hip = ARMATURE @ _T(dx, 0, 1) @ _Rz(a)
        spine = hip @ SPINE_REST
        out.append([hip, spine, spine @ TIP_REST])
    return np.array(out)


def test_handmade_geometry_groups_and_skin(handmade):
    c = read_collada(handmade, up_axis=None)
    np.testing.assert_array_equal(c.mesh.F, [[0, 1, 2], [0, 2, 3], [3, 2, 5], [3, 5, 4], [3, 5, 4]])
    assert {k: v.tolist() for k, v in c.mesh.groups.items()} == {"cloth": [0, 1], "skin": [2, 3]}
    assert c.skeleton.names == ("hip", "spine", "tip")           # pre-order, controller order was spine, hip
    assert list(c.skeleton.parents) == [-1, 0, 1]
    # the armature's transform is folded into the root; the holder's translate is ignored
    np.testing.assert_allclose(rest_world_transforms(c.skeleton), _expected_handmade_worlds([0], [0])[0],
                               atol=1e-12)
    W = c.skin.dense()
    np.testing.assert_allclose(W, [[1, 0, 0], [1, 0, 0], [0.5, 0.5, 0], [0.25, 0.75, 0], [0, 1, 0], [0, 1, 0]])
    assert c.skin.max_influences == 2
    np.testing.assert_allclose(c.skin.bind_shape, BIND_SHAPE)
    # the unlisted tip: zero weights, inverse bind = inverse rest world
    np.testing.assert_allclose(c.skin.inverse_bind[2], np.linalg.inv(rest_world_transforms(c.skeleton)[2]),
                               atol=1e-12)
    rest = pose_mesh(c, motion=Motion.rest(c.skeleton))[0]
    np.testing.assert_allclose(rest, c.mesh.V + [0, 0, 0.25], atol=1e-12)


def test_handmade_trs_channels_resampled_and_posed(handmade):
    c = read_collada(handmade, up_axis=None)
    # keys at 0, 1, 1.5 s: every key on a frame at 0.5 s spacing
    assert c.motion.n_frames == 4 and c.motion.frame_time == pytest.approx(0.5)
    angle, x = [0, 45, 90, 45], [0, 0, 0, 3]                    # linear ANGLE, STEP location.X
    expected = _expected_handmade_worlds(angle, x)
    np.testing.assert_allclose(forward_kinematics(c.skeleton, c.motion), expected, atol=1e-12)
    W = c.skin.dense()
    Vh = np.c_[c.mesh.V, np.ones(6)]
    IB = c.skin.inverse_bind
    for f in range(4):
        hand = sum(W[:, j, None] * (Vh @ (expected[f, j] @ IB[j] @ BIND_SHAPE).T)[:, :3] for j in range(3))
        np.testing.assert_allclose(pose_mesh(c, frames=f)[0], hand, atol=1e-12)


def test_handmade_fps_option_and_axis_conversion(handmade):
    c = read_collada(handmade, up_axis=None, fps=4)
    assert c.motion.n_frames == 7
    expected = _expected_handmade_worlds([0, 22.5, 45, 67.5, 90, 67.5, 45], [0, 0, 0, 0, 0, 0, 3])
    np.testing.assert_allclose(forward_kinematics(c.skeleton, c.motion), expected, atol=1e-12)
    y = read_collada(handmade, fps=4)
    C4 = np.eye(4)
    C4[:3, :3] = Z_TO_Y
    np.testing.assert_allclose(forward_kinematics(y.skeleton, y.motion), C4 @ expected @ C4.T, atol=1e-12)
    np.testing.assert_allclose(pose_mesh(y), pose_mesh(c) @ Z_TO_Y.T, atol=1e-12)
    assert collada_unit(handmade) == ("centimeter", 0.01)


def test_handmade_animated_ancestor_is_folded_and_other_nodes_ignored(handmade, tmp_path):
    path = _edit(handmade, tmp_path / "ancestor.dae", 'target="Armature_hip/location.X"',
                 'target="Armature/location.X"')
    c = read_collada(path, up_axis=None)
    for f, (a, x) in enumerate(zip([0, 45, 90, 45], [0, 0, 0, 3])):
        hip = _T(x, 0, 0.5) @ _Rz(90) @ HIP_REST @ _Rz(a)
        np.testing.assert_allclose(forward_kinematics(c.skeleton, c.motion)[f, 0], hip, atol=1e-12)
    other = _edit(handmade, tmp_path / "other.dae", 'target="Armature_hip/location.X"', 'target="holder/x.X"')
    assert read_collada(other).motion.n_frames == 4
    missing = _edit(handmade, tmp_path / "missing.dae", 'target="Armature_hip/location.X"', 'target="nobody/x.X"')
    _raises(missing, '<channel source="#a2-s"', "no element with id 'nobody'")
    wrong = _edit(handmade, tmp_path / "wrong.dae", 'target="Armature_hip/location.X"', 'target="Armature_hip/loc.X"')
    _raises(wrong, '<channel source="#a2-s"', "no transform with sid 'loc'")


def test_handmade_without_skeleton_element_reads_the_same(handmade, tmp_path):
    path = _edit(handmade, tmp_path / "noskel.dae", "<skeleton>#Armature_hip</skeleton>", "")
    a, b = read_collada(handmade), read_collada(path)
    assert a.skeleton.names == b.skeleton.names
    np.testing.assert_allclose(pose_mesh(a), pose_mesh(b), atol=1e-12)


def test_handmade_name_array_of_ids_and_idref_array(handmade, tmp_path):
    ids = _edit(handmade, tmp_path / "ids.dae", ">spine hip</Name_array>", ">Armature_spine Armature_hip</Name_array>")
    c = read_collada(ids)
    assert c.skeleton.names[:2] == ("Armature_hip", "Armature_spine")
    text = ids.read_text().replace("<Name_array id=\"joints-a\"", "<IDREF_array id=\"joints-a\"", 1)
    text = text.replace("Armature_hip</Name_array>", "Armature_hip</IDREF_array>", 1)
    (tmp_path / "idref.dae").write_text(text)
    d = read_collada(tmp_path / "idref.dae")
    np.testing.assert_allclose(pose_mesh(c), pose_mesh(d), atol=1e-12)


def test_handmade_scale_on_a_joint_path_is_refused(handmade, tmp_path):
    path = _edit(handmade, tmp_path / "scaled.dae", '<scale sid="scale">1 1 1</scale>', '<scale sid="scale">2 2 2</scale>')
    _raises(path, '<node id="Armature"', "scale", "rigid")


def test_handmade_bezier_is_refused(handmade, tmp_path):
    path = _edit(handmade, tmp_path / "bezier.dae", "STEP STEP", "BEZIER BEZIER")
    _raises(path, "<Name_array", "BEZIER")


def test_handmade_missing_controller_joint(handmade, tmp_path):
    path = _edit(handmade, tmp_path / "missing.dae", ">spine hip</Name_array>", ">spine knee</Name_array>")
    _raises(path, "<Name_array", "'knee'", "skeleton roots")


# ============================================================ 3. bad input
def test_bad_joint_index(written, tmp_path):
    path = _edit(written, tmp_path / "bad.dae", r"<v>(\d+) ", r"<v>7 ", regex=True)
    _raises(path, "<v>", "weights for a joint that does not exist", "refers to joint 7", "entry 0")


def test_bad_weight_sum(written, tmp_path):
    path = _edit(written, tmp_path / "bad.dae", r'(-weights-array" count="\d+">)([^ ]+) ', r"\g<1>0.5 ", regex=True)
    err = _raises(path, "<vertex_weights", "weights of vertex 0 sum to 0.5", "expected 1")
    assert err.where.startswith("<vertex_weights")


def test_bad_weight_sum_normalize_is_an_explicit_logged_repair(written, tmp_path, caplog):
    path = _edit(written, tmp_path / "bad.dae", r'(-weights-array" count="\d+">)([^ ]+) ', r"\g<1>0.5 ", regex=True)
    with caplog.at_level(logging.WARNING, logger="workbench.io.collada"):
        c = read_collada(path, normalize=True)
    assert "normalising the weights of 1 vertices" in caplog.text
    np.testing.assert_allclose(np.asarray(c.skin.weights.sum(axis=1)).ravel(), 1.0)


def test_bad_no_skin(written, tmp_path):
    text = written.read_text()
    text = re.sub(r"<library_controllers>.*</library_controllers>", "", text, flags=re.S)
    text = re.sub(r"<instance_controller.*</instance_controller>", "", text, flags=re.S)
    (tmp_path / "noskin.dae").write_text(text)
    _raises(tmp_path / "noskin.dae", "no skin controller: expected a rigged character")


def test_bad_malformed_xml(written, tmp_path):
    path = _edit(written, tmp_path / "bad.dae", "</vertices>", "</vertice>")
    err = _raises(path, "malformed XML")
    assert err.where.startswith("line ")
    (tmp_path / "empty.dae").write_text("")
    _raises(tmp_path / "empty.dae", "malformed XML")
    (tmp_path / "other.dae").write_text("<html/>")
    _raises(tmp_path / "other.dae", "expected a <COLLADA> root element")


def test_bad_vcount_too_short(written, tmp_path):
    path = _edit(written, tmp_path / "bad.dae", r"(<vcount>[^<]*) \d+</vcount>", r"\1</vcount>", regex=True)
    _raises(path, "<vcount>", "expected 274 entries (one per vertex), got 273")


def test_bad_missing_source(written, tmp_path):
    path = _edit(written, tmp_path / "bad.dae", 'semantic="WEIGHT" source="#', 'semantic="WEIGHT" source="#nope')
    _raises(path, '<input source="#nope', "names no element with id 'nope", "missing element")


def test_bad_v_truncated(written, tmp_path):
    path = _edit(written, tmp_path / "bad.dae", r" \d+ \d+</v>", "</v>", regex=True)
    _raises(path, "<v>", "indices", "got")


def test_bad_face_index_and_missing_file(written, tmp_path):
    path = _edit(written, tmp_path / "bad.dae", r"<p>\d+ ", "<p>9999 ", regex=True)
    _raises(path, "<p>", "refers to vertex 9999", "[0, 274)")
    _raises(tmp_path / "nothing.dae", "no such file")


def test_bad_controller_choice(written, tmp_path):
    with pytest.raises(WorkbenchError, match="no skin controller with id 'nope'"):
        read_collada(written, controller="nope")
    with pytest.raises(WorkbenchError, match="up_axis"):
        read_collada(written, up_axis="W")


_NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e-?\d+)?")


@pytest.fixture(scope="module")
def small_text(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("fuzz") / "small.dae"
    write_collada(path, synthetic_character(n_frames=3, rings=5, segments=6))
    return path.read_text()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_corruptions_raise_workbench_error_or_read(data, small_text, tmp_path_factory):
    text = small_text
    kind = data.draw(st.sampled_from(["delete", "number", "truncate"]))
    if kind == "delete":
        a = data.draw(st.integers(0, len(text) - 1))
        b = data.draw(st.integers(a + 1, min(len(text), a + 300)))
        bad = text[:a] + text[b:]
    elif kind == "number":
        spans = [m.span() for m in _NUMBER.finditer(text)]
        a, b = spans[data.draw(st.integers(0, len(spans) - 1))]
        junk = data.draw(st.sampled_from(["x", "-1", "1e999", "99999999999999999999", "nan", "", "0",
                                          "-0.5", "3.5", "100000", "<", "&amp;", "1.2.3"]))
        bad = text[:a] + junk + text[b:]
    else:
        bad = text[:data.draw(st.integers(0, len(text) - 1))]
    path = tmp_path_factory.getbasetemp() / "corrupt.dae"
    path.write_text(bad)
    logging.disable(logging.WARNING)
    try:
        result = read_collada(path)
    except WorkbenchError as exc:
        assert str(path) in str(exc)
    else:
        assert isinstance(result, Character)
    finally:
        logging.disable(logging.NOTSET)


# ================================================= 4. inputs kept, outputs atomic
def _fingerprint(path: Path):
    st_ = path.stat()
    return hashlib.sha256(path.read_bytes()).hexdigest(), st_.st_mtime_ns, st_.st_size


def test_read_never_modifies_the_input(written, tmp_path):
    paths = [written] + [p for p in (CESIUM, RIGGED) if p.exists()]
    ro = tmp_path / "readonly.dae"
    ro.write_bytes(written.read_bytes())
    ro.chmod(0o444)
    paths.append(ro)
    for p in paths:
        before = _fingerprint(p)
        read_collada(p)
        assert _fingerprint(p) == before
    assert sorted(os.listdir(tmp_path)) == ["readonly.dae"]


def test_write_is_atomic(tmp_path, synthetic, monkeypatch):
    target = tmp_path / "out.dae"

    def fail(*args, **kwargs):
        raise OSError("disk full")

    with monkeypatch.context() as m:
        m.setattr(os, "fsync", fail)
        with pytest.raises(OSError, match="disk full"):
            write_collada(target, synthetic)
    assert os.listdir(tmp_path) == []
    write_collada(target, synthetic)
    before = _fingerprint(target)
    calls = {"n": 0}
    real = collada_io._numbers

    def fail_later(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > 5:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(collada_io, "_numbers", fail_later)
        with pytest.raises(KeyboardInterrupt):
            write_collada(target, synthetic.with_motion(None))
    assert _fingerprint(target) == before
    assert os.listdir(tmp_path) == ["out.dae"]


def test_write_rejects_bad_arguments(tmp_path, synthetic):
    with pytest.raises(WorkbenchError, match="expected a Character"):
        write_collada(tmp_path / "x.dae", synthetic.mesh)
    with pytest.raises(WorkbenchError, match="meter"):
        write_collada(tmp_path / "x.dae", synthetic, meter=0)
    with pytest.raises(WorkbenchError, match="up_axis"):
        write_collada(tmp_path / "x.dae", synthetic, up_axis="y")
    assert os.listdir(tmp_path) == []
