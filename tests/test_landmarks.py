"""Landmarks: the JSON file, validation of bad input, and automatic landmarks measured against truth.

The automatic landmarks are checked against MakeHuman's ground truth: a shape
variant keeps the base topology, so each source point's barycentric
coordinates evaluated on the variant are its true position there; the
decimated topologies have the raw base mesh's shape, so there the truth is
the closest point of the target to the source point.
"""

import json
import logging
import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from workbench import Landmarks, Mesh, SurfacePoint, WorkbenchError
from workbench.assets.synthetic import tube_mesh
from workbench.stages.landmarks import (
    MIN_PAIRS, RECOMMENDED_PAIRS, FewLandmarksWarning, auto_landmarks, auto_landmarks_detailed,
    find_body_parts, format_landmarks, landmark_errors, load_landmarks, parse_landmarks,
    resolve_landmarks, save_landmarks, true_target_positions, validate_landmarks,
)

SOURCE = tube_mesh()                                   # 274 vertices, 544 faces
TARGET = tube_mesh(rings=9, segments=8, height=2.0)    # 74 vertices, 144 faces


def _interior_points(mesh, faces, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for f in faces:
        b = rng.uniform(0.05, 1.0, 3)
        out.append(SurfacePoint(int(f), b / b.sum()))
    return out


def _landmarks(k, seed=0):
    rng = np.random.default_rng(seed)
    fs = rng.choice(SOURCE.n_faces, k, replace=False)
    ft = rng.choice(TARGET.n_faces, k, replace=False)
    return Landmarks(_interior_points(SOURCE, fs, seed), _interior_points(TARGET, ft, seed + 1))


def _pairs(k, seed=0):
    """A valid decoded landmark file with `k` pairs (vertex and face points mixed)."""
    lm = _landmarks(k, seed)
    pairs = json.loads(format_landmarks(lm))
    pairs[0]["source"] = {"vertex": 7}
    return pairs


def _write(tmp_path, obj, name="lm.json"):
    path = tmp_path / name
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj), encoding="utf-8")
    return path


def _same(a: Landmarks, b: Landmarks) -> bool:
    if (a.weights is None) != (b.weights is None) or (a.weights is not None and
                                                       a.weights.tobytes() != b.weights.tobytes()):
        return False
    return len(a) == len(b) and all(
        p.face == q.face and p.barycentric.tobytes() == q.barycentric.tobytes()
        for side in ("source", "target") for p, q in zip(getattr(a, side), getattr(b, side)))


# ------------------------------------------------------------------------- files
def test_round_trip_is_exact(tmp_path):
    lm = _landmarks(60)
    path = save_landmarks(tmp_path / "sub" / "pairs.json", lm)
    assert isinstance(json.loads(path.read_text()), list)          # DESIGN.md: a list of pairs
    assert _same(load_landmarks(path, SOURCE, TARGET), lm)
    path2 = save_landmarks(tmp_path / "meta.json", lm, meta={"made_by": "test", "seed": 3})
    obj = json.loads(path2.read_text())
    assert obj["meta"] == {"made_by": "test", "seed": 3} and len(obj["pairs"]) == 60
    assert _same(load_landmarks(path2, SOURCE, TARGET), lm)
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_pair_weights_are_optional_and_round_trip(tmp_path):
    pairs = _pairs(60)
    assert load_landmarks(_write(tmp_path, pairs), SOURCE, TARGET).weights is None   # no key, no weights
    pairs[3]["weight"] = 10
    pairs[4]["weight"] = 0.25
    lm = load_landmarks(_write(tmp_path, pairs), SOURCE, TARGET)
    w = np.ones(60)
    w[3], w[4] = 10.0, 0.25                                          # a pair without the key weighs 1
    assert lm.weights.tolist() == w.tolist()
    back = load_landmarks(save_landmarks(tmp_path / "w.json", lm), SOURCE, TARGET)
    assert _same(back, lm)
    assert [p.get("weight") for p in json.loads((tmp_path / "w.json").read_text())][2:5] == [1.0, 10.0, 0.25]


