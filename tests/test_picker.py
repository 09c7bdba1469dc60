"""The landmark picker: its state under simulated clicks, and the widget assembled off screen.

The state (snapping, pairing rules, undo / delete / clear, save / load) is
pure Python and tested directly. The widget is built on an off-screen
plotter; a click is simulated through VTK's interactor at the screen position
of a mesh point, which runs pyvista's picking and the registered callback as
a mouse click would, and the table text and the counter must follow.
"""

import json
import os

import numpy as np
import pytest

from workbench import Landmarks, SurfacePoint, WorkbenchError
from workbench.assets.synthetic import tube_mesh
from workbench.geometry.closest import closest_points
from workbench.stages.landmarks import FewLandmarksWarning, load_landmarks
from workbench.viz import LandmarkPicker, PickerState

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")

SOURCE = tube_mesh()                                               # 274 vertices
TARGET = tube_mesh(rings=9, segments=8, height=2.0).with_vertices(
    tube_mesh(rings=9, segments=8, height=2.0).V * 1.5 + [3.0, 0.0, 0.0])


def _off_surface(mesh, k, push, seed=0):
    """k points near `mesh`: random surface points moved by `push` along a random direction."""
    rng = np.random.default_rng(seed)
    faces = rng.integers(0, mesh.n_faces, k)
    b = rng.uniform(0.05, 1.0, (k, 3))
    b /= b.sum(1, keepdims=True)
    on = np.einsum("ki,kij->kj", b, mesh.V[mesh.F[faces]])
    d = rng.normal(size=(k, 3))
    return on + push * d / np.linalg.norm(d, axis=1, keepdims=True)


def _pairs(state, k, seed=0):
    S, T = _off_surface(SOURCE, k, 1e-3, seed), _off_surface(TARGET, k, 1e-3, seed + 1)
    for s, t in zip(S, T):
        assert state.pick("source", s) == "pending"
        assert state.pick("target", t) == "paired"
    return S, T


# ------------------------------------------------------------------------- state
def test_snapping_puts_the_point_on_the_surface():
    state = PickerState(SOURCE, TARGET)
    P = _off_surface(SOURCE, 20, 0.02, seed=3)
    for p in P:
        sp = state.snap("source", p)
        on = sp.position(SOURCE)
        truth = closest_points(p[None], SOURCE.V, SOURCE.F)
        assert np.sqrt(truth.sqr_distance[0]) == pytest.approx(np.linalg.norm(on - p), abs=1e-9)
        assert np.sqrt(closest_points(on[None], SOURCE.V, SOURCE.F).sqr_distance[0]) < 1e-9
        assert sp.barycentric.min() >= 0 and sp.barycentric.sum() == pytest.approx(1.0)


def test_pairing_rules():
    state = PickerState(SOURCE, TARGET)
    t0 = TARGET.V[5]
    assert state.pick("target", t0) == "ignored" and len(state) == 0 and not state.can_undo
    assert state.pick("source", SOURCE.V[10]) == "pending"
    assert state.pick("source", SOURCE.V[20]) == "replaced"          # a second source click replaces
    assert np.allclose(state.pending_position(), SOURCE.V[20])
    assert len(state) == 0 and len(state.landmarks()) == 0           # pending is not a pair
    assert state.pick("target", t0) == "paired" and state.pending is None
    Ps, Pt = state.positions()
    assert np.allclose(Ps, [SOURCE.V[20]]) and np.allclose(Pt, [t0])
    assert "pair 0 made" in state.message


def test_duplicate_and_bad_points_are_refused():
    state = PickerState(SOURCE, TARGET)
    state.pick("source", SOURCE.V[10])
    state.pick("target", TARGET.V[3])
    with pytest.raises(WorkbenchError, match="already used by pair 0"):
        state.pick("source", SOURCE.V[10])
    state.pick("source", SOURCE.V[11])
    with pytest.raises(WorkbenchError, match="target point is already used by pair 0"):
        state.pick("target", TARGET.V[3])
    with pytest.raises(WorkbenchError, match="not a point on the mesh"):
        state.pick("target", [50.0, 0.0, 0.0])
    for bad in ([np.nan, 0, 0], [1, 2], "abc"):
        with pytest.raises(WorkbenchError, match="3 finite numbers|3 numbers"):
            state.pick("source", bad)
    with pytest.raises(WorkbenchError, match="side must be"):
        state.pick("left", SOURCE.V[0])
    assert len(state) == 1 and state.pending is not None            # nothing changed by a refusal


