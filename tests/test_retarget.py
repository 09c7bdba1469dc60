"""Motion retargeting onto a transferred skeleton: scale, frame rotation, checks, and the convention end to end."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from workbench import WorkbenchError
from workbench.assets.motions import generate_motion
from workbench.assets.synthetic import synthetic_character
from workbench.model import Motion, Skeleton, Skin
from workbench.skinning import (forward_kinematics, joint_positions, linear_blend_skinning, rest_inverse_bind,
                                turned_motion)
from workbench.stages.orientation import transferred_skeleton
from workbench.stages.retarget import leg_length, retarget_motion, root_scale

Q = Rotation.from_euler("zyx", [40, -25, 60], degrees=True).as_matrix()


def _humanoid():
    """A small rig with MakeHuman default-rig names (so the legs are recognised); the pelvis is not at the origin."""
    names, parents, offsets, ends = [], [], [], []

    def add(name, parent, offset, end=False):
        names.append(name)
        parents.append(-1 if parent is None else names.index(parent))
        offsets.append(offset)
        ends.append(end)

    add("root", None, [0.0, 9.0, 0.3])
    add("spine05", "root", [0, 1.0, 0])
    add("spine03", "spine05", [0, 1.5, 0.1])
    add("neck01", "spine03", [0, 2.0, 0])
    add("head", "neck01", [0, 0.8, 0.1])
    add("head_end", "head", [0, 1.5, 0], True)
    for side, x in (("L", 1.0), ("R", -1.0)):
        add(f"upperleg01.{side}", "root", [x, -0.5, 0])
        add(f"lowerleg01.{side}", f"upperleg01.{side}", [0.1 * x, -4.0, 0.1])
        add(f"foot.{side}", f"lowerleg01.{side}", [0, -4.2, -0.2])
        add(f"toe_end.{side}", f"foot.{side}", [0, -0.3, 1.2], True)
        add(f"upperarm01.{side}", "spine03", [1.5 * x, 1.8, 0])
        add(f"lowerarm01.{side}", f"upperarm01.{side}", [2.5 * x, -1.5, 0])
        add(f"wrist.{side}", f"lowerarm01.{side}", [2.2 * x, -1.3, 0.1])
    return Skeleton(names, parents, offsets, end_sites=ends)


@pytest.fixture(scope="module")
def humanoid():
    skel = _humanoid()
    return skel, generate_motion(skel, "walk", n_frames=20)


@pytest.fixture(scope="module")
def tube():
    return synthetic_character()


def _scaled(skel, k, joints=None):
    off = np.array(skel.offsets)
    idx = slice(None) if joints is None else [skel.index(n) for n in joints]
    off[idx] *= k
    return dataclasses.replace(skel, offsets=off)


# ------------------------------------------------------------------------------------ scale 1
def test_same_skeleton_reproduces_the_motion_exactly(tube):
    skel, m = tube.skeleton, tube.motion
    for scale in (1.0, None):
        out = retarget_motion(skel, m, skel, scale=scale)
        assert np.array_equal(out.rotations, m.rotations)
        assert np.array_equal(out.translations, m.translations)
        assert out.frame_time == m.frame_time and out.n_frames == m.n_frames and out.name == m.name


def test_same_humanoid_reproduces_the_motion(humanoid):
    skel, m = humanoid
    out = retarget_motion(skel, m, skel)
    assert np.array_equal(out.rotations, m.rotations)
    assert np.abs(out.translations - m.translations).max() < 1e-12       # o + (t - o): round-off only
    assert np.abs(joint_positions(skel, out) - joint_positions(skel, m)).max() < 1e-12


# ------------------------------------------------------------------------------ scaled skeleton
@pytest.mark.parametrize("k", [0.5, 1.7])
def test_uniformly_scaled_skeleton_scales_the_posed_joints(humanoid, k):
    skel, m = humanoid
    big = _scaled(skel, k)
    assert leg_length(big) == pytest.approx(k * leg_length(skel), rel=1e-12)
    assert root_scale(skel, big) == pytest.approx(k, rel=1e-12)
    out = retarget_motion(skel, m, big)                  # scale=None: the leg-length ratio
    assert np.array_equal(out.rotations, m.rotations)
    P_src = joint_positions(skel, m)
    P_big = joint_positions(big, out)
    size = np.ptp(P_src.reshape(-1, 3), axis=0).max()
    assert np.abs(P_big - k * P_src).max() < 1e-12 * size * k
    # and the root really travels: the walk moves it by metres, not just the rest offset
    assert np.linalg.norm(P_src[-1, 0] - P_src[0, 0]) > 1.0


def test_uniformly_scaled_tube(tube):
    skel, m = tube.skeleton, tube.motion
    k = 2.5
    big = _scaled(skel, k)
    assert leg_length(skel) == pytest.approx(4.0)        # no legs: total bone length 0.5 + 1.2 + 1.2 + 1.1
    assert root_scale(skel, big) == pytest.approx(k)
    out = retarget_motion(skel, m, big)
    assert np.abs(joint_positions(big, out) - k * joint_positions(skel, m)).max() < 1e-12


def test_the_scale_is_the_leg_length_ratio_not_the_total_bone_length(humanoid):
    skel, m = humanoid
    P = joint_positions(skel)
    legs = [np.linalg.norm(P[skel.index(f"lowerleg01.{s}")] - P[skel.index(f"upperleg01.{s}")])
            + np.linalg.norm(P[skel.index(f"foot.{s}")] - P[skel.index(f"lowerleg01.{s}")]) for s in "LR"]
    assert leg_length(skel) == pytest.approx(np.mean(legs), rel=1e-12)
    long_legs = _scaled(skel, 2.0, ["lowerleg01.L", "foot.L", "lowerleg01.R", "foot.R"])
    assert root_scale(skel, long_legs) == pytest.approx(2.0, rel=1e-12)
    out = retarget_motion(skel, m, long_legs)
    root = skel.index("root")
    d_src = m.translations[:, root] - skel.offsets[root]
    assert np.allclose(out.translations[:, root] - long_legs.offsets[root], 2.0 * d_src, atol=1e-12)
    # an explicit scale wins
    out3 = retarget_motion(skel, m, long_legs, scale=3.0)
    assert np.allclose(out3.translations[:, root] - long_legs.offsets[root], 3.0 * d_src, atol=1e-12)


# ------------------------------------------------------------------------------ frame rotation
def test_frame_rotation_turns_the_root_displacements_only(humanoid):
    skel, m = humanoid
    out = retarget_motion(skel, m, skel, frame_rotation=Q, scale=1.5)
    root = 0
    d = m.translations[:, root] - skel.offsets[root]
    assert np.allclose(out.translations[:, root], skel.offsets[root] + 1.5 * d @ Q.T, atol=1e-12)
    assert not np.allclose(out.translations[:, root], skel.offsets[root] + 1.5 * d, atol=1e-3)
    others = skel.parents >= 0
    assert np.allclose(out.translations[:, others], skel.offsets[others], atol=1e-12)   # non-roots: no change
    assert np.array_equal(out.rotations, m.rotations)


def test_identity_frame_rotation_is_the_default(tube):
    a = retarget_motion(tube.skeleton, tube.motion, tube.skeleton, frame_rotation=np.eye(3))
    b = retarget_motion(tube.skeleton, tube.motion, tube.skeleton)
    assert np.array_equal(a.translations, b.translations)


# -------------------------------------------------------------------------------------- checks
def test_mismatched_skeletons_and_bad_arguments_are_refused(tube):
    skel, m = tube.skeleton, tube.motion
    renamed = dataclasses.replace(skel, names=("root", "lower", "MIDDLE", "upper", "upper_end"))
    with pytest.raises(WorkbenchError, match="joints"):
        retarget_motion(skel, m, renamed)
    reparented = Skeleton(skel.names, [-1, 0, 0, 2, 3], skel.offsets, end_sites=skel.end_sites)
    with pytest.raises(WorkbenchError, match="hierarchy"):
        retarget_motion(skel, m, reparented)
    fewer = Skeleton(skel.names[:4], skel.parents[:4], skel.offsets[:4])
    with pytest.raises(WorkbenchError):
        retarget_motion(skel, m, fewer)
    with pytest.raises(WorkbenchError):                            # the motion does not fit the source
        retarget_motion(fewer, m, fewer)
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(WorkbenchError, match="scale"):
            retarget_motion(skel, m, skel, scale=bad)
    for bad in (2 * np.eye(3), np.eye(4), np.ones((3, 3))):
        with pytest.raises(WorkbenchError, match="frame_rotation"):
            retarget_motion(skel, m, skel, frame_rotation=bad)
    flat = Skeleton(["a", "b"], [-1, 0], [[0, 1, 0], [0, 0, 0]])
    with pytest.raises(WorkbenchError, match="non-zero length"):
        leg_length(flat)


# ------------------------------------------------------------------------------- end to end
@pytest.mark.parametrize("s, tau", [(1.0, (0.0, 0.0, 0.0)), (1.4, (2.0, -1.0, 3.0))])
def test_rotated_target_plays_the_rotated_motion(tube, s, tau):
    """Target = s Q source + tau; skeleton at s Q J + tau with corrections Q; motion with frame_rotation Q
    (scale from the skeletons): every posed target vertex is s Q (posed source) + tau."""
    c = tube
    tau = np.asarray(tau)
    Vt = s * c.mesh.V @ Q.T + tau
    Jt = s * joint_positions(c.skeleton) @ Q.T + tau
    target = transferred_skeleton(c.skeleton, Jt, np.tile(Q, (c.skeleton.n_joints, 1, 1)))
    motion = retarget_motion(c.skeleton, c.motion, target, frame_rotation=Q)
    skin = Skin(c.skin.weights, rest_inverse_bind(target))
    posed_t = linear_blend_skinning(Vt, skin, forward_kinematics(target, motion))
    posed_s = linear_blend_skinning(c.mesh.V, c.skin, forward_kinematics(c.skeleton, c.motion))
    assert posed_t.shape == (c.motion.n_frames, c.mesh.n_vertices, 3)
    assert np.abs(posed_t - (s * posed_s @ Q.T + tau)).max() < 1e-9
    # the motion is not trivial: the source really moves away from its rest shape
    assert np.abs(posed_s - c.mesh.V).max() > 0.5


def test_hand_made_motion_on_a_rotated_target(tube):
    """The same convention with a hand-made motion that also translates a non-root joint."""
    c = tube
    rng = np.random.default_rng(0)
    F, J = 4, c.skeleton.n_joints
    R = Rotation.random(F * J, random_state=1).as_matrix().reshape(F, J, 3, 3)
    T = np.broadcast_to(c.skeleton.offsets, (F, J, 3)) + 0.2 * rng.normal(size=(F, J, 3))
    m = Motion(1 / 24, R, T, name="random")
    Jt = joint_positions(c.skeleton) @ Q.T
    target = transferred_skeleton(c.skeleton, Jt, np.tile(Q, (J, 1, 1)))
    mt = retarget_motion(c.skeleton, m, target, frame_rotation=Q)
    skin = Skin(c.skin.weights, rest_inverse_bind(target))
    posed_t = linear_blend_skinning(c.mesh.V @ Q.T, skin, forward_kinematics(target, mt))
    posed_s = linear_blend_skinning(c.mesh.V, c.skin, forward_kinematics(c.skeleton, m))
    assert np.abs(posed_t - posed_s @ Q.T).max() < 1e-9


def test_docstring_examples():
    import doctest

    from workbench.stages import retarget
    result = doctest.testmod(retarget)
    assert result.attempted > 0 and result.failed == 0


def _arm_rest_turned(skel, degrees):
    """Corrections that turn each arm (upper arm and below) down by `degrees` about the forward axis,
    and the transferred skeleton resting that way (a T-pose source onto an A-pose target)."""
    P = joint_positions(skel)
    C = np.tile(np.eye(3), (skel.n_joints, 1, 1))
    for side, sign in (("L", -1.0), ("R", 1.0)):
        D = Rotation.from_euler("z", sign * degrees, degrees=True).as_matrix()
        top = skel.index(f"upperarm01.{side}")
        chain = [top, skel.index(f"lowerarm01.{side}"), skel.index(f"wrist.{side}")]
        for j in chain:
            C[j] = D
            P[j] = P[top] + D @ (P[j] - P[top])
    return C, transferred_skeleton(skel, P, C)


def _bone_directions(skel, motion):
    X = joint_positions(skel, motion)
    par = skel.parents
    kids = np.flatnonzero(par >= 0)
    v = X[:, kids] - X[:, par[kids]]
    return v / np.linalg.norm(v, axis=-1, keepdims=True), kids


def test_pose_mode_points_every_bone_where_the_source_does(humanoid):
    skel, motion = humanoid
    C, target = _arm_rest_turned(skel, 45.0)
    H = Rotation.from_euler("y", 30, degrees=True).as_matrix()
    C = H @ C                                               # the whole target also faces 30 degrees away
    target = transferred_skeleton(skel, joint_positions(target) @ H.T, C)
    src_dirs, kids = _bone_directions(skel, motion)
    pose = retarget_motion(skel, motion, target, frame_rotation=H, scale=1.0, mode="pose", corrections=C)
    got, _ = _bone_directions(target, pose)
    np.testing.assert_allclose(got, src_dirs @ H.T, atol=1e-9)
    # the thesis' mode keeps the target's own rest: the arms stay 45 degrees off the source's
    rest = retarget_motion(skel, motion, target, frame_rotation=H, scale=1.0)
    got_rest, _ = _bone_directions(target, rest)
    wrist = list(kids).index(skel.index("wrist.L"))
    angle = np.degrees(np.arccos(np.clip((got_rest[:, wrist] * (src_dirs[:, wrist] @ H.T)).sum(-1), -1, 1)))
    assert np.all((angle > 40.0) & (angle < 46.0))
    assert np.allclose(rest.rotations, motion.rotations)


def test_pose_mode_equals_rest_mode_when_the_rests_agree(humanoid):
    skel, motion = humanoid
    H = Rotation.from_euler("y", -70, degrees=True).as_matrix()
    C = np.tile(H, (skel.n_joints, 1, 1))
    target = transferred_skeleton(skel, joint_positions(skel) @ H.T * 1.3, C)
    a = retarget_motion(skel, motion, target, frame_rotation=H, mode="pose", corrections=C)
    b = retarget_motion(skel, motion, target, frame_rotation=H)
    np.testing.assert_allclose(a.rotations, b.rotations, atol=1e-12)
    np.testing.assert_allclose(a.translations, b.translations)


def test_pose_mode_needs_corrections(humanoid):
    skel, motion = humanoid
    with pytest.raises(WorkbenchError, match="needs the orientation corrections"):
        retarget_motion(skel, motion, skel, mode="pose")
    with pytest.raises(WorkbenchError, match="corrections of shape"):
        retarget_motion(skel, motion, skel, mode="pose", corrections=np.eye(3))
    with pytest.raises(WorkbenchError, match="'rest' or 'pose'"):
        retarget_motion(skel, motion, skel, mode="world")


# ------------------------------------------------------------ a motion of another skeleton (adapt_motion)
def _clip_skeleton(skel, *, arm_up=45.0, legs=1.2, units=2.54, heading=90.0, prefix="mixamorig:"):
    """The humanoid as a mocap performer's: arms raised by `arm_up` (a T-pose where the source rests in an
    A-pose), longer legs, other units, facing another way, names with a prefix."""
    P = joint_positions(skel)
    for side, sign in (("L", 1.0), ("R", -1.0)):
        D = Rotation.from_euler("z", sign * arm_up, degrees=True).as_matrix()
        top = skel.index(f"upperarm01.{side}")
        for name in (f"lowerarm01.{side}", f"wrist.{side}"):
            j = skel.index(name)
            P[j] = P[top] + D @ (P[j] - P[top])
    off = np.array([P[j] - P[p] if p >= 0 else P[j] for j, p in enumerate(skel.parents)])
    for name in ("lowerleg01.L", "lowerleg01.R", "foot.L", "foot.R"):
        off[skel.index(name)] *= legs
    turn = Rotation.from_euler("y", heading, degrees=True).as_matrix()
    off = off @ turn.T * units
    return Skeleton([prefix + n for n in skel.names], skel.parents, off, end_sites=skel.end_sites), turn


@pytest.fixture(scope="module")
def clip(humanoid):
    from workbench.stages.retarget import adapt_motion
    skel, _ = humanoid
    clip_skel, turn = _clip_skeleton(skel)
    clip_motion = generate_motion(clip_skel, "walk", n_frames=24)
    return skel, clip_skel, clip_motion, turn, adapt_motion(skel, clip_skel, clip_motion)


def _single_child_bones(skel):
    """(parent, child) pairs whose parent is not a root and has this one child."""
    par = skel.parents
    return [(int(par[j]), j) for j in range(skel.n_joints)
            if par[j] >= 0 and par[par[j]] >= 0 and len(skel.children(par[j])) == 1]


def test_adapted_motion_points_every_bone_where_the_clips_does(clip):
    skel, clip_skel, clip_motion, turn, adapted = clip
    X, Xc = joint_positions(skel, adapted), joint_positions(clip_skel, clip_motion)
    bones = _single_child_bones(skel)
    assert len(bones) >= 8
    for p, j in bones:
        u = X[:, j] - X[:, p]
        v = (Xc[:, j] - Xc[:, p]) @ turn                 # the clip's bone, turned back to the source's heading
        cos = (u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
        np.testing.assert_allclose(cos, 1.0, atol=1e-10, err_msg=skel.names[j])
    # the clip standing at its rest (a T-pose) lifts the source's arms out of its A-pose by the 45 degrees
    from workbench.stages.retarget import adapt_motion
    rest = joint_positions(skel, adapt_motion(skel, clip_skel, Motion.rest(clip_skel)))[0]
    own = joint_positions(skel)
    top, elbow = skel.index("upperarm01.L"), skel.index("lowerarm01.L")
    u, v = rest[elbow] - rest[top], own[elbow] - own[top]
    angle = np.degrees(np.arccos(u @ v / np.linalg.norm(u) / np.linalg.norm(v)))
    assert angle == pytest.approx(45.0, abs=1e-6)


def test_adapted_root_path_is_scaled_by_the_legs_and_turned(clip):
    skel, clip_skel, clip_motion, turn, adapted = clip
    s = root_scale(clip_skel, skel)
    assert s == pytest.approx(leg_length(skel) / leg_length(clip_skel))
    root = skel.index("root")
    d = (joint_positions(clip_skel, clip_motion)[:, root] - joint_positions(clip_skel)[root]) @ turn
    got = joint_positions(skel, adapted)[:, root] - joint_positions(skel)[root]
    np.testing.assert_allclose(got[:, [0, 2]], s * d[:, [0, 2]], atol=1e-9)
    assert np.ptp(got[:, 2]) > 0.5                        # it walks forward (+z, the source's front)


def test_adapted_lowest_joint_keeps_its_height_above_the_floor(clip):
    skel, clip_skel, clip_motion, turn, adapted = clip
    s = root_scale(clip_skel, skel)
    low = joint_positions(skel, adapted)[..., 1].min(axis=1)
    low_clip = joint_positions(clip_skel, clip_motion)[..., 1].min(axis=1)
    floor = joint_positions(skel)[:, 1].min()
    np.testing.assert_allclose(low - floor, s * (low_clip - np.percentile(low_clip, 5)), atol=1e-9)


def test_adapting_a_motion_to_its_own_skeleton_keeps_it(humanoid):
    from workbench.stages.retarget import adapt_motion
    skel, motion = humanoid
    a = adapt_motion(skel, skel, motion)
    np.testing.assert_allclose(a.rotations, motion.rotations, atol=1e-12)
    shift = joint_positions(skel, a) - joint_positions(skel, motion)
    np.testing.assert_allclose(shift[..., [0, 2]], 0.0, atol=1e-12)
    np.testing.assert_allclose(shift[..., 1], shift[0, 0, 1], atol=1e-12)   # one vertical shift for all
    assert a.frame_time == motion.frame_time and a.name == motion.name


def test_unmatched_joints_keep_their_rest_pose_and_names_map_matches_them(humanoid):
    from workbench.stages.retarget import adapt_motion
    skel, _ = humanoid
    clip_skel, _ = _clip_skeleton(skel, prefix="")
    names = list(clip_skel.names)
    names[skel.index("neck01")] = "nape_of_the_clip"      # no name that a rig uses, not a part a motion needs
    renamed = dataclasses.replace(clip_skel, names=names)
    motion = generate_motion(clip_skel, "walk", n_frames=6)
    a = adapt_motion(skel, renamed, motion)
    j = skel.index("neck01")
    np.testing.assert_allclose(a.rotations[:, j], np.broadcast_to(np.eye(3), (6, 3, 3)))
    b = adapt_motion(skel, renamed, motion, names_map={"neck01": "nape_of_the_clip"})
    c = adapt_motion(skel, clip_skel, motion)
    np.testing.assert_allclose(b.rotations, c.rotations, atol=1e-12)
    assert not np.allclose(a.rotations[:, j], c.rotations[:, j])


def test_a_joint_of_unknown_name_is_matched_by_its_body_part(humanoid):
    """A forearm named as no rig names it: the clip's body parts come from its shape
    (:func:`workbench.assets.roles.structural_roles`), so it still plays the clip's forearm."""
    from workbench.stages.retarget import adapt_motion
    skel, _ = humanoid
    clip_skel, _ = _clip_skeleton(skel, prefix="")
    names = list(clip_skel.names)
    names[skel.index("lowerarm01.L")] = "forearm_of_the_clip"
    motion = generate_motion(clip_skel, "walk", n_frames=6)
    a = adapt_motion(skel, dataclasses.replace(clip_skel, names=names), motion)
    np.testing.assert_allclose(a.rotations, adapt_motion(skel, clip_skel, motion).rotations, atol=1e-12)


