"""Pick landmark pairs by clicking on a source and a target mesh (JupyterLab).

Two layers:

:class:`PickerState`
    Pure Python, no pyvista: it is handed a clicked 3D point and the side it
    was clicked on (``"source"`` or ``"target"``), snaps it onto that mesh as
    a ``(face, barycentric)`` surface point (libigl's AABB tree through
    :class:`~workbench.geometry.closest.ClosestPointQuery`) and applies the
    pairing rules below. Undo, delete, clear, save and load live here too, so
    all of it is tested with simulated clicks.
:class:`LandmarkPicker`
    A thin pyvista + ipywidgets layer: the two meshes side by side, surface
    point picking whose callback only calls :meth:`PickerState.pick`, spheres
    and numbers drawn at the picked points, a table of the pairs, buttons and
    a counter.

Pairing rules
-------------
* A pair is made by a click on the **source**, then a click on the
  **target**. The source point waits ("pending", drawn in orange) until the
  target click completes the pair.
* A second source click while one is pending **replaces** the pending point
  (a correction, not a new pair).
* A target click with no pending source point is **ignored** (the outcome
  is ``"ignored"`` and nothing changes): every pair starts on the source.
* A point already used on its side (same position, to 1e-9 of the mesh's
  diagonal, as :func:`~workbench.stages.landmarks.validate_landmarks`
  checks) is refused with a :class:`~workbench.errors.WorkbenchError`, so
  whatever the picker saves loads back.
* :meth:`PickerState.undo` restores the state before the last change of any
  kind (a pick, a pair, a delete, a clear, a load). Undoing a completed pair
  leaves its source point pending, so the target can be clicked again.
* Pairs are numbered from 0, as :class:`~workbench.model.Landmarks` and the
  error messages of :mod:`workbench.stages.landmarks` number them. A pending
  point is not a pair: it is neither counted, returned nor saved.
"""

from __future__ import annotations

import html
import io
import os
import warnings
from pathlib import Path

import numpy as np

from ..errors import WorkbenchError
from ..geometry.closest import ClosestPointQuery
from ..model import Landmarks, Mesh, SurfacePoint

__all__ = ["PickerState", "LandmarkPicker", "SIDES"]

SIDES = ("source", "target")
_DUPLICATE_TOL = 1e-9          # as validate_landmarks: fraction of the bounding-box diagonal

_PAIR_COLOR = "#c0392b"
_PENDING_COLOR = "#f39c12"
_SELECTED_COLOR = "#27ae60"


def _recommended() -> int:
    from ..stages.landmarks import RECOMMENDED_PAIRS
    return RECOMMENDED_PAIRS


def _check_side(side) -> str:
    if side not in SIDES:
        raise WorkbenchError(f"picker: side must be 'source' or 'target', got {side!r}")
    return side