def test_vertex_points_become_surface_points(tmp_path):
    pairs = _pairs(RECOMMENDED_PAIRS)
    pairs[1]["target"] = {"vertex": 73}
    lm = load_landmarks(_write(tmp_path, {"pairs": pairs}), SOURCE, TARGET)
    np.testing.assert_array_equal(lm.source[0].position(SOURCE), SOURCE.V[7])
    np.testing.assert_array_equal(lm.target[1].position(TARGET), TARGET.V[73])
    assert lm.source[0] == lm.source[0] and sorted(lm.source[0].barycentric.tolist()) == [0, 0, 1]


def test_save_refuses_bad_meta(tmp_path):
    with pytest.raises(WorkbenchError, match="meta"):
        save_landmarks(tmp_path / "x.json", _landmarks(5), meta={"a": float("nan")})
    with pytest.raises(WorkbenchError, match="meta must be a dict"):
        save_landmarks(tmp_path / "x.json", _landmarks(5), meta=[1])
    assert not (tmp_path / "x.json").exists()


def _set(path_in_obj, value):
    def edit(pairs):
        node = pairs
        for key in path_in_obj[:-1]:
            node = node[key]
        node[path_in_obj[-1]] = value
        return pairs
    return edit


def _delete(path_in_obj):
    def edit(pairs):
        node = pairs
        for key in path_in_obj[:-1]:
            node = node[key]
        del node[path_in_obj[-1]]
        return pairs
    return edit


BAD = [
    # (edit of a valid 60-pair list, expected message part)
    (_set([2, "source"], {"vertex": 274}), r"pair 2: source: vertex 274 does not exist \(the mesh has 274"),
    (_set([2, "target"], {"vertex": -1}), r"pair 2: target: vertex -1 does not exist"),
    (_set([1, "target", "face"], 144), r"pair 1: target: face 144 out of range \(the mesh has 144 faces\)"),
    (_set([1, "source", "face"], -3), r"pair 1: source: face -3 out of range"),
    (_set([3, "source", "barycentric"], [0.5, 0.5]), r"pair 3: source: barycentric: expected a list of 3"),
    (_set([3, "source", "barycentric"], [0.5, 0.25, "0.25"]), r"pair 3: source: .*list of 3 numbers"),
    (_set([3, "target", "barycentric"], 1.0), r"pair 3: target: .*list of 3 numbers"),
    (_set([4, "source", "barycentric"], [-0.1, 0.6, 0.5]), r"pair 4: source: .*values >= 0"),
    (_set([4, "target", "barycentric"], [0.2, 0.2, 0.2]), r"pair 4: target: .*summing to 1"),
    (_set([4, "target", "barycentric"], [0.5, 0.5, 1e-5]), r"pair 4: target: .*summing to 1"),
    (_set([5, "source", "barycentric"], [float("nan"), 0.5, 0.5]), r"pair 5: source: .*finite"),
    (_set([5, "target", "barycentric"], [float("inf"), 0.0, 0.0]), r"pair 5: target: .*finite"),
    (_set([5, "target", "barycentric"], [10 ** 400, 0, 0]), r"pair 5: target: .*finite"),
    (_set([6, "source"], {"vertex": float("nan")}), r"pair 6: source: vertex: expected an integer"),
    (_set([6, "source"], {"vertex": 3.0}), r"pair 6: source: vertex: expected an integer"),
    (_set([6, "source"], {"vertex": True}), r"pair 6: source: vertex: expected an integer"),
    (_set([6, "target"], {"vertex": "3"}), r"pair 6: target: vertex: expected an integer"),
    (_set([6, "target", "face"], 2.0), r"pair 6: target: face: expected an integer"),
    (_delete([7, "target"]), r"pair 7: missing key 'target'"),
    (_delete([7, "source", "barycentric"]), r"pair 7: source: missing key 'barycentric'"),
    (_set([7, "source", "weight"], 1), r"pair 7: source: unknown key"),
    (_set([7, "note"], "x"), r"pair 7: unknown key\(s\) \['note'\]"),
    (_set([5, "weight"], 0), r"pair 5: weight: expected a positive number, got 0"),
    (_set([5, "weight"], -2.5), r"pair 5: weight: expected a positive number"),
    (_set([5, "weight"], "3"), r"pair 5: weight: expected a positive number, got '3'"),
    (_set([5, "weight"], True), r"pair 5: weight: expected a positive number, got True"),
    (_set([5, "weight"], 10 ** 400), r"pair 5: weight: expected a positive number"),
    (_set([8, "source"], {"vertex": 1, "face": 0}), r"pair 8: source: a vertex point takes only"),
    (_set([8, "target"], [0, 1]), r"pair 8: target: expected \{'vertex': i\}"),
    (_set([8, "target"], {"point": 1}), r"pair 8: target: expected \{'vertex': i\}"),
    (_set([9], [1, 2]), r"pair 9: expected an object"),
    (lambda p: p + [p[3]], r"pair 60: source: the same source point as pair 3"),
    (_set([11, "target"], None), r"pair 11: target: expected"),
]


