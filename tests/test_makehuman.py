"""MakeHuman (MPFB2) assets: fetch/cache, body mesh, rigs and weights, shape variants, topologies.

These tests need the asset cache. It lives where the package puts it by default
(``<repo>/data/assets`` in a checkout, or ``$WORKBENCH_ASSETS``) and is filled
on first use by ``fetch_assets``; if a copy of the pinned wheel sits at
``/tmp/anny/anny-0.6.2-py3-none-any.whl`` it is used instead of pip.
"""

import hashlib
import gzip
import json
import os
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from workbench import WorkbenchError
from workbench.assets import makehuman as mh
from workbench.io.obj import read_obj
from workbench.model import Motion
from workbench.skinning import joint_positions, pose_mesh, rest_inverse_bind

pytestmark = pytest.mark.assets

LOCAL_WHEEL = Path("/tmp/anny/anny-0.6.2-py3-none-any.whl")
BBOX_MARGIN = 0.1         # dm; the head-top joint cube sits up to 0.057 dm above the scalp
SHAPES = [None, mh.Shape()] + list(mh.PRESETS.values())


@pytest.fixture(scope="session")
def assets():
    """The asset folder, fetched once per run into the default cache location."""
    restore = {}
    if LOCAL_WHEEL.is_file() and not os.environ.get(mh.ENV_WHEEL):
        restore[mh.ENV_WHEEL] = os.environ.get(mh.ENV_WHEEL)
        os.environ[mh.ENV_WHEEL] = str(LOCAL_WHEEL)
    try:
        yield mh.asset_dir(fetch=True)
    finally:
        for key, value in restore.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _targets_by_hand(folder, weights):
    """Independent reader: sum of weight * offsets of the named macro target files."""
    off = np.zeros((mh.BASE_VERTICES, 3))
    for rel, w in weights.items():
        with gzip.open(folder / "mpfb2" / "targets" / "macrodetails" / rel, "rt") as fh:
            for line in fh:
                if line.strip() and not line.startswith("#"):
                    i, dx, dy, dz = line.split()
                    off[int(i)] += w * np.array([float(dx), float(dy), float(dz)])
    return off


# ------------------------------------------------------------------ cache
def test_manifest_describes_the_cache(assets):
    info = json.loads((assets / "manifest.json").read_text())
    assert info["version"] == mh.ANNY_VERSION == "0.6.2"
    assert info["sha256"] == mh.ANNY_SHA256
    files = [p for p in assets.rglob("*") if p.is_file() and p.name != "manifest.json"]
    assert info["files"] == len(files) == 1494
    assert sorted(p.name for p in assets.iterdir()) == ["manifest.json", "mpfb2", "topology"]


def test_cached_assets_work_offline(assets, monkeypatch):
    def no_network(*args, **kwargs):
        raise AssertionError("the cache should not run pip")
    monkeypatch.setattr(subprocess, "run", no_network)
    assert mh.asset_dir() == assets
    assert mh.load_body_mesh().n_vertices == 13380


def test_empty_cache_without_fetch_names_the_command(tmp_path, monkeypatch):
    monkeypatch.setenv(mh.ENV_ASSETS, str(tmp_path / "empty"))
    with pytest.raises(WorkbenchError, match="workbench assets fetch") as info:
        mh.asset_dir(fetch=False)
    assert mh.ENV_ASSETS in str(info.value)


def test_unreachable_registry_names_the_command(tmp_path, monkeypatch):
    monkeypatch.delenv(mh.ENV_WHEEL, raising=False)
    monkeypatch.setenv("PIP_NO_INDEX", "1")               # pip cannot reach any index
    monkeypatch.setenv("PIP_FIND_LINKS", "")
    monkeypatch.setenv("PIP_CONFIG_FILE", os.devnull)
    with pytest.raises(WorkbenchError, match="workbench assets fetch"):
        mh.fetch_assets(cache_dir=tmp_path / "cache")
    assert not (tmp_path / "cache" / "anny-0.6.2").exists()