def test_match_joints_strips_prefixes_and_folds_case_when_unambiguous():
    from workbench.stages.retarget import match_joints
    got = match_joints(["Hips", "Head_end", "a:b", "Spine"], ["mixamorig:Hips", "Head_End", "a_b", "spine", "SPINE"])
    assert got.tolist() == [0, 1, 2, -1]                  # "Spine" is both "spine" and "SPINE": unmatched
    with pytest.raises(WorkbenchError, match="'Neck' is not a joint"):
        match_joints(["Hips"], ["Hips"], names_map={"Neck": "Hips"})
    with pytest.raises(WorkbenchError, match="no joint 'Chest'"):
        match_joints(["Hips"], ["Hips"], names_map={"Hips": "Chest"})
    with pytest.raises(WorkbenchError, match="to several joints"):
        match_joints(["Hips", "Pelvis"], ["Hips"], names_map={"Hips": "Hips", "Pelvis": "Hips"})
    # a looser level never takes what a stricter one matched: "Root" does not fold onto "root"'s joint
    assert match_joints(["Root", "root"], ["mixamorig:root"]).tolist() == [-1, 0]
    assert match_joints(["Hips", "Pelvis"], ["Hips"], names_map={"Pelvis": "Hips"}).tolist() == [-1, 0]


