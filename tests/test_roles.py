"""Body roles from a skeleton's shape: the same joints the name tables give, on rigs of other names too."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from workbench import WorkbenchError
from workbench.assets.motions import find_roles, generate_motion
from workbench.assets.roles import structural_roles
from workbench.model import Skeleton
from workbench.skinning import forward_kinematics

TESTDATA = Path(__file__).resolve().parents[2] / "shared" / "testdata"


def data_file(name: str) -> Path:
    path = TESTDATA / name
    if not path.is_file():
        pytest.skip(f"{path} is absent: the third-party test files live in ../shared/testdata")
    return path


def _bvh_skeleton(name):
    from workbench.io.bvh import read_bvh
    return read_bvh(data_file(name))


def _renamed(skel: Skeleton) -> Skeleton:
    return dataclasses.replace(skel, names=[f"j{k}" for k in range(skel.n_joints)])


def _named(skel, roles):
    return {role: skel.names[j] for role, j in roles.items()}


# a small rig: toes forward (+z), the left side at +x, a head, no clavicles
NAMES = list("abcdefghijklmnopq")
PARENTS = [-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 9, 13, 14, 9]
OFFSETS = [[0, 9, 0], [1, 0, 0], [0, -4, 0], [0, -4, 0], [0, -1, 1],
           [-1, 0, 0], [0, -4, 0], [0, -4, 0], [0, -1, 1],
           [0, 4, 0], [2, 0, 0], [3, 0, 0], [2.5, 0, 0],
           [-2, 0, 0], [-3, 0, 0], [-2.5, 0, 0], [0, 3, 0]]


@pytest.mark.parametrize("rig", ["default", "cmu_mb", "game_engine", "mixamo"])
def test_shape_gives_the_name_tables_roles_on_the_makehuman_rigs(rig):
    from workbench.assets.makehuman import load_rig
    skel = load_rig(rig).skeleton
    by_name = find_roles(skel)
    assert by_name == structural_roles(skel)            # every role, the spine and head included
    assert find_roles(_renamed(skel)) == by_name        # names unknown: found from the shape alone


def test_shape_gives_the_name_tables_roles_on_a_cmu_mocap_skeleton():
    skel, _ = _bvh_skeleton("cmu_01_01.bvh")
    by_name = find_roles(skel)
    assert structural_roles(skel) == by_name
    assert _named(skel, by_name)["hand.R"] == "RightHand"    # not its zero-length child RightFingerBase
    assert _named(skel, by_name)["upper_arm.L"] == "LeftArm"  # not the clavicle LeftShoulder


def test_cesium_man_is_recognised_from_its_shape():
    from workbench.io.collada import read_collada
    skel = read_collada(data_file("CesiumMan.dae")).skeleton
    roles = _named(skel, find_roles(skel))
    assert roles == {
        "pelvis": "Skeleton_torso_joint_1", "spine_low": "Skeleton_torso_joint_2", "spine_mid": "torso_joint_3",
        "spine_high": "torso_joint_3", "neck": "Skeleton_neck_joint_1", "head": "Skeleton_neck_joint_2",
        "upper_leg.L": "leg_joint_L_1", "lower_leg.L": "leg_joint_L_2", "foot.L": "leg_joint_L_3",
        "upper_leg.R": "leg_joint_R_1", "lower_leg.R": "leg_joint_R_2", "foot.R": "leg_joint_R_3",
        "upper_arm.L": "Skeleton_arm_joint_L__4_", "lower_arm.L": "Skeleton_arm_joint_L__3_",
        "hand.L": "Skeleton_arm_joint_L__2_", "upper_arm.R": "Skeleton_arm_joint_R",
        "lower_arm.R": "Skeleton_arm_joint_R__2_", "hand.R": "Skeleton_arm_joint_R__3_"}


def test_an_old_makehuman_rig_stood_upright_is_recognised():
    """MakeHuman 1.0's BVH rig (``UpLeg_L``, Z up): turned to stand along +y, its spine hangs from ``Root``
    beside the legs' ``Hips``, and its shoulders sit beyond two clavicle joints."""
    skel, _ = _bvh_skeleton("makehuman_walk1.bvh")
    with pytest.raises(WorkbenchError, match=r"does not stand along \+y"):
        find_roles(skel)
    upright = dataclasses.replace(skel, offsets=skel.offsets @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]]).T)
    roles = _named(skel, structural_roles(upright))
    expected = {"pelvis": "Root", "spine_low": "Spine1", "spine_mid": "Spine2", "spine_high": "Spine3",
                "neck": "Neck", "head": "Head"}
    for side in "LR":
        expected.update({f"upper_leg.{side}": f"UpLeg_{side}", f"lower_leg.{side}": f"LoLeg_{side}",
                         f"foot.{side}": f"Foot_{side}", f"upper_arm.{side}": f"UpArm_{side}",
                         f"lower_arm.{side}": f"LoArm_{side}", f"hand.{side}": f"Hand_{side}"})
    assert roles == expected