@pytest.mark.parametrize("edit, message", BAD, ids=[m for _, m in BAD])
def test_bad_pairs_name_file_and_pair(tmp_path, edit, message):
    path = _write(tmp_path, edit(_pairs(60)), name="bad.json")
    with pytest.raises(WorkbenchError, match=message) as info:
        load_landmarks(path, SOURCE, TARGET)
    assert str(info.value).startswith(str(path) + ": ")


def test_duplicate_points(tmp_path):
    pairs = _pairs(60)
    pairs[9]["target"] = pairs[4]["target"]
    with pytest.raises(WorkbenchError, match=r"pair 9: target: the same target point as pair 4"):
        parse_landmarks(pairs, SOURCE, TARGET)
    # the same place written two ways: a vertex, and a corner of a face using it
    pairs = _pairs(60)
    f = int(np.argwhere(SOURCE.F == 100)[-1][0])
    b = [0.0, 0.0, 0.0]
    b[int(np.flatnonzero(SOURCE.F[f] == 100)[0])] = 1.0
    pairs[2]["source"] = {"vertex": 100}
    pairs[12]["source"] = {"face": f, "barycentric": b}
    with pytest.raises(WorkbenchError, match=r"pair 12: source: the same source point as pair 2"):
        parse_landmarks(pairs, SOURCE, TARGET)


def test_file_level_errors(tmp_path):
    with pytest.raises(WorkbenchError, match=r"2 landmark pairs: need at least 3 pairs for alignment"):
        load_landmarks(_write(tmp_path, _pairs(2)), SOURCE, TARGET)
    with pytest.raises(WorkbenchError, match="at least 3 pairs"):
        load_landmarks(_write(tmp_path, []), SOURCE, TARGET)
    text = json.dumps(_pairs(4), indent=1).replace('"target"', '"target" x', 1)
    with pytest.raises(WorkbenchError, match=r"bad.json: line \d+, column \d+: malformed JSON"):
        load_landmarks(_write(tmp_path, text, "bad.json"), SOURCE, TARGET)
    with pytest.raises(WorkbenchError, match="expected a list of pairs or an object"):
        load_landmarks(_write(tmp_path, "42"), SOURCE, TARGET)
    with pytest.raises(WorkbenchError, match=r"missing key 'pairs'"):
        load_landmarks(_write(tmp_path, {"meta": {}}), SOURCE, TARGET)
    with pytest.raises(WorkbenchError, match=r"unknown top-level key"):
        load_landmarks(_write(tmp_path, {"pairs": _pairs(3), "extra": 1}), SOURCE, TARGET)
    with pytest.raises(WorkbenchError, match=r"'meta' must be an object"):
        load_landmarks(_write(tmp_path, {"pairs": _pairs(3), "meta": 3}), SOURCE, TARGET)
    with pytest.raises(WorkbenchError, match="no such file"):
        load_landmarks(tmp_path / "missing.json", SOURCE, TARGET)
    (tmp_path / "latin1.json").write_bytes(b'[{"source": "\xe9"}]')
    with pytest.raises(WorkbenchError, match="not UTF-8"):
        load_landmarks(tmp_path / "latin1.json", SOURCE, TARGET)
    with pytest.raises(WorkbenchError, match="malformed JSON"):
        load_landmarks(_write(tmp_path, "[" + "9" * 5000 + "]"), SOURCE, TARGET)


