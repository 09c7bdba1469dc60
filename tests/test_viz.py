"""Views render off screen; the player shows a different picture per frame."""

import numpy as np
import pytest

from workbench import WorkbenchError, pose_mesh, viz
from workbench.assets.synthetic import synthetic_character
from workbench.skinning import joint_positions


@pytest.fixture(scope="module")
def posed():
    c = synthetic_character()
    return c, pose_mesh(c), joint_positions(c.skeleton, c.motion)


def test_render_frames_writes_distinct_pngs(posed, tmp_path):
    c, P, J = posed
    paths = viz.render_frames(c.mesh, P[[0, 8]], [tmp_path / "a.png", tmp_path / "b.png"],
                              skeleton=c.skeleton, frames_joints=J[[0, 8]])
    from PIL import Image
    a, b = (np.asarray(Image.open(p)) for p in paths)
    assert a.shape == b.shape and a.shape[0] > 100
    assert (a != b).any(axis=-1).mean() > 0.01          # the pose changed the picture
    assert (a != 255).any()                              # something was drawn


def test_motion_player_changes_image(posed):
    c, P, J = posed
    player = viz.motion_player(c.mesh, P, skeleton=c.skeleton, frames_joints=J, window_size=(200, 200))
    first, later = player.show_frame(0), player.show_frame(8)
    assert first[:8] == b"\x89PNG\r\n\x1a\n" and first != later


def test_weights_plotter_checks_length(posed):
    c, _, _ = posed
    with pytest.raises(WorkbenchError, match="expected 274 weights"):
        viz.weights_plotter(c.mesh, np.zeros(3))
    img = viz.screenshot(viz.weights_plotter(c.mesh, c.skin.dense()[:, 2]))
    assert img.ndim == 3


# ------------------------------------------------------------------ transfer views (skeleton, skin, motion)
from workbench.viz import views  # noqa: E402  (the new helpers are not re-exported by workbench.viz yet)


def _drawn(img) -> float:
    """Fraction of pixels that are not the white background."""
    return float((np.asarray(img) != 255).any(axis=-1).mean())


def _names(plotter, k: int) -> set:
    return set(plotter.renderers[k].actors)


@pytest.fixture(scope="module")
def bigger(posed):
    c, _, _ = posed
    return c.mesh.with_vertices(c.mesh.V * 1.5)


def test_skeleton_side_by_side_panels_categories_reference(posed, bigger):
    c, _, _ = posed
    J = joint_positions(c.skeleton)
    how = np.array(["coefficients"] * 4 + ["parent"])
    p = views.skeleton_side_by_side([c.mesh, bigger], [c.skeleton] * 2, [J, 1.5 * J], titles=["a", "b"],
                                    categories=[None, how], reference_joints=[None, 1.4 * J])
    assert p.shape == (1, 2)
    assert {"mesh", "bones", "joints", "title"} <= _names(p, 0)
    assert {"mesh", "bones", "joints-coefficients", "joints-parent", "reference-bones",
            "reference-joints", "reference-label"} <= _names(p, 1)
    assert "joints" not in _names(p, 1) and "reference-bones" not in _names(p, 0)
    assert p.renderers[1].actors["mesh"].prop.opacity == pytest.approx(0.3)
    assert _drawn(views.screenshot(p)) > 0.01
    p.close()
    with pytest.raises(WorkbenchError, match=r"joints\[1\]: expected shape \(5, 3\)"):
        views.skeleton_side_by_side([c.mesh, bigger], [c.skeleton] * 2, [J, J[:3]])
    with pytest.raises(WorkbenchError, match="categories\\[0\\]: expected 5 labels"):
        views.skeleton_side_by_side([c.mesh], [c.skeleton], [J], categories=[how[:2]])