def test_left_is_where_the_toes_point_or_what_the_names_say():
    roles = structural_roles(Skeleton(NAMES, PARENTS, OFFSETS))
    assert _named(Skeleton(NAMES, PARENTS, OFFSETS), roles)["upper_leg.L"] == "b"          # +x, toes +z
    back = np.array(OFFSETS, dtype=float)
    back[[4, 8], 2] *= -1                                                                  # toes to -z
    assert structural_roles(Skeleton(NAMES, PARENTS, back))["upper_leg.L"] == 5
    # no toes (the feet straight below the ankles): the names decide, and must
    flat = np.array(OFFSETS, dtype=float)
    flat[[4, 8], 2] = 0.0
    with pytest.raises(WorkbenchError, match="cannot tell left from right"):
        structural_roles(Skeleton(NAMES, PARENTS, flat))
    sided = list(NAMES)
    sided[1:5] = ["hip_R", "knee_R", "ankle_R", "sole_R"]
    sided[5:9] = ["LeftHip", "LeftKnee", "LeftAnkle", "LeftSole"]
    assert structural_roles(Skeleton(sided, PARENTS, flat))["upper_leg.L"] == 5


def test_what_is_not_an_upright_humanoid_is_refused():
    chain = Skeleton(["a", "b", "c"], [-1, 0, 1], [[0, 0, 0], [0, 1, 0], [0, 1, 0]])
    with pytest.raises(WorkbenchError, match="no two feet"):
        structural_roles(chain)
    with pytest.raises(WorkbenchError, match="no joint for role 'pelvis'.*no two feet"):
        find_roles(chain)
    legs_only = Skeleton(NAMES[:9], PARENTS[:9], OFFSETS[:9])
    with pytest.raises(WorkbenchError, match="nothing above the legs"):
        structural_roles(legs_only)
    lying = dataclasses.replace(Skeleton(NAMES, PARENTS, OFFSETS),
                                offsets=np.array(OFFSETS, dtype=float)[:, [0, 2, 1]])     # z up
    with pytest.raises(WorkbenchError, match=r"does not stand along \+y"):
        structural_roles(lying)


def _angle(P, a, b, c):
    u, v = P[:, a] - P[:, b], P[:, c] - P[:, b]
    return np.degrees(np.arccos(np.clip((u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1),
                                        -1, 1)))


def test_a_cmu_clip_plays_on_cesium_man_knee_for_knee():
    from workbench.io import load_source
    src = load_source(data_file("CesiumMan.dae"), motion=data_file("cmu_01_01.bvh"))
    clip_skel, clip = _bvh_skeleton("cmu_01_01.bvh")
    P = forward_kinematics(src.skeleton, src.motion)[..., :3, 3]
    Q = forward_kinematics(clip_skel, clip)[..., :3, 3]
    assert src.motion.n_frames == clip.n_frames
    s, c = src.skeleton.index, clip_skel.index
    for ours, theirs in (
            (("leg_joint_L_1", "leg_joint_L_2", "leg_joint_L_3"), ("LeftUpLeg", "LeftLeg", "LeftFoot")),
            (("leg_joint_R_1", "leg_joint_R_2", "leg_joint_R_3"), ("RightUpLeg", "RightLeg", "RightFoot")),
            (("Skeleton_arm_joint_L__4_", "Skeleton_arm_joint_L__3_", "Skeleton_arm_joint_L__2_"),
             ("LeftArm", "LeftForeArm", "LeftHand")),
            (("Skeleton_arm_joint_R", "Skeleton_arm_joint_R__2_", "Skeleton_arm_joint_R__3_"),
             ("RightArm", "RightForeArm", "RightHand"))):
        mine, clips = _angle(P, *map(s, ours)), _angle(Q, *map(c, theirs))
        assert np.ptp(clips) > 40                           # the clip bends them
        np.testing.assert_allclose(mine, clips, atol=1e-3)


