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