def test_undo_delete_clear():
    state = PickerState(SOURCE, TARGET)
    S, T = _pairs(state, 4)
    assert len(state) == 4
    before = [p.face for p in state.landmarks().source]
    state.delete(1)
    assert [p.face for p in state.landmarks().source] == before[:1] + before[2:]
    assert state.undo() and [p.face for p in state.landmarks().source] == before
    assert state.undo()                         # undoing pair 3 leaves its source point pending
    assert len(state) == 3 and np.linalg.norm(state.pending_position() - S[3]) < 2e-3
    assert state.pick("target", T[3]) == "paired" and len(state) == 4
    state.clear()
    assert len(state) == 0 and state.pending is None
    assert state.undo() and len(state) == 4
    for bad in (4, -1, 1.5, True):
        with pytest.raises(WorkbenchError, match="delete"):
            state.delete(bad)
    fresh = PickerState(SOURCE, TARGET)
    assert fresh.undo() is False and fresh.message == "nothing to undo"


def test_save_load_round_trip(tmp_path):
    state = PickerState(SOURCE, TARGET)
    _pairs(state, 5, seed=7)
    state.pick("source", SOURCE.V[100])          # pending: not saved
    path = tmp_path / "sub" / "picked.json"
    with pytest.warns(FewLandmarksWarning):
        state.save(path, meta={"who": "test"})
    assert not [p for p in path.parent.iterdir() if p.name != "picked.json"]   # no temporary left
    meta = json.loads(path.read_text())["meta"]
    assert meta["who"] == "test" and meta["source"]["vertices"] == SOURCE.n_vertices
    with pytest.warns(FewLandmarksWarning):
        back = load_landmarks(path, SOURCE, TARGET)
    lm = state.landmarks()
    assert len(back) == 5
    for a, b in zip(lm.source + lm.target, back.source + back.target):
        assert a.face == b.face and np.array_equal(a.barycentric, b.barycentric)
    other = PickerState(SOURCE, TARGET)
    other.pick("source", SOURCE.V[0])
    with pytest.warns(FewLandmarksWarning):
        assert other.load(path) == 5
    assert other.pending is None and len(other) == 5
    assert other.undo() and len(other) == 0 and other.pending is not None      # load is undoable


def test_save_needs_three_pairs_and_load_reports_bad_files(tmp_path):
    state = PickerState(SOURCE, TARGET)
    _pairs(state, 2)
    with pytest.raises(WorkbenchError, match="at least 3"):
        state.save(tmp_path / "x.json")
    assert not (tmp_path / "x.json").exists()
    bad = tmp_path / "bad.json"
    bad.write_text('[{"source": {"vertex": 99999}, "target": {"vertex": 0}}]')
    with pytest.raises(WorkbenchError, match="does not exist"):
        state.load(bad)
    assert len(state) == 2                         # unchanged


def test_initial_landmarks_are_checked():
    p = SurfacePoint(SOURCE.n_faces + 5, [1, 0, 0])
    with pytest.raises(WorkbenchError, match="out of range"):
        PickerState(SOURCE, TARGET, landmarks=Landmarks([p], [SurfacePoint(0, [1, 0, 0])]))
    with pytest.raises(WorkbenchError, match="expected a Mesh"):
        PickerState(SOURCE.V, TARGET)


# ------------------------------------------------------------------------ widget
@pytest.fixture
def picker(tmp_path):
    pk = LandmarkPicker(SOURCE, TARGET, path=tmp_path / "lm.json", window_size=(600, 400), off_screen=True)
    yield pk
    pk.close()


def _front_point(mesh, picker, side):
    """A vertex facing the camera of the `side` view (so a click there hits it)."""
    cam = np.array(picker.plotter.renderers[0 if side == "source" else 1].camera.position)
    return mesh.V[int(np.argmin(np.linalg.norm(mesh.V - cam, axis=1)))]


def test_widget_assembles_with_empty_table(picker):
    assert picker.plotter.shape == (1, 2)
    assert picker.table.options == () and picker.counter_text.startswith("0 / 50")
    labels = [b.description for b in picker.buttons.values()]
    assert labels == ["undo", "delete selected", "clear", "save", "load"]
    img = picker.png()
    assert img[:8] == b"\x89PNG\r\n\x1a\n"


def test_registered_callback_pairs_and_updates_table(picker):
    # the callback pyvista calls, with the picked point and the picker (its actor tells the side)
    class FakePicker:
        def __init__(self, actor):
            self.actor = actor

        def GetActor(self):
            return self.actor

    picker._on_pick(SOURCE.V[40], FakePicker(picker._actors["source"]))
    assert picker.last_outcome == "pending" and picker.table.options == ()
    picker._on_pick(TARGET.V[7], FakePicker(picker._actors["target"]))
    assert picker.last_outcome == "paired"
    assert len(picker.table.options) == 1 and picker.table.options[0][0].strip().startswith("0")
    assert "1 / 50 pairs" in picker.counter.value
    picker._on_pick(TARGET.V[8], FakePicker(None))                    # a click on nothing
    assert picker.last_outcome is None and len(picker.state) == 1