def test_warning_under_fifty_pairs(tmp_path, caplog):
    path = _write(tmp_path, _pairs(RECOMMENDED_PAIRS - 1), name="few.json")
    with caplog.at_level(logging.WARNING, logger="workbench.stages.landmarks"):
        with pytest.warns(FewLandmarksWarning, match=r"few.json: 49 landmark pairs: the thesis uses at least 50"):
            lm = load_landmarks(path, SOURCE, TARGET)
    assert len(lm) == 49 and any("49 landmark pairs" in r.getMessage() for r in caplog.records)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(load_landmarks(_write(tmp_path, _pairs(RECOMMENDED_PAIRS)), SOURCE, TARGET)) == 50


def test_validate_in_memory():
    lm = _landmarks(60)
    validate_landmarks(lm, SOURCE, TARGET)
    small = tube_mesh(rings=3, segments=4)                     # 24 faces
    with pytest.raises(WorkbenchError, match=r"pair \d+: target: face \d+ out of range \(the mesh has 24 faces\)"):
        validate_landmarks(lm, SOURCE, small)
    p = lm.source
    with pytest.raises(WorkbenchError, match=r"pair 5: source: the same source point as pair 0"):
        validate_landmarks(Landmarks(p[:5] + p[:1] + p[6:], lm.target), SOURCE, TARGET)
    with pytest.raises(WorkbenchError, match="at least 3 pairs for alignment"):
        validate_landmarks(Landmarks(p[:2], lm.target[:2]), SOURCE, TARGET)
    with pytest.raises(WorkbenchError, match="expected Landmarks"):
        validate_landmarks([p], SOURCE, TARGET)
    with pytest.warns(FewLandmarksWarning):
        validate_landmarks(Landmarks(p[:MIN_PAIRS], lm.target[:MIN_PAIRS]), SOURCE, TARGET)


def test_resolve_landmarks(tmp_path):
    lm = _landmarks(60)
    assert resolve_landmarks(lm, SOURCE, TARGET) is lm
    path = save_landmarks(tmp_path / "r.json", lm)
    assert _same(resolve_landmarks(str(path), SOURCE, TARGET), lm)
    assert _same(resolve_landmarks(path, SOURCE, TARGET), lm)
    with pytest.raises(WorkbenchError, match="expected a file path, a Landmarks object or 'auto'"):
        resolve_landmarks(42, SOURCE, TARGET)
    with pytest.raises(WorkbenchError, match="no such file"):
        resolve_landmarks("automatic", SOURCE, TARGET)


# -------------------------------------------------------------------- properties
def _points(mesh, n_points):
    bary = st.lists(st.floats(0.0, 1.0, allow_nan=False), min_size=3, max_size=3).filter(lambda b: sum(b) > 1e-3)
    return st.tuples(st.lists(st.integers(0, mesh.n_faces - 1), min_size=n_points, max_size=n_points, unique=True),
                     st.lists(bary, min_size=n_points, max_size=n_points))


@st.composite
def landmark_sets(draw):
    k = draw(st.integers(MIN_PAIRS, 70))
    out = []
    for mesh in (SOURCE, TARGET):
        faces, barys = draw(_points(mesh, k))
        pts = [SurfacePoint(f, np.array(b) / sum(b)) for f, b in zip(faces, barys)]
        P = np.array([p.position(mesh) for p in pts])
        d = np.linalg.norm(P[:, None] - P[None], axis=2) + np.eye(k)
        if d.min() < 1e-6:                          # two points on a shared edge or corner
            pts = [SurfacePoint(f, np.array([0.25, 0.25, 0.5])) for f in faces]
        out.append(pts)
    weights = draw(st.none() | st.lists(st.floats(1e-6, 1e6, allow_nan=False), min_size=k, max_size=k))
    return Landmarks(*out, weights=weights)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(lm=landmark_sets(), meta=st.none() | st.dictionaries(st.text(max_size=5), st.integers(), max_size=3))
