"""Correspondence onto a character made by another tool (CesiumMan), judged by its own rig's body parts."""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
import pytest

from workbench.assets.synthetic import synthetic_character
from workbench.errors import WorkbenchError
from workbench.experiments import characters
from workbench.metrics import label_agreement

CESIUM = characters.default_testdata() / "CesiumMan.dae"


def _needs_cesium():
    if not CESIUM.exists():
        pytest.skip(f"third-party test file {CESIUM.name} not found in {CESIUM.parent} "
                    "(the shared testdata folder is only present on CI)")


def test_label_agreement_weighs_by_the_weights_and_refuses_bad_shapes():
    assert label_agreement(np.array(["a", "b", "b"]), np.array(["a", "a", "b"]), np.array([2.0, 1.0, 1.0])) == 75.0
    assert label_agreement(np.array([1, 2]), np.array([2, 1]), np.ones(2)) == 0.0
    with pytest.raises(WorkbenchError, match="must be the same"):
        label_agreement(np.zeros(3), np.zeros(2), np.ones(3))
    with pytest.raises(WorkbenchError, match="non-negative"):
        label_agreement(np.zeros(2), np.zeros(2), np.array([1.0, -1.0]))


def test_part_weights_needs_every_weighted_joint_named():
    c = synthetic_character()
    names = c.skeleton.names
    W = characters.part_weights(c, {j: ("trunk" if k % 2 else "head") for k, j in enumerate(names)})
    assert W.shape == (c.mesh.n_vertices, len(characters.PARTS))
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    with pytest.raises(WorkbenchError, match="no body part"):
        characters.part_weights(c, {names[0]: "trunk"})
    with pytest.raises(WorkbenchError, match="unknown parts"):
        characters.part_weights(c, {j: "tail" for j in names})


def test_makehuman_parts_are_on_the_right_sides():
    from workbench.assets.makehuman import load_character
    src = load_character("cmu_mb")
    parts = characters.part_weights(src, characters.RIG_PARTS["makehuman_cmu_mb"]).argmax(axis=1)
    V = src.mesh.V                                     # MakeHuman faces +z, so the body's left is +x
    for k, p in enumerate(characters.PARTS):
        m = parts == k
        assert m.sum() > 30, p
        if p.startswith("L "):
            assert np.all(V[m, 0] > 0), p
        elif p.startswith("R "):
            assert np.all(V[m, 0] < 0), p
    up = {p: V[parts == characters.PARTS.index(p), 1].mean() for p in characters.PARTS}
    assert up["head"] > up["trunk"] > up["L thigh"] > up["L shin"] > up["L foot"]


def test_cesium_parts_follow_its_rig():
    _needs_cesium()
    from workbench.io.collada import read_collada
    ces = read_collada(CESIUM)
    parts = characters.part_weights(ces, characters.RIG_PARTS["CesiumMan"]).argmax(axis=1)
    V = ces.mesh.V                                     # its toes point along +x (Y-up), so its left is -z
    for side, sign in (("L", -1), ("R", 1)):
        for limb in ("upper arm", "forearm", "hand", "thigh", "shin", "foot"):
            m = parts == characters.PARTS.index(f"{side} {limb}")
            assert m.sum() > 10 and np.all(sign * V[m, 2] > 0), (side, limb)
        arm = [np.abs(V[parts == characters.PARTS.index(f"{side} {x}"), 2]).mean()
               for x in ("upper arm", "forearm", "hand")]
        assert arm[0] < arm[1] < arm[2]                # shoulder -> elbow -> wrist outwards (T-pose)


def test_cesium_correspondence_keeps_parts_and_sides(tmp_path):
    _needs_cesium()
    df = characters.run_characters(out=tmp_path, methods=("workbench", "closest"))
    assert {"characters.csv", "characters.md"} <= {p.name for p in tmp_path.iterdir()}
    back = pd.read_csv(tmp_path / "characters.csv")
    assert list(back["method"]) == ["workbench", "workbench (first fit)", "closest"] * 2
    assert list(back["direction"].unique()) == ["MakeHuman -> CesiumMan", "CesiumMan -> MakeHuman"]
    fwd = df[df.direction == "MakeHuman -> CesiumMan"].set_index("method")
    ours, closest = fwd.loc["workbench"], fwd.loc["closest"]
    # measured 2026-12-17 (with the posing: CesiumMan rests in a T-pose): ours 88.8 % / 92.4 % coarse,
    # closest point 79.1 % / 85.7 %; no swaps. Posing moved the shoulders' part boundary: trunk
    # 86.2 -> 90.6 %, upper arms 99.6 / 98.3 -> 88.4 / 89.6 % (the posing's coarse level; 91.0 / 91.8
    # with 30 steps on the source alone)
    assert ours["swapped_%"] < 0.1
    assert ours["coarse_%"] > 88.0 and ours["parts_%"] > 85.0
    assert ours["parts_%"] > closest["parts_%"] + 4.0
    for p in ("head", "L hand", "R hand", "L foot", "R foot"):
        assert ours[f"{p} %"] > 93.0, p
    for p in ("L upper arm", "R upper arm", "trunk"):
        assert ours[f"{p} %"] > 86.0, p
    assert ours["residual_%"] < 0.1                    # the new source lies on CesiumMan's surface
    back_ours = df[df.direction == "CesiumMan -> MakeHuman"].set_index("method").loc["workbench"]
    assert back_ours["swapped_%"] < 0.1 and back_ours["coarse_%"] > 85.0
    text = (tmp_path / "characters.md").read_text()
    assert "CesiumMan" in text and "CC-BY 4.0" in text and "| workbench |" in text


def test_characters_without_files_is_an_error_naming_the_folder(tmp_path):
    with pytest.raises(WorkbenchError, match="no third-party character found"):
        characters.run_characters(out=tmp_path, testdata=tmp_path / "nothing")
    with pytest.raises(WorkbenchError, match="unknown methods"):
        characters.run_characters(out=tmp_path, methods=("magic",))


def test_characters_parser():
    parser = argparse.ArgumentParser()
    characters.add_characters_parser(parser.add_subparsers(dest="experiment"))
    args = parser.parse_args(["characters", "--methods", "workbench", "--testdata", "x"])
    assert args.func is characters.cmd_characters and args.methods == ["workbench"] and args.testdata == "x"


def test_docstring_examples_run():
    import doctest

    from workbench import metrics
    for module in (characters, metrics):
        result = doctest.testmod(module)
        assert result.attempted > 0 and result.failed == 0, module.__name__