def test_adapt_motion_refuses_what_it_cannot_match(humanoid):
    from workbench.stages.retarget import adapt_motion
    skel, _ = humanoid
    clip_skel, _ = _clip_skeleton(skel, prefix="")
    motion = generate_motion(clip_skel, "walk", n_frames=3)
    names = list(clip_skel.names)
    names[0] = "pelvis_of_another"
    few = [n if k in (0, 1) else f"other{k}" for k, n in enumerate(clip_skel.names)]
    # standing, the clip's body parts come from its shape, whatever its joints are called
    reference = adapt_motion(skel, clip_skel, motion)
    np.testing.assert_allclose(adapt_motion(skel, dataclasses.replace(clip_skel, names=names), motion).rotations,
                               reference.rotations, atol=1e-12)
    X, Y = (joint_positions(skel, m) for m in (adapt_motion(skel, dataclasses.replace(clip_skel, names=few), motion),
                                               reference))
    for a, b in (("upperleg01.L", "lowerleg01.L"), ("lowerleg01.R", "foot.R"), ("upperarm01.R", "lowerarm01.R"),
                 ("lowerarm01.L", "wrist.L"), ("spine05", "spine03")):     # the limbs point as the named clip's
        u, v = (Z[:, skel.index(b)] - Z[:, skel.index(a)] for Z in (X, Y))
        np.testing.assert_allclose(u, v, atol=1e-9)
    # with every joint at one point it shows no body along any axis, and has only its names
    shapeless = np.zeros_like(clip_skel.offsets)
    with pytest.raises(WorkbenchError, match="no joint named 'root' \\(the root\\)"):
        adapt_motion(skel, dataclasses.replace(clip_skel, names=names, offsets=shapeless), motion)
    with pytest.raises(WorkbenchError, match="no joint named as 13 of the skeleton's 15 joints with children"):
        adapt_motion(skel, dataclasses.replace(clip_skel, names=few, offsets=shapeless), motion)
    # laid on its back (turned so that its y runs along +z), it is stood up again and plays as standing
    Q = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    back, back_motion = turned_motion(dataclasses.replace(clip_skel, names=few), motion, Q)
    np.testing.assert_allclose(joint_positions(skel, adapt_motion(skel, back, back_motion)), X, atol=1e-9)
    swapped = list(clip_skel.names)              # the left knee's name on the right knee and back
    a, b = skel.index("lowerleg01.L"), skel.index("lowerleg01.R")
    swapped[a], swapped[b] = swapped[b], swapped[a]
    with pytest.raises(WorkbenchError, match="hangs below"):
        adapt_motion(skel, dataclasses.replace(clip_skel, names=swapped), motion)
    two = Skeleton(["a", "b"], [-1, 0], [[0, 0, 0], [0, 1.0, 0]])
    with pytest.raises(WorkbenchError):
        adapt_motion(skel, clip_skel, Motion.rest(two))      # a motion that is not of its skeleton