def test_weights_side_by_side_grid(posed, bigger):
    c, _, _ = posed
    W = c.skin.dense()
    p = views.weights_side_by_side([c.mesh, bigger], [[W[:, 1], W[:, 1]], [W[:, 2], W[:, 3]]],
                                   titles=["x", "y"], row_labels=["lower", "middle"])
    assert p.shape == (2, 2)
    assert all("weights" in _names(p, k) and "title" in _names(p, k) for k in range(4))
    img = views.screenshot(p)
    h, w = img.shape[:2]
    assert _drawn(img) > 0.01
    assert (img[: h // 2, w // 2:] != img[h // 2:, w // 2:]).any()        # other bones, other pictures
    p.close()
    with pytest.raises(WorkbenchError, match=r"weights\[0\]\[1\]: expected 274 values"):
        views.weights_side_by_side([c.mesh, bigger], [[W[:, 1], W[:3, 1]]])
    with pytest.raises(WorkbenchError, match="has 1 arrays for 2 meshes"):
        views.weights_side_by_side([c.mesh, bigger], [[W[:, 1]]])


def test_weights_browser_shows_the_chosen_bone(posed, bigger):
    c, _, _ = posed
    box = views.weights_browser([c.mesh, bigger], [c.skin.weights, c.skin.dense()], c.skeleton.names,
                                titles=["sparse", "dense"], options=["lower", "upper"])
    lower, upper = box.show_bone("lower"), box.show_bone("upper")
    assert lower[:8] == b"\x89PNG\r\n\x1a\n" and lower != upper
    assert box.show_bone("lower") == lower                                 # deterministic
    assert box.children[0].options == ("lower", "upper")
    with pytest.raises(WorkbenchError, match="unknown bone 'nose'"):
        box.show_bone("nose")
    with pytest.raises(WorkbenchError, match=r"weights\[1\]: expected shape \(274, 5\)"):
        views.weights_browser([c.mesh, bigger], [c.skin.weights, c.skin.dense()[:, :3]], c.skeleton.names)


def test_poses_side_by_side_rows_and_frames(posed, bigger):
    c, P, J = posed
    frames = [0, 10, 20]
    p = views.poses_side_by_side([c.mesh, bigger], [P[frames], 1.5 * P[frames]], skeletons=[c.skeleton] * 2,
                                 frames_joints=[J[frames], 1.5 * J[frames]], titles=["src", "tgt"], opacity=0.5)
    assert p.shape == (2, 3)
    assert all({"mesh", "bones", "joints", "title"} <= _names(p, k) for k in range(6))
    img = views.screenshot(p)
    h, w = img.shape[:2]
    assert _drawn(img) > 0.01
    assert (img[: h // 2, : w // 3] != img[: h // 2, w // 3: 2 * (w // 3)]).any()   # frames differ
    p.close()
    p = views.poses_side_by_side([c.mesh], [P[frames]], share_frame=False)
    assert p.shape == (1, 3) and "bones" not in _names(p, 0)
    p.close()
    with pytest.raises(WorkbenchError, match="same number of frames"):
        views.poses_side_by_side([c.mesh, bigger], [P[frames], P[:2]])
    with pytest.raises(WorkbenchError, match="both skeletons and frames_joints"):
        views.poses_side_by_side([c.mesh], [P[frames]], skeletons=[c.skeleton])


def test_motion_player_side_by_side_changes_image(posed, bigger):
    c, P, J = posed
    player = views.motion_player_side_by_side([c.mesh, bigger], [P, 1.5 * P], skeletons=[c.skeleton] * 2,
                                              frames_joints=[J, 1.5 * J], titles=["a", "b"],
                                              panel_size=(160, 200))
    first, later = player.show_frame(0), player.show_frame(8)
    assert first[:8] == b"\x89PNG\r\n\x1a\n" and first != later
    assert player.show_frame(0) == first
    play, slider = player.children[0].children
    assert (play.max, slider.max) == (len(P) - 1, len(P) - 1)
    with pytest.raises(WorkbenchError, match="frame 30 outside 0..29"):
        player.show_frame(30)
    with pytest.raises(WorkbenchError, match="same number of frames"):
        views.motion_player_side_by_side([c.mesh, bigger], [P, P[:4]])


def test_energy_monitor_draws_the_reported_history():
    from workbench import progress
    with viz.energy_monitor(display=False) as m:
        first = m.widget.value
        for k, e in enumerate([10.0, 3.0, 1.0]):
            progress.report("fitting", k, 5, e)
        progress.report("fairing", 0, 5, 2.0)
    assert m.history == {"fitting": [10.0, 3.0, 1.0], "fairing": [2.0]}
    assert m.widget.value[:4] == b"\x89PNG" and m.widget.value != first
    progress.report("fitting", 3, 5, 0.5)             # after the block: no longer listening
    assert m.history["fitting"] == [10.0, 3.0, 1.0]


def test_stages_report_every_outer_iteration():
    import numpy as np
    from workbench import progress
    from workbench.assets.synthetic import synthetic_character
    from workbench.model import Landmarks, SurfacePoint
    from workbench.pipeline import correspond
    c = synthetic_character()
    t = c.mesh.with_vertices(c.mesh.V * 1.1)
    idx = np.linspace(0, c.mesh.n_vertices - 1, 50).astype(int)
    lm = Landmarks([SurfacePoint.at_vertex(c.mesh, int(i)) for i in idx],
                   [SurfacePoint.at_vertex(t, int(i)) for i in idx])
    seen = []
    with progress.listen(lambda *a: seen.append(a)):
        r = correspond(c.mesh, t, lm, cache=False)
    fit = [e for s, _, _, e in seen if s == "fitting"]
    fair = [e for s, _, _, e in seen if s == "fairing"]
    assert np.allclose(fit, r.fitting.energy) and np.allclose(fair, r.fairing.energy)