class PickerState:
    """The pairs picked so far, and the rules that turn clicks into pairs.

    Parameters
    ----------
    source_mesh, target_mesh : Mesh
        The meshes clicked on (``n_s`` and ``n_t`` vertices, any topologies).
    landmarks : Landmarks, optional, keyword-only
        Pairs to start from (checked against the meshes).
    max_distance : float, keyword-only
        A clicked point farther than this fraction of its mesh's
        bounding-box diagonal from the mesh is refused (a click lands on the
        rendered surface, so the distance is normally ~0).

    Notes
    -----
    The pairing rules are in the module docstring. Every method that changes
    the state first records it, so :meth:`undo` can step back.

    Examples
    --------
    >>> from workbench.model import Mesh
    >>> m = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> s = PickerState(m, m)
    >>> s.pick("target", [0.2, 0.2, 0.0])
    'ignored'
    >>> s.pick("source", [0.2, 0.2, 0.0]), s.pick("target", [0.5, 0.25, 0.001])
    ('pending', 'paired')
    >>> len(s), s.landmarks().target[0].barycentric.tolist()
    (1, [0.25, 0.5, 0.25])
    """

    def __init__(self, source_mesh: Mesh, target_mesh: Mesh, *, landmarks: Landmarks | None = None,
                 max_distance: float = 0.01):
        for side, m in zip(SIDES, (source_mesh, target_mesh)):
            if not isinstance(m, Mesh):
                raise WorkbenchError(f"picker: {side} mesh: expected a Mesh, got {type(m).__name__}")
        if not (np.isfinite(max_distance) and max_distance > 0):
            raise WorkbenchError(f"picker: max_distance must be a positive number, got {max_distance!r}")
        self.meshes = {"source": source_mesh, "target": target_mesh}
        self._queries = {s: ClosestPointQuery(m.V, m.F) for s, m in self.meshes.items()}
        self._diag = {s: float(np.linalg.norm(np.ptp(m.V, axis=0))) or 1.0 for s, m in self.meshes.items()}
        self.max_distance = float(max_distance)
        self._pairs: list[tuple[SurfacePoint, SurfacePoint]] = []
        self._pending: SurfacePoint | None = None
        self._history: list[tuple[tuple, SurfacePoint | None]] = []
        self.message = "click a point on the source"
        if landmarks is not None:
            self._set_landmarks(landmarks)
            self._history.clear()

    # ------------------------------------------------------------------ reading
    def __len__(self) -> int:
        return len(self._pairs)

    @property
    def n_pairs(self) -> int:
        """Completed pairs."""
        return len(self._pairs)

    @property
    def pending(self) -> SurfacePoint | None:
        """The source point waiting for its target click, or None."""
        return self._pending

    @property
    def can_undo(self) -> bool:
        return bool(self._history)

    def landmarks(self) -> Landmarks:
        """The completed pairs as :class:`Landmarks` (the pending point excluded)."""
        return Landmarks([a for a, _ in self._pairs], [b for _, b in self._pairs])

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """``((k, 3), (k, 3)) float64``: the pairs' points on the source and on the target."""
        if not self._pairs:
            return np.zeros((0, 3)), np.zeros((0, 3))
        return self.landmarks().positions(self.meshes["source"], self.meshes["target"])

    def pending_position(self) -> np.ndarray | None:
        """``(3,) float64``: where the pending source point is, or None."""
        return None if self._pending is None else self._pending.position(self.meshes["source"])

    def rows(self) -> list[dict]:
        """One dict per pair: ``pair``, ``source_face``, ``source_barycentric (3,)``, ``target_face``,
        ``target_barycentric (3,)``, ``source_position (3,)``, ``target_position (3,)``."""
        Ps, Pt = self.positions()
        return [{"pair": k, "source_face": a.face, "source_barycentric": a.barycentric,
                 "target_face": b.face, "target_barycentric": b.barycentric,
                 "source_position": Ps[k], "target_position": Pt[k]}
                for k, (a, b) in enumerate(self._pairs)]

    # ---------------------------------------------------------------- changing
    def snap(self, side: str, point) -> SurfacePoint:
        """The surface point of mesh `side` closest to ``point : (3,)``.

        Raises
        ------
        WorkbenchError
            For an unknown side, a point that is not 3 finite numbers, or one
            farther than ``max_distance`` (times the diagonal) from the mesh.
        """
        side = _check_side(side)
        try:
            P = np.asarray(point, dtype=np.float64)
        except (TypeError, ValueError):
            raise WorkbenchError(f"picker: {side} point: expected 3 numbers, got {point!r}") from None
        if P.shape != (3,) or not np.all(np.isfinite(P)):
            raise WorkbenchError(f"picker: {side} point: expected 3 finite numbers, got {P.tolist()!r}")
        hit = self._queries[side].query(P[None])
        d = float(hit.distance[0])
        if d > self.max_distance * self._diag[side]:
            raise WorkbenchError(f"picker: the {side} point {P.tolist()} is {d:.4g} from the {side} mesh, "
                                 f"more than {self.max_distance:g} of its size: not a point on the mesh")
        return SurfacePoint(int(hit.faces[0]), hit.barycentric[0])

    def _check_new(self, side: str, sp: SurfacePoint) -> None:
        mesh = self.meshes[side]
        p = sp.position(mesh)
        k = 0 if side == "source" else 1
        for i, pair in enumerate(self._pairs):
            if np.linalg.norm(pair[k].position(mesh) - p) <= _DUPLICATE_TOL * self._diag[side]:
                raise WorkbenchError(f"picker: this {side} point is already used by pair {i}")

    def _record(self) -> None:
        self._history.append((tuple(self._pairs), self._pending))

    def pick(self, side: str, point) -> str:
        """Apply one click: ``point : (3,)`` on mesh `side` (``"source"`` or ``"target"``).

        Returns
        -------
        str
            ``"pending"`` (a source point now waits for its target),
            ``"replaced"`` (it replaced the pending source point),
            ``"paired"`` (a target click completed pair ``len(self) - 1``) or
            ``"ignored"`` (a target click with no pending source point).

        Raises
        ------
        WorkbenchError
            See :meth:`snap`; also for a point already used on its side.
        """
        side = _check_side(side)
        if side == "target" and self._pending is None:
            self.message = "target click ignored: click a point on the source first"
            return "ignored"
        sp = self.snap(side, point)
        self._check_new(side, sp)
        self._record()
        if side == "source":
            outcome = "replaced" if self._pending is not None else "pending"
            self._pending = sp
            self.message = ("source point replaced" if outcome == "replaced" else "source point picked") \
                + f": now click its match on the target (pair {len(self._pairs)})"
            return outcome
        self._pairs.append((self._pending, sp))
        self._pending = None
        self.message = f"pair {len(self._pairs) - 1} made: click the next source point"
        return "paired"

    def undo(self) -> bool:
        """Restore the state before the last change; False if there is nothing to undo."""
        if not self._history:
            self.message = "nothing to undo"
            return False
        pairs, pending = self._history.pop()
        self._pairs, self._pending = list(pairs), pending
        self.message = "undone" + (": click the target again" if pending is not None else "")
        return True

    def delete(self, row: int) -> None:
        """Remove pair `row` (numbered from 0); the later pairs move up by one."""
        if isinstance(row, bool) or not isinstance(row, (int, np.integer)):
            raise WorkbenchError(f"picker: delete: row must be an integer, got {row!r}")
        if not 0 <= int(row) < len(self._pairs):
            raise WorkbenchError(f"picker: delete: no pair {row} (there are {len(self._pairs)} pairs)")
        self._record()
        del self._pairs[int(row)]
        self.message = f"pair {int(row)} deleted"

    def clear(self) -> None:
        """Remove every pair and the pending point (undoable)."""
        if self._pairs or self._pending is not None:
            self._record()
        self._pairs, self._pending = [], None
        self.message = "cleared"

    def _set_landmarks(self, landmarks: Landmarks) -> None:
        if not isinstance(landmarks, Landmarks):
            raise WorkbenchError(f"picker: expected Landmarks, got {type(landmarks).__name__}")
        landmarks.check_on(self.meshes["source"], self.meshes["target"])
        self._pairs = list(zip(landmarks.source, landmarks.target))
        self._pending = None

    def set_landmarks(self, landmarks: Landmarks) -> None:
        """Replace the pairs by `landmarks` (undoable); the pending point is dropped."""
        self._record()
        try:
            self._set_landmarks(landmarks)
        except WorkbenchError:
            self._history.pop()
            raise
        self.message = f"{len(self._pairs)} pairs set"

    def save(self, path, *, meta: dict | None = None) -> Path:
        """Write the pairs to a landmark JSON file, atomically.

        The file is the format of :mod:`workbench.stages.landmarks` and is
        checked first as :func:`~workbench.stages.landmarks.load_landmarks`
        would check it (at least 3 pairs; a ``FewLandmarksWarning`` under 50).
        The pending point is not saved.

        Parameters
        ----------
        path : str or PathLike
        meta : dict, optional, keyword-only
            Merged into the file's ``meta`` (which records the meshes' names
            and vertex counts and that the picker made it).

        Returns
        -------
        Path
        """
        from ..stages.landmarks import MIN_PAIRS, save_landmarks, validate_landmarks
        if len(self._pairs) < MIN_PAIRS:
            raise WorkbenchError(f"picker: save: {len(self._pairs)} pairs, a landmark file needs at least "
                                 f"{MIN_PAIRS}")
        lm = self.landmarks()
        validate_landmarks(lm, self.meshes["source"], self.meshes["target"])
        info = {"made_by": "workbench.viz.LandmarkPicker",
                "source": {"name": self.meshes["source"].name, "vertices": self.meshes["source"].n_vertices},
                "target": {"name": self.meshes["target"].name, "vertices": self.meshes["target"].n_vertices}}
        info.update(meta or {})
        out = save_landmarks(path, lm, meta=info)
        self.message = f"saved {len(lm)} pairs to {os.fspath(path)}"
        return out

    def load(self, path) -> int:
        """Replace the pairs by those of a landmark file (undoable); returns how many."""
        from ..stages.landmarks import load_landmarks
        lm = load_landmarks(path, self.meshes["source"], self.meshes["target"])
        self.set_landmarks(lm)
        self.message = f"loaded {len(lm)} pairs from {os.fspath(path)}"
        return len(lm)