def test_property_round_trip(tmp_path, lm, meta):
    path = save_landmarks(tmp_path / "p.json", lm, meta=meta)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FewLandmarksWarning)
        back = load_landmarks(path, SOURCE, TARGET)
    assert _same(back, lm)


BAD_VALUES = st.sampled_from([None, True, "1", 1.5, -1, 10 ** 6, [], {}, [0.5], [1, 0], float("nan"),
                              float("inf"), [0.2, 0.2, 0.2], [-1.0, 1.0, 1.0], [1.0, 0.0, "0"], {"x": 1}])


@settings(max_examples=150, deadline=None)
@given(k=st.integers(0, 11), side=st.sampled_from(["source", "target"]),
       key=st.sampled_from(["face", "barycentric", "vertex", "self"]), bad=BAD_VALUES)
def test_property_structural_corruption_names_the_pair(k, side, key, bad):
    pairs = _pairs(12, seed=5)
    pairs[0]["source"] = {"face": 3, "barycentric": [0.2, 0.3, 0.5]}
    if key == "self":
        pairs[k][side] = bad
    elif key == "vertex":
        pairs[k][side] = {"vertex": bad}
    else:
        pairs[k][side][key] = bad
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FewLandmarksWarning)
        with pytest.raises(WorkbenchError, match=rf"lm.json: pair {k}: {side}: "):
            parse_landmarks(pairs, SOURCE, TARGET, path="lm.json")


VALID_TEXT = format_landmarks(_landmarks(8, seed=2), meta={"note": "ok"})


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_property_text_corruption_raises_only_workbench_error(tmp_path, data):
    """Random edits of a valid file: it loads, or fails with a WorkbenchError naming the file."""
    text = VALID_TEXT
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(text)))
        j = data.draw(st.integers(i, min(len(text), i + 8)))
        repl = data.draw(st.text(alphabet='{}[]":,.-0123456789eE aftrunlsxNI\n\\', max_size=4))
        text = text[:i] + repl + text[j:]
    path = tmp_path / "edited.json"
    path.write_text(text, encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FewLandmarksWarning)
        try:
            lm = load_landmarks(path, SOURCE, TARGET)
        except WorkbenchError as exc:
            assert str(exc).startswith(str(path) + ": ")
            return
    assert isinstance(lm, Landmarks) and len(lm) >= MIN_PAIRS


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(0, len(VALID_TEXT) - 3), flip=st.binary(min_size=1, max_size=3))
def test_property_truncated_or_binary_file_raises_workbench_error(tmp_path, cut, flip):
    path = tmp_path / "c.json"
    path.write_bytes(VALID_TEXT.encode()[:cut] + flip)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FewLandmarksWarning)
        try:
            load_landmarks(path, SOURCE, TARGET)
        except WorkbenchError as exc:
            assert str(exc).startswith(str(path))


# ----------------------------------------------------------------- error measure
def test_landmark_errors_units():
    lm = _landmarks(10)
    _, P = lm.positions(SOURCE, TARGET)
    truth = P + np.array([0.0, 0.0, 0.02])
    err = landmark_errors(lm, SOURCE, TARGET, truth)
    assert err.height == pytest.approx(2.0)
    np.testing.assert_allclose(err.percent, 1.0)
    assert err.mean == pytest.approx(1.0) and err.max == pytest.approx(1.0)
    assert landmark_errors(lm, SOURCE, TARGET, truth, height=4.0).mean == pytest.approx(0.5)
    with pytest.raises(WorkbenchError, match=r"expected shape \(10, 3\)"):
        landmark_errors(lm, SOURCE, TARGET, truth[:3])
    with pytest.raises(WorkbenchError, match="height must be a positive"):
        landmark_errors(lm, SOURCE, TARGET, truth, height=0)
    # a known correspondence: the source itself, scaled, is the truth
    same = Landmarks(lm.source, lm.source)
    scaled = SOURCE.with_vertices(SOURCE.V * 2)
    np.testing.assert_allclose(true_target_positions(same, scaled), 2 * same.positions(SOURCE, SOURCE)[0])


