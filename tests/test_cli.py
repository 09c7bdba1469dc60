"""The `workbench` command: demo, assets export, and errors as messages (not tracebacks)."""

import json

import numpy as np
import pytest

from workbench.cli import main
from workbench.io.bvh import read_bvh
from workbench.io.collada import read_collada
from workbench.io.obj import read_obj

pytestmark = pytest.mark.assets


def test_demo_writes_character_frames_and_report(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--frames", "2"]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["vertices"] == 13380 and report["frames"] >= 60
    pngs = sorted(tmp_path.glob("frame_*.png"))
    assert len(pngs) == 2 and all(p.stat().st_size > 10_000 for p in pngs)
    c = read_collada(tmp_path / "character.dae")
    assert c.mesh.n_vertices == 13380 and c.motion.n_frames == report["frames"]
    assert "wrote" in capsys.readouterr().out


def test_export_makehuman_with_shape(tmp_path):
    out = tmp_path / "child"
    assert main(["assets", "export", "makehuman", "--rig", "cmu_mb", "--motion", "squat",
                 "--shape", "child,weight=0.8", "--max-influences", "4", "--out", str(out)]) == 0
    c = read_collada(out / "character.dae")
    skeleton, motion = read_bvh(out / "character.bvh")
    mesh = read_obj(out / "character.obj")
    assert c.skin.max_influences <= 4 and c.skeleton.n_joints == skeleton.n_joints
    assert mesh.n_vertices == c.mesh.n_vertices == 13380
    assert np.allclose(mesh.V, c.mesh.V)
    assert motion.n_frames == c.motion.n_frames == 60


def test_bad_shape_is_an_error_message(tmp_path, capsys):
    code = main(["assets", "export", "makehuman", "--shape", "age=7", "--out", str(tmp_path)])
    assert code == 2
    assert "error" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
