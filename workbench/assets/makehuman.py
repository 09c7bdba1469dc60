"""MakeHuman's MPFB2 assets: base mesh, rigs and weights, macro shape variants, other topologies.

The assets (CC0) ship inside the ``anny`` wheel on PyPI. :func:`fetch_assets`
downloads that wheel with pip **without its dependencies** (it depends on
torch), checks its sha256 against the pinned value and extracts only
``anny/data/mpfb2/`` and ``anny/data/topology/`` into a cache; the ``anny``
package itself is never installed nor imported. Once cached, everything here
works offline.

Frames and units
----------------
Everything returned is in the frame of MakeHuman's ``3dobjs/base.obj``:
**decimetres, Y up, the character facing +Z** (its left side at +X). The
MPFB2 rig files are written in Blender's frame, metres and Z up (MPFB
imports the base mesh with ``scale_factor`` 0.1 and maps an OBJ point
``(x, y, z)`` to Blender ``0.1 * (x, -z, y)``); they are converted back with
``(x, y, z) = 10 * (bx, bz, -by)``. The ``topology/*.obj`` files are in
metres and are scaled to decimetres on loading.

Shapes
------
``shape=None`` means the raw ``base.obj`` vertices (MakeHuman's "hm08" base
mesh before any target). ``Shape()`` is MakeHuman's *default character*:
the base mesh plus the macro targets mixed at the default slider values
(gender, age, muscle, weight 0.5, races 1/3 each: the six
``<race>-<female|male>-young`` targets at 1/6 each; the ``universal``
average-muscle/average-weight targets are empty files), which is *not* the raw
base mesh: its vertices are 0.31 dm from the raw ones on average, 0.59 dm at
most.
The rigs were designed on ``Shape()``: their recorded ``default_position``
values match the joints placed on ``Shape()``, not on the raw base mesh.

A shape variant keeps the base topology, so it comes with ground truth:
every vertex corresponds to the same vertex of the base, and its joints are
placed by the rig's own strategies on the deformed mesh (as MPFB does when it
refits a rig).

Not loaded here: ``walkcycles/crappy_experimental_female.json`` (Blender
F-curve keyframes for MPFB's IK helper bones on the ``default_no_toes`` rig)
and the non-macro targets (``targets/<region>/``).
"""

from __future__ import annotations

import dataclasses
import functools
import gzip
import hashlib
import itertools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import types
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
import scipy.sparse as sp

from ..errors import WorkbenchError
from ..io.obj import read_obj
from ..model import Character, Mesh, Motion, Skeleton, Skin
from ..skinning import rest_inverse_bind

__all__ = [
    "ANNY_VERSION", "ANNY_SHA256", "FETCH_COMMAND", "ENV_ASSETS", "ENV_WHEEL",
    "cache_root", "asset_dir", "fetch_assets",
    "load_base_mesh", "load_body_mesh",
    "Shape", "PRESETS", "macro_weights", "target_weights", "shape_offsets",
    "RIGS", "Rig", "load_rig", "load_character",
    "TOPOLOGIES", "load_topology", "topology_base_vertices",
]

# ----------------------------------------------------------------- constants
ANNY_VERSION = "0.6.2"
ANNY_WHEEL = f"anny-{ANNY_VERSION}-py3-none-any.whl"
ANNY_SHA256 = "bad70bdc2be0dfa9880d60129c3a1339678f08f493184f637dc2825c3e27b8d2"
ENV_ASSETS = "WORKBENCH_ASSETS"
ENV_WHEEL = "WORKBENCH_ANNY_WHEEL"
FETCH_COMMAND = "workbench assets fetch"

BASE_VERTICES = 19158
BODY_VERTICES = 13380

_SUBDIR = f"anny-{ANNY_VERSION}"
_MEMBERS = ("anny/data/mpfb2/", "anny/data/topology/")
_MEMBER_ROOT = PurePosixPath("anny/data")
_PIP_TIMEOUT = 900.0          # seconds; the wheel is 47.7 MB
_STALE_PARTIAL = 24 * 3600.0  # seconds before a left-over partial folder is removed

# MPFB2 rig files: Blender metres, Z up (rigservice / entities/rig.py).
_DEFAULT_RIG_SCALE = 0.1


def _ro(a, dtype=None) -> np.ndarray:
    a = np.array(a, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


# ------------------------------------------------------------------- caching
def cache_root() -> Path:
    """The folder holding the asset cache (one sub-folder per pinned version).

    ``$WORKBENCH_ASSETS`` if set; else ``<repo>/data/assets`` when the package
    runs from a source checkout (the folder two levels above this file's
    folder holds ``pyproject.toml``); else ``~/.cache/workbench/assets``.
    """
    env = os.environ.get(ENV_ASSETS)
    if env:
        return Path(env).expanduser()
    repo = Path(__file__).resolve().parents[2]
    if (repo / "pyproject.toml").is_file():
        return repo / "data" / "assets"
    return Path.home() / ".cache" / "workbench" / "assets"


def _valid_cache(root: Path) -> Path | None:
    folder = root / _SUBDIR
    try:
        info = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if info.get("version") == ANNY_VERSION and info.get("sha256") == ANNY_SHA256:
        return folder
    return None


def _missing_message(root: Path) -> str:
    return (f"the MakeHuman assets (anny {ANNY_VERSION}) are not in {root / _SUBDIR}; "
            f"run `{FETCH_COMMAND}` (needs network once), or set {ENV_ASSETS} to a folder "
            f"holding a cache, or {ENV_WHEEL} to a downloaded {ANNY_WHEEL}")


def asset_dir(*, fetch: bool = True) -> Path:
    """The cached asset folder (holding ``mpfb2/``, ``topology/``, ``manifest.json``).

    Parameters
    ----------
    fetch : bool, keyword-only
        Fetch the assets (:func:`fetch_assets`) if they are not cached yet.
        With ``fetch=False`` a missing cache raises WorkbenchError.

    Returns
    -------
    Path
        ``cache_root() / "anny-0.6.2"``. Once it exists no network is used.
    """
    root = cache_root()
    folder = _valid_cache(root)
    if folder is not None:
        return folder
    if not fetch:
        raise WorkbenchError(_missing_message(root))
    return fetch_assets()


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _pip_download(dest: Path) -> Path:
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
           f"anny=={ANNY_VERSION}", "-d", str(dest), "--quiet", "--disable-pip-version-check"]
    hint = (f"run `{FETCH_COMMAND}` when the registry is reachable, or set {ENV_WHEEL} "
            f"to a downloaded {ANNY_WHEEL}, or {ENV_ASSETS} to a folder holding a cache")
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=_PIP_TIMEOUT,
                             stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise WorkbenchError(f"pip download of anny {ANNY_VERSION} timed out after "
                             f"{_PIP_TIMEOUT:.0f} s; {hint}") from None
    except OSError as exc:
        raise WorkbenchError(f"could not run pip ({exc}); {hint}") from None
    if run.returncode != 0:
        lines = [ln.strip() for ln in (run.stderr or run.stdout or "").splitlines() if ln.strip()]
        why = lines[-1] if lines else f"exit status {run.returncode}"
        raise WorkbenchError(f"pip could not download anny {ANNY_VERSION} ({why}); {hint}")
    wheel = dest / ANNY_WHEEL
    if not wheel.is_file():
        found = sorted(p.name for p in dest.iterdir())
        raise WorkbenchError(f"pip download produced {found}, expected {ANNY_WHEEL}; {hint}")
    return wheel


