"""Correspondence onto characters made by other tools, measured by body parts.

``workbench experiments characters`` writes ``reports/characters.csv`` and
``reports/characters.md``.

The benchmark of :mod:`workbench.experiments.correspondence` knows every true
position, but all its targets are MakeHuman bodies. A character from another
tool has no true positions, but it has a rig made by its artist: each vertex
belongs to the body part of the bone that moves it most. So the source's body
parts should land on the same parts of the target's rig, both ways: MakeHuman's
base mesh (its 13380 body vertices as ``base.obj`` has them, without the default
macro mix; its ``cmu_mb`` rig) onto the character, and the character onto
that body (whose animation then plays on MakeHuman). For every method, with the
same automatic landmarks:

- ``parts_%``: the share of the source's surface (vertex areas) whose image on
  the target lies on the same one of 14 parts (head, trunk, and per side upper
  arm, forearm, hand, thigh, shin, foot);
- ``coarse_%``: the same for 6 parts (head, trunk, two arms, two legs);
- ``swapped_%``: the share of the source's lateral parts (arms and legs) that
  landed on a part of the other side;
- ``residual_%``: the mean distance of the new source to the target's surface;
- ``flipped``: source triangles whose normal points against the target's at their
  image, and ``flipped_area_%`` their share of the source's surface (on a
  low-poly target they are where detail has nowhere to go: fingers in a mitten,
  toes, ears);
- one ``%`` column per fine part.

Two rigs do not cut a body at the same places (where the thigh ends and the
trunk begins is the artist's choice), so no method reaches 100 %: the
numbers compare methods on one character, they are not an error in cm.

The third-party files are not part of the project: they are read from the
shared test-data folder (``../shared/testdata`` beside the checkout, or
``$WORKBENCH_TESTDATA``); a character whose file is missing is skipped with a note.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import scipy.sparse as sp

from .._files import atomic_write
from ..errors import WorkbenchError
from ..metrics import label_agreement
from ..model import Character

__all__ = ["PARTS", "RIG_PARTS", "ThirdParty", "CHARACTERS", "default_testdata", "part_weights",
           "parts_at", "run_characters", "add_characters_parser", "cmd_characters"]

#: the fine body parts, in the tables' order
PARTS = ("head", "trunk",
         "L upper arm", "L forearm", "L hand", "L thigh", "L shin", "L foot",
         "R upper arm", "R forearm", "R hand", "R thigh", "R shin", "R foot")


def _coarse(part: str) -> str:
    if part in ("head", "trunk"):
        return part
    return f"{part[0]} {'leg' if part.split()[-1] in ('thigh', 'shin', 'foot') else 'arm'}"


def _side(part: str) -> str:
    return part[0] if part[0] in "LR" and part[1] == " " else ""


def _makehuman_cmu_mb() -> dict:
    table = {j: "trunk" for j in ("Hips", "LHipJoint", "RHipJoint", "LowerBack", "Spine", "Spine1",
                                  "LeftShoulder", "RightShoulder")}
    table.update({j: "head" for j in ("Neck", "Neck1", "Head")})
    for side, s in (("Left", "L"), ("Right", "R")):
        table.update({f"{side}Arm": f"{s} upper arm", f"{side}ForeArm": f"{s} forearm",
                      f"{side}Hand": f"{s} hand", f"{s}Thumb": f"{s} hand", f"{side}FingerBase": f"{s} hand",
                      f"{side}HandFinger1": f"{s} hand", f"{side}UpLeg": f"{s} thigh", f"{side}Leg": f"{s} shin",
                      f"{side}Foot": f"{s} foot", f"{side}ToeBase": f"{s} foot"})
    return table


def _cesium_man() -> dict:
    # read from the file's joints and the vertices each one moves most: the arm chain runs shoulder ->
    # elbow -> wrist (the left one numbered 4, 3, 2, the right one 1, 2, 3); leg joint 5 is the toes
    table = {"Skeleton_torso_joint_1": "trunk", "Skeleton_torso_joint_2": "trunk", "torso_joint_3": "trunk",
             "Skeleton_neck_joint_1": "head", "Skeleton_neck_joint_2": "head",
             "Skeleton_arm_joint_L__4_": "L upper arm", "Skeleton_arm_joint_L__3_": "L forearm",
             "Skeleton_arm_joint_L__2_": "L hand", "Skeleton_arm_joint_R": "R upper arm",
             "Skeleton_arm_joint_R__2_": "R forearm", "Skeleton_arm_joint_R__3_": "R hand"}
    for s in ("L", "R"):
        table.update({f"leg_joint_{s}_1": f"{s} thigh", f"leg_joint_{s}_2": f"{s} shin",
                      f"leg_joint_{s}_3": f"{s} foot", f"leg_joint_{s}_5": f"{s} foot"})
    return table


#: joint name -> body part, per rig
RIG_PARTS = {"makehuman_cmu_mb": _makehuman_cmu_mb(), "CesiumMan": _cesium_man()}


@dataclass(frozen=True)
class ThirdParty:
    """A character file made by another tool, and the rig table that names its body parts."""

    name: str
    file: str
    rig: str
    source: str
    licence: str


CHARACTERS = (
    ThirdParty("CesiumMan", "CesiumMan.dae", "CesiumMan",
               "KhronosGroup/glTF, old sampleModels/CesiumMan/collada/ (Collada 1.4.1, 2338 vertices, 19 joints)",
               "CC-BY 4.0 (c) Cesium"),
)

METHODS = ("workbench", "closest", "nricp_amberg", "nricp_sumner")


def default_testdata() -> Path:
    """``$WORKBENCH_TESTDATA``, else ``../shared/testdata`` beside the project's checkout."""
    env = os.environ.get("WORKBENCH_TESTDATA")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "testdata"


