"""The package's layout rules (ARCHITECTURE.md): imports point up the list, with the documented
exceptions; only ``viz/`` imports pyvista; nothing imports anny or torch."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "workbench"

#: The rooms of ARCHITECTURE.md's diagram, from the bottom up (viz/ is drawn beside them).
LEVELS = {"errors": 0, "_files": 0, "progress": 0, "metrics": 0, "threads": 0, "model": 1, "skinning": 2,
          "io": 3, "assets": 4, "solvers": 5, "acceleration": 5, "geometry": 6, "stages": 7, "pipeline": 8,
          "transfer": 9, "batch": 10, "cli": 11, "experiments": 11, "viz": 12}

#: The function-level imports that point down, as ARCHITECTURE.md lists them: (importing room, imported room).
DOCUMENTED_DOWNWARD = {("solvers", "geometry"), ("io", "stages"), ("batch", "experiments"), ("cli", "viz"),
                       ("experiments", "viz")}


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        yield path, ast.parse(path.read_text(), filename=str(path))


def _room(path: Path) -> str:
    first = path.relative_to(PACKAGE).parts[0]
    return first[:-3] if first.endswith(".py") else first


def _imported_rooms(path: Path, node: ast.ImportFrom) -> list:
    """The rooms of the package that a relative ``from ... import ...`` reaches."""
    if not node.level:
        return []
    base = list(path.relative_to(PACKAGE).parts[:-1])
    base = base[:len(base) - (node.level - 1)]
    target = base + (node.module.split(".") if node.module else [])
    if target:
        return [target[0]]
    return [alias.name for alias in node.names]          # from . import x / from .. import x


def _downward_imports():
    found = set()
    for path, tree in _modules():
        room = _room(path)
        if room not in LEVELS:
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                for other in _imported_rooms(path, node):
                    if other in LEVELS and LEVELS[other] > LEVELS[room] and room != "viz":
                        found.add((room, other, f"{path.relative_to(PACKAGE)}:{node.lineno}"))
    return found


def _absolute_imports():
    for path, tree in _modules():
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    yield path, node.lineno, alias.name.split(".")[0]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                yield path, node.lineno, node.module.split(".")[0]


def test_every_room_of_the_package_is_in_the_diagram():
    rooms = {_room(p) for p, _ in _modules()} - {"__init__"}
    assert rooms <= set(LEVELS), f"not in ARCHITECTURE.md's diagram: {sorted(rooms - set(LEVELS))}"


def test_imports_point_up_except_the_documented_ones():
    undocumented = sorted(where for room, other, where in _downward_imports()
                          if (room, other) not in DOCUMENTED_DOWNWARD)
    assert not undocumented, f"imports pointing down the layers, not in ARCHITECTURE.md: {undocumented}"


def test_the_documented_exceptions_still_exist():
    # a listed exception that the code no longer has should leave ARCHITECTURE.md too
    present = {(room, other) for room, other, _ in _downward_imports()}
    assert DOCUMENTED_DOWNWARD <= present, sorted(DOCUMENTED_DOWNWARD - present)


def test_only_viz_imports_pyvista_and_nothing_imports_anny_or_torch():
    pyvista = sorted(f"{p.relative_to(PACKAGE)}:{line}" for p, line, name in _absolute_imports()
                     if name in ("pyvista", "vtk", "trame") and _room(p) != "viz")
    assert not pyvista, f"pyvista outside viz/: {pyvista}"
    banned = sorted(f"{p.relative_to(PACKAGE)}:{line}" for p, line, name in _absolute_imports()
                    if name in ("anny", "torch"))
    assert not banned, f"imports of anny or torch: {banned}"