CMU_NAMES = {"root": "Hips", "spine05": "LowerBack", "spine03": "Spine", "neck01": "Neck", "head": "Head",
             "upperleg01.L": "LeftUpLeg", "lowerleg01.L": "LeftLeg", "foot.L": "LeftFoot",
             "upperleg01.R": "RightUpLeg", "lowerleg01.R": "RightLeg", "foot.R": "RightFoot",
             "upperarm01.L": "LeftArm", "lowerarm01.L": "LeftForeArm", "wrist.L": "LeftHand",
             "upperarm01.R": "RightArm", "lowerarm01.R": "RightForeArm", "wrist.R": "RightHand"}


def test_body_parts_match_where_the_names_differ(humanoid):
    """MakeHuman's names on the body, CMU's on the clip: the rigs' body parts pair them."""
    from workbench.stages.retarget import adapt_motion
    skel, _ = humanoid
    clip_skel, turn = _clip_skeleton(skel, prefix="")
    clip_skel = dataclasses.replace(clip_skel, names=[CMU_NAMES.get(n, f"clip_{n}") for n in skel.names])
    motion = generate_motion(clip_skel, "walk", n_frames=12)
    by_part = adapt_motion(skel, clip_skel, motion)
    by_name = adapt_motion(skel, clip_skel, motion, names_map=CMU_NAMES)
    np.testing.assert_allclose(by_part.rotations, by_name.rotations, atol=1e-12)
    X, Xc = joint_positions(skel, by_part), joint_positions(clip_skel, motion)
    for p, j in (("upperleg01.L", "lowerleg01.L"), ("lowerarm01.R", "wrist.R")):
        p, j = skel.index(p), skel.index(j)
        u, v = X[:, j] - X[:, p], (Xc[:, j] - Xc[:, p]) @ turn
        np.testing.assert_allclose((u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1), 1.0,
                                   atol=1e-10)