def test_simulated_clicks_go_through_vtk_picking(picker, tmp_path):
    s, t = _front_point(SOURCE, picker, "source"), _front_point(TARGET, picker, "target")
    assert picker.click("target", t) == "ignored"
    assert picker.click("source", s) == "pending"
    pend = picker.state.pending_position()
    assert np.linalg.norm(pend - s) < 0.05 * np.ptp(SOURCE.V[:, 1])    # it landed where we clicked
    assert picker.click("target", t) == "paired"
    assert picker.state.positions()[1].shape == (1, 3)
    assert picker.table.options[0][0].startswith("  0  f")
    assert "1 / 50" in picker.counter.value
    # a click outside both meshes hits nothing
    renderer = picker.plotter.renderers[0]
    far = np.array(renderer.camera.focal_point) + 50 * np.array(renderer.camera.up)
    assert picker.click("source", far) is None


def test_buttons_undo_delete_clear_save_load(picker, tmp_path):
    for i in range(3):
        picker.state.pick("source", SOURCE.V[30 + 40 * i])
        picker.state.pick("target", TARGET.V[5 + 10 * i])
    picker.refresh()
    assert len(picker.table.options) == 3
    picker.table.value = 1
    picker.buttons["delete selected"].click()
    assert len(picker.table.options) == 2 and "pair 1 deleted" in picker.status.value
    picker.buttons["undo"].click()
    assert len(picker.table.options) == 3
    picker.path_box.value = os.fspath(tmp_path / "saved.json")
    picker.buttons["save"].click()
    assert (tmp_path / "saved.json").is_file() and "saved 3 pairs" in picker.status.value
    assert "thesis uses at least 50" in picker.status.value            # the warning is shown, not raised
    picker.buttons["clear"].click()
    assert picker.table.options == () and picker.counter_text.startswith("0 /")
    picker.buttons["load"].click()
    assert len(picker.table.options) == 3 and "loaded 3 pairs" in picker.status.value
    picker.path_box.value = os.fspath(tmp_path / "missing.json")
    picker.buttons["load"].click()
    assert "no such file" in picker.status.value and len(picker.table.options) == 3


def test_picker_loads_its_file_and_shows_static_image(tmp_path, picker):
    for i in range(3):
        picker.state.pick("source", SOURCE.V[30 + 40 * i])
        picker.state.pick("target", TARGET.V[5 + 10 * i])
    path = tmp_path / "again.json"
    with pytest.warns(FewLandmarksWarning):
        picker.state.save(path)
    other = LandmarkPicker(SOURCE, TARGET, path=path, off_screen=True, window_size=(400, 300))
    try:
        assert len(other.state) == 3 and not other.state.can_undo
        other.show(interactive=False)                # headless: a static picture, kept current
        first = other.image.value
        assert first[:4] == b"\x89PNG"
        other.state.pick("source", SOURCE.V[200])
        other.refresh()
        assert other.image.value != first
    finally:
        other.close()


def test_show_interactive_without_trame_says_what_to_install(picker):
    from workbench.viz.picker import _trame_available
    if _trame_available():
        pytest.skip("trame is installed here")
    with pytest.raises(ImportError, match="pyvista\\[jupyter\\]"):
        picker.show(interactive=True)


# ------------------------------------------------------------- drawing helpers
def test_marker_and_landmark_views_check_their_input():
    from workbench import viz
    lm = Landmarks([SurfacePoint(f, [1, 0, 0]) for f in (0, 50, 100)],
                   [SurfacePoint(f, [0, 1, 0]) for f in (0, 40, 80)])
    p = viz.landmarks_plotter(SOURCE, TARGET, lm)
    assert viz.screenshot(p).ndim == 3
    p.close()
    with pytest.raises(WorkbenchError, match="3 landmarks but 2 labels"):
        viz.landmarks_plotter(SOURCE, TARGET, lm, labels=["a", "b"])
    with pytest.raises(WorkbenchError, match="shape \\(k, 3\\)"):
        viz.add_markers(p, np.zeros((4, 2)), radius=0.1)
    with pytest.raises(WorkbenchError, match="positive"):
        viz.marker_radius(SOURCE, fraction=0)
    with pytest.raises(WorkbenchError, match="expected 274 values"):
        viz.scalar_plotter(SOURCE, np.zeros(3))
    with pytest.raises(WorkbenchError, match="as many value arrays"):
        viz.show_scalars_side_by_side([SOURCE, TARGET], [np.zeros(SOURCE.n_vertices)])
    with pytest.raises(WorkbenchError, match="2 meshes but 1 colours"):
        viz.overlay_plotter([SOURCE, TARGET], colors=["red"])
