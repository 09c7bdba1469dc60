"""The transfer benchmark's rows over a mocap clip (``transfer_mocap.csv``, a section of ``transfer.md``)."""

import numpy as np
import pandas as pd
import pytest

from workbench import WorkbenchError
from workbench.experiments import transfer as bench
from workbench.experiments.characters import default_testdata

pytestmark = pytest.mark.assets

CLIP = default_testdata() / "cmu_01_01.bvh"


def _clip():
    if not CLIP.is_file():
        pytest.skip(f"{CLIP} is absent (the shared testdata folder is only present on CI)")
    return CLIP


def test_mocap_motion_plays_the_clip_at_30_fps_on_the_source_rig():
    from workbench.assets.makehuman import load_rig
    skeleton = load_rig("default").skeleton
    m = bench.mocap_motion(skeleton, _clip())
    assert m.n_frames == 688 and m.fps == pytest.approx(30, abs=0.01) and m.name == "cmu_01_01"
    assert m.n_joints == skeleton.n_joints and np.all(np.isfinite(m.rotations))
    assert bench.mocap_motion(skeleton, _clip(), fps=120).n_frames == 2752
    with pytest.raises(WorkbenchError, match="fps must be positive"):
        bench.mocap_motion(skeleton, _clip(), fps=0)


def test_the_benchmark_measures_the_pairs_over_the_clip_too(tmp_path):
    kw = dict(shapes=("child",), remeshes=("decimate",), correspondences=("exact",), skin_methods=("thesis",),
              orientations=("none",), progress=False)
    df, _ = bench.run_benchmark(out=tmp_path / "a", mocap=_clip(), **kw)
    clip = pd.read_csv(tmp_path / "a" / "transfer_mocap.csv")
    assert len(clip) == 1 and clip.motion[0] == "cmu_01_01" and clip.frames[0] == 688
    assert df.motion[0] == "walk" and clip.joint_mean_cm[0] == pytest.approx(df.joint_mean_cm[0])
    # the clip's poses (hops, a crouch) bend the body further than the walk: more to get wrong
    assert clip.deform_mean_cm[0] > df.deform_mean_cm[0] > 0
    assert 0 < clip.deform_centred_mean_cm[0] <= clip.deform_max_cm[0]
    text = (tmp_path / "a" / "transfer.md").read_text()
    assert "## Over a mocap clip (cmu_01_01, 688 frames at 30 fps)" in text
    assert "| exact | none | " in text.split("clip centred")[1]
    bench.run_benchmark(out=tmp_path / "b", mocap=None, **kw)
    assert not (tmp_path / "b" / "transfer_mocap.csv").exists()
    assert "Over a mocap clip" not in (tmp_path / "b" / "transfer.md").read_text()
