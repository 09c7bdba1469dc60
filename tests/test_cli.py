"""The `workbench` command: demo, assets export, and errors as messages (not tracebacks)."""

import json

import numpy as np
import pytest

from workbench.cli import main
from workbench.io.bvh import read_bvh
from workbench.io.collada import read_collada
from workbench.io.obj import read_obj

pytestmark = pytest.mark.assets


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--out", str(out), "--frames", "2", "--targets", "child"]) == 0
    return out


def test_demo_writes_source_transfer_frames_and_report(demo_out, capsys):
    report = json.loads((demo_out / "report.json").read_text())
    assert report["source"]["vertices"] == 13380 and report["source"]["frames"] >= 60
    child = report["targets"]["child"]
    assert child["target_vertices"] == 13380 and child["joints"] == report["source"]["joints"]
    assert child["frames"] == report["source"]["frames"] and "fitting" in child["seconds"]
    for folder in ("source", "child"):
        pngs = sorted((demo_out / folder).glob("frame_*.png"))
        assert len(pngs) == 2 and all(p.stat().st_size > 10_000 for p in pngs)
    c = read_collada(demo_out / "child" / "character.dae")
    assert c.mesh.n_vertices == 13380 and c.motion.n_frames == child["frames"]
    assert c.skin.max_influences <= 4
    # the child is smaller than the source: its transferred skeleton is too
    src = read_collada(demo_out / "source" / "character.dae")
    assert np.ptp(c.mesh.V[:, 1]) < 0.8 * np.ptp(src.mesh.V[:, 1])


def test_transfer_command_from_demo_files(demo_out, tmp_path, capsys):
    out = tmp_path / "t"
    args = ["transfer", "--source", str(demo_out / "source" / "character.dae"),
            "--skeleton", str(demo_out / "source" / "character.bvh"),
            "--target", str(demo_out / "child" / "character.obj"),
            "--landmarks", str(demo_out / "child" / "landmarks.json"), "--out", str(out)]
    assert main(args) == 0
    assert {p.name for p in out.iterdir()} >= {"character.dae", "character.bvh", "character.obj",
                                                "new_source.obj", "report.json"}
    c = read_collada(out / "character.dae")
    ref = read_collada(demo_out / "child" / "character.dae")
    assert c.mesh.n_vertices == ref.mesh.n_vertices and c.skeleton.n_joints == ref.skeleton.n_joints
    rep = json.loads((out / "report.json").read_text())
    assert rep["landmarks"] == json.loads((demo_out / "child" / "report.json").read_text())["landmarks"]
    assert "wrote" in capsys.readouterr().out
    # the same folder again: refused without --overwrite, nothing changed
    before = (out / "report.json").read_bytes()
    assert main(args) == 2
    assert "not empty" in capsys.readouterr().err
    assert (out / "report.json").read_bytes() == before
    # writing into the folder that holds an input is refused
    assert main(args[:-1] + [str(demo_out / "child"), "--overwrite"]) == 2
    assert "holds an input" in capsys.readouterr().err
    assert (demo_out / "child" / "character.dae").is_file()