def part_weights(character: Character, table: dict) -> np.ndarray:
    """How much each body part moves each vertex.

    Parameters
    ----------
    character : Character
        A skinned character (``n`` vertices, ``J`` joints).
    table : dict
        Joint name -> one of :data:`PARTS`. Every joint with skin weight must be
        named; joints that move nothing (end sites) may be left out.

    Returns
    -------
    (n, len(PARTS)) float64
        Rows sum to 1 (a vertex's skin weights, summed per part).

    Examples
    --------
    >>> from workbench.assets.synthetic import synthetic_character
    >>> c = synthetic_character()
    >>> W = part_weights(c, {j: "trunk" for j in c.skeleton.names})
    >>> W.shape == (c.mesh.n_vertices, len(PARTS)), bool(np.all(W[:, PARTS.index("trunk")] == 1))
    (True, True)
    """
    if character.skin is None:
        raise WorkbenchError(f"part_weights: character {character.name!r} has no skin")
    W = sp.csr_matrix(character.skin.weights)
    bad = sorted(set(table.values()) - set(PARTS))
    if bad:
        raise WorkbenchError(f"part_weights: unknown parts {bad}, expected some of {list(PARTS)}")
    moving = np.flatnonzero(np.asarray(abs(W).sum(axis=0)).ravel() > 0)
    names = character.skeleton.names
    missing = [names[j] for j in moving if names[j] not in table]
    if missing:
        raise WorkbenchError(f"part_weights: {len(missing)} joint(s) of {character.name!r} with skin weight have "
                             f"no body part: {missing[:8]}")
    P = np.zeros((len(names), len(PARTS)))
    for j, name in enumerate(names):
        if name in table:
            P[j, PARTS.index(table[name])] = 1.0
    out = np.asarray(W @ P)
    return out / out.sum(axis=1, keepdims=True)


def parts_at(part_w: np.ndarray, F: np.ndarray, faces: np.ndarray, barycentric: np.ndarray) -> np.ndarray:
    """The body part (an index into :data:`PARTS`) at surface points ``(faces (k,), barycentric (k, 3))``."""
    return np.einsum("ki,kip->kp", barycentric, part_w[F[faces]]).argmax(axis=1)


def _height(mesh) -> float:
    return float(np.ptp(mesh.V[:, 1]))                 # the readers give Y-up meshes