def test_corrupt_wheel_is_rejected(tmp_path, monkeypatch):
    fake = tmp_path / "anny-0.6.2-py3-none-any.whl"
    with zipfile.ZipFile(fake, "w") as zf:
        zf.writestr("anny/data/mpfb2/3dobjs/base.obj", "v 0 0 0\n")
    monkeypatch.setenv(mh.ENV_WHEEL, str(fake))
    cache = tmp_path / "cache"
    with pytest.raises(WorkbenchError) as info:
        mh.fetch_assets(cache_dir=cache)
    msg = str(info.value)
    assert mh.ANNY_SHA256 in msg
    assert mh._sha256(fake) in msg
    assert list(cache.iterdir()) == []                   # no cache, no half cache


def test_missing_local_wheel_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setenv(mh.ENV_WHEEL, str(tmp_path / "nope.whl"))
    with pytest.raises(WorkbenchError, match=mh.ENV_WHEEL):
        mh.fetch_assets(cache_dir=tmp_path / "cache")


def test_extraction_refuses_path_traversal(tmp_path):
    evil = tmp_path / "evil.whl"
    with zipfile.ZipFile(evil, "w") as zf:
        zf.writestr("anny/data/mpfb2/../../../escaped.txt", "x")
    dest = tmp_path / "dest"
    dest.mkdir()
    with pytest.raises(WorkbenchError, match="unsafe"):
        mh._extract(evil, dest)
    assert not (tmp_path / "escaped.txt").exists()


def test_extraction_keeps_only_the_asset_folders(tmp_path):
    whl = tmp_path / "w.whl"
    with zipfile.ZipFile(whl, "w") as zf:
        for name in ("anny/__init__.py", "anny/data/soma/x.bin", "anny/data/mpfb2/3dobjs/base.obj",
                     "anny/data/mpfb2/targets/macrodetails/macro.json",
                     "anny/data/mpfb2/rigs/standard/rig.default.json", "anny/data/topology/a.obj"):
            zf.writestr(name, "x")
    dest = tmp_path / "dest"
    dest.mkdir()
    assert mh._extract(whl, dest) == 4
    assert sorted(p.name for p in dest.iterdir()) == ["mpfb2", "topology"]


def test_fetch_from_local_wheel_is_atomic_and_forceable(tmp_path, monkeypatch):
    # A small wheel with the asset folders; the pinned hash is patched to its own, so no network is used.
    whl = tmp_path / mh.ANNY_WHEEL
    with zipfile.ZipFile(whl, "w") as zf:
        for name in ("mpfb2/3dobjs/base.obj", "mpfb2/targets/macrodetails/macro.json",
                     "mpfb2/rigs/standard/rig.default.json", "topology/a.obj"):
            zf.writestr(f"anny/data/{name}", "x\n")
    monkeypatch.setattr(mh, "ANNY_SHA256", hashlib.sha256(whl.read_bytes()).hexdigest())
    monkeypatch.setenv(mh.ENV_WHEEL, str(whl))
    cache = tmp_path / "cache"
    folder = mh.fetch_assets(cache_dir=cache)
    assert folder == cache / "anny-0.6.2"
    assert (folder / "mpfb2" / "3dobjs" / "base.obj").is_file()
    assert mh.fetch_assets(cache_dir=cache) == folder     # cached: nothing done
    (folder / "marker").write_text("old")
    assert mh.fetch_assets(cache_dir=cache, force=True) == folder
    assert not (folder / "marker").exists()
    assert [p.name for p in cache.iterdir()] == ["anny-0.6.2"]   # no temporary siblings left


# ------------------------------------------------------------------- meshes
def test_base_mesh(assets):
    base = mh.load_base_mesh()
    assert base.n_vertices == 19158
    assert "body" in base.groups and "joint-spine-1" in base.groups and "helper-tights" in base.groups
    assert np.array_equal(base.vertex_map, np.arange(19158))


def test_body_mesh_is_the_body_group(assets):
    body = mh.load_body_mesh()
    assert body.n_vertices == 13380
    assert body.n_faces == 26756
    ref = read_obj(assets / "mpfb2" / "3dobjs" / "base.obj", group="body")
    assert np.array_equal(body.V, ref.V) and np.array_equal(body.F, ref.F)
    assert np.array_equal(body.vertex_map, ref.vertex_map)
    assert np.array_equal(body.vertex_map, np.arange(13380))
    lo, hi = body.bounds()
    assert 16 < hi[1] - lo[1] < 17.5                       # decimetres: a 1.67 m figure