def test_a_floor_root_stays_and_the_joint_below_it_carries_the_path(humanoid, clip):
    """A game rig's ``Root`` (on the floor, one child, not in the clip) keeps its rest; the pelvis walks."""
    from workbench.stages.retarget import adapt_motion
    skel, clip_skel, clip_motion, turn, adapted = clip
    floor_y = joint_positions(skel)[:, 1].min()
    names = ["Root"] + list(skel.names)
    parents = np.r_[-1, np.asarray(skel.parents) + 1]
    offsets = np.vstack([[0.0, floor_y, 0.0], skel.offsets])
    offsets[1] = skel.offsets[0] - offsets[0]
    game = Skeleton(names, parents, offsets, end_sites=np.r_[False, skel.end_sites])
    a = adapt_motion(game, clip_skel, clip_motion)
    np.testing.assert_allclose(a.rotations[:, 0], np.broadcast_to(np.eye(3), (clip_motion.n_frames, 3, 3)))
    np.testing.assert_allclose(a.translations[:, 0], np.broadcast_to(offsets[0], (clip_motion.n_frames, 3)))
    np.testing.assert_allclose(joint_positions(game, a)[:, 1:], joint_positions(skel, adapted), atol=1e-9)
    two_children = Skeleton(["Root", "a", "b"], [-1, 0, 0], [[0, 0, 0], [0, 1.0, 0], [0, 2.0, 0]])
    with pytest.raises(WorkbenchError, match="no joint named 'Root' \\(the root\\)"):
        adapt_motion(two_children, clip_skel, clip_motion, names_map={"a": "mixamorig:root", "b": "mixamorig:spine05"})


# ------------------------------------------------------------ --motion-names, as a parser
_JOINT = st.text(st.characters(blacklist_characters="=,", blacklist_categories=("Cs",)), min_size=1, max_size=12) \
    .map(str.strip).filter(bool)


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(_JOINT, _JOINT, min_size=1, max_size=6))
def test_names_map_text_round_trips(pairs):
    from workbench.stages.retarget import parse_names_map
    assert parse_names_map(",".join(f"{k}={v}" for k, v in pairs.items())) == pairs


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=40))
def test_any_names_map_text_parses_or_is_a_workbench_error(text):
    from workbench.stages.retarget import parse_names_map
    try:
        out = parse_names_map(text)
    except WorkbenchError as exc:
        assert "SOURCE_JOINT=MOTION_JOINT" in str(exc)
    else:
        assert all(k and v and k == k.strip() and v == v.strip() for k, v in out.items())