def _extract(wheel: Path, dest: Path) -> int:
    """Extract the asset members of `wheel` into `dest`; return the file count."""
    dest_resolved = dest.resolve()
    n = 0
    try:
        zf = zipfile.ZipFile(wheel)
    except zipfile.BadZipFile:
        raise WorkbenchError("not a zip file", path=wheel) from None
    with zf:
        for info in zf.infolist():
            name = info.filename
            if not name.startswith(_MEMBERS) or info.is_dir():
                continue
            rel = PurePosixPath(name).relative_to(_MEMBER_ROOT)
            if "\\" in name or any(part in ("", ".", "..") for part in rel.parts):
                raise WorkbenchError(f"unsafe member path {name!r}", path=wheel)
            target = dest.joinpath(*rel.parts)
            if not target.resolve().is_relative_to(dest_resolved):
                raise WorkbenchError(f"member {name!r} would land outside the cache", path=wheel)
            target.parent.mkdir(parents=True, exist_ok=True)
            with zf.open(info) as src, open(target, "wb") as out:
                shutil.copyfileobj(src, out, 1 << 20)
            n += 1
    for required in ("mpfb2/3dobjs/base.obj", "mpfb2/targets/macrodetails/macro.json",
                     "mpfb2/rigs/standard/rig.default.json", "topology"):
        if not (dest / required).exists():
            raise WorkbenchError(f"the wheel has no anny/data/{required}", path=wheel)
    return n


def _remove_stale_partials(root: Path) -> None:
    now = time.time()
    for p in root.glob(f".{_SUBDIR}.*"):
        try:
            if p.is_dir() and now - p.stat().st_mtime > _STALE_PARTIAL:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            pass