def test_transfer_command_rejects_a_motion_of_another_skeleton(demo_out, tmp_path, capsys):
    bvh = tmp_path / "other.bvh"
    bvh.write_text("HIERARCHY\nROOT hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition "
                   "Zrotation Xrotation Yrotation\n End Site\n {\n  OFFSET 0 1 0\n }\n}\n"
                   "MOTION\nFrames: 1\nFrame Time: 0.0333333\n0 0 0 0 0 0\n")
    code = main(["transfer", "--source", str(demo_out / "source" / "character.dae"), "--motion", str(bvh),
                 "--target", str(demo_out / "child" / "character.obj"), "--auto-landmarks",
                 "--out", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err
    assert "other.bvh" in err and "no joint named" in err
    assert not (tmp_path / "o").exists()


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


def test_transfer_command_from_the_makehuman_exporter(demo_out, tmp_path, capsys):
    src = tmp_path / "src"
    assert main(["assets", "export", "makehuman", "--rig", "game_engine", "--motion", "wave",
                 "--max-influences", "4", "--out", str(src)]) == 0
    out = tmp_path / "t"
    assert main(["transfer", "--source", str(src / "character.dae"), "--motion", str(src / "character.bvh"),
                 "--target", str(demo_out / "child" / "character.obj"), "--auto-landmarks",
                 "--skin-method", "inpainting", "--out", str(out)]) == 0
    c = read_collada(out / "character.dae")
    s = read_collada(src / "character.dae")
    assert c.skeleton.n_joints == s.skeleton.n_joints and c.mesh.n_vertices == 13380
    assert c.motion.n_frames == s.motion.n_frames
    rep = json.loads((out / "report.json").read_text())
    assert rep["landmarks"] >= 50 and rep["max_influences"] == 4
    assert "fitting (refit)" in capsys.readouterr().out         # automatic landmarks are refined once
    assert main(["transfer", "--source", str(src / "character.dae"), "--motion", str(src / "character.bvh"),
                 "--target", str(demo_out / "child" / "character.obj"), "--auto-landmarks",
                 "--refine-passes", "0", "--retarget", "pose", "--out", str(tmp_path / "t0")]) == 0
    printed = capsys.readouterr().out
    assert "fitting" in printed and "(refit)" not in printed
    assert rep["retarget"] == "rest" and json.loads((tmp_path / "t0" / "report.json").read_text())["retarget"] == "pose"


def test_transfer_options_set_the_fast_preset_and_refine_passes_override_it():
    from workbench.cli import build_parser, transfer_params

    def params(*extra):
        args = build_parser().parse_args(["transfer", "--source", "s.dae", "--target", "t.obj", "--auto-landmarks",
                                          "--out", "o", *extra])
        return transfer_params(args)

    assert params()["refine_passes"] is None and "rest_frames" not in params()
    assert params("--refine-passes", "2")["refine_passes"] == 2
    fast = params("--fast")
    assert fast["refine_passes"] is None and fast["refine_where"] == "posed" and fast["rest_frames"] == "aligned"
    given = params("--fast", "--refine-passes", "1")              # that many refits, on every target
    assert given["refine_passes"] == 1 and "refine_where" not in given and given["rest_frames"] == "aligned"
    assert params("--fast", "--skin-method", "closest")["method"] == "closest"
    assert "max_target_vertices" not in params()                   # the pipeline's default, 100000
    assert params("--max-target-vertices", "50000")["max_target_vertices"] == 50000
    assert params("--max-target-vertices", "0")["max_target_vertices"] is None


def test_demo_character_reads_back_in_pycollada_and_assimp(demo_out):
    collada = pytest.importorskip("collada")
    from test_collada import assimp_pose, assimp_scene
    from workbench.io.collada import collada_unit
    from workbench.skinning import pose_mesh

    path = demo_out / "child" / "character.dae"
    c = read_collada(path)
    doc = collada.Collada(str(path))
    assert doc.geometries[0].primitives[0].vertex.shape == (13380, 3)
    (ctrl,) = doc.controllers
    assert len(ctrl.joint_matrices) == c.skeleton.n_joints and len(ctrl.weights) == c.skin.weights.nnz
    scene = assimp_scene(path)
    mesh = scene["meshes"][0]
    corners = c.mesh.F.ravel()
    assert len(mesh["V"]) == len(corners)
    meter = collada_unit(path).meter
    size = np.ptp(c.mesh.V, axis=0).max()
    posed = pose_mesh(c, frames=[0, 17, 45])
    for k, f in enumerate([0, 17, 45]):
        assert np.abs(assimp_pose(scene, f) / meter - posed[k][corners]).max() < 1e-5 * size


def test_transfer_command_plays_a_cmu_mocap_clip(demo_out, tmp_path, capsys, caplog):
    import logging
    from workbench.experiments.characters import default_testdata
    clip = default_testdata() / "cmu_01_01.bvh"
    if not clip.is_file():
        pytest.skip(f"{clip} is absent (the shared testdata folder is only present on CI)")
    src = tmp_path / "src"
    assert main(["assets", "export", "makehuman", "--rig", "cmu_mb", "--out", str(src)]) == 0
    out = tmp_path / "t"
    args = ["transfer", "--source", str(src / "character.dae"), "--motion", str(clip),
            "--target", str(demo_out / "child" / "character.obj"), "--auto-landmarks", "--out", str(out)]
    with caplog.at_level(logging.INFO, logger="workbench.stages.retarget"):
        assert main(args + ["--motion-names", "LeftHandFinger1=LFingers,RightHandFinger1=RFingers,"
                                              "LeftHandFinger1_end=LFingers_End,RightHandFinger1_end=RFingers_End"]) == 0
    assert "played by bone directions; 38 of the 38 joints matched" in caplog.text
    c = read_collada(out / "character.dae")
    assert c.motion.n_frames == 2752 and c.motion.fps == pytest.approx(120, abs=0.01)
    from workbench.skinning import joint_positions
    P = joint_positions(c.skeleton, c.motion)
    height = np.ptp(c.mesh.V[:, 1])
    # the clip starts standing: so does the child, its lowest joint where it rests
    assert abs(P[0, :, 1].min() - joint_positions(c.skeleton)[:, 1].min()) < 0.01 * height
    assert np.ptp(P[:, 0, 2]) > 0.5 * height                    # and hops forward
    code = main(args + ["--motion-names", "LeftHandFinger1", "--overwrite"])
    assert code == 2 and "SOURCE_JOINT=MOTION_JOINT" in capsys.readouterr().err

