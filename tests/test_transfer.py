"""workbench.transfer: the whole chain on the synthetic tube (fast) and the saved folder."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench import WorkbenchError
from workbench.assets.synthetic import synthetic_character
from workbench.io.bvh import read_bvh
from workbench.io.collada import read_collada
from workbench.io.obj import read_obj
from workbench.model import Landmarks, SurfacePoint
from workbench.skinning import joint_positions, pose_mesh
from workbench.transfer import transfer


def _moved(seed=0):
    src = synthetic_character()
    rng = np.random.default_rng(seed)
    R = Rotation.from_euler("yxz", rng.uniform(-40, 40, 3), degrees=True).as_matrix()
    s, t = 1.3, np.array([0.5, -0.2, 2.0])
    tgt = src.mesh.with_vertices(s * src.mesh.V @ R.T + t)
    idx = rng.choice(src.mesh.n_vertices, 50, replace=False)
    lm = Landmarks([SurfacePoint.at_vertex(src.mesh, int(i)) for i in idx],
                   [SurfacePoint.at_vertex(tgt, int(i)) for i in idx])
    return src, tgt, lm, s, R, t


def test_similar_target_gets_the_moved_rig_and_the_same_motion(tmp_path):
    src, tgt, lm, s, R, t = _moved()
    r = transfer(src, tgt, lm, cache=tmp_path, root_turn="full")
    size = np.ptp(tgt.V, axis=0).max()
    assert np.abs(r.new_source.V - tgt.V).max() < 1e-3 * size
    J = joint_positions(r.skeleton)
    assert np.abs(J - (s * joint_positions(src.skeleton) @ R.T + t)).max() < 2e-3 * size
    assert np.allclose(r.orientation.corrections, R, atol=2e-3)
    assert r.root_scale == pytest.approx(s, rel=2e-3)
    # weights: same topology, so each vertex keeps its own (limited to 4)
    assert np.abs(r.skin.dense() - src.skin.limited(4).dense()).max() < 1e-3
    P_src, P_tgt = pose_mesh(src), pose_mesh(r.character)
    assert np.abs(P_tgt - (s * P_src @ R.T + t)).max() < 5e-3 * size
    assert set(r.timings.stage) >= {"alignment", "fitting", "joints", "orientation", "motion", "skin"}


def test_root_translation_turns_with_the_heading_by_default(tmp_path):
    src, tgt, lm, s, R, t = _moved()
    r = transfer(src, tgt, lm, cache=tmp_path)
    H = r.root_turn
    assert np.allclose(H[1], [0, 1, 0], atol=1e-9) and np.allclose(H @ H.T, np.eye(3))
    # the heading is the turn about the vertical closest to the alignment's R
    from workbench.stages.retarget import heading_of
    assert np.allclose(H, heading_of(r.correspondence.alignment.transform.R))
    assert np.trace(H.T @ R) > max(np.trace(heading_of(np.eye(3)).T @ R), 1.0)
    d_src = src.motion.translations[:, 0] - src.skeleton.offsets[0]
    d_tgt = r.motion.translations[:, 0] - r.skeleton.offsets[0]
    assert np.allclose(d_tgt, r.root_scale * d_src @ H.T, atol=1e-9)
    none = transfer(src, tgt, lm, cache=tmp_path, root_turn="none")
    assert np.allclose(none.motion.translations[:, 0] - none.skeleton.offsets[0], none.root_scale * d_src)


def test_result_is_cached_and_inputs_untouched(tmp_path):
    src, tgt, lm, *_ = _moved(1)
    V0, W0 = src.mesh.V.copy(), src.skin.dense().copy()
    transfer(src, tgt, lm, cache=tmp_path)
    r2 = transfer(src, tgt, lm, cache=tmp_path)
    assert r2.timings.set_index("stage").loc[["joints", "orientation", "skin", "fitting"], "cached"].all()
    assert np.array_equal(src.mesh.V, V0) and np.array_equal(src.skin.dense(), W0)


def test_skin_methods_and_params_are_routed(tmp_path):
    src, tgt, lm, *_ = _moved(2)
    r = transfer(src, tgt, lm, cache=tmp_path, method="inpainting", mode="none", max_influences=2, w2=1e-3)
    assert r.skin.max_influences == 2 and r.skin.influences().max() <= 2
    assert np.allclose(r.orientation.corrections, np.eye(3))
    assert r.skin_transfer.matched is not None and r.skin_transfer.matched.all()
    with pytest.raises(WorkbenchError, match="unknown parameter"):
        transfer(src, tgt, lm, cache=False, nonsense=1)


def test_bad_inputs(tmp_path):
    src, tgt, lm, *_ = _moved(3)
    with pytest.raises(WorkbenchError, match="Character"):
        transfer(src.mesh, tgt, lm, cache=False)
    with pytest.raises(WorkbenchError, match="Mesh"):
        transfer(src, "target.obj", lm, cache=False)
    with pytest.raises(WorkbenchError, match="method"):
        transfer(src, tgt, lm, cache=False, method="nearest")


def test_save_writes_a_complete_folder_atomically(tmp_path):
    src, tgt, lm, *_ = _moved(4)
    r = transfer(src, tgt, lm, cache=tmp_path / "cache")
    out = tmp_path / "out"
    paths = r.save(out)
    assert {p.name for p in out.iterdir()} == {"character.dae", "character.bvh", "character.obj",
                                                "new_source.obj", "landmarks.json", "report.json"}
    c = read_collada(paths["dae"])
    assert c.mesh.n_vertices == tgt.n_vertices and c.skeleton.n_joints == src.skeleton.n_joints
    assert c.motion.n_frames == src.motion.n_frames
    assert np.abs(pose_mesh(c) - pose_mesh(r.character)).max() < 1e-6 * np.ptp(tgt.V)
    sk, mo = read_bvh(paths["bvh"])
    joints = [n for n, e in zip(r.skeleton.names, r.skeleton.end_sites) if not e]
    assert [n for n, e in zip(sk.names, sk.end_sites) if not e] == joints and mo.n_frames == src.motion.n_frames
    assert np.allclose(joint_positions(sk, mo), joint_positions(r.skeleton, r.motion), atol=1e-4)
    assert read_obj(paths["new_source"]).n_vertices == src.mesh.n_vertices
    rep = json.loads(paths["report"].read_text())
    assert rep["target_vertices"] == tgt.n_vertices and rep["joints"] == 5 and "fitting" in rep["seconds"]
    # a second save into the non-empty folder is refused, then allowed with overwrite
    with pytest.raises(WorkbenchError, match="not empty"):
        r.save(out)
    r.save(out, overwrite=True)
    # an input inside the folder is never overwritten
    inp = out / "character.obj"
    before = inp.read_bytes()
    with pytest.raises(WorkbenchError, match="holds an input"):
        r.save(out, overwrite=True, inputs=[inp])
    assert inp.read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


# ------------------------------------------------------------------ bad input
def _written_source(tmp_path):
    from workbench.io.collada import write_collada
    src = synthetic_character()
    path = tmp_path / "src.dae"
    write_collada(path, src)
    return src, path


def test_source_without_skin_is_an_error(tmp_path):
    import re
    from workbench.io import load_source
    _, path = _written_source(tmp_path)
    text = path.read_text()
    geom = re.search(r'<geometry id="([^"]+)"', text).group(1)
    text = re.sub(r"<library_controllers>.*</library_controllers>", "", text, flags=re.S)
    text = re.sub(r"<instance_controller.*?</instance_controller>", f'<instance_geometry url="#{geom}"/>', text,
                  flags=re.S)
    bad = tmp_path / "noskin.dae"
    bad.write_text(text)
    with pytest.raises(WorkbenchError, match="no skin controller") as info:
        load_source(bad)
    assert "noskin.dae" in str(info.value)


def test_weights_of_a_missing_joint_are_an_error(tmp_path):
    from workbench.io import load_source
    _, path = _written_source(tmp_path)
    text = path.read_text()
    bad = tmp_path / "missing.dae"
    bad.write_text(text.replace(">root lower middle upper upper_end<", ">root lower middle nobody upper_end<", 1))
    with pytest.raises(WorkbenchError, match="nobody") as info:
        load_source(bad)
    assert "missing.dae" in str(info.value)


def test_bvh_skeleton_must_cover_the_weighted_joints_and_motion_needs_frames(tmp_path):
    from workbench.io import load_source
    from workbench.io.bvh import write_bvh
    src, path = _written_source(tmp_path)
    bvh = tmp_path / "src.bvh"
    write_bvh(bvh, src.skeleton, src.motion)
    c = load_source(path, skeleton=bvh)          # matching names: fine
    assert c.skeleton.n_joints == src.skeleton.n_joints and c.motion.n_frames == src.motion.n_frames
    renamed = tmp_path / "renamed.bvh"
    renamed.write_text(bvh.read_text().replace("JOINT middle", "JOINT centre"))
    with pytest.raises(WorkbenchError, match="middle") as info:
        load_source(path, skeleton=renamed)
    assert "renamed.bvh" in str(info.value)
    empty = tmp_path / "empty.bvh"
    text = bvh.read_text()
    empty.write_text(text[:text.index("Frames:")] + "Frames: 0\nFrame Time: 0.0333333\n")
    with pytest.raises(WorkbenchError, match="positive number of frames"):
        load_source(path, motion=empty)


def test_target_with_a_hole_and_a_second_component_is_rigged(tmp_path, caplog):
    import logging
    from workbench.model import Mesh
    src, tgt, lm, *_ = _moved(5)
    keep = np.ones(tgt.n_faces, bool)
    keep[[10, 11, 12]] = False                     # a hole
    box = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]) * 0.1 + tgt.V.max(axis=0) + 0.5
    V = np.vstack([tgt.V, box])
    n = tgt.n_vertices
    F = np.vstack([tgt.F[keep], n + np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])])
    holed = Mesh(V, F, name="holed")
    lm2 = Landmarks(lm.source, [SurfacePoint.at_vertex(holed, int(tgt.F[p.face][np.argmax(p.barycentric)]))
                                for p in lm.target])
    with caplog.at_level(logging.INFO, logger="workbench.pipeline"):
        r = transfer(src, holed, lm2, cache=tmp_path)
    assert "2 components" in caplog.text
    assert r.skin.n_vertices == holed.n_vertices and np.all(np.isfinite(r.skin.dense()))
    assert np.allclose(r.skin.dense().sum(axis=1), 1)


def test_a_source_s_flat_and_duplicate_faces_and_stray_vertex_are_dropped_with_its_skin_row(caplog):
    import dataclasses
    import logging

    import scipy.sparse as sp
    from workbench.model import Mesh
    src, tgt, lm, *_ = _moved(3)
    V, F, n, m = src.mesh.V, src.mesh.F, src.mesh.n_vertices, src.mesh.n_faces
    k = lm.source[7].face
    # a flat face on pair 7's face's first edge, a copy of face 3 (turned), and a vertex on no face
    worn_mesh = Mesh(np.vstack([V, [[5.0, 5.0, 5.0]]]), np.vstack([F, [[F[k, 0], F[k, 1], F[k, 0]]], F[3, [1, 2, 0]]]))
    W = sp.vstack([src.skin.weights, src.skin.weights[:1]]).tocsr()
    worn = dataclasses.replace(src, mesh=worn_mesh, skin=dataclasses.replace(src.skin, weights=W))
    on_worn = list(lm.source)
    on_worn[7] = SurfacePoint(m, [0.3, 0.7, 0.0])          # on the flat face: 0.3 F[k, 0] + 0.7 F[k, 1]
    with caplog.at_level(logging.INFO, logger="workbench.geometry.checks"):
        r = transfer(worn, tgt, Landmarks(on_worn, lm.target), cache=False)
    assert "source mesh: dropped 1 zero-area and 1 duplicate faces" in caplog.text
    assert "source mesh: dropped 1 unreferenced vertices (the first is vertex %d)" % n in caplog.text
    c = r.correspondence
    assert np.array_equal(c.source_face_map, np.arange(m)) and np.array_equal(c.source_vertex_map, np.arange(n))
    assert np.array_equal(r.source.mesh.F, F) and np.array_equal(r.source.mesh.V, src.mesh.V)
    assert (r.source.skin.weights != src.skin.weights).nnz == 0
    # pair 7 kept its position, on a face of the source as used
    assert np.allclose(c.landmarks.source[7].position(src.mesh), SurfacePoint(m, [0.3, 0.7, 0.0]).position(worn_mesh))
    # and everything is what the source without the defects gives with those pairs
    clean = transfer(src, tgt, c.landmarks, cache=False)
    assert clean.correspondence.source_face_map is None and clean.correspondence.source_vertex_map is None
    assert np.array_equal(r.new_source.V, clean.new_source.V)
    assert np.array_equal(joint_positions(r.skeleton), joint_positions(clean.skeleton))
    assert (r.skin.weights != clean.skin.weights).nnz == 0
    # a correspondence of the worn source carries over; one of another source does not
    again = transfer(worn, tgt, correspondence=c, cache=False)
    assert (again.skin.weights != r.skin.weights).nnz == 0
    with pytest.raises(WorkbenchError, match="for another source"):
        transfer(src, tgt, correspondence=dataclasses.replace(c, source_vertex_map=np.arange(n + 1)), cache=False)
    from workbench.transfer import TransferPipeline
    with pytest.raises(WorkbenchError, match=f"new source has {n} vertices, the source {n + 1} .*TransferResult.source"):
        TransferPipeline(cache=False).rig(worn, tgt, c.new_source)
    assert TransferPipeline(cache=False).rig(r.source, tgt, c.new_source)["skin"].n_vertices == tgt.n_vertices


def test_a_cmu_clip_plays_on_makehuman_cmu_rig_by_bone_directions(tmp_path, caplog):
    import logging
    from workbench.assets.makehuman import Shape, load_character
    from workbench.experiments.characters import default_testdata
    from workbench.io import load_source
    from workbench.io.bvh import read_bvh
    from workbench.io.collada import write_collada
    from workbench.skinning import joint_positions
    clip = default_testdata() / "cmu_01_01.bvh"
    if not clip.is_file():
        pytest.skip(f"{clip} is absent (the shared testdata folder is only present on CI)")
    path = tmp_path / "cmu_mb.dae"
    write_collada(path, load_character("cmu_mb", shape=Shape()))
    with caplog.at_level(logging.INFO, logger="workbench.stages.retarget"):
        c = load_source(path, motion=clip)
    # CMU's finger chains are named otherwise: they keep their rest pose on the hands
    assert "at rest relative to their parents: LeftHandFinger1, RightHandFinger1" in caplog.text
    assert c.motion.n_frames == 2752 and c.motion.name == "cmu_01_01"
    sk, mo = read_bvh(clip)
    P, Pc = joint_positions(c.skeleton, c.motion), joint_positions(sk, mo)
    names = list(sk.names)
    for bone in ("LeftUpLeg", "LeftLeg", "RightLeg", "LeftArm", "RightForeArm", "Neck1"):
        j = c.skeleton.index(bone)
        kid = int(c.skeleton.children(j)[0])
        u = P[:, kid] - P[:, j]
        v = Pc[:, names.index(c.skeleton.names[kid])] - Pc[:, names.index(bone)]
        cos = (u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.5, bone   # the clip and the body face alike
    # the clip starts in a T-pose, which the body (resting in an A-pose) takes: arms level
    arm = P[0, c.skeleton.index("LeftHand")] - P[0, c.skeleton.index("LeftArm")]
    assert abs(arm[1]) < 0.15 * np.linalg.norm(arm)
    # the same skeleton's own BVH still plays as local rotations (no adaptation, nothing logged)
    from workbench.io.bvh import write_bvh
    own = tmp_path / "own.bvh"
    src = load_character("cmu_mb", shape=Shape(), motion=None)
    from workbench.assets.motions import generate_motion
    walk = generate_motion(src.skeleton, "walk", n_frames=5)
    write_bvh(own, src.skeleton, walk)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="workbench.stages.retarget"):
        d = load_source(path, motion=own)
    assert "bone directions" not in caplog.text
    np.testing.assert_allclose(joint_positions(d.skeleton, d.motion), joint_positions(src.skeleton, walk), atol=1e-4)


@pytest.mark.parametrize("rig", ["default", "game_engine", "mixamo"])
def test_a_cmu_clip_plays_on_other_rigs_by_their_body_parts(rig):
    """MakeHuman's own names (upperleg01.L), a game rig's (thigh_l, under a floor Root), Mixamo's prefixed
    ones: the body parts pair them with CMU's, and the limbs point where the clip's do."""
    from workbench.assets.makehuman import Shape, load_character
    from workbench.assets.motions import find_roles
    from workbench.experiments.characters import default_testdata
    from workbench.io.bvh import read_bvh
    from workbench.skinning import joint_positions
    from workbench.stages.retarget import adapt_motion
    clip = default_testdata() / "cmu_01_01.bvh"
    if not clip.is_file():
        pytest.skip(f"{clip} is absent (the shared testdata folder is only present on CI)")
    sk, mo = read_bvh(clip)
    mo = mo.frames(slice(0, 2752, 8))
    body = load_character(rig, shape=Shape()).skeleton
    a = adapt_motion(body, sk, mo)
    P, Pc = joint_positions(body, a), joint_positions(sk, mo)
    roles, roles_c = find_roles(body), find_roles(sk)
    for top, low in (("upper_leg.L", "lower_leg.L"), ("lower_leg.R", "foot.R"), ("upper_arm.L", "lower_arm.L"),
                     ("lower_arm.R", "hand.R")):
        u = P[:, roles[low]] - P[:, roles[top]]
        v = Pc[:, roles_c[low]] - Pc[:, roles_c[top]]
        cos = (u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.5, (rig, low)
    pelvis = roles["pelvis"]
    assert np.ptp(P[:, pelvis, 2]) > 1.5 * np.ptp(joint_positions(body)[:, 1])   # three hops forward and back