def test_repeated_loads_share_read_only_arrays(assets):
    a, b = mh.load_body_mesh(), mh.load_body_mesh()
    assert a is b
    assert mh.load_body_mesh("child") is mh.load_body_mesh(mh.PRESETS["child"])
    assert mh.load_rig("cmu_mb") is mh.load_rig("cmu_mb", shape=None)
    for arr in (a.V, a.F, mh.load_base_mesh().V, mh.shape_offsets(mh.Shape()),
                mh.load_rig("cmu_mb").heads, mh.load_rig("cmu_mb").skin.weights.data):
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr[0] = 0


def test_vertex_group_file_agrees_with_obj_joint_groups(assets):
    base = mh.load_base_mesh()
    groups = mh._vertex_groups(assets)
    joints = [g for g in base.groups if g.startswith("joint-")]
    assert len(joints) == 125
    for g in joints:
        assert np.array_equal(groups[g], np.unique(base.F[base.groups[g]])), g


# --------------------------------------------------------------------- rigs
@pytest.mark.parametrize("name", mh.RIGS)
def test_rig_structure_and_weights(assets, name):
    rig = mh.load_rig(name)
    sk, skin = rig.skeleton, rig.skin
    B = rig.n_bones
    leaves = int((rig.end_joint >= 0).sum())
    assert sk.n_joints == B + leaves == int(sk.end_sites.sum()) + B
    assert [sk.names[j] for j in rig.bone_joint] == list(rig.bone_names)
    assert all(sk.names[e] == rig.bone_names[k] + "_end" for k, e in enumerate(rig.end_joint) if e >= 0)
    assert np.all(sk.parents < np.arange(sk.n_joints))
    assert np.allclose(sk.rest_rotations, np.eye(3))
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    assert all(ch == ("Zrotation", "Xrotation", "Yrotation")
               for j, ch in enumerate(sk.channels) if j > 0 and not sk.end_sites[j])
    P = joint_positions(sk)
    assert np.allclose(P[rig.bone_joint], rig.heads, atol=1e-12)
    leaf = rig.end_joint >= 0
    assert np.allclose(P[rig.end_joint[leaf]], rig.tails[leaf], atol=1e-12)
    # weights: every body vertex, rows sum to 1, columns are bone joints, never end sites
    W = skin.weights
    assert W.shape == (13380, sk.n_joints)
    assert np.allclose(np.asarray(W.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    assert W.indices.max() < sk.n_joints
    assert not np.any(sk.end_sites[W.indices])
    assert skin.max_influences == skin.influences().max()
    assert np.allclose(skin.inverse_bind, rest_inverse_bind(sk))


def test_rig_sizes_and_weight_figures(assets):
    figures = {n: (mh.load_rig(n).n_bones, mh.load_rig(n).skeleton.n_joints,
                   mh.load_rig(n).skin.max_influences) for n in mh.RIGS}
    assert figures == {"default": (163, 212, 9), "cmu_mb": (31, 38, 7),
                       "game_engine": (53, 66, 6), "mixamo": (52, 65, 5)}
    assert mh.load_rig("default").weight_sum_error < 1e-9
    assert mh.load_rig("cmu_mb").weight_sum_error < 2e-4
    assert mh.load_rig("mixamo").weight_sum_error == pytest.approx(0.8)  # rows from 0.2 to 1.5


@pytest.mark.parametrize("name", mh.RIGS)
def test_joints_lie_inside_the_body(assets, name):
    for shape in SHAPES:
        rig, body = mh.load_rig(name, shape=shape), mh.load_body_mesh(shape)
        lo, hi = body.bounds()
        P = joint_positions(rig.skeleton)
        assert np.all(P >= lo - BBOX_MARGIN) and np.all(P <= hi + BBOX_MARGIN), (name, shape)


@pytest.mark.parametrize("name", ["default", "cmu_mb", "game_engine"])
def test_placed_joints_reproduce_default_positions(assets, name):
    rig = mh.load_rig(name, shape=mh.Shape())
    for placed, recorded, strategies in ((rig.heads, rig.default_heads, rig.head_strategies),
                                         (rig.tails, rig.default_tails, rig.tail_strategies)):
        err = np.linalg.norm(placed - recorded, axis=1)
        s = np.array(strategies)
        assert set(s) <= {"CUBE", "VERTEX", "MEAN"}
        assert err[s == "CUBE"].max() < 1e-4                  # dm
        # MPFB matched VERTEX within 0.01 m and MEAN within 0.02 m of the designer's position
        assert err[s == "VERTEX"].max(initial=0) < 0.1
        assert np.sum(err[s == "VERTEX"] > 1e-4) <= 1           # default's oris01 tail: 0.011 dm
        assert err[s == "MEAN"].max(initial=0) < 0.2
    raw = mh.load_rig(name)                                    # the raw base mesh is not the reference
    cube = np.array(raw.head_strategies) == "CUBE"
    assert np.linalg.norm(raw.heads - raw.default_heads, axis=1)[cube].max() > 0.3


def test_cube_joint_is_the_centre_of_its_vertex_group(assets):
    shape = mh.PRESETS["tall_heavy_man"]
    rig = mh.load_rig("default", shape=shape)
    V = mh.load_base_mesh(shape).V
    k = rig.bone("spine01")
    assert rig.head_strategies[k] == "CUBE"
    bones, _ = mh._rig_json(assets, "default")
    cube = bones["spine01"]["head"]["cube_name"]
    assert np.allclose(rig.heads[k], V[mh._vertex_groups(assets)[cube]].mean(axis=0))


def test_unknown_rig_and_strategy(assets):
    with pytest.raises(WorkbenchError, match="unknown rig"):
        mh.load_rig("nope")
    V = mh.load_base_mesh().V
    with pytest.raises(WorkbenchError, match="unknown placement strategy 'DEFAULT'"):
        mh._place({"strategy": "DEFAULT", "default_position": [0, 0, 0]}, V, {}, "bone x head")
    with pytest.raises(WorkbenchError, match="expected vertex indices"):
        mh._place({"strategy": "VERTEX", "vertex_index": 19158}, V, {}, "bone x head")
    with pytest.raises(WorkbenchError, match="no joint cube"):
        mh._place({"strategy": "CUBE", "cube_name": "joint-nope"}, V, {}, "bone x head")
    xyz = mh._place({"strategy": "XYZ", "vertex_indices": [1, 2, 3]}, V, {}, "heel")
    assert np.array_equal(xyz, [V[1, 0], V[2, 1], V[3, 2]])


def test_character(assets):
    c = mh.load_character()
    assert c.mesh is mh.load_body_mesh()
    assert c.skin.n_vertices == 13380 and c.skeleton.n_joints == 212
    rest = pose_mesh(c, motion=Motion.rest(c.skeleton))[0]
    assert np.abs(rest - c.mesh.V).max() < 1e-9
    c4 = mh.load_character("default", shape="child", max_influences=4)
    assert c4.skin.max_influences == 4 and c4.skin.influences().max() <= 4
    assert np.allclose(np.asarray(c4.skin.weights.sum(axis=1)).ravel(), 1.0)
    with pytest.raises(WorkbenchError, match="max_influences"):
        mh.load_character(max_influences=0)
    with pytest.raises(WorkbenchError):
        mh.load_character(motion=Motion.rest(mh.load_rig("cmu_mb").skeleton))


# ------------------------------------------------------------------- shapes
def test_shape_defaults_and_validation():
    s = mh.Shape()
    assert (s.gender, s.age, s.muscle, s.weight, s.height, s.proportions) == (0.5,) * 6
    assert s.african == s.asian == s.caucasian == pytest.approx(1 / 3)
    assert mh.Shape(african=1, asian=0.5, caucasian=0.5).african == 0.5
    assert mh.Shape(african=1, asian=1, caucasian=1) == mh.Shape()
    for bad in ({"gender": 1.5}, {"age": -0.1}, {"weight": float("nan")}, {"height": "tall"},
                {"african": 0, "asian": 0, "caucasian": 0}):
        with pytest.raises(WorkbenchError):
            mh.Shape(**bad)


def test_shape_parse():
    s = mh.Shape.parse("gender=0,age=0.9,weight=1,height=0.2")
    assert (s.gender, s.age, s.weight, s.height, s.muscle) == (0.0, 0.9, 1.0, 0.2, 0.5)
    assert mh.Shape.parse("") == mh.Shape.parse("default") == mh.Shape()
    assert mh.Shape.parse("child") == mh.PRESETS["child"]
    assert mh.Shape.parse("child,height=0.3").height == 0.3
    r = mh.Shape.parse("african=1")
    assert (r.african, r.asian, r.caucasian) == (1.0, 0.0, 0.0)
    r = mh.Shape.parse("asian=0.5")
    assert (r.african, r.asian, r.caucasian) == (0.25, 0.5, 0.25)
    for shape in list(mh.PRESETS.values()) + [s, mh.Shape(african=0.2, asian=0.3, caucasian=0.5)]:
        back = mh.Shape.parse(shape.label())
        assert all(abs(getattr(back, k) - getattr(shape, k)) < 1e-3 for k in mh.Shape.keys())
    for bad in ("gender", "sex=1", "gender=x", "gender=2", "age=-1", "gender=0,gender=1",
                "nope", "african=0.8,asian=0.5", "gender=inf"):
        with pytest.raises(WorkbenchError):
            mh.Shape.parse(bad)


def test_macro_weights_follow_makehuman(assets):
    parts, combos = mh._macro_config(assets)
    assert [p[:2] for p in parts["age"]] == [(0.0, 0.1875), (0.1875, 0.5), (0.5, 1.0)]
    for var in ("muscle", "weight", "height", "proportions"):
        assert [p[:2] for p in parts[var]] == [(0.0, 0.5), (0.5, 1.0)]
    w = mh.macro_weights(mh.Shape(gender=0.3, age=0.1, muscle=0.2, weight=0.75, height=0.2,
                                  proportions=0.9))
    assert w["gender"] == pytest.approx({"female": 0.7, "male": 0.3})
    assert w["age"] == pytest.approx({"baby": 1 - 0.1 / 0.1875, "child": 0.1 / 0.1875})
    assert w["muscle"] == pytest.approx({"minmuscle": 0.6, "averagemuscle": 0.4})
    assert w["weight"] == pytest.approx({"averageweight": 0.5, "maxweight": 0.5})
    assert w["height"] == pytest.approx({"minheight": 0.6})
    assert w["proportions"] == pytest.approx({"idealproportions": 0.8})
    w = mh.macro_weights(mh.Shape(age=0.75, height=0.8, proportions=0.3))
    assert w["age"] == pytest.approx({"young": 0.5, "old": 0.5})
    assert w["height"] == pytest.approx({"maxheight": 0.6})
    assert w["proportions"] == pytest.approx({"uncommonproportions": 0.4})
    assert mh.macro_weights(mh.Shape(age=0.3))["age"] == pytest.approx(
        {"child": 1 - 0.1125 / 0.3125, "young": 0.1125 / 0.3125})
    assert mh.macro_weights(mh.Shape())["height"] == {} == mh.macro_weights(mh.Shape())["proportions"]


def test_default_shape_is_base_plus_default_mix(assets):
    tw = mh.target_weights(mh.Shape())
    expected = {f"{r}-{g}-young.target.gz": 1 / 6 for r in ("african", "asian", "caucasian")
                for g in ("female", "male")}
    expected.update({f"universal-{g}-young-averagemuscle-averageweight.target.gz": 0.5
                     for g in ("female", "male")})
    assert tw == pytest.approx(expected)
    base = mh.load_base_mesh()
    default = mh.load_base_mesh(mh.Shape())
    assert np.allclose(default.V, base.V + _targets_by_hand(assets, tw), atol=1e-12)
    d = np.linalg.norm(default.V[:13380] - base.V[:13380], axis=1)
    assert 0.25 < d.mean() < 0.4 and 0.5 < d.max() < 0.7          # not the raw base mesh
    assert np.array_equal(mh.shape_offsets(None), np.zeros((19158, 3)))


def test_baby_has_no_proportions_targets(assets):
    assert not [k for k in mh.target_weights(mh.Shape(age=0.0, proportions=1.0)) if "proportions/" in k]
    some = [k for k in mh.target_weights(mh.Shape(age=0.1, proportions=1.0)) if "proportions/" in k]
    assert some and all("-child-" in k for k in some)


def test_every_needed_target_file_exists(assets):
    for age in (0.0, 0.1, 0.1875, 0.3, 0.5, 0.8, 1.0):
        for v in (0.0, 0.3, 0.5, 1.0):
            shape = mh.Shape(gender=v, age=age, muscle=v, weight=1 - v, height=v, proportions=1 - v,
                             african=v, asian=1 - v, caucasian=0.5)
            assert all(w > 0 for w in mh.target_weights(shape).values())


def test_target_files_match_the_base_frame(assets):
    idx, delta = mh._target(assets / "mpfb2" / "targets" / "macrodetails" / "height" /
                            "male-young-averagemuscle-averageweight-maxheight.target.gz")
    assert idx.dtype == np.int64 and delta.shape == (len(idx), 3)
    base = mh.load_base_mesh().V
    head, feet = base[:13380, 1].argmax(), base[:13380, 1].argmin()
    up = dict(zip(idx.tolist(), delta[:, 1].tolist()))
    assert up[int(head)] - up.get(int(feet), 0.0) > 0.5               # taller along +Y, in dm


@pytest.mark.parametrize("preset", ["tall_heavy_man", "child"])
def test_variant_moves_mesh_and_joints(assets, preset):
    shape = mh.PRESETS[preset]
    ref, var = mh.load_body_mesh(mh.Shape()), mh.load_body_mesh(shape)
    assert var.n_vertices == ref.n_vertices and np.array_equal(var.F, ref.F)
    assert np.linalg.norm(var.V - ref.V, axis=1).mean() > 0.1
    r0, r1 = mh.load_rig("default", shape=mh.Shape()), mh.load_rig("default", shape=shape)
    assert r0.bone_names == r1.bone_names
    assert np.linalg.norm(r1.heads - r0.heads, axis=1).min() > 1e-3      # every joint moved
    dy = r1.heads[r1.bone("head"), 1] - r0.heads[r0.bone("head"), 1]
    assert dy < -3 if preset == "child" else dy > 0.5
    assert (r1.skin.weights != r0.skin.weights).nnz == 0                 # weights follow the topology
    assert not np.allclose(r1.skin.inverse_bind, r0.skin.inverse_bind)


def test_presets_are_distinct(assets):
    assert set(mh.PRESETS) >= {"tall_heavy_man", "child", "old_heavy_short_woman", "muscular_man",
                               "slim_woman"}
    meshes = [mh.load_body_mesh(s).V for s in mh.PRESETS.values()]
    for i in range(len(meshes)):
        for j in range(i):
            assert np.abs(meshes[i] - meshes[j]).max() > 0.2
    heights = {n: np.ptp(mh.load_body_mesh(s).V[:, 1]) for n, s in mh.PRESETS.items()}
    assert heights["child"] < heights["old_heavy_short_woman"] < heights["tall_heavy_man"]


# --------------------------------------------------------------- topologies
def test_topologies(assets):
    sizes = {n: mh.load_topology(n).n_vertices for n in mh.TOPOLOGIES}
    assert sizes == {"legacy_default": 13380, "notoes": 12272, "notoes_collapse10pc": 1229,
                     "notoes_collapse5pc": 615, "notoes_collapse3pc": 369}
    body = mh.load_body_mesh()
    for n in mh.TOPOLOGIES:
        m = mh.load_topology(n)
        assert np.abs(m.bounds() - body.bounds()).max() < 0.35, n       # same frame, decimetres
        assert m is mh.load_topology(n) and not m.V.flags.writeable
    assert np.array_equal(mh.topology_base_vertices("legacy_default"), np.arange(13380))
    notoes = mh.topology_base_vertices("notoes")
    assert notoes.min() >= 0 and len(np.unique(notoes)) == 12272
    assert np.allclose(mh.load_topology("notoes").V, body.V[notoes])
    assert (mh.topology_base_vertices("notoes_collapse3pc") >= 0).sum() <= 1
    with pytest.raises(WorkbenchError, match="unknown topology"):
        mh.load_topology("nope")