def _face_normals(V, F):
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def _measure(X, source, target, src_parts, tgt_w, area, face_area, t_normals, query) -> dict:
    """One method's row; `area` ``(n,)`` and `face_area` ``(m,)`` are the source's vertex and face
    areas, `t_normals` ``(m_t, 3)`` the target's unit face normals."""
    h = _height(target)
    near = query.query(X)
    at = parts_at(tgt_w, target.F, near.faces, near.barycentric)
    names = np.array(PARTS)
    s_lab, t_lab = names[src_parts], names[at]
    coarse = np.vectorize(_coarse)
    side_s, side_t = np.vectorize(_side)(s_lab), np.vectorize(_side)(t_lab)
    lateral = side_s != ""
    swapped = lateral & (side_t != "") & (side_t != side_s)
    centroids = X[source.F].mean(axis=1)
    cq = query.query(centroids)
    flipped = np.einsum("ij,ij->i", _face_normals(X, source.F), t_normals[cq.faces]) < 0
    row = {"parts_%": label_agreement(s_lab, t_lab, area),
           "coarse_%": label_agreement(coarse(s_lab), coarse(t_lab), area),
           "swapped_%": float(100.0 * area[swapped].sum() / area[lateral].sum()),
           "residual_%": float(100.0 * np.linalg.norm(near.points - X, axis=1).mean() / h),
           "flipped": int(flipped.sum()),
           "flipped_area_%": float(100.0 * face_area[flipped].sum() / face_area.sum())}
    for k, p in enumerate(PARTS):
        m = src_parts == k
        row[f"{p} %"] = float(100.0 * area[m][at[m] == k].sum() / area[m].sum()) if m.any() else float("nan")
    return row


def run_character(character: Character, thirdparty: ThirdParty, source: Character, methods=METHODS, *,
                  reverse: bool = False, n_landmarks: int = 60, seed: int = 0, cache: bool = False) -> list:
    """Every method from MakeHuman's `source` onto one third-party `character` (or, with
    `reverse`, from the character onto MakeHuman's body); one table row per method."""
    from ..geometry.closest import ClosestPointQuery
    from ..geometry.operators import face_areas, vertex_areas
    from ..pipeline import automatic_params, correspond
    from ..stages.alignment import Alignment
    from ..stages.landmarks import auto_landmarks
    from .correspondence import peer_correspondence

    (src, src_rig), (tgt, tgt_rig) = (source, "makehuman_cmu_mb"), (character, thirdparty.rig)
    if reverse:
        (src, src_rig), (tgt, tgt_rig) = (tgt, tgt_rig), (src, src_rig)
    target = tgt.mesh
    src_parts = part_weights(src, RIG_PARTS[src_rig]).argmax(axis=1)
    tgt_w = part_weights(tgt, RIG_PARTS[tgt_rig])
    area, face_area = vertex_areas(src.mesh.V, src.mesh.F), face_areas(src.mesh.V, src.mesh.F)
    t_normals = _face_normals(target.V, target.F)
    query = ClosestPointQuery(target.V, target.F)
    base = {"character": thirdparty.name, "direction": f"{thirdparty.name} -> MakeHuman" if reverse
            else f"MakeHuman -> {thirdparty.name}", "source_vertices": src.mesh.n_vertices,
            "target_vertices": target.n_vertices, "landmarks": "auto"}
    t0 = time.perf_counter()
    lm = auto_landmarks(src.mesh, target, n=n_landmarks, seed=seed)
    # as correspond(.., "auto"): a weak first fit, then one refit with refined pairs, posed where the pose differs
    res = correspond(src.mesh, target, lm, cache=cache, **automatic_params())
    seconds = time.perf_counter() - t0
    aligned = Alignment(cache=False).run(src.mesh, target, lm).aligned       # the peers' start, raw landmarks

    def row(method, X, secs):
        return {**base, "method": method, "n_landmarks": len(lm), "seconds": secs,
                **_measure(X, src.mesh, target, src_parts, tgt_w, area, face_area, t_normals, query)}
    rows = []
    if "workbench" in methods:
        rows.append(row("workbench", res.new_source.V, seconds))
        if res.first_fit is not None:
            rows.append(row("workbench (first fit)", res.first_fit.V, float("nan")))
    for method in methods:
        if method != "workbench":
            t1 = time.perf_counter()
            X = peer_correspondence(method, target, _height(target), lm, aligned)
            rows.append(row(method, X, time.perf_counter() - t1))
    return rows