def test_generated_walk_on_cesium_man_swings_its_legs_in_antiphase():
    from workbench.io.collada import read_collada
    skel = read_collada(data_file("CesiumMan.dae")).skeleton
    m = generate_motion(skel, "walk")
    P = forward_kinematics(skel, m)[..., :3, 3]
    pelvis, lf, rf = (skel.index(n) for n in ("Skeleton_torso_joint_1", "leg_joint_L_3", "leg_joint_R_3"))
    ahead_l, ahead_r = P[:, lf, 0] - P[:, pelvis, 0], P[:, rf, 0] - P[:, pelvis, 0]    # CesiumMan faces +x
    assert np.corrcoef(ahead_l, ahead_r)[0, 1] < -0.9
    assert P[-1, pelvis, 0] - P[0, pelvis, 0] > 0.5                                    # walked forward


def test_a_clip_standing_along_z_is_stood_up_and_played_knee_for_knee():
    """MakeHuman 1.0's walk (Z up, ``UpLeg_L``, zero-length ``__*`` helpers) on MakeHuman's cmu_mb rig."""
    from workbench.assets.makehuman import load_character
    from workbench.assets.roles import upright_turn
    from workbench.stages.retarget import adapt_motion
    from workbench.skinning import turned_motion
    clip_skel, clip = _bvh_skeleton("makehuman_walk1.bvh")
    axis, Q = upright_turn(clip_skel)
    assert axis == "+z"
    stood, stood_clip = turned_motion(clip_skel, clip, Q)
    np.testing.assert_allclose(forward_kinematics(stood, stood_clip)[..., :3, 3],
                               forward_kinematics(clip_skel, clip)[..., :3, 3] @ Q.T, atol=1e-9)
    c = load_character("cmu_mb")
    played = adapt_motion(c.skeleton, clip_skel, clip)
    P = forward_kinematics(c.skeleton, played)[..., :3, 3]
    Pc = forward_kinematics(clip_skel, clip)[..., :3, 3]
    s, k = c.skeleton.index, clip_skel.index
    for side, theirs in (("Left", "L"), ("Right", "R")):
        mine = _angle(P, s(f"{side}UpLeg"), s(f"{side}Leg"), s(f"{side}Foot"))
        clips = _angle(Pc, k(f"UpLeg_{theirs}"), k(f"LoLeg_{theirs}"), k(f"Foot_{theirs}"))
        assert np.ptp(clips) > 20
        np.testing.assert_allclose(mine, clips, atol=1e-3)
    assert np.all(P[:, s("Head"), 1] > P[:, s("LeftFoot"), 1] + 10)          # standing, not lying: y up


# ------------------------------------------------------------------ rigs with more than a body
def _rig(name):
    from workbench.assets.makehuman import load_rig
    return load_rig(name).skeleton


def _with_joints(skel, new):
    """`skel` with joints added: (name, parent name or None, world position, end site); rest frames identity."""
    from workbench.skinning import rest_world_transforms
    names, parents, offsets = list(skel.names), list(skel.parents), list(skel.offsets)
    rests, ends = list(skel.rest_rotations), list(skel.end_sites)
    for name, parent, where, end in new:
        W = rest_world_transforms(Skeleton(names, parents, np.array(offsets), rest_rotations=np.array(rests),
                                           end_sites=np.array(ends)))
        p = -1 if parent is None else names.index(parent)
        offsets.append(np.asarray(where, float) if p < 0 else W[p, :3, :3].T @ (np.asarray(where, float) - W[p, :3, 3]))
        names.append(name), parents.append(p), rests.append(np.eye(3)), ends.append(end)
    return Skeleton(names, parents, np.array(offsets), rest_rotations=np.array(rests), end_sites=np.array(ends))


def _at(skel, name):
    from workbench.skinning import joint_positions
    return joint_positions(skel)[skel.index(name)]


def _extras():
    """The game-engine rig with what real rigs carry beside the body, each case a skeleton."""
    base = _rig("game_engine")
    floor = min(_at(base, f"ball_{x}")[1] for x in "lr")
    lerp = lambda a, b, t: (1 - t) * _at(base, a) + t * _at(base, b)
    height = float(np.ptp([_at(base, n)[1] for n in base.names]))
    return base, {
        # a heel below the toes, behind the ankle: the toes, not the lowest leaf, say where forward is
        "heels": [(f"heel_{x}", f"foot_{x}", _at(base, f"foot_{x}") * [1, 0, 1] + [0, floor - 0.1, -0.6], True)
                  for x in "lr"],
        "ground marker": [("ground", "Root", _at(base, "Root") * [1, 0, 1] + [0, floor - 0.2, 0], True)],
        "tail 0.4 of the height": [("tail", "pelvis", _at(base, "pelvis") + [0, 0, -0.4 * height], True)],
        "forearm twist joints": [(f"lowerarm_twist_{x}", f"lowerarm_{x}", lerp(f"lowerarm_{x}", f"hand_{x}", 0.7), False)
                                 for x in "lr"],
        "ik feet on the floor": [("ik_root", "Root", _at(base, "Root"), False)]
        + [(f"ik_foot_{x}", "ik_root", _at(base, f"foot_{x}") * [1, 0, 1] + [0, floor, 0], True) for x in "lr"],
    }


