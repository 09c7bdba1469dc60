"""Tests of workbench.io.bvh: real files, an independent forward kinematics,
round trips, bad input and file safety."""

from __future__ import annotations

import math
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import workbench
import workbench.io.bvh as bvh
from workbench.errors import WorkbenchError
from workbench.io.bvh import channels_for_motion, format_bvh, parse_bvh, read_bvh, write_bvh
from workbench.model import POSITION_CHANNELS, ROTATION_CHANNELS, Motion, Skeleton

TESTDATA = Path(__file__).resolve().parents[2] / "shared" / "testdata"
ALL_CHANNELS = POSITION_CHANNELS + ROTATION_CHANNELS
NEG_ZERO = re.compile(r"(?<!\S)-0(\.0*)?(?!\S)")


def numbers_of(text: str) -> str:
    """The numeric part of a BVH text: OFFSET lines and the MOTION values."""
    lines = text.split("\n")
    start = lines.index("MOTION") + 3
    return "\n".join([x for x in lines[:start] if x.strip().startswith("OFFSET")] + lines[start:])


def data_file(name: str) -> Path:
    path = TESTDATA / name
    if not path.is_file():
        pytest.skip(f"{path} is absent: the third-party test files live in ../shared/testdata "
                    "beside the checkout (present on CI, not in a fresh clone)")
    return path


# ------------------------------------------------------------------ the fixture
# Hand-written hierarchy: per-joint channel orders (ZXY, ZYX, XYZ, YXZ, YZX, ZY, X, ZX),
# position channels on a non-root joint, joints with 0 channels (CHANNELS 0 and no
# CHANNELS line), two ROOTs, End Sites (one on a single line), a brace on the JOINT
# line, tabs, runs of spaces, scientific notation, CRLF line ends.
FIXTURE_HIERARCHY = [
    "HIERARCHY",
    "ROOT Hips",
    "{",
    "\tOFFSET   0.0\t1.5e+01   -2.0",
    "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    "\tJOINT Chest",
    "\t{",
    "\t\tOFFSET 0 5.0 0",
    "\t\tCHANNELS 3 Zrotation Yrotation Xrotation",
    "\t\tJOINT Neck",
    "\t\t{",
    "\t\t  OFFSET  0  4  0.5",
    "\t\t  CHANNELS 3 Xrotation  Yrotation  Zrotation",
    "\t\t  End Site",
    "\t\t  {",
    "\t\t    OFFSET 0 2 0",
    "\t\t  }",
    "\t\t}",
    "\t\tJOINT LeftArm {",
    "\t\t\tOFFSET 3 1 0",
    "\t\t\tCHANNELS 6 Yrotation Zposition Xrotation Xposition Zrotation Yposition",
    "\t\t\tJOINT LeftHand",
    "\t\t\t{",
    "\t\t\t\tOFFSET 4 0 0",
    "\t\t\t\tCHANNELS 2 Zrotation Yrotation",
    "\t\t\t\tEnd Site { OFFSET 1 0 0 }",
    "\t\t\t}",
    "\t\t}",
    "\t\tJOINT Fixed",
    "\t\t{",
    "\t\t\tOFFSET -3 1 0",
    "\t\t\tCHANNELS 0",
    "\t\t}",
    "\t\tJOINT NoChannels",
    "\t\t{",
    "\t\t\tOFFSET 0 -1 1",
    "\t\t\tJOINT Leaf",
    "\t\t\t{",
    "\t\t\t\tOFFSET 0 0 2.5E-1",
    "\t\t\t\tCHANNELS 1 Xrotation",
    "\t\t\t}",
    "\t\t}",
    "\t}",
    "\tJOINT RightLeg",
    "\t{",
    "\t\tOFFSET -1 -2 0",
    "\t\tCHANNELS 3 Yrotation Zrotation Xrotation",
    "\t}",
    "}",
    "ROOT Prop",
    "{",
    "  OFFSET 10 0 0",
    "  CHANNELS 4 Zrotation Xposition Xrotation Yposition",
    "  End Site",
    "  {",
    "    OFFSET 0 1 0",
    "  }",
    "}",
    "MOTION",
    "Frames: 4",
    "Frame Time: 3.3333333e-02",
]
FIXTURE_NAMES = ("Hips", "Chest", "Neck", "Neck_End", "LeftArm", "LeftHand", "LeftHand_End", "Fixed",
                 "NoChannels", "Leaf", "RightLeg", "Prop", "Prop_End")
FIXTURE_PARENTS = [-1, 0, 1, 2, 1, 4, 5, 1, 1, 8, 0, -1, 11]
FIXTURE_CHANNELS = 28