def test_auto_rejects_a_non_humanoid():
    with pytest.raises(WorkbenchError, match="found 2 extremities, a humanoid needs 5"):
        auto_landmarks(SOURCE, SOURCE)
    with pytest.raises(WorkbenchError, match="need at least 3 pairs"):
        auto_landmarks(SOURCE, SOURCE, n=2)
    with pytest.raises(WorkbenchError, match="n must be an integer"):
        auto_landmarks(SOURCE, SOURCE, n=60.0)


# ------------------------------------------------------- automatic, on MakeHuman
# Measured (n=60, seed 0; % of body height): tall_heavy_man 0.67 mean / 2.12 max, child 0.71 / 2.23,
# slim_woman 0.56 / 1.54; raw base -> notoes_collapse10pc 0.60 / 2.07, -> notoes_collapse3pc 0.90 / 2.53.
MEAN_LIMIT = 1.0       # % of body height, same-topology variants
P95_LIMIT = 2.5
DECIMATED_MEAN_LIMIT = 1.3


@pytest.fixture(scope="module")
def mh():
    from workbench.assets import makehuman
    return makehuman


@pytest.fixture(scope="module")
def source(mh):
    return mh.load_body_mesh(mh.Shape())


@pytest.fixture(scope="module")
def child_auto(mh, source):
    target = mh.load_body_mesh(mh.PRESETS["child"])
    return target, auto_landmarks_detailed(source, target)


@pytest.mark.assets
def test_body_parts_and_frame(mh, source):
    parts = find_body_parts(source)
    # MakeHuman: Y up, facing +Z, the character's left at +X (workbench.assets.makehuman)
    np.testing.assert_allclose(parts.up, [0, 1, 0], atol=0.05)
    np.testing.assert_allclose(parts.front, [0, 0, 1], atol=0.05)
    np.testing.assert_allclose(parts.left, [1, 0, 0], atol=0.05)
    pos = parts.positions(source)
    assert pos["left_hand"][0] > 4 and pos["right_hand"][0] < -4
    assert pos["left_foot"][0] > 1 and pos["right_foot"][0] < -1 and pos["left_foot"][1] < -7.5
    assert pos["head_top"][1] > 8.3 and abs(pos["crotch"][0]) < 1e-6


@pytest.mark.assets
def test_auto_count_valid_and_deterministic(child_auto, source):
    target, res = child_auto
    lm = res.landmarks
    assert len(lm) == 60 and res.n_candidates >= 100 and len(set(res.names)) == 60
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        validate_landmarks(lm, source, target)
    assert res.names[:6] == ("head_top", "left_hand_tip", "right_hand_tip", "left_foot_tip",
                             "right_foot_tip", "crotch")
    assert lm.weights.tolist() == [1.0, 10.0, 10.0] + [1.0] * 57    # the hand tips are the surest points
    again = auto_landmarks(source, target, seed=0)
    assert _same(again, lm)
    other = auto_landmarks(source, target, seed=1)
    assert not _same(other, lm)
    assert len(auto_landmarks(source, target, n=120)) == 120


@pytest.mark.assets
@pytest.mark.parametrize("preset", ["tall_heavy_man", "child", "slim_woman"])
def test_auto_error_on_shape_variants(mh, source, child_auto, preset):
    target = child_auto[0] if preset == "child" else mh.load_body_mesh(mh.PRESETS[preset])
    lm = child_auto[1].landmarks if preset == "child" else auto_landmarks(source, target)
    err = landmark_errors(lm, source, target, true_target_positions(lm, target))
    assert err.mean < MEAN_LIMIT and err.p95 < P95_LIMIT, err