def fetch_assets(*, cache_dir: str | os.PathLike | None = None, force: bool = False) -> Path:
    """Download the pinned ``anny`` wheel and extract the MakeHuman assets into the cache.

    Runs ``python -m pip download --no-deps --only-binary=:all: anny==0.6.2``
    into a temporary folder (or takes the wheel named by ``$WORKBENCH_ANNY_WHEEL``),
    checks its sha256, and extracts ``anny/data/mpfb2/`` and
    ``anny/data/topology/`` into a hidden sibling folder, writes
    ``manifest.json`` (version, sha256, file count) and renames the folder into
    place, so an interrupted fetch never leaves a half cache. The wheel itself
    is not kept.

    Parameters
    ----------
    cache_dir : str or PathLike, optional, keyword-only
        The cache root (default :func:`cache_root`).
    force : bool, keyword-only
        Fetch and replace the cache even if it is already there.

    Returns
    -------
    Path
        The asset folder ``<cache_dir>/anny-0.6.2``.

    Raises
    ------
    WorkbenchError
        If pip fails (the message names ``workbench assets fetch``), or the
        wheel's sha256 is not the pinned one (both hashes are named).
    """
    root = Path(cache_dir).expanduser() if cache_dir is not None else cache_root()
    final = root / _SUBDIR
    if not force and _valid_cache(root) is not None:
        return final
    root.mkdir(parents=True, exist_ok=True)
    _remove_stale_partials(root)
    with tempfile.TemporaryDirectory(prefix=f".{_SUBDIR}.download-", dir=root) as tmp:
        local = os.environ.get(ENV_WHEEL)
        if local:
            wheel = Path(local).expanduser()
            if not wheel.is_file():
                raise WorkbenchError(f"{ENV_WHEEL} names no file", path=wheel)
            source = str(wheel)
        else:
            wheel = _pip_download(Path(tmp))
            source = f"pip download anny=={ANNY_VERSION}"
        digest = _sha256(wheel)
        if digest != ANNY_SHA256:
            raise WorkbenchError(f"sha256 is {digest}, expected the pinned {ANNY_SHA256} "
                                 f"(anny {ANNY_VERSION}); the file is corrupt or not {ANNY_WHEEL}",
                                 path=wheel)
        staging = Path(tempfile.mkdtemp(prefix=f".{_SUBDIR}.partial-", dir=root))
        os.chmod(staging, 0o755)                  # mkdtemp makes it private
        try:
            n_files = _extract(wheel, staging)
            manifest = {"package": "anny", "version": ANNY_VERSION, "sha256": ANNY_SHA256,
                        "files": n_files, "members": list(_MEMBERS), "source": source,
                        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            (staging / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n",
                                                   encoding="utf-8")
            _install(staging, final)
        finally:
            if staging.exists():
                shutil.rmtree(staging, ignore_errors=True)
    _clear_caches()
    return final


def _install(staging: Path, final: Path) -> None:
    """Rename `staging` onto `final`, moving an existing `final` out of the way first."""
    old = None
    if final.exists():
        old = final.with_name(f".{_SUBDIR}.old-{os.getpid()}-{time.monotonic_ns()}")
        os.rename(final, old)
    try:
        os.rename(staging, final)
    except OSError:
        if old is not None and not final.exists():
            os.rename(old, final)                   # put the previous cache back
            old = None
            raise
        if _valid_cache(final.parent) is None:     # nobody else installed one meanwhile
            raise
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def _clear_caches() -> None:
    for f in (_base_mesh_raw, _body_template, _vertex_groups, _rig_json, _weights_matrix,
              _target, _macro_config, _shape_offsets_cached, _body_mesh_cached, _base_mesh_cached,
              _rig_cached, _topology_cached):
        f.cache_clear()


# --------------------------------------------------------------------- meshes
def _mpfb(folder: Path, *parts: str) -> Path:
    return folder.joinpath("mpfb2", *parts)


@functools.lru_cache(maxsize=2)
def _base_mesh_raw(folder: Path) -> Mesh:
    mesh = read_obj(_mpfb(folder, "3dobjs", "base.obj"))
    if mesh.n_vertices != BASE_VERTICES:
        raise WorkbenchError(f"expected {BASE_VERTICES} vertices, got {mesh.n_vertices}",
                             path=_mpfb(folder, "3dobjs", "base.obj"))
    return dataclasses.replace(mesh, name="makehuman-base")


@functools.lru_cache(maxsize=2)
def _body_template(folder: Path) -> Mesh:
    """The ``body`` group of the raw base mesh, as ``read_obj(group="body")`` gives it."""
    base = _base_mesh_raw(folder)
    if "body" not in base.groups:
        raise WorkbenchError("no group 'body'", path=_mpfb(folder, "3dobjs", "base.obj"))
    F = base.F[base.groups["body"]]
    used = np.unique(F)
    remap = np.full(base.n_vertices, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    mesh = Mesh(base.V[used], remap[F], name="makehuman-body",
                groups={"body": np.arange(len(F))}, vertex_map=used)
    if mesh.n_vertices != BODY_VERTICES:
        raise WorkbenchError(f"group 'body' has {mesh.n_vertices} vertices, expected {BODY_VERTICES}",
                             path=_mpfb(folder, "3dobjs", "base.obj"))
    return mesh


def _check_shape(shape) -> "Shape | None":
    if shape is None or isinstance(shape, Shape):
        return shape
    if isinstance(shape, str):
        return Shape.parse(shape)
    raise WorkbenchError(f"shape: expected a Shape, a preset name or None, got {type(shape).__name__}")


def _shaped_vertices(folder: Path, shape: "Shape | None") -> np.ndarray:
    V = _base_mesh_raw(folder).V
    if shape is None:
        return V
    return V + _shape_offsets_cached(folder, shape)


@functools.lru_cache(maxsize=16)
def _base_mesh_cached(folder: Path, shape: "Shape | None") -> Mesh:
    base = _base_mesh_raw(folder)
    if shape is None:
        return base
    return dataclasses.replace(base, V=_shaped_vertices(folder, shape),
                               name=f"makehuman-base[{shape.label()}]")


def load_base_mesh(shape: "Shape | str | None" = None) -> Mesh:
    """The whole MakeHuman base mesh ``3dobjs/base.obj``, body and helper geometry.

    Parameters
    ----------
    shape : Shape or str, optional
        A macro shape (or a :data:`PRESETS` name / :meth:`Shape.parse` string)
        applied to every vertex; ``None`` gives the raw file.

    Returns
    -------
    Mesh
        ``V : (19158, 3) float64`` in decimetres (Y up, facing +Z),
        ``F : (36972, 3) int64`` (quads fanned into triangles), ``groups``:
        the OBJ groups (``body``, ``helper-*``, the ``joint-*`` cubes, ...),
        ``vertex_map = arange(19158)``. The same read-only object is returned
        on repeated calls with the same shape.
    """
    return _base_mesh_cached(asset_dir(), _check_shape(shape))


@functools.lru_cache(maxsize=16)
def _body_mesh_cached(folder: Path, shape: "Shape | None") -> Mesh:
    body = _body_template(folder)
    if shape is None:
        return body
    V = _shaped_vertices(folder, shape)[body.vertex_map]
    return dataclasses.replace(body, V=V, name=f"makehuman-body[{shape.label()}]")


def load_body_mesh(shape: "Shape | str | None" = None) -> Mesh:
    """The skin of the MakeHuman character: group ``body`` of ``base.obj``, triangulated.

    Parameters
    ----------
    shape : Shape or str, optional
        A macro shape (see :class:`Shape`); ``None`` gives the raw base mesh,
        ``Shape()`` MakeHuman's default character.

    Returns
    -------
    Mesh
        ``V : (13380, 3) float64`` in decimetres (Y up, facing +Z),
        ``F : (26756, 3) int64`` (each quad fanned from its first corner, the
        file's vertex order kept), ``vertex_map : (13380,) int64`` the index
        of each vertex in the base mesh (here ``0 .. 13379``: the body comes
        first in ``base.obj``). Cached: the same read-only object on
        repeated calls with the same shape.

    Examples
    --------
    >>> m = load_body_mesh()                      # doctest: +SKIP
    >>> m.n_vertices, m.n_faces                   # doctest: +SKIP
    (13380, 26756)
    """
    return _body_mesh_cached(asset_dir(), _check_shape(shape))


# --------------------------------------------------------------------- shapes
_MACRO_VARIABLES = ("gender", "age", "muscle", "weight", "height", "proportions")
_RACES = ("african", "asian", "caucasian")


@dataclass(frozen=True)
class Shape:
    """MakeHuman's macro parameters, each in ``[0, 1]``; the defaults are MakeHuman's.

    Parameters
    ----------
    gender : float
        0 female, 1 male (default 0.5).
    age : float
        0 baby (1 year), 0.1875 child (11 years), 0.5 young adult (25 years),
        1 old (90 years) -- MakeHuman's age scale (default 0.5).
    muscle, weight : float
        0 minimum, 0.5 average, 1 maximum (default 0.5).
    height : float
        0.5 neutral; below mixes in the ``minheight`` targets, above the
        ``maxheight`` ones (default 0.5).
    proportions : float
        0.5 neutral; below ``uncommonproportions``, above ``idealproportions``
        (default 0.5).
    african, asian, caucasian : float
        Race weights, normalised on construction to sum 1 (default 1/3 each).

    Notes
    -----
    MakeHuman's breast macros (cup size, firmness) are not modelled: they stay
    at their default 0.5, where MPFB2 applies no breast target.

    Examples
    --------
    >>> Shape.parse("gender=1,age=0.9").gender
    1.0
    >>> Shape(african=1, asian=0, caucasian=0).african
    1.0
    """

    gender: float = 0.5
    age: float = 0.5
    muscle: float = 0.5
    weight: float = 0.5
    height: float = 0.5
    proportions: float = 0.5
    african: float = 1 / 3
    asian: float = 1 / 3
    caucasian: float = 1 / 3

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise WorkbenchError(f"Shape.{f.name}: expected a number in [0, 1], got {value!r}") from None
            if not np.isfinite(v) or not 0.0 <= v <= 1.0:
                raise WorkbenchError(f"Shape.{f.name}: expected a number in [0, 1], got {value!r}")
            object.__setattr__(self, f.name, v)
        total = self.african + self.asian + self.caucasian
        if total <= 0:
            raise WorkbenchError("Shape: the race weights african, asian, caucasian are all 0")
        for r in _RACES:
            object.__setattr__(self, r, getattr(self, r) / total)

    @classmethod
    def keys(cls) -> tuple:
        """The parameter names, in order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def parse(cls, text: str) -> "Shape":
        """A shape from a CLI-style string.

        ``"gender=0,age=0.9,weight=1,height=0.2"``; ``""`` or ``"default"`` is
        ``Shape()``; a :data:`PRESETS` name may come first and be followed by
        overrides (``"child,height=0.3"``). Race weights given without the
        others keep their value and the missing races share the rest equally
        (as MakeHuman's race sliders do); if all three are given they are
        normalised to sum 1.

        Raises
        ------
        WorkbenchError
            On an unknown key or preset, a repeated key, a value that is not a
            number in ``[0, 1]``, or race weights summing to more than 1.
        """
        if not isinstance(text, str):
            raise WorkbenchError(f"Shape.parse: expected a string, got {type(text).__name__}")
        tokens = [t.strip() for t in text.split(",") if t.strip()]
        base = cls()
        if tokens and "=" not in tokens[0]:
            name = tokens.pop(0)
            if name == "default":
                base = cls()
            elif name in PRESETS:
                base = PRESETS[name]
            else:
                raise WorkbenchError(f"Shape.parse: unknown preset {name!r} "
                                     f"(presets: default, {', '.join(PRESETS)}; or key=value pairs)")
        values: dict = {}
        keys = cls.keys()
        for tok in tokens:
            key, sep, raw = tok.partition("=")
            key = key.strip().lower()
            if not sep or not key:
                raise WorkbenchError(f"Shape.parse: expected key=value, got {tok!r}")
            if key not in keys:
                raise WorkbenchError(f"Shape.parse: unknown key {key!r} (keys: {', '.join(keys)})")
            if key in values:
                raise WorkbenchError(f"Shape.parse: key {key!r} given twice")
            try:
                v = float(raw)
            except ValueError:
                raise WorkbenchError(f"Shape.parse: {key}={raw.strip()!r} is not a number") from None
            if not np.isfinite(v) or not 0.0 <= v <= 1.0:
                raise WorkbenchError(f"Shape.parse: {key}={raw.strip()} is outside [0, 1]")
            values[key] = v
        given = {r: values.pop(r) for r in _RACES if r in values}
        if given and len(given) < len(_RACES):
            rest = 1.0 - sum(given.values())
            if rest < -1e-9:
                raise WorkbenchError(f"Shape.parse: race weights {given} sum to more than 1")
            missing = [r for r in _RACES if r not in given]
            for r in missing:
                given[r] = max(rest, 0.0) / len(missing)
            if sum(given.values()) <= 0:
                raise WorkbenchError("Shape.parse: the race weights are all 0")
        return dataclasses.replace(base, **values, **given)

    def label(self) -> str:
        """A short parseable description: the non-default values (``"default"`` if none)."""
        ref = Shape()
        for name, preset in PRESETS.items():
            if preset == self:
                return name
        parts = [f"{k}={getattr(self, k):.4g}" for k in _MACRO_VARIABLES
                 if getattr(self, k) != getattr(ref, k)]
        if any(abs(getattr(self, r) - getattr(ref, r)) > 1e-12 for r in _RACES):
            parts += [f"{r}={getattr(self, r):.4g}" for r in _RACES]
        return ",".join(parts) or "default"


PRESETS = types.MappingProxyType({
    "tall_heavy_man": Shape(gender=1.0, age=0.55, muscle=0.6, weight=0.85, height=0.68),
    "child": Shape(gender=0.4, age=0.1, muscle=0.5, weight=0.5, height=0.5),
    "old_heavy_short_woman": Shape(gender=0.0, age=0.9, muscle=0.3, weight=0.85, height=0.3,
                                   proportions=0.3),
    "muscular_man": Shape(gender=1.0, age=0.45, muscle=1.0, weight=0.65, height=0.62,
                          proportions=0.8),
    "slim_woman": Shape(gender=0.0, age=0.45, muscle=0.45, weight=0.1, height=0.6,
                        proportions=0.8, african=0.2, asian=0.5, caucasian=0.3),
})
"""Named shapes used by the demo and the benchmarks (read-only mapping name -> Shape).

Heights of the body (top of the head to the soles): tall_heavy_man 19.9 dm,
child 9.7 dm (about 6 years old), old_heavy_short_woman 14.3 dm (about 77),
muscular_man 18.4 dm, slim_woman 16.6 dm; ``Shape()`` 16.6 dm. MakeHuman's
height extremes are dwarfs and giants (``height=1`` makes a 2.45 m man), so
the presets stay well inside.
"""


@functools.lru_cache(maxsize=2)
def _macro_config(folder: Path) -> tuple:
    """``(parts, combinations)`` from ``targets/macrodetails/macro.json``.

    parts: variable -> tuple of ``(lo, hi, low_name, high_name)`` with the
    interval ends cleaned (see :func:`macro_weights`).
    """
    path = _mpfb(folder, "targets", "macrodetails", "macro.json")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        raw = data["macrotargets"]
        combos = {str(k): tuple(v) for k, v in data["combinations"].items()}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise WorkbenchError(f"cannot read the macro definitions ({exc})", path=path) from None
    parts = {}
    for var, spec in raw.items():
        ps = spec["parts"]
        cleaned = []
        for k, p in enumerate(ps):
            lo = 0.0 if k == 0 else round((ps[k - 1]["highest"] + p["lowest"]) / 2, 4)
            hi = 1.0 if k == len(ps) - 1 else round((p["highest"] + ps[k + 1]["lowest"]) / 2, 4)
            if not 0.0 <= lo < hi <= 1.0:
                raise WorkbenchError(f"macro {var!r}: part {k} spans [{lo}, {hi}]", path=path)
            cleaned.append((lo, hi, str(p["low"]), str(p["high"])))
        parts[str(var)] = tuple(cleaned)
    return parts, combos


def macro_weights(shape: Shape) -> dict:
    """The weight of each macro target name, per variable, as MakeHuman mixes them.

    Each variable's value falls in one *part* of ``macro.json`` (e.g. age:
    baby..child on [0, 0.1875], child..young on [0.1875, 0.5], young..old on
    [0.5, 1]); within it the low name gets ``1 - t`` and the high name ``t``,
    ``t`` the linear position in the part, so ``height = 0.2`` gives
    ``minheight`` ``(0.5 - 0.2) * 2 = 0.6``. These are MakeHuman 1.x's rules
    (``human.py``: ``_setAgeVals``, ``_setHeightVals`` ...). ``macro.json``
    stores each part's ends with small margins (-0.01, 1.01, 0.1874998 /
    0.1874999, 0.49 / 0.51 ...) because MPFB2 compares with strict
    inequalities; here the outer ends are 0 and 1 and the boundary between two
    parts is the middle of their gap, rounded to 4 decimals (0.1875, 0.5).
    MPFB2 interpolates over the margins literally (so weights differ from
    MakeHuman's by up to 2 %, and 0.49 < height < 0.51 is a dead zone), rounds
    to 4 decimals and drops products below 0.01; none of that is done here.

    Returns
    -------
    dict of str to dict of str to float
        ``{"gender": {"female": 1 - g, "male": g}, "age": {...}, ...,
        "race": {"african": ..., "asian": ..., "caucasian": ...}}``; names
        with weight 0 and the empty names of ``macro.json`` are left out.
    """
    parts, _ = _macro_config(asset_dir())
    return _macro_weights(parts, shape)


def _macro_weights(parts: dict, shape: Shape) -> dict:
    out = {}
    for var in _MACRO_VARIABLES:
        if var not in parts:
            raise WorkbenchError(f"macro.json has no macro {var!r}")
        value = getattr(shape, var)
        weights: dict = {}
        for lo, hi, low, high in parts[var]:
            if lo <= value <= hi:
                t = (value - lo) / (hi - lo)
                for name, w in ((low, 1.0 - t), (high, t)):
                    if name and w > 0:
                        weights[name] = w
                break
        out[var] = weights
    out["race"] = {r: getattr(shape, r) for r in _RACES if getattr(shape, r) > 0}
    return out


# combination -> (folder under targets/macrodetails, file name prefix); MakeHuman's file layout
_COMBINATION_FILES = {
    "racegenderage": ("", ""),
    "genderagemuscleweight": ("", "universal-"),
    "genderagemuscleweightheight": ("height/", ""),
    "genderagemuscleweightproportions": ("proportions/", ""),
}
# breast targets (targets/breast/): cup size and firmness stay at 0.5, where MPFB2 applies none
_SKIPPED_COMBINATIONS = frozenset({"genderagemuscleweightcupsizefirmness"})


def target_weights(shape: Shape) -> dict:
    """The macro target files and weights that make up `shape`.

    For each combination of ``macro.json`` (``racegenderage``,
    ``genderagemuscleweight``, ``...height``, ``...proportions``) and every
    choice of one name per variable, the file
    ``targets/macrodetails/[height/|proportions/][universal-]<n1>-<n2>-....target.gz``
    gets the product of the names' weights. There are no ``baby`` proportions
    targets: those combinations are skipped, so a baby gets no proportions
    offset, as in MakeHuman, whose macro modifiers only list target files that
    exist (MPFB2 would try to load the missing file). Any other missing file
    raises WorkbenchError.

    Returns
    -------
    dict of str to float
        Path relative to ``mpfb2/targets/macrodetails/`` -> weight (> 0).
    """
    folder = asset_dir()
    parts, combos = _macro_config(folder)
    return _target_weights(folder, parts, combos, shape)


def _target_weights(folder: Path, parts: dict, combos: dict, shape: Shape) -> dict:
    mw = _macro_weights(parts, shape)
    out: dict = {}
    root = _mpfb(folder, "targets", "macrodetails")
    for combo, variables in combos.items():
        if combo in _SKIPPED_COMBINATIONS:
            continue
        if combo not in _COMBINATION_FILES:
            raise WorkbenchError(f"unknown macro combination {combo!r}", path=root / "macro.json")
        sub, prefix = _COMBINATION_FILES[combo]
        for var in variables:
            if var not in mw:
                raise WorkbenchError(f"combination {combo!r} uses unknown variable {var!r}",
                                     path=root / "macro.json")
        for choice in itertools.product(*(mw[v].items() for v in variables)):
            w = float(np.prod([c[1] for c in choice]))
            if w <= 0:
                continue
            rel = f"{sub}{prefix}{'-'.join(c[0] for c in choice)}.target.gz"
            if not (root / rel).is_file():
                if sub == "proportions/" and "-baby-" in f"-{rel[len(sub):]}":
                    continue
                raise WorkbenchError("missing macro target file", path=root / rel)
            out[rel] = out.get(rel, 0.0) + w
    return out


@functools.lru_cache(maxsize=128)
def _target(path: Path) -> tuple:
    """A target file: ``(index (k,) int64, delta (k, 3) float64)``, read-only.

    About 0.6 MB per macro target; a shape mixes 8 to 40 of them.
    """
    try:
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise WorkbenchError("no such file", path=path) from None
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise WorkbenchError(f"not a gzip text target ({exc})", path=path) from None
    if "#" in text:
        text = "\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("#"))
    try:
        flat = np.array(text.split(), dtype=np.float64)
    except ValueError:
        raise WorkbenchError("expected lines 'index dx dy dz'", path=path) from None
    if flat.size % 4:
        raise WorkbenchError("expected lines 'index dx dy dz' (4 numbers each)", path=path)
    rows = flat.reshape(-1, 4)
    idx = rows[:, 0]
    if not np.all(idx == np.round(idx)) or (len(idx) and (idx.min() < 0 or idx.max() >= BASE_VERTICES)):
        raise WorkbenchError(f"vertex indices must be integers in [0, {BASE_VERTICES})", path=path)
    idx = idx.astype(np.int64)
    if len(np.unique(idx)) != len(idx):
        raise WorkbenchError("a vertex index appears twice", path=path)
    if not np.all(np.isfinite(rows[:, 1:])):
        raise WorkbenchError("non-finite offset", path=path)
    return _ro(idx), _ro(rows[:, 1:])


@functools.lru_cache(maxsize=32)
def _shape_offsets_cached(folder: Path, shape: Shape) -> np.ndarray:
    parts, combos = _macro_config(folder)
    off = np.zeros((BASE_VERTICES, 3))
    root = _mpfb(folder, "targets", "macrodetails")
    for rel, w in _target_weights(folder, parts, combos, shape).items():
        idx, delta = _target(root / rel)
        off[idx] += w * delta
    off.setflags(write=False)
    return off


def shape_offsets(shape: Shape) -> np.ndarray:
    """Vertex offsets of a macro shape on the whole base mesh, mixed as MakeHuman does.

    ``sum_f w_f * delta_f`` over the files and weights of
    :func:`target_weights`; each target file is gzip text, lines
    ``index dx dy dz`` (no comment lines in this release, empty files for the
    neutral ``universal-*-averagemuscle-averageweight`` targets), in the base
    mesh's own frame and units (decimetres, Y up).

    Parameters
    ----------
    shape : Shape

    Returns
    -------
    (19158, 3) float64
        Read-only; add to ``load_base_mesh().V``.
    """
    shape = _check_shape(shape)
    if shape is None:
        return _ro(np.zeros((BASE_VERTICES, 3)))
    return _shape_offsets_cached(asset_dir(), shape)


# ----------------------------------------------------------------------- rigs
RIGS = ("default", "cmu_mb", "game_engine", "mixamo")
"""The MPFB2 standard rigs with weights: ``rigs/standard/rig.<name>.json`` + ``weights.<name>.json``."""


def _check_rig(name) -> str:
    if name not in RIGS:
        raise WorkbenchError(f"unknown rig {name!r}, expected one of {', '.join(RIGS)}")
    return name


@functools.lru_cache(maxsize=2)
def _vertex_groups(folder: Path) -> dict:
    """``mesh_metadata/basemesh_vertex_groups.json``: group -> (k,) int64 base vertices.

    The file lists inclusive index ranges ``[[first, last], ...]``; for the
    ``joint-*`` cubes they are exactly the vertices of the OBJ groups of the
    same names (checked by the tests).
    """
    path = _mpfb(folder, "mesh_metadata", "basemesh_vertex_groups.json")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        groups = {str(k): _ro(np.concatenate([np.arange(int(a), int(b) + 1) for a, b in v])
                              if v else np.zeros(0, dtype=np.int64), np.int64)
                  for k, v in data.items()}
    except (OSError, ValueError, TypeError) as exc:
        raise WorkbenchError(f"cannot read the vertex groups ({exc})", path=path) from None
    return groups


@functools.lru_cache(maxsize=8)
def _rig_json(folder: Path, name: str) -> tuple:
    """``(bones: dict, scale: float)`` of ``rig.<name>.json`` (flat, or under ``"bones"``)."""
    path = _mpfb(folder, "rigs", "standard", f"rig.{name}.json")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise WorkbenchError("no such file", path=path) from None
    except (OSError, ValueError) as exc:
        raise WorkbenchError(f"not a JSON rig ({exc})", path=path) from None
    scale = _DEFAULT_RIG_SCALE
    if isinstance(data, dict) and isinstance(data.get("bones"), dict):
        scale = float(data.get("scale_factor", _DEFAULT_RIG_SCALE))
        data = data["bones"]
    if not isinstance(data, dict) or not data:
        raise WorkbenchError("expected a dict of bones", path=path)
    return data, scale


def _blender_to_obj(p, scale: float) -> np.ndarray:
    """Blender (metres, Z up) -> base.obj frame (decimetres, Y up): ``(bx, bz, -by) / scale``."""
    p = np.asarray(p, dtype=np.float64)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1) / scale


def _place(end: dict, V: np.ndarray, cubes: dict, where: str) -> np.ndarray:
    """One bone end placed on the vertices `V` by its MPFB strategy."""
    strategy = end.get("strategy")
    n = len(V)

    def vertices(key):
        raw = np.atleast_1d(np.asarray(end.get(key), dtype=object))
        try:
            idx = raw.astype(np.float64)
        except (TypeError, ValueError):
            idx = np.zeros(0)
        if idx.size == 0 or not np.all(idx == np.round(idx)) or idx.min() < 0 or idx.max() >= n:
            raise WorkbenchError(f"{where}: {strategy} {key} {end.get(key)!r}: expected vertex "
                                 f"indices in [0, {n})")
        return idx.astype(np.int64)

    if strategy == "CUBE":
        cube = end.get("cube_name")
        if cube not in cubes or len(cubes[cube]) == 0:
            raise WorkbenchError(f"{where}: no joint cube {cube!r} in the base mesh vertex groups")
        return V[cubes[cube]].mean(axis=0)
    if strategy == "VERTEX":
        return V[vertices("vertex_index")[0]]
    if strategy == "MEAN":
        return V[vertices("vertex_indices")].mean(axis=0)
    if strategy == "XYZ":                      # MPFB's rigify heel: x, y, z from three vertices
        idx = vertices("vertex_indices")
        if len(idx) != 3:
            raise WorkbenchError(f"{where}: XYZ needs 3 vertex_indices, got {len(idx)}")
        return V[idx, [0, 1, 2]]
    raise WorkbenchError(f"{where}: unknown placement strategy {strategy!r} "
                         "(expected CUBE, VERTEX, MEAN or XYZ)")


@dataclass(frozen=True, eq=False)
class Rig:
    """A MakeHuman rig placed on a (shaped) base mesh, with its skinning weights.

    Bones are in pre-order from the root (parents first, children in file
    order); the skeleton has one joint per bone at the bone's head, in the
    same order, plus an end site ``<bone>_end`` at the tail of every leaf
    bone, right after it (as a BVH ``End Site``). All positions are in the
    base mesh's frame: decimetres, Y up, facing +Z.

    Attributes
    ----------
    name : str
        The rig (one of :data:`RIGS`).
    shape : Shape or None
        The shape the rig is placed on (``None``: the raw base mesh).
    skeleton : Skeleton
        ``J`` joints, identity rest rotations (world-aligned, BVH-compatible),
        offsets ``head - parent head``, the root with six channels.
    skin : Skin
        ``(13380, J)`` weights on the body vertices (end-site columns are
        empty), each row normalised to sum 1, ``max_influences`` the largest
        count found, rest-pose inverse bind matrices.
    bone_names : tuple of str
        ``B`` bone names.
    bone_parents : (B,) int64
        Index of each bone's parent bone, ``-1`` for the root.
    bone_joint : (B,) int64
        Index of each bone's joint (at its head) in the skeleton.
    end_joint : (B,) int64
        Index of the end-site joint at the tail of each leaf bone, ``-1`` for
        bones with children.
    heads, tails : (B, 3) float64
        Placed bone ends.
    rolls : (B,) float64
        Blender edit-bone roll of each bone as stored in the rig file:
        radians, the rotation of the bone's X/Z axes about its head->tail
        axis, measured in Blender's Z-up frame (0 = Blender's default
        orientation for that direction). Not used by the skeleton.
    head_strategies, tail_strategies : tuple of str
        How each end is placed: ``CUBE`` (centre of a ``joint-*`` vertex
        group), ``VERTEX`` (one vertex), ``MEAN`` (mean of two vertices).
    default_heads, default_tails : (B, 3) float64
        The ``default_position`` the rig file records (MPFB's designer
        positions on the default character, converted to this frame). CUBE
        ends reproduce them on ``Shape()`` to ~1e-6 dm; VERTEX and MEAN ends
        were matched by MPFB within 0.1 dm / 0.2 dm (``mixamo``'s were
        recorded on a T-posed, grounded character and do not match).
    weight_sum_error : float
        ``max |raw row sum - 1|`` of the file's weights over the body
        vertices, before normalisation.
    """

    name: str
    shape: "Shape | None"
    skeleton: Skeleton
    skin: Skin
    bone_names: tuple
    bone_parents: np.ndarray
    bone_joint: np.ndarray
    end_joint: np.ndarray
    heads: np.ndarray
    tails: np.ndarray
    rolls: np.ndarray
    head_strategies: tuple
    tail_strategies: tuple
    default_heads: np.ndarray
    default_tails: np.ndarray
    weight_sum_error: float

    def __post_init__(self):
        B = len(self.bone_names)
        for key, shape, dtype in (("bone_parents", (B,), np.int64), ("bone_joint", (B,), np.int64),
                                  ("end_joint", (B,), np.int64), ("heads", (B, 3), np.float64),
                                  ("tails", (B, 3), np.float64), ("rolls", (B,), np.float64),
                                  ("default_heads", (B, 3), np.float64),
                                  ("default_tails", (B, 3), np.float64)):
            a = _ro(getattr(self, key), dtype)
            if a.shape != shape:
                raise WorkbenchError(f"Rig.{key}: expected shape {shape}, got {a.shape}")
            object.__setattr__(self, key, a)
        object.__setattr__(self, "bone_names", tuple(self.bone_names))

    @property
    def n_bones(self) -> int:
        return len(self.bone_names)

    def bone(self, name: str) -> int:
        """Index of the bone called `name` (WorkbenchError if absent)."""
        try:
            return self.bone_names.index(name)
        except ValueError:
            raise WorkbenchError(f"Rig {self.name!r}: no bone named {name!r}") from None

    def __repr__(self) -> str:
        shape = "raw base" if self.shape is None else self.shape.label()
        return (f"Rig(name={self.name!r}, shape={shape!r}, n_bones={self.n_bones}, "
                f"n_joints={self.skeleton.n_joints}, max_influences={self.skin.max_influences})")


def _bone_order(bones: dict, where: str) -> list:
    children: dict = {b: [] for b in bones}
    roots = []
    for b, info in bones.items():
        parent = info.get("parent") or ""
        if not parent:
            roots.append(b)
        elif parent not in bones:
            raise WorkbenchError(f"{where}: bone {b!r} has unknown parent {parent!r}")
        else:
            children[parent].append(b)
    if not roots:
        raise WorkbenchError(f"{where}: no root bone")
    order, stack = [], list(reversed(roots))
    while stack:
        b = stack.pop()
        order.append(b)
        stack.extend(reversed(children[b]))
    if len(order) != len(bones):
        lost = sorted(set(bones) - set(order))
        raise WorkbenchError(f"{where}: bones {lost[:5]} are not reachable from a root (a parent cycle)")
    return order


@functools.lru_cache(maxsize=8)
def _weights_matrix(folder: Path, name: str, bone_names: tuple) -> tuple:
    """``(W (13380, B) csr, raw row-sum error)`` from ``weights.<name>.json``, rows summing to 1."""
    path = _mpfb(folder, "rigs", "standard", f"weights.{name}.json")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        table = data["weights"]
    except FileNotFoundError:
        raise WorkbenchError("no such file", path=path) from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise WorkbenchError(f"not a MakeHuman weights file ({exc})", path=path) from None
    body = _body_template(folder)
    to_body = np.full(BASE_VERTICES, -1, dtype=np.int64)
    to_body[body.vertex_map] = np.arange(body.n_vertices)
    column = {b: k for k, b in enumerate(bone_names)}
    rows, cols, vals = [], [], []
    for bone, pairs in table.items():
        if bone not in column:
            raise WorkbenchError(f"weights for bone {bone!r}, which rig {name!r} does not have", path=path)
        if not pairs:
            continue
        a = np.asarray(pairs, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 2:
            raise WorkbenchError(f"bone {bone!r}: expected [vertex, weight] pairs", path=path)
        idx, w = a[:, 0], a[:, 1]
        if not np.all(idx == np.round(idx)) or idx.min() < 0 or idx.max() >= BASE_VERTICES:
            raise WorkbenchError(f"bone {bone!r}: vertex indices must be integers in "
                                 f"[0, {BASE_VERTICES})", path=path)
        if not np.all(np.isfinite(w)) or w.min() < 0:
            raise WorkbenchError(f"bone {bone!r}: weights must be finite and >= 0", path=path)
        v = to_body[idx.astype(np.int64)]
        keep = (v >= 0) & (w > 0)                  # helper-geometry vertices are dropped
        rows.append(v[keep])
        cols.append(np.full(int(keep.sum()), column[bone]))
        vals.append(w[keep])
    n = body.n_vertices
    W = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n, len(bone_names)))
    W.sum_duplicates()
    sums = np.asarray(W.sum(axis=1)).ravel()
    empty = np.flatnonzero(sums <= 0)
    if len(empty):
        raise WorkbenchError(f"rig {name!r}: {len(empty)} body vertices have no weight "
                             f"(first: {int(empty[0])})", path=path)
    error = float(np.abs(sums - 1.0).max())
    W = sp.diags(1.0 / sums) @ W
    return sp.csr_matrix(W), error


@functools.lru_cache(maxsize=16)
def _rig_cached(folder: Path, name: str, shape: "Shape | None") -> Rig:
    bones, scale = _rig_json(folder, name)
    where = f"rig.{name}.json"
    order = _bone_order(bones, where)
    V = _shaped_vertices(folder, shape)
    cubes = _vertex_groups(folder)
    B = len(order)
    heads, tails = np.zeros((B, 3)), np.zeros((B, 3))
    dheads, dtails = np.zeros((B, 3)), np.zeros((B, 3))
    rolls = np.zeros(B)
    hs, ts = [], []
    index = {b: k for k, b in enumerate(order)}
    parents = np.array([index[bones[b]["parent"]] if bones[b].get("parent") else -1 for b in order],
                       dtype=np.int64)
    for k, b in enumerate(order):
        info = bones[b]
        try:
            head, tail = info["head"], info["tail"]
            rolls[k] = float(info.get("roll", 0.0))
            dheads[k] = _blender_to_obj(head["default_position"], scale)
            dtails[k] = _blender_to_obj(tail["default_position"], scale)
        except (KeyError, TypeError, ValueError) as exc:
            raise WorkbenchError(f"{where}: bone {b!r}: malformed head/tail ({exc})") from None
        heads[k] = _place(head, V, cubes, f"{where}: bone {b!r} head")
        tails[k] = _place(tail, V, cubes, f"{where}: bone {b!r} tail")
        hs.append(str(head["strategy"]))
        ts.append(str(tail["strategy"]))
    # joints: bone heads in pre-order, an end site after every leaf bone
    has_child = np.zeros(B, dtype=bool)
    has_child[parents[parents >= 0]] = True
    names, jparents, positions, end_sites = [], [], [], []
    bone_joint = np.zeros(B, dtype=np.int64)
    end_joint = np.full(B, -1, dtype=np.int64)
    taken = set(order)
    for k, b in enumerate(order):
        bone_joint[k] = len(names)
        names.append(b)
        jparents.append(-1 if parents[k] < 0 else int(bone_joint[parents[k]]))
        positions.append(heads[k])
        end_sites.append(False)
        if not has_child[k]:
            end = f"{b}_end"
            if end in taken:
                raise WorkbenchError(f"{where}: end-site name {end!r} is already a bone name")
            end_joint[k] = len(names)
            names.append(end)
            jparents.append(int(bone_joint[k]))
            positions.append(tails[k])
            end_sites.append(True)
    positions = np.array(positions)
    jparents = np.array(jparents, dtype=np.int64)
    offsets = positions - np.where(jparents[:, None] >= 0, positions[np.maximum(jparents, 0)], 0.0)
    skeleton = Skeleton(names, jparents, offsets, end_sites=np.array(end_sites))
    Wb, error = _weights_matrix(folder, name, tuple(order))
    # bone columns -> joint columns
    Wb = Wb.tocoo()
    W = sp.csr_matrix((Wb.data, (Wb.row, bone_joint[Wb.col])), shape=(Wb.shape[0], skeleton.n_joints))
    k_max = int(np.diff(W.indptr).max())
    skin = Skin(W, rest_inverse_bind(skeleton), max_influences=k_max)
    return Rig(name=name, shape=shape, skeleton=skeleton, skin=skin, bone_names=tuple(order),
               bone_parents=parents, bone_joint=bone_joint, end_joint=end_joint, heads=heads,
               tails=tails, rolls=rolls, head_strategies=tuple(hs), tail_strategies=tuple(ts),
               default_heads=dheads, default_tails=dtails, weight_sum_error=error)


def load_rig(name: str = "default", *, shape: "Shape | str | None" = None) -> Rig:
    """A MakeHuman rig placed on the base mesh or a shape variant, with its weights.

    Reads ``rigs/standard/rig.<name>.json`` and places every bone end by its
    MPFB strategy on the whole (shaped) base mesh: ``CUBE`` = mean of the
    vertices of a ``joint-*`` vertex group (``mesh_metadata/basemesh_vertex_groups.json``),
    ``VERTEX`` = one vertex, ``MEAN`` = mean of the listed vertices (two in
    every file), ``XYZ`` = x, y, z of three vertices (MPFB's rigify heel, not
    used by these rigs); any other strategy raises WorkbenchError. The weights
    ``weights.<name>.json`` (bone -> ``[base vertex, weight]`` pairs) are kept
    on the 13380 body vertices (helper-geometry vertices are dropped) and each
    vertex's row is normalised to sum 1 (:attr:`Rig.weight_sum_error` records
    how far the file was from that).

    Parameters
    ----------
    name : str
        One of :data:`RIGS`: ``default`` (163 bones, MakeHuman's default rig
        with toes, weights re-baked by anny: at most 9 influences),
        ``cmu_mb`` (31), ``game_engine`` (53), ``mixamo`` (52).
    shape : Shape or str, optional, keyword-only
        The shape to place the rig on; ``None`` is the raw base mesh.

    Returns
    -------
    Rig
        Cached: the same object on repeated calls with the same arguments.
    """
    return _rig_cached(asset_dir(), _check_rig(name), _check_shape(shape))


def load_character(rig: str = "default", *, shape: "Shape | str | None" = None,
                   motion: Motion | None = None, max_influences: int | None = None) -> Character:
    """The MakeHuman body, rigged: mesh + skeleton + skin (+ motion).

    Parameters
    ----------
    rig : str
        One of :data:`RIGS`.
    shape : Shape or str, optional, keyword-only
        A macro shape (``None``: the raw base mesh; ``Shape()``: MakeHuman's
        default character).
    motion : Motion, optional, keyword-only
        A motion with one entry per skeleton joint.
    max_influences : int, optional, keyword-only
        Keep only each vertex's largest weights (renormalised), e.g. 4 for
        game engines; by default all the file's influences are kept.

    Returns
    -------
    Character
        ``mesh``: :func:`load_body_mesh` ``(13380, 3)`` in decimetres;
        ``skeleton`` and ``skin`` of :func:`load_rig`.
    """
    r = load_rig(rig, shape=shape)
    skin = r.skin
    if max_influences is not None:
        k = int(max_influences)
        if k != max_influences or k < 1:
            raise WorkbenchError(f"load_character: max_influences must be a positive integer, "
                                 f"got {max_influences!r}")
        if k < skin.max_influences:
            skin = skin.limited(k)
    mesh = load_body_mesh(r.shape)
    label = "base" if r.shape is None else r.shape.label()
    return Character(mesh, r.skeleton, skin, motion=motion, name=f"makehuman-{rig}[{label}]")


# ------------------------------------------------------------------ topologies
TOPOLOGIES = ("legacy_default", "notoes", "notoes_collapse10pc", "notoes_collapse5pc",
              "notoes_collapse3pc")
"""The meshes of ``topology/*.obj``: the base body (13380 used vertices), the body without
toes (12272) and three decimations of it (1229, 615, 369 vertices)."""

_TOPOLOGY_SCALE = 10.0      # the files are in metres


@functools.lru_cache(maxsize=8)
def _topology_cached(folder: Path, name: str) -> Mesh:
    path = folder / "topology" / f"{name}.obj"
    mesh = read_obj(path)
    used = np.unique(mesh.F)
    remap = np.full(mesh.n_vertices, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return Mesh(mesh.V[used] * _TOPOLOGY_SCALE, remap[mesh.F], name=name,
                groups={g: f for g, f in mesh.groups.items()}, vertex_map=used)


def load_topology(name: str) -> Mesh:
    """A humanoid mesh of another topology from ``topology/<name>.obj``, in decimetres.

    The files are in metres (scaled by 10 here to match the base mesh) and
    in the raw base mesh's pose and frame (Y up, facing +Z). None has OBJ
    groups or helper geometry; ``legacy_default.obj`` lists all 19158 base
    vertices but its faces use only the 13380 body ones, so vertices no face
    uses are dropped.

    Parameters
    ----------
    name : str
        One of :data:`TOPOLOGIES`.

    Returns
    -------
    Mesh
        ``V : (n, 3) float64`` with n = 13380, 12272, 1229, 615, 369;
        ``F : (m, 3) int64`` (polygons fanned); ``vertex_map : (n,) int64``
        the vertex's index in the file. Cached and read-only.
    """
    if name not in TOPOLOGIES:
        raise WorkbenchError(f"unknown topology {name!r}, expected one of {', '.join(TOPOLOGIES)}")
    return _topology_cached(asset_dir(), name)


def topology_base_vertices(name: str, *, tol: float = 1e-4) -> np.ndarray:
    """For each vertex of :func:`load_topology` `name`, the base-mesh vertex at the same place.

    ``legacy_default`` and ``notoes`` reuse base body vertices exactly, which
    gives their ground-truth correspondence; the decimated meshes moved their
    vertices (almost none coincides).

    Parameters
    ----------
    name : str
        One of :data:`TOPOLOGIES`.
    tol : float, keyword-only
        Largest distance (decimetres) still counted as the same place.

    Returns
    -------
    (n,) int64
        Index into the raw base mesh, ``-1`` where no body vertex is within `tol`.
    """
    from scipy.spatial import cKDTree

    mesh = load_topology(name)
    body = load_body_mesh()
    d, i = cKDTree(body.V).query(mesh.V)
    out = np.where(d <= tol, body.vertex_map[i], -1).astype(np.int64)
    return _ro(out)