def run_characters(*, out="reports", testdata=None, methods=METHODS, n_landmarks: int = 60, seed: int = 0,
                   characters=CHARACTERS) -> pd.DataFrame:
    """Run :func:`run_character` on every third-party character found; write ``characters.{csv,md}``.

    Raises
    ------
    WorkbenchError
        If none of the characters' files is found in `testdata`.
    """
    from ..assets.makehuman import load_character
    from ..io.collada import read_collada
    from .tables import markdown_table

    folder = default_testdata() if testdata is None else Path(testdata)
    bad = sorted(set(methods) - set(METHODS))
    if bad:
        raise WorkbenchError(f"characters: unknown methods {bad}, expected some of {list(METHODS)}")
    source = load_character("cmu_mb")
    rows, skipped = [], []
    for tp in characters:
        path = folder / tp.file
        if not path.exists():
            skipped.append(f"{tp.name}: {path} not found")
            continue
        character = read_collada(path)
        for reverse in (False, True):
            rows += run_character(character, tp, source, methods, reverse=reverse, n_landmarks=n_landmarks,
                                  seed=seed)
    if not rows:
        raise WorkbenchError(f"characters: no third-party character found in {folder} ({'; '.join(skipped)}); "
                             "set WORKBENCH_TESTDATA or pass --testdata")
    df = pd.DataFrame(rows)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / "characters.csv") as fh:
        df.to_csv(fh, index=False)
    main = ["direction", "method", "source_vertices", "target_vertices", "n_landmarks", "seconds", "parts_%", "coarse_%",
            "swapped_%", "residual_%", "flipped", "flipped_area_%"]
    lines = ["# Correspondence onto characters from other tools", "",
             "MakeHuman's base mesh (its 13380 body vertices as `base.obj` has them, the `cmu_mb` rig's skin) onto characters made by other "
             "tools, and each character onto that body, with automatic landmarks (the same points for every method; the peers start from our "
             "alignment). There are no true positions, so the target's own rig judges: the share of the "
             "source's surface whose image lies on the same body part of the target's rig (14 parts: head, "
             "trunk, and per side upper arm, forearm, hand, thigh, shin, foot; 6 coarse ones: head, trunk, arms, "
             "legs), and the share of the arms and legs that landed on the other side; `flipped` counts "
             "source triangles facing against the target's surface at their image. Two rigs do not cut the "
             "body at the same places, so no method reaches 100 %. `workbench (first fit)` is our fit before "
             "the refinement of the automatic landmarks. Command: `workbench experiments characters`.", "",
             "Characters:", ""]
    lines += [f"- {tp.name}: {tp.source}; {tp.licence}" for tp in characters]
    lines += [f"- skipped: {s}" for s in skipped]
    lines += ["", "## Every method", "", markdown_table(df, main).rstrip(), "",
              "## Per body part (% of the part's surface that landed on the same part)", "",
              markdown_table(df, ["direction", "method"] + [f"{p} %" for p in PARTS]).rstrip(), ""]
    with atomic_write(out / "characters.md") as fh:
        fh.write("\n".join(lines))
    return df


def add_characters_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``characters`` to the ``workbench experiments`` subparsers."""
    p = subparsers.add_parser("characters", help="correspondence onto characters from other tools, judged by "
                                                 "their own rigs' body parts")
    p.add_argument("--out", default="reports", help="report folder (default: reports)")
    p.add_argument("--testdata", default=None,
                   help="folder with the third-party files (default: $WORKBENCH_TESTDATA or ../shared/testdata)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    p.add_argument("--n-landmarks", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_characters)
    return p


def cmd_characters(args) -> int:
    df = run_characters(out=args.out, testdata=args.testdata, methods=tuple(args.methods),
                        n_landmarks=args.n_landmarks, seed=args.seed)
    cols = ["direction", "method", "seconds", "parts_%", "coarse_%", "swapped_%", "residual_%", "flipped_area_%"]
    print(df[cols].to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print(f"wrote {args.out}/characters.csv and {args.out}/characters.md")
    return 0