def _fixture_text() -> str:
    """The fixture with 4 frames x 28 values in mixed notations, wrapped 9 values a line."""
    rng = np.random.default_rng(7)
    formats = ["%.6f", "%.4e", "%g", "%+.3f", "%.2E"]
    seps = [" ", "  ", "\t", " \t "]
    values = [formats[k % 5] % v for k, v in enumerate(rng.uniform(-200, 200, 4 * FIXTURE_CHANNELS))]
    lines = list(FIXTURE_HIERARCHY)
    for start in range(0, len(values), 9):
        chunk = values[start:start + 9]
        lines.append("".join(v + seps[(start + k) % 4] for k, v in enumerate(chunk)).rstrip())
    return "\r\n".join(lines) + "\r\n"


FIXTURE = _fixture_text()


# ------------------------------------------- an independent token walk and FK
def mini_parse(text: str):
    """Joints (pre-order dicts) and all MOTION values, from a plain walk of the tokens."""
    toks = text.split()
    joints, stack, i = [], [], 0
    while True:
        t = toks[i]
        if t == "HIERARCHY":
            i += 1
        elif t in ("ROOT", "JOINT", "End"):
            joints.append({"parent": stack[-1] if stack else -1, "offset": None, "channels": [],
                           "end": t == "End"})
            stack.append(len(joints) - 1)
            i += 3                                  # name or 'Site', then '{'
        elif t == "OFFSET":
            joints[stack[-1]]["offset"] = [float(x) for x in toks[i + 1:i + 4]]
            i += 4
        elif t == "CHANNELS":
            n = int(toks[i + 1])
            joints[stack[-1]]["channels"] = toks[i + 2:i + 2 + n]
            i += 2 + n
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "MOTION":
            frames = int(toks[i + 2])
            values = [float(x) for x in toks[i + 6:]]
            return joints, frames, values
        else:
            raise AssertionError(f"mini_parse: unexpected token {t!r}")


def elementary(axis: str, degrees: float) -> np.ndarray:
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    if axis == "X":
        return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def independent_positions(text: str, n_frames: int | None = None) -> np.ndarray:
    """World joint positions ``(frames, J, 3)``, one joint and one frame at a time."""
    joints, frames, values = mini_parse(text)
    C = sum(len(j["channels"]) for j in joints)
    frames = frames if n_frames is None else min(frames, n_frames)
    out = np.empty((frames, len(joints), 3))
    for f in range(frames):
        row, k, world = values[f * C:(f + 1) * C], 0, []
        for j, joint in enumerate(joints):
            R, t = np.eye(3), list(joint["offset"])
            for ch in joint["channels"]:
                if ch.endswith("rotation"):
                    R = R @ elementary(ch[0], row[k])
                else:
                    t["XYZ".index(ch[0])] = row[k]
                k += 1
            M = np.eye(4)
            M[:3, :3], M[:3, 3] = R, t
            if joint["parent"] >= 0:
                M = world[joint["parent"]] @ M
            world.append(M)
            out[f, j] = M[:3, 3]
    return out


def workbench_positions(text: str, n_frames: int | None = None) -> np.ndarray:
    s, m = parse_bvh(text)
    if n_frames is not None:
        m = m.frames(slice(0, n_frames))
    return workbench.forward_kinematics(s, m)[..., :3, 3]


# ---------------------------------------------------------------- comparisons
def assert_same_skeleton(a: Skeleton, b: Skeleton, precision: int) -> None:
    assert a.names == b.names
    assert a.parents.tolist() == b.parents.tolist()
    assert a.channels == b.channels
    assert a.end_sites.tolist() == b.end_sites.tolist()
    np.testing.assert_allclose(b.offsets, a.offsets, rtol=0, atol=0.5 * 10.0 ** -precision + 1e-9)


def assert_same_motion(a: Motion, b: Motion, precision: int) -> None:
    """Equal to printed precision: half a unit of the last printed digit per channel."""
    half = 0.5 * 10.0 ** -precision
    assert a.n_frames == b.n_frames and a.n_joints == b.n_joints
    assert b.frame_time == a.frame_time
    # three elementary rotations, each off by at most `half` degrees: |dR| <= 3 * radians(half)
    np.testing.assert_allclose(b.rotations, a.rotations, rtol=0, atol=3 * math.radians(half) + 1e-12)
    np.testing.assert_allclose(b.translations, a.translations, rtol=0, atol=half + 1e-9)


# ------------------------------------------------------------ 1. real files
def test_cmu_file_has_the_documented_figures():
    s, m = read_bvh(data_file("cmu_01_01.bvh"))
    assert s.n_joints == 31 + 7
    assert int(s.end_sites.sum()) == 7
    assert s.n_channels == 96
    assert s.names[0] == "Hips" and s.roots.tolist() == [0]
    assert s.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    assert {s.channels[j] for j in range(1, s.n_joints) if not s.end_sites[j]} == \
        {("Zrotation", "Yrotation", "Xrotation")}
    assert all(s.channels[j] == () for j in np.flatnonzero(s.end_sites))
    assert m.n_frames == 2752 and m.n_joints == 38
    assert m.frame_time == 0.0083333
    assert m.fps == pytest.approx(120, abs=0.01)
    assert m.name == "cmu_01_01"
    np.testing.assert_array_equal(s.rest_rotations, np.broadcast_to(np.eye(3), (38, 3, 3)))