@pytest.mark.assets
def test_auto_left_hand_lands_on_left_hand(child_auto, source):
    target, res = child_auto
    lm, names = res.landmarks, res.names
    truth = true_target_positions(lm, target)
    _, P = lm.positions(source, target)
    height = np.ptp(target.V[:, 1])
    for name in ("left_hand_tip", "right_hand_tip", "left_foot_tip", "right_foot_tip"):
        k = res.index(name)
        assert np.linalg.norm(P[k] - truth[k]) < 0.01 * height, name
    # every landmark on the source's left (+X) lands on the target's left
    Ps, _ = lm.positions(source, target)
    side = [i for i, n in enumerate(names) if n.startswith(("LA", "LL", "left"))]
    assert len(side) >= 10 and np.all(Ps[side, 0] > 0) and np.all(P[side, 0] > 0)


@pytest.mark.assets
def test_auto_is_invariant_to_similarity_and_facing(child_auto, source):
    target, res = child_auto
    _, P0 = res.landmarks.positions(source, target)
    R = Rotation.from_euler("xyz", [30, 100, -20], degrees=True).as_matrix()
    moved = Mesh(3.7 * target.V @ R.T + [5, -2, 40], target.F)
    lm = auto_landmarks(source, moved)
    _, P1 = lm.positions(source, moved)
    np.testing.assert_allclose(((P1 - [5, -2, 40]) / 3.7) @ R, P0, atol=1e-9)
    # facing -Z: the left hand is now at -X, and still the same vertex
    turned = Mesh(target.V * [-1, 1, -1], target.F)
    lm = auto_landmarks(source, turned)
    k = res.index("left_hand_tip")
    assert lm.target[k].position(turned)[0] < -2
    np.testing.assert_allclose(lm.target[k].position(target), P0[k])


@pytest.mark.assets
def test_auto_mirror_image_swaps_anatomical_sides(child_auto, source):
    """A mirror image (x -> -x) still faces +Z with its head up, so its left (up x front) is +X:
    its left hand is the image of the original right hand. Left/right follow anatomy, not indices."""
    target, res = child_auto
    mirror = Mesh(target.V * [-1, 1, 1], target.F[:, ::-1])
    lm = auto_landmarks(source, mirror)
    k = res.index("left_hand_tip")
    p = lm.target[k].position(mirror)
    right_tip = res.target_parts.right_hand.position(target) * [-1, 1, 1]
    assert p[0] > 2 and np.linalg.norm(p - right_tip) < 1e-9
    np.testing.assert_allclose(find_body_parts(mirror).left, [1, 0, 0], atol=0.05)


@pytest.mark.assets
@pytest.mark.parametrize("topology", ["notoes_collapse10pc", "notoes_collapse3pc"])
def test_auto_on_decimated_topology(mh, topology):
    raw = mh.load_body_mesh()               # the topologies have the raw base mesh's shape
    target = mh.load_topology(topology)
    res = auto_landmarks_detailed(raw, target)
    lm = res.landmarks
    assert len(lm) == 60
    validate_landmarks(lm, raw, target)
    err = landmark_errors(lm, raw, target, true_target_positions(lm, raw, target_mesh=target))
    assert err.mean < DECIMATED_MEAN_LIMIT, err
    k = res.index("left_hand_tip")
    assert lm.target[k].position(target)[0] > 4


@pytest.mark.assets
def test_auto_uses_the_largest_component_and_welds_seams(child_auto, source):
    target, res = child_auto
    _, P0 = res.landmarks.positions(source, target)
    # a detached blob (an eye, a prop) does not matter
    ball = tube_mesh(rings=4, segments=6, height=0.3, radius=0.2)
    extra = Mesh(np.r_[target.V, ball.V + [0, 0, 5]], np.r_[target.F, ball.F + target.n_vertices])
    lm = auto_landmarks(source, extra)
    np.testing.assert_allclose(lm.positions(source, extra)[1], P0, atol=1e-12)
    # the right half's vertices duplicated (a UV seam down the midline) gives the same points
    F, V = target.F.copy(), target.V
    right = V[F].mean(axis=1)[:, 0] < 0
    used = np.unique(F[right])
    remap = np.arange(len(V))
    remap[used] = len(V) + np.arange(len(used))
    F[right] = remap[F[right]]
    split = Mesh(np.r_[V, V[used]], F)
    lm = auto_landmarks(source, split)
    np.testing.assert_allclose(lm.positions(source, split)[1], P0, atol=1e-12)
