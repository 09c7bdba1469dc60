"""OBJ: groups, polygons fanned with the vertex order kept, exact round trips, strict errors."""

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from workbench import WorkbenchError
from workbench.io.obj import format_obj, parse_obj, read_obj, write_obj
from workbench.assets.synthetic import tube_mesh

SAMPLE = """# a quad, a pentagon and a triangle in two groups
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 2 0 0
v 2 1 0
vt 0 0
vn 0 0 1
g first
usemtl skin
f 1/1/1 2/1/1 3/1/1 4/1/1
g second
s off
f 2//1 5//1 6//1 3//1 -3//1
f -1 -2 -3
"""


def test_groups_and_fan_triangulation():
    m = parse_obj(SAMPLE)
    assert m.n_vertices == 6
    assert m.F.tolist()[:2] == [[0, 1, 2], [0, 2, 3]]            # quad fanned from its first corner
    assert m.F.tolist()[2:5] == [[1, 4, 5], [1, 5, 2], [1, 2, 3]]  # pentagon (with a negative index)
    assert m.F.tolist()[5] == [5, 4, 3]                           # relative indices
    assert m.groups["first"].tolist() == [0, 1] and m.groups["second"].tolist() == [2, 3, 4, 5]


def test_group_selection_keeps_order_and_maps_back():
    m = parse_obj(SAMPLE, group="second")
    assert m.vertex_map.tolist() == [1, 2, 3, 4, 5]
    full = parse_obj(SAMPLE)
    assert np.allclose(m.V, full.V[m.vertex_map])
    assert np.all(m.vertex_map[m.F] == full.F[full.groups["second"]])
    with pytest.raises(WorkbenchError, match="no group 'third'"):
        parse_obj(SAMPLE, group="third")


@pytest.mark.parametrize("text,where,msg", [
    ("v 0 0 0\nv 1 0 0\nf 1 2 3\n", "line 3", "only 2 vertices"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", None, "no faces"),
    ("v 0 0\n", "line 1", "expected 'v x y z'"),
    ("v 0 a 0\n", "line 1", "expected three numbers"),
    ("v 0 0 nan\n", "line 1", "not finite"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "line 4", "at least 3 corners"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "line 4", "index 0"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", "line 4", "expected a vertex index"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 2\n", "line 4", "twice"),
    ("v 0 0 0\nbogus 1\n", "line 2", "unknown OBJ statement"),
])
def test_bad_input_names_file_and_line(text, where, msg):
    with pytest.raises(WorkbenchError, match=msg) as err:
        parse_obj(text, path="bad.obj")
    assert str(err.value).startswith("bad.obj")
    if where:
        assert where in str(err.value)


def test_write_read_round_trip_is_exact(tmp_path):
    m = tube_mesh()
    m = m.with_vertices(m.V * np.pi)
    path = tmp_path / "tube.obj"
    write_obj(path, m)
    back = read_obj(path)
    assert np.array_equal(back.V, m.V) and np.array_equal(back.F, m.F)
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_reader_does_not_modify_input(tmp_path):
    path = tmp_path / "s.obj"
    path.write_text(SAMPLE)
    before = (path.stat().st_mtime_ns, path.read_bytes())
    read_obj(path)
    assert (path.stat().st_mtime_ns, path.read_bytes()) == before


def test_missing_file():
    with pytest.raises(WorkbenchError, match="no such file"):
        read_obj("/nonexistent/x.obj")


@st.composite
def meshes(draw):
    n = draw(st.integers(3, 12))
    coords = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
    V = np.array(draw(st.lists(st.tuples(coords, coords, coords), min_size=n, max_size=n)))
    faces = draw(st.lists(st.lists(st.integers(0, n - 1), min_size=3, max_size=3, unique=True),
                          min_size=1, max_size=10))
    labels = draw(st.lists(st.sampled_from(["", "a", "b c"]), min_size=len(faces), max_size=len(faces)))
    groups = {g: [i for i, l in enumerate(labels) if l == g] for g in {"a", "b c"} if g in labels}
    from workbench.model import Mesh
    return Mesh(V, np.array(faces), groups=groups)


@settings(max_examples=60, deadline=None)
@given(meshes())
def test_round_trip_property(m):
    back = parse_obj(format_obj(m))
    assert np.array_equal(back.V, m.V) and np.array_equal(back.F, m.F)
    for g, idx in m.groups.items():
        assert back.groups[g].tolist() == list(idx)


VALID = format_obj(tube_mesh(rings=3, segments=4))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_corruptions_raise_workbench_error_only(data):
    text = VALID
    kind = data.draw(st.sampled_from(["truncate", "delete", "garbage", "swap"]))
    if kind == "truncate":
        text = text[: data.draw(st.integers(0, len(text)))]
    elif kind == "delete":
        i = data.draw(st.integers(0, len(text) - 1))
        text = text[:i] + text[i + data.draw(st.integers(1, 20)):]
    elif kind == "garbage":
        i = data.draw(st.integers(0, len(text) - 1))
        text = text[:i] + data.draw(st.sampled_from(["x", "-0", "/", "nan", "1e999", "f 9 9 9", "\x00"])) + text[i:]
    else:
        lines = text.splitlines()
        i, j = data.draw(st.integers(0, len(lines) - 1)), data.draw(st.integers(0, len(lines) - 1))
        lines[i], lines[j] = lines[j], lines[i]
        text = "\n".join(lines)
    try:
        parse_obj(text, path="c.obj")
    except WorkbenchError:
        pass