def test_makehuman_walk_has_the_documented_figures():
    s, m = read_bvh(data_file("makehuman_walk1.bvh"))
    assert s.n_joints - int(s.end_sites.sum()) == 75
    assert int(s.end_sites.sum()) == 16
    assert s.channels[0] == ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
    assert {s.channels[j] for j in range(1, s.n_joints) if not s.end_sites[j]} == \
        {("Xrotation", "Yrotation", "Zrotation")}
    assert s.n_channels == 6 + 74 * 3
    assert m.n_frames == 14
    assert m.fps == pytest.approx(24, abs=0.01)
    assert any(n.startswith("__") for n in s.names)


# ------------------------------------------------- 2. independent kinematics
def test_fixture_structure_is_read_as_written():
    s, m = parse_bvh(FIXTURE)
    assert s.names == FIXTURE_NAMES
    assert s.parents.tolist() == FIXTURE_PARENTS
    assert s.roots.tolist() == [0, 11]
    assert np.flatnonzero(s.end_sites).tolist() == [3, 6, 12]
    assert s.n_channels == FIXTURE_CHANNELS
    assert s.channels[4] == ("Yrotation", "Zposition", "Xrotation", "Xposition", "Zrotation", "Yposition")
    assert s.channels[7] == () and s.channels[8] == ()
    assert s.offsets[0].tolist() == [0.0, 15.0, -2.0]
    assert s.offsets[9].tolist() == [0.0, 0.0, 0.25]
    assert m.n_frames == 4 and m.frame_time == pytest.approx(1 / 30, rel=1e-7)
    # joints without position channels keep their offset; Prop's Z keeps the offset's 0
    np.testing.assert_array_equal(m.translations[:, 1], np.broadcast_to(s.offsets[1], (4, 3)))
    assert np.all(m.translations[:, 11, 2] == 0.0)
    np.testing.assert_array_equal(m.rotations[:, 7], np.broadcast_to(np.eye(3), (4, 3, 3)))


def test_rotation_is_the_product_in_channel_order():
    text = ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n}\n"
            "MOTION\nFrames: 1\nFrame Time: 1\n30 -40 50\n")
    R = parse_bvh(text)[1].rotations[0, 0]
    expected = elementary("Z", 30) @ elementary("X", -40) @ elementary("Y", 50)
    np.testing.assert_allclose(R, expected, atol=1e-14)


@pytest.mark.parametrize("name", ["cmu_01_01.bvh", "makehuman_walk1.bvh", "fixture"])
def test_forward_kinematics_agrees_with_an_independent_one(name):
    text = FIXTURE if name == "fixture" else data_file(name).read_text()
    n = 100 if name.startswith("cmu") else None
    ours = independent_positions(text, n)
    theirs = workbench_positions(text, n)
    assert ours.shape == theirs.shape
    np.testing.assert_allclose(theirs, ours, rtol=0, atol=1e-9)


def test_line_ends_and_spacing_do_not_matter():
    base = parse_bvh(FIXTURE)
    for variant in (FIXTURE.replace("\r\n", "\n"), FIXTURE.replace("\r\n", "\r"),
                    FIXTURE.replace("\t", "    "), FIXTURE.replace(" ", " \t  "),
                    FIXTURE.replace("3.3333333e-02\r\n", "3.3333333e-02 "),      # values on that line
                    FIXTURE.replace("\r\n", "\r\n\r\n")):
        s, m = parse_bvh(variant)
        assert s.names == base[0].names
        np.testing.assert_array_equal(m.rotations, base[1].rotations)
        np.testing.assert_array_equal(m.translations, base[1].translations)


def test_keywords_and_channel_names_are_case_insensitive():
    text = ("hierarchy\nroot a\n{\noffset 0 0 0\nchannels 2 XPOSITION zRotation\nend site\n{\noffset 1 0 0\n}\n}\n"
            "motion\nframes: 1\nframe time: 0.1\n2 90\n")
    s, m = parse_bvh(text)
    assert s.channels[0] == ("Xposition", "Zrotation")
    assert s.names == ("a", "a_End")
    assert m.translations[0, 0].tolist() == [2.0, 0.0, 0.0]


def test_names_with_spaces_and_clashing_end_site_names():
    text = ("HIERARCHY\nROOT left  arm {\nOFFSET 0 0 0\nEnd Site\n{\nOFFSET 1 0 0\n}\n"
            "JOINT left arm_End\n{\nOFFSET 0 1 0\n}\nEnd Site\n{\nOFFSET 0 0 1\n}\n}\n"
            "MOTION\nFrames: 1\nFrame Time: 0.1\n\n")
    s, _ = parse_bvh(text)
    assert s.names == ("left arm", "left arm_End_2", "left arm_End", "left arm_End_3")
    assert s.end_sites.tolist() == [False, True, False, True]
    assert s.channels == ((), (), (), ())