def _fmt_point(sp: SurfacePoint) -> str:
    return f"f{sp.face:<6d}({sp.barycentric[0]:.2f} {sp.barycentric[1]:.2f} {sp.barycentric[2]:.2f})"


class LandmarkPicker:
    """Click landmark pairs on two meshes shown side by side (JupyterLab).

    Right-click a point of the source, then its match on the target;
    repeat. Each click is snapped onto the mesh as a
    ``(face, barycentric)`` point and drawn as a sphere with the pair's
    number on both meshes. A table lists the pairs; the buttons undo the
    last change, delete the selected row, clear everything, and save or load
    the landmark file named in the text box. The pairing rules are in the
    module docstring (:class:`PickerState` applies them).

    Parameters
    ----------
    source_mesh, target_mesh : Mesh
    landmarks : Landmarks, optional, keyword-only
        Pairs to start from.
    path : str or PathLike, optional, keyword-only
        The landmark file of the save / load buttons (default
        ``landmarks.json``); if it is given, exists and `landmarks` is None,
        its pairs are loaded.
    window_size : (w, h), keyword-only
        Pixels of the two views together.
    off_screen : bool, optional, keyword-only
        Render off screen (default: when headless, as the other views).

    Attributes
    ----------
    state : PickerState
    plotter : pyvista.Plotter
        Shape (1, 2): source left, target right.
    panel : ipywidgets.VBox
        Counter, buttons, table and status line.

    Notes
    -----
    Mouse picking needs a server-rendered view: in JupyterLab :meth:`show`
    uses pyvista's trame server backend (installed by the ``notebook``
    extra), whose view forwards the browser's mouse events to this
    plotter's VTK interactor, so the right-click runs VTK's cell picker and
    :meth:`_on_pick`. Without trame (and in headless runs, e.g.
    ``PYVISTA_OFF_SCREEN=true``) :meth:`show` displays a static picture of
    the current pairs, and :meth:`click` simulates a click at a 3D point
    through the same VTK picking path.
    """

    def __init__(self, source_mesh: Mesh, target_mesh: Mesh, *, landmarks: Landmarks | None = None,
                 path: str | os.PathLike | None = None, window_size: tuple[int, int] = (1100, 700),
                 off_screen: bool | None = None):
        import ipywidgets as widgets

        from . import views

        self.path = Path(path) if path is not None else Path("landmarks.json")
        self._error: str | None = None
        self._warning: str | None = None
        self.state = PickerState(source_mesh, target_mesh, landmarks=landmarks)
        if landmarks is None and path is not None and self.path.is_file():
            self._run(lambda: self.state.load(self.path), refresh=False)
            self.state._history.clear()
        self._radius = {s: views.marker_radius(m, fraction=0.009) for s, m in self.state.meshes.items()}
        self.last_outcome: str | None = None
        self._selected: int | None = None
        self._updating = False

        # ---- the two views
        p = views._plotter(shape=(1, 2), window_size=window_size, off_screen=off_screen)
        self.plotter = p
        self._actors = {}
        for col, side in enumerate(SIDES):
            p.subplot(0, col)
            mesh = self.state.meshes[side]
            self._actors[side] = p.add_mesh(views._polydata(mesh.V, mesh.F), name=side, pickable=True)
            p.add_text(side, font_size=11, color="black", position="upper_right", name=f"{side}-title")
            views._front_camera(p, mesh.bounds())
        p.subplot(0, 0)
        # right-click picking (VTK's RightButtonPressEvent): the trame server view forwards the
        # browser's mouse events to this interactor, so it fires in JupyterLab as on a desktop;
        # the cell picker reports the actor hit, which tells the side (markers are not pickable)
        p.enable_surface_point_picking(callback=self._on_pick, use_picker=True, show_point=False,
                                       picker="cell", font_size=10, left_clicking=False,
                                       show_message="right-click a source point, then its match on the target")
        self.viewer = None                        # the trame view, once shown interactively

        # ---- the panel
        self.counter = widgets.HTML()
        self.status = widgets.HTML()
        self.table = widgets.Select(options=[], rows=14, layout=widgets.Layout(width="100%"))
        self.table.add_class("workbench-picker-table")
        self.header = widgets.HTML("<style>.workbench-picker-table select {font-family: monospace}</style>"
                                   "<pre style='margin:0'>  #  source: face (barycentric)    "
                                   "target: face (barycentric)</pre>")
        self.path_box = widgets.Text(value=os.fspath(self.path), description="file",
                                     layout=widgets.Layout(width="60%"))
        buttons = {}
        for label, icon, handler in (("undo", "undo", self._on_undo), ("delete selected", "trash", self._on_delete),
                                     ("clear", "times", self._on_clear), ("save", "save", self._on_save),
                                     ("load", "folder-open", self._on_load)):
            b = widgets.Button(description=label, icon=icon, layout=widgets.Layout(width="auto"))
            b.on_click(views.on_main_thread(handler))    # it renders: on the main thread (views.on_main_thread)
            buttons[label] = b
        self.buttons = buttons
        self.table.observe(views.on_main_thread(self._on_select, coalesce=True), names="value")
        self.image = widgets.Image(format="png")
        self.panel = widgets.VBox([self.counter, widgets.HBox(list(buttons.values())), self.path_box,
                                   self.header, self.table, self.status])
        self.refresh()

    # --------------------------------------------------------------- callbacks
    def _side_of(self, actor) -> str | None:
        for side, a in self._actors.items():
            if actor is a:
                return side
        return None

    def _on_pick(self, point, picker=None) -> None:
        """pyvista's picking callback: hands the point and the side to :meth:`PickerState.pick`."""
        side = self._side_of(picker.GetActor()) if picker is not None else None
        if side is None:
            self.last_outcome = None
            return
        self.last_outcome = self._run(lambda: self.state.pick(side, np.asarray(point, dtype=np.float64)))

    def _run(self, action, *, refresh: bool = True):
        """Run a state change; a WorkbenchError (or a warning) becomes the status line."""
        result = None
        self._error = self._warning = None
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                result = action()
            except WorkbenchError as exc:
                self._error = str(exc)
        if caught:
            self._warning = str(caught[-1].message)
        if refresh:
            self.refresh()
        return result

    def _status_html(self) -> str:
        def esc(text):
            return html.escape(text, quote=False)
        if self._error is not None:
            out = f"<span style='color:#c0392b'>{esc(self._error)}</span>"
        else:
            out = esc(self.state.message)
        if self._warning is not None:
            out += f" <span style='color:#b9770e'>({esc(self._warning)})</span>"
        return out

    def _on_undo(self, _button=None) -> None:
        self._run(self.state.undo)

    def _on_delete(self, _button=None) -> None:
        row = self.table.value
        if row is None:
            self._error, self._warning = None, None
            self.state.message = "select a row of the table first"
            self.refresh()
            return
        self._selected = None
        self._run(lambda: self.state.delete(int(row)))

    def _on_clear(self, _button=None) -> None:
        self._run(self.state.clear)

    def _on_save(self, _button=None) -> None:
        self._run(lambda: self.state.save(self.path_box.value))

    def _on_load(self, _button=None) -> None:
        self._run(lambda: self.state.load(self.path_box.value))

    def _on_select(self, change) -> None:
        if self._updating:
            return
        self._selected = change["new"]
        self._draw()
        if self.image.value:
            self.image.value = self.png()

    # ----------------------------------------------------------------- drawing
    def _draw(self) -> None:
        from .views import add_markers

        Ps, Pt = self.state.positions()
        k = len(Ps)
        numbers = [str(i) for i in range(k)]
        sel = self._selected if self._selected is not None and self._selected < k else None
        active = self.plotter.renderers.active_index
        for col, (side, P) in enumerate((("source", Ps), ("target", Pt))):
            self.plotter.subplot(0, col)
            add_markers(self.plotter, P, radius=self._radius[side], color=_PAIR_COLOR, labels=numbers,
                        name="pairs", font_size=11)
            add_markers(self.plotter, P[[sel]] if sel is not None else np.zeros((0, 3)),
                        radius=1.6 * self._radius[side], color=_SELECTED_COLOR, name="selected")
        self.plotter.subplot(0, 0)
        pend = self.state.pending_position()
        add_markers(self.plotter, np.zeros((0, 3)) if pend is None else pend[None],
                    radius=1.3 * self._radius["source"], color=_PENDING_COLOR, labels=None if pend is None
                    else [f"{k}?"], name="pending", font_size=11)
        self.plotter.subplot(*self.plotter.renderers.index_to_loc(active))
        if getattr(self.plotter, "_rendered", False):
            self.plotter.render()
        if self.viewer is not None:                # the trame view: push the new picture to the browser
            try:
                self.viewer.update()
            except Exception:                      # a closed view (kernel-side): nothing to update
                self.viewer = None

    def table_lines(self) -> list[str]:
        """The table's rows as text: ``#  source face (barycentric)  target face (barycentric)``."""
        return [f"{k:3d}  {_fmt_point(a)}  {_fmt_point(b)}" for k, (a, b) in enumerate(self.state._pairs)]

    @property
    def counter_text(self) -> str:
        """``"k / 50 pairs (the thesis' recommendation)"``."""
        return f"{self.state.n_pairs} / {_recommended()} pairs (the thesis' recommendation)"

    def refresh(self) -> None:
        """Redraw the markers and update the table, counter and status from the state."""
        lines = self.table_lines()
        selected = self._selected if self._selected is not None and self._selected < len(lines) else None
        self._updating = True                     # new options reset the selection: keep ours
        try:
            self.table.options = [(line, k) for k, line in enumerate(lines)]
            self.table.value = selected
        finally:
            self._updating = False
        self._selected = selected
        k = self.state.n_pairs
        colour = "#27ae60" if k >= _recommended() else "#b9770e"
        self.counter.value = f"<b style='color:{colour}'>{self.counter_text}</b>"
        self.status.value = self._status_html()
        self._draw()
        if self.image.value:                       # the static picture is on show: keep it current
            self.image.value = self.png()

    # ------------------------------------------------------------------ public
    def click(self, side: str, point) -> str | None:
        """Simulate a right-click on the screen position of ``point : (3,)`` in the `side` view.

        The click goes through VTK's picker exactly as a mouse click does (so
        it lands on whatever surface is visible there) and returns the
        outcome of :meth:`PickerState.pick`, or None if the click hit no mesh.
        """
        side = _check_side(side)
        P = np.asarray(point, dtype=np.float64)
        if P.shape != (3,) or not np.all(np.isfinite(P)):
            raise WorkbenchError(f"picker: click: expected 3 finite numbers, got {point!r}")
        if not getattr(self.plotter, "_rendered", False):
            self.plotter.screenshot(return_img=True)           # sets up the cameras and viewports
        renderer = self.plotter.renderers[SIDES.index(side)]
        renderer.SetWorldPoint(*P, 1.0)
        renderer.WorldToDisplay()
        x, y, _ = renderer.GetDisplayPoint()
        self.last_outcome = None
        interactor = self.plotter.iren.interactor
        interactor.SetEventPosition(int(round(x)), int(round(y)))
        interactor.RightButtonPressEvent()
        interactor.RightButtonReleaseEvent()
        return self.last_outcome

    def png(self) -> bytes:
        """The two views as a PNG image (bytes)."""
        from PIL import Image
        img = self.plotter.screenshot(return_img=True)
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="PNG")
        return buf.getvalue()

    def show(self, *, interactive: bool | None = None) -> None:
        """Display the picker in Jupyter: the two views, then the panel (counter, buttons, table).

        Parameters
        ----------
        interactive : bool, optional, keyword-only
            True: a server-rendered trame view (pyvista's ``"server"``
            backend, the trame server rendering this plotter) in which a
            right-click picks; an ImportError says what to install if trame
            is missing. False: a static picture kept current as the state
            changes. Default: interactive when :func:`workbench.viz.configure`
            chose a trame backend (in a Jupyter kernel, not
            ``PYVISTA_OFF_SCREEN=true``), else static.
        """
        from IPython.display import display
        import ipywidgets as widgets

        from . import views

        if interactive is None:
            interactive = views.current_backend() in views.TRAME_BACKENDS and _trame_available()
        elif interactive and not _trame_available():
            raise ImportError("LandmarkPicker.show(interactive=True) needs pyvista's trame backend: "
                              "pip install -e '.[notebook]' (or 'pyvista[jupyter]')")
        if interactive:
            if views.current_backend() not in views.TRAME_BACKENDS:
                views._server_proxy_settings(views._pv())
                views._skip_vtk_wasm()
            # "server": always server-side rendering (the "trame" view's client mode would render in
            # the browser, where no pick reaches the interactor); the menu starts collapsed so it
            # covers little of the source view
            viewer = self.plotter.show(jupyter_backend="server", return_viewer=True,
                                       jupyter_kwargs={"collapse_menu": True})
            self.viewer = getattr(viewer, "viewer", None)
            if isinstance(viewer, widgets.Widget):
                display(widgets.VBox([viewer, self.panel]))
            else:
                display(viewer, self.panel)
            return
        self.image.value = self.png()
        display(widgets.VBox([self.image, self.panel]))

    def close(self) -> None:
        """Close the plotter (frees its render window); the state and the widgets stay readable."""
        self.plotter.close()

    def _repr_png_(self) -> bytes:
        return self.png()

    def landmarks(self) -> Landmarks:
        """The completed pairs (see :meth:`PickerState.landmarks`)."""
        return self.state.landmarks()

    def __repr__(self) -> str:
        return f"LandmarkPicker({self.counter_text}, pending={self.state.pending is not None})"


def _trame_available() -> bool:
    """Whether pyvista's trame Jupyter backend is installed (checked without importing or changing it)."""
    from .views import _trame_installed
    return _trame_installed()