@pytest.mark.parametrize("case", ["heels", "ground marker", "tail 0.4 of the height", "forearm twist joints",
                                  "ik feet on the floor"])
def test_joints_beside_the_body_do_not_move_its_parts(case):
    base, extras = _extras()
    skel = _with_joints(base, extras[case])
    assert structural_roles(skel) == find_roles(base)
    assert find_roles(_renamed(skel)) == find_roles(base)


def test_a_hand_without_fingers_beside_a_forearm_twist_joint():
    base = _rig("game_engine")
    keep = [j for j in range(base.n_joints)
            if not base.names[j].startswith(("index", "middle", "pinky", "ring", "thumb"))]
    from workbench.skinning import joint_positions
    P = joint_positions(base)[keep]
    parents = [keep.index(base.parents[j]) if base.parents[j] >= 0 else -1 for j in keep]
    mitten = Skeleton([base.names[j] for j in keep], parents,
                      np.array([P[i] - (P[p] if p >= 0 else 0) for i, p in enumerate(parents)]),
                      end_sites=base.end_sites[keep])
    lerp = lambda a, b, t: (1 - t) * _at(mitten, a) + t * _at(mitten, b)
    mitten = _with_joints(mitten, [(f"lowerarm_twist_{x}", f"lowerarm_{x}", lerp(f"lowerarm_{x}", f"hand_{x}", 0.7),
                                    False) for x in "lr"])
    roles = _named(mitten, structural_roles(mitten))
    assert (roles["upper_arm.L"], roles["lower_arm.L"], roles["hand.L"]) == ("upperarm_l", "lowerarm_l", "hand_l")


def test_arms_hanging_straight_down_are_still_arms():
    from scipy.spatial.transform import Rotation
    from workbench.skinning import joint_positions
    base = _rig("mixamo")
    P = joint_positions(base)
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        top = base.index(f"mixamorig:{side}Arm")
        d = P[base.index(f"mixamorig:{side}ForeArm")] - P[top]
        drop = np.degrees(np.arctan2(-d[1], abs(d[0])))                # how far below horizontal it rests
        R = Rotation.from_euler("z", -sign * (90 - drop), degrees=True).as_matrix()
        below = [j for j in range(base.n_joints) if top in _ancestors(base, j) or j == top]
        P[below] = (P[below] - P[top]) @ R.T + P[top]
    hanging = Skeleton(base.names, base.parents,
                       np.array([P[j] - (P[p] if p >= 0 else 0) for j, p in enumerate(base.parents)]),
                       end_sites=base.end_sites)
    assert structural_roles(_renamed(hanging)) == find_roles(base)


def _ancestors(skel, j):
    out = []
    while skel.parents[j] >= 0:
        j = int(skel.parents[j])
        out.append(j)
    return out


@pytest.mark.parametrize("axis", ["+y", "+z", "-z", "+x", "-x", "-y"])
@pytest.mark.parametrize("heading", [0, 90])
def test_a_rig_standing_along_any_axis_is_found_and_stood_up(axis, heading):
    from scipy.spatial.transform import Rotation
    from workbench.assets.motions import roles_by_name
    from workbench.assets.roles import upright_turn
    from workbench.skinning import turned_motion
    from workbench.model import Motion
    base = _rig("cmu_mb")
    turn = Rotation.from_euler("y", heading, degrees=True).as_matrix()
    from workbench.assets.roles import _UPRIGHT_TURNS
    Q = _UPRIGHT_TURNS[axis].T @ turn                     # stand it along `axis`, facing `heading`
    lying, _ = turned_motion(base, Motion.rest(base), Q)
    named_axis, _ = upright_turn(lying, roles=roles_by_name(lying))
    shape_axis, back = upright_turn(_renamed(lying))
    assert named_axis == shape_axis == axis
    stood, _ = turned_motion(_renamed(lying), Motion.rest(lying), back)
    assert structural_roles(stood) == find_roles(base)