# -------------------------------------------------------------- 3. round trips
@pytest.mark.parametrize("name", ["cmu_01_01.bvh", "makehuman_walk1.bvh", "fixture"])
@pytest.mark.parametrize("precision", [6, 3])
def test_write_then_read_gives_the_same_skeleton_and_motion(name, precision, tmp_path):
    if name == "fixture":
        s, m = parse_bvh(FIXTURE)
    else:
        s, m = read_bvh(data_file(name))
    out = tmp_path / "out.bvh"
    write_bvh(out, s, m, precision=precision)
    s2, m2 = read_bvh(out)
    assert_same_skeleton(s, s2, precision)
    assert_same_motion(m, m2, precision)
    assert not NEG_ZERO.search(numbers_of(out.read_text()))


def test_written_file_has_the_standard_layout():
    s, m = parse_bvh(FIXTURE)
    text = format_bvh(s, m)
    lines = text.split("\n")
    assert lines[:5] == ["HIERARCHY", "ROOT Hips", "{", "\tOFFSET 0.000000 15.000000 -2.000000",
                         "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    assert "\t\t\tEnd Site" in lines and "ROOT Prop" in lines and "\t\t\tCHANNELS 0" in lines
    i = lines.index("MOTION")
    assert lines[i + 1] == "Frames: 4"
    assert lines[i + 2] == "Frame Time: 0.033333333"
    frames = lines[i + 3:]
    assert frames[-1] == "" and len(frames) == 4 + 1          # one line per frame, final newline
    assert all(len(row.split()) == FIXTURE_CHANNELS for row in frames[:-1])
    assert "\r" not in text


def test_negative_zero_is_written_as_zero():
    s = Skeleton(["a", "b"], [-1, 0], [[-0.0, -1e-9, 1.0], [0.0, 1.0, -0.0]],
                 channels=[("Xposition", "Zrotation"), ("Xrotation",)])
    R = np.broadcast_to(np.eye(3), (2, 2, 3, 3)).copy()
    T = np.broadcast_to(s.offsets, (2, 2, 3)).copy()
    T[:, 0, 0] = [-0.0, -4e-7]
    text = format_bvh(s, Motion(0.1, R, T))
    assert not NEG_ZERO.search(numbers_of(text))
    assert "OFFSET 0.000000 0.000000 1.000000" in text
    assert text.endswith("0.000000 0.000000 0.000000\n0.000000 0.000000 0.000000\n")


def test_non_preorder_skeleton_is_written_depth_first():
    s = Skeleton(["root", "a", "b", "a1"], [-1, 0, 0, 1], [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    rot = np.stack([elementary("Z", 10 * f + 5) for f in range(3)])
    R = np.broadcast_to(np.eye(3), (3, 4, 3, 3)).copy()
    R[:, 1] = rot
    T = np.broadcast_to(s.offsets, (3, 4, 3)).copy()
    T[:, 0] = [[0, 0, 0], [1, 2, 3], [4, 5, 6]]
    m = Motion(0.1, R, T)
    s2, m2 = parse_bvh(format_bvh(s, m))
    assert s2.names == ("root", "a", "a1", "b")
    order = [0, 1, 3, 2]
    np.testing.assert_allclose(workbench.forward_kinematics(s2, m2),
                               workbench.forward_kinematics(s, m)[:, order], atol=1e-6)


WORD = st.text(alphabet="abcdefgXYZ019-.:", min_size=1, max_size=4)


@st.composite
def bvh_cases(draw):
    """A random pre-order skeleton, its channel values, and the motion they give."""
    n = draw(st.integers(1, 9))
    names, parents, channels, ends, path = [], [], [], [], []
    for j in range(n):
        top = len(path) - (1 if path and ends[path[-1]] else 0)
        d = 0 if j == 0 else draw(st.integers(0, top))
        parent = path[d - 1] if d > 0 else -1
        path = path[:d] + [j]
        end = parent >= 0 and draw(st.integers(0, 3)) == 0
        parents.append(parent)
        ends.append(end)
        if end:
            names.append(None)
            channels.append(())
        else:
            names.append(" ".join(draw(st.lists(WORD, min_size=1, max_size=2))) + f"#{j}")
            k = draw(st.sampled_from([0, 1, 2, 3, 3, 3, 4, 5, 6, 6]))
            channels.append(tuple(draw(st.permutations(ALL_CHANNELS))[:k]))
    taken = {x for x in names if x is not None}
    for j in range(n):
        if ends[j]:
            base = name = f"{names[parents[j]]}_End"
            k = 1
            while name in taken:
                k += 1
                name = f"{base}_{k}"
            taken.add(name)
            names[j] = name
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    special = [0.0, -0.0, -1e-12]

    def snap(x):
        mask = rng.random(x.shape) < 0.15
        x[mask] = rng.choice(special, size=int(mask.sum()))
        return x

    offsets = snap(rng.uniform(-50, 50, (n, 3)))
    F = draw(st.integers(1, 3))
    values = []
    R = np.empty((F, n, 3, 3))
    T = np.empty((F, n, 3))
    for j in range(n):
        rot = [c for c in channels[j] if c.endswith("rotation")]
        cols = []
        for c in channels[j]:
            if c.endswith("position"):
                cols.append(rng.uniform(-100, 100, F))
            elif len(rot) == 3 and c == rot[1]:
                cols.append(rng.uniform(-89, 89, F))
            else:
                cols.append(rng.uniform(-179, 179, F))
        v = snap(np.stack(cols, axis=1)) if cols else np.zeros((F, 0))
        values.append(v)
        for f in range(F):
            R[f, j], T[f, j] = np.eye(3), offsets[j]
            for k, c in enumerate(channels[j]):
                if c.endswith("rotation"):
                    R[f, j] = R[f, j] @ elementary(c[0], v[f, k])
                else:
                    T[f, j, "XYZ".index(c[0])] = v[f, k]
    skeleton = Skeleton(names, parents, offsets, channels=channels, end_sites=ends)
    motion = Motion(draw(st.floats(1e-4, 1.0)), R, T)
    return skeleton, motion, np.concatenate(values, axis=1), draw(st.sampled_from([3, 4, 6, 8]))


@settings(max_examples=150, deadline=None)
@given(bvh_cases())
def test_random_skeletons_and_motions_round_trip(case):
    s, m, values, precision = case
    text = format_bvh(s, m, precision=precision)
    assert not NEG_ZERO.search(numbers_of(text))
    s2, m2 = parse_bvh(text)
    assert_same_skeleton(s, s2, precision)
    assert_same_motion(m, m2, precision)
    # the printed channel values are the ones the motion was made of (unique Euler ranges)
    lines = text.split("\n")
    start = lines.index("MOTION") + 3
    printed = np.array(" ".join(lines[start:]).split(), dtype=float).reshape(m.n_frames, s.n_channels)
    np.testing.assert_allclose(printed, values, rtol=0, atol=0.5 * 10.0 ** -precision + 1e-9)


# -------------------------------------------------------------- 4. bad input
BASE = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Chest
\t{
\t\tOFFSET 0 5 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 3 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.04
1 2 3 4 5 6 7 8 9
1 2 3 4 5 6 7 8 9
"""


def _edit(line: int, new: str | None):
    """Replace (or delete, if None) 1-based `line` of BASE."""
    def apply(text: str) -> str:
        lines = text.split("\n")
        if new is None:
            del lines[line - 1]
        else:
            lines[line - 1] = new
        return "\n".join(lines)
    return apply


BAD = {
    # name: (corruption, line reported, words in the message)
    "empty": (lambda t: "", 1, "empty file"),
    "blank": (lambda t: " \n\t\n", 1, "empty file"),
    "no HIERARCHY": (_edit(1, "HIERARCH"), 1, "expected 'HIERARCHY'"),
    "no ROOT": (lambda t: "HIERARCHY\nMOTION\nFrames: 1\nFrame Time: 1\n", 2, "expected 'ROOT'"),
    "missing open brace": (_edit(7, None), 7, "expected '{' after JOINT 'Chest', got 'OFFSET'"),
    "missing close brace": (_edit(15, None), 15, "missing '}'"),
    "missing inner close brace": (_edit(13, None), 15, "missing '}': ROOT 'Hips' (opened at line 2)"),
    "End Site not closed": (_edit(13, "\t\tJOINT Hand"), 13, "expected '}' closing End Site"),
    "extra close brace": (_edit(15, "}\n}"), 16, "expected 'ROOT' or 'MOTION', got '}'"),
    "unknown keyword": (_edit(8, "\t\tOFFSETT 0 5 0"), 8, "unknown keyword 'OFFSETT'"),
    "joint without name": (_edit(6, "\tJOINT"), 6, "expected a joint name"),
    "End without Site": (_edit(10, "\t\tEnd"), 11, "expected 'Site'"),
    "unknown channel name": (_edit(9, "\t\tCHANNELS 3 Zrotation Wrotation Yrotation"), 9,
                             "unknown channel name 'Wrotation'"),
    "CHANNELS count too big": (_edit(9, "\t\tCHANNELS 4 Zrotation Xrotation Yrotation"), 9,
                               "CHANNELS 4 is followed by 3 channel names"),
    "CHANNELS count too small": (_edit(9, "\t\tCHANNELS 2 Zrotation Xrotation Yrotation"), 9,
                                 "CHANNELS 2 is followed by 3 channel names"),
    "CHANNELS count not a number": (_edit(9, "\t\tCHANNELS three Zrotation"), 9, "number of channels"),
    "CHANNELS count > 6": (_edit(9, "\t\tCHANNELS 7 Zrotation"), 9, "0 to 6 channels"),
    "repeated channel": (_edit(9, "\t\tCHANNELS 3 Zrotation Xrotation Zrotation"), 9, "appears twice"),
    "OFFSET non-number": (_edit(8, "\t\tOFFSET 0 five 0"), 8, "expected 3 numbers after OFFSET"),
    "OFFSET too short": (_edit(8, "\t\tOFFSET 0 5"), 9, "expected 3 numbers after OFFSET"),
    "OFFSET NaN": (_edit(8, "\t\tOFFSET 0 nan 0"), 8, "NaN"),
    "OFFSET missing": (_edit(8, None), 9, "expected OFFSET"),
    "duplicate names": (_edit(6, "\tJOINT Hips"), 6, "duplicate joint name 'Hips' (first defined at line 2)"),
    "missing Frames:": (_edit(17, None), 17, "expected 'Frames:'"),
    "zero frames": (_edit(17, "Frames: 0"), 17, "positive number of frames"),
    "negative frames": (_edit(17, "Frames: -3"), 17, "positive number of frames"),
    "fractional frames": (_edit(17, "Frames: 2.5"), 17, "number of frames"),
    "missing Frame Time:": (_edit(18, None), 18, "expected 'Frame Time:'"),
    "zero frame time": (_edit(18, "Frame Time: 0"), 18, "positive frame time"),
    "negative frame time": (_edit(18, "Frame Time: -0.04"), 18, "positive frame time"),
    "bad frame time": (_edit(18, "Frame Time: fast"), 18, "frame time"),
    "infinite frame time": (_edit(18, "Frame Time: inf"), 18, "frame time"),
    "too few values": (_edit(20, "1 2 3 4 5 6 7 8"), 20, "expected 2 frames x 9 channels = 18 values, got 17"),
    "no values": (lambda t: t.split("1 2 3")[0], 18, "= 18 values, got 0"),
    "too many values": (_edit(20, "1 2 3 4 5 6 7 8 9 10"), 20, "= 18 values, got 19"),
    "an extra frame line": (_edit(21, "1 2 3 4 5 6 7 8 9"), 21, "= 18 values, got 27"),
    "NaN value": (_edit(19, "1 2 NaN 4 5 6 7 8 9"), 19, "frame 0, Hips Zposition"),
    "inf value": (_edit(20, "1 2 3 4 5 6 7 8 -inf"), 20, "frame 1, Chest Yrotation"),
    "overflowing value": (_edit(20, "1 2 3 4 5 6 7 1e999 9"), 20, "out of range"),
    "non-numeric value": (_edit(19, "1 2 3 4 x 6 7 8 9"), 19, "expected a number (frame 0, Hips Xrotation), got 'x'"),
    "garbled number": (_edit(20, "1 2 3 4 5 6.6.6 7 8 9"), 20, "got '6.6.6'"),
    "truncated hierarchy": (lambda t: t[:t.index("\t\tEnd Site")], 9, "missing '}'"),
    "truncated motion": (lambda t: t[:-8], 20, "(truncated file"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_input_names_file_line_and_problem(name, tmp_path):
    corrupt, line, words = BAD[name]
    path = tmp_path / "bad.bvh"
    path.write_text(corrupt(BASE))
    with pytest.raises(WorkbenchError) as info:
        read_bvh(path)
    err = info.value
    assert err.path == str(path) and str(path) in str(err)
    assert err.where == f"line {line}", str(err)
    assert words in err.message, str(err)


def test_base_of_the_bad_input_table_is_valid():
    s, m = parse_bvh(BASE)
    assert s.n_joints == 3 and m.n_frames == 2


def test_undecodable_bytes_name_the_line(tmp_path):
    path = tmp_path / "latin.bvh"
    path.write_bytes(BASE.replace("Chest", "Ch\xe9st").encode("latin-1"))
    with pytest.raises(WorkbenchError, match="UTF-8") as info:
        read_bvh(path)
    assert info.value.where == "line 6"


def _fails_cleanly_or_parses(data) -> None:
    try:
        parse_bvh(data, path="corrupt.bvh")
    except WorkbenchError as exc:
        assert exc.path == "corrupt.bvh"
        assert exc.where is not None and exc.where.startswith("line "), str(exc)


SPANS = [m.span() for m in re.finditer(r"\S+", FIXTURE)]
FIXTURE_LINES = FIXTURE.split("\r\n")
GARBAGE = st.one_of(
    st.sampled_from(["{", "}", "ROOT", "JOINT", "End", "Site", "End Site", "OFFSET", "CHANNELS", "MOTION",
                     "Frames:", "Frame Time:", "HIERARCHY", "Xrotation", "Zposition", "0", "3", "6", "-1",
                     "7", "99999999999999999999", "1e999", "nan", "-inf", "1e", "--1", ".", "1_0", "0x10",
                     "\x00", "é", "١٢", "\u2028", "\x0c", "1.5e+01", "}}", "{{"]),
    st.text(min_size=1, max_size=6))


@settings(max_examples=120, deadline=None)
@given(st.data())
@pytest.mark.parametrize("op", ["delete", "replace", "insert", "truncate", "swap"])
def test_random_corruptions_raise_workbench_error_only(op, data):
    text = FIXTURE
    if op in ("delete", "replace"):
        a, b = SPANS[data.draw(st.integers(0, len(SPANS) - 1))]
        new = "" if op == "delete" else data.draw(GARBAGE)
        text = text[:a] + new + text[b:]
    elif op == "insert":
        at = data.draw(st.sampled_from([a for a, _ in SPANS] + [len(text)]))
        text = text[:at] + data.draw(GARBAGE) + " " + text[at:]
    elif op == "truncate":
        raw = text.encode()
        text = raw[:data.draw(st.integers(0, len(raw)))]
    else:
        lines = list(FIXTURE_LINES)
        i = data.draw(st.integers(0, len(lines) - 1))
        k = data.draw(st.integers(0, len(lines) - 1))
        lines[i], lines[k] = lines[k], lines[i]
        text = "\r\n".join(lines)
    _fails_cleanly_or_parses(text)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=400), st.integers(0, len(FIXTURE) - 1), st.binary(min_size=1, max_size=3))
def test_random_bytes_raise_workbench_error_only(blob, at, patch):
    _fails_cleanly_or_parses(blob)
    raw = FIXTURE.encode()
    _fails_cleanly_or_parses(raw[:at] + patch + raw[at + len(patch):])


def test_channel_less_skeleton_may_not_claim_endless_frames():
    text = "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\n}\nMOTION\nFrames: 99999999999\nFrame Time: 1\n"
    with pytest.raises(WorkbenchError, match="at most") as info:
        parse_bvh(text)
    assert info.value.where == "line 7"
    s, m = parse_bvh(text.replace("99999999999", "3"))
    assert m.n_frames == 3 and s.n_channels == 0


# --------------------------------------------------------- writer refusals
def _two_joints(channels):
    s = Skeleton(["hip", "knee"], [-1, 0], [[0, 1, 0], [0, -0.5, 0]], channels=channels)
    R = np.broadcast_to(np.eye(3), (3, 2, 3, 3)).copy()
    T = np.broadcast_to(s.offsets, (3, 2, 3)).copy()
    return s, R, T


def test_writer_refuses_rest_rotations():
    s = Skeleton(["a", "b"], [-1, 0], [[0, 0, 0], [1, 0, 0]],
                 rest_rotations=[np.eye(3), elementary("Z", 30)])
    with pytest.raises(WorkbenchError, match="bake_rest_rotations"):
        format_bvh(s, Motion.rest(s))
    baked, motion = workbench.skinning.bake_rest_rotations(s, Motion.rest(s))
    parse_bvh(format_bvh(baked, motion))


def test_writer_refuses_rotations_the_channels_cannot_hold():
    s, R, T = _two_joints([POSITION_CHANNELS + ROTATION_CHANNELS, ("Zrotation", "Xrotation")])
    R[:, 1] = elementary("Z", 20) @ elementary("X", 30)           # representable
    parse_bvh(format_bvh(s, Motion(0.1, R, T)))
    R[2, 1] = elementary("Y", 10)
    with pytest.raises(WorkbenchError, match=r"joint 'knee', frame 2: .*Zrotation Xrotation"):
        format_bvh(s, Motion(0.1, R, T))
    s, R, T = _two_joints([POSITION_CHANNELS + ROTATION_CHANNELS, ()])
    R[1, 1] = elementary("X", 1)
    with pytest.raises(WorkbenchError, match=r"joint 'knee', frame 1: .*no rotation channel"):
        format_bvh(s, Motion(0.1, R, T))


def test_writer_refuses_translations_without_position_channel():
    s, R, T = _two_joints([("Xposition", "Zrotation"), ("Zrotation",)])
    T[:, 0, 0] = [1, 2, 3]                                          # has a channel: fine
    T[:, 1] += 1e-9                                                 # within tolerance: fine
    parse_bvh(format_bvh(s, Motion(0.1, R, T)))
    T[1, 0, 1] += 0.01
    with pytest.raises(WorkbenchError, match=r"joint 'hip', frame 1: .* on Y, which has no position channel"):
        format_bvh(s, Motion(0.1, R, T))


@pytest.mark.parametrize("name", ["", " a", "a  b", "a\tb", "a{", "b}", "a\nb"])
def test_writer_refuses_names_that_would_not_read_back(name):
    s = Skeleton([name], [-1], [[0, 0, 0]])
    with pytest.raises(WorkbenchError, match="cannot be written"):
        format_bvh(s, Motion.rest(s))


def test_writer_checks_its_arguments():
    s = Skeleton(["a"], [-1], [[0, 0, 0]])
    with pytest.raises(WorkbenchError, match="precision"):
        format_bvh(s, Motion.rest(s), precision=-1)
    with pytest.raises(WorkbenchError, match="joints"):
        format_bvh(s, Motion.rest(Skeleton(["a", "b"], [-1, 0], [[0, 0, 0]] * 2)))


def test_channels_for_motion_adds_only_the_channels_the_motion_needs():
    s = Skeleton(["hip", "knee", "toe", "toe_End", "arm"], [-1, 0, 1, 2, 0],
                 [[0, 1, 0], [0, -0.5, 0], [0, -0.4, 0.1], [0, 0, 0.1], [0.3, 0.2, 0]],
                 channels=[POSITION_CHANNELS + ("Zrotation", "Xrotation", "Yrotation"),
                           ("Zrotation", "Xrotation", "Yrotation"), ("Xrotation",), (), ("Yrotation", "Xrotation")],
                 end_sites=[False, False, False, True, False])
    F = 3
    R = np.broadcast_to(np.eye(3), (F, 5, 3, 3)).copy()
    T = np.broadcast_to(s.offsets, (F, 5, 3)).copy()
    for f in range(F):
        R[f, 0] = elementary("Y", 20 * f)
        T[f, 0] = [f, 1, -f]                        # root: has position channels
        T[f, 1, 2] += 0.01 * f                      # knee slides along Z
        R[f, 2] = elementary("Z", 5 * f)            # toe turns about an axis it has no channel for
        R[f, 3] = elementary("X", 3 * f)            # the end site turns
        R[f, 4] = elementary("Y", 7 * f) @ elementary("X", -9 * f)   # representable
    m = Motion(0.1, R, T)
    with pytest.raises(WorkbenchError, match="channels_for_motion"):
        format_bvh(s, m)
    s2 = channels_for_motion(s, m, rotation_order="yzx")
    assert s2.channels[0] == s.channels[0] and s2.channels[4] == s.channels[4]
    assert s2.channels[1] == POSITION_CHANNELS + ("Zrotation", "Xrotation", "Yrotation")
    assert s2.channels[2] == ("Yrotation", "Zrotation", "Xrotation")
    assert s2.channels[3] == ("Yrotation", "Zrotation", "Xrotation") and not s2.end_sites[3]
    s3, m3 = parse_bvh(format_bvh(s2, m))
    assert s3.channels == s2.channels
    assert_same_motion(m, m3, 6)
    np.testing.assert_allclose(workbench.forward_kinematics(s3, m3), workbench.forward_kinematics(s, m), atol=1e-5)
    rest = Motion.rest(s, n_frames=2)
    assert channels_for_motion(s, rest).channels == s.channels
    with pytest.raises(WorkbenchError, match="rotation_order"):
        channels_for_motion(s, rest, rotation_order="XXY")


# ------------------------------------------------------------ 5. file safety
def test_read_never_modifies_the_input(tmp_path):
    path = tmp_path / "in.bvh"
    path.write_bytes(FIXTURE.encode())
    os.utime(path, ns=(1_000_000_000, 1_000_000_000))
    before = path.stat()
    read_bvh(path)
    after = path.stat()
    assert path.read_bytes() == FIXTURE.encode()
    assert (after.st_mtime_ns, after.st_size) == (before.st_mtime_ns, before.st_size)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.bvh"]


def test_failed_write_leaves_no_file_and_no_temporary(tmp_path):
    s, R, T = _two_joints([POSITION_CHANNELS + ROTATION_CHANNELS, ()])
    R[1, 1] = elementary("X", 1)
    target = tmp_path / "out.bvh"
    with pytest.raises(WorkbenchError):
        write_bvh(target, s, Motion(0.1, R, T))
    assert list(tmp_path.iterdir()) == []
    target.write_text("old content")
    with pytest.raises(WorkbenchError):
        write_bvh(target, s, Motion(0.1, R, T))
    assert target.read_text() == "old content"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bvh"]


def test_write_failing_mid_way_keeps_the_old_file(tmp_path, monkeypatch):
    s, m = parse_bvh(FIXTURE)
    m = Motion(m.frame_time, np.repeat(m.rotations, 800, axis=0), np.repeat(m.translations, 800, axis=0))
    calls = []
    real = bvh._format_rows

    def failing(values, precision):
        calls.append(len(values))
        if len(calls) == 2:
            raise RuntimeError("disk full")
        return real(values, precision)

    target = tmp_path / "out.bvh"
    target.write_text("old content")
    monkeypatch.setattr(bvh, "_format_rows", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        write_bvh(target, s, m)
    assert len(calls) == 2                                # the header and a block were written first
    assert target.read_text() == "old content"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bvh"]
    monkeypatch.setattr(bvh, "_format_rows", real)
    write_bvh(target, s, m)
    assert read_bvh(target)[1].n_frames == 3200
    assert [p.name for p in tmp_path.iterdir()] == ["out.bvh"]
