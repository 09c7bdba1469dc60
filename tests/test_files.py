"""_files.atomic_directory: a folder built beside its target and moved into place in one rename."""

import stat

import pytest

from workbench import WorkbenchError
from workbench._files import atomic_directory


class Boom(Exception):
    pass


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_the_folder_appears_only_after_the_block(tmp_path):
    out = tmp_path / "out"
    with atomic_directory(out) as tmp:
        (tmp / "a.txt").write_text("hi")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "b.txt").write_text("there")
        assert not out.exists()                           # nothing at the target while writing
        assert tmp.parent == tmp_path and tmp != out      # the work is done in a sibling
    assert out.is_dir()
    assert _names(out) == ["a.txt", "sub"]
    assert (out / "sub" / "b.txt").read_text() == "there"
    assert _names(tmp_path) == ["out"]                    # no temporary left beside it


def test_parents_are_created(tmp_path):
    out = tmp_path / "deep" / "er" / "out"
    with atomic_directory(out) as tmp:
        (tmp / "x").write_text("1")
    assert (out / "x").read_text() == "1"


def test_an_exception_leaves_no_folder_and_no_partial_sibling(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(Boom):
        with atomic_directory(out) as tmp:
            (tmp / "a.txt").write_text("half")
            raise Boom
    assert not out.exists()
    assert _names(tmp_path) == []


def test_an_exception_keeps_an_existing_folder_untouched(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(Boom):
        with atomic_directory(out, overwrite=True) as tmp:
            (tmp / "new.txt").write_text("new")
            raise Boom
    assert _names(out) == ["old.txt"] and (out / "old.txt").read_text() == "old"
    assert _names(tmp_path) == ["out"]


def test_a_non_empty_folder_is_refused_without_overwrite(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    entered = []
    with pytest.raises(WorkbenchError, match="not empty"):
        with atomic_directory(out) as tmp:
            entered.append(tmp)
    assert entered == []                                  # refused before the block runs
    assert _names(out) == ["old.txt"]
    assert _names(tmp_path) == ["out"]


def test_overwrite_replaces_the_folder(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with atomic_directory(out, overwrite=True) as tmp:
        (tmp / "new.txt").write_text("new")
        assert _names(out) == ["old.txt"]                 # the old one stays until the block succeeds
    assert _names(out) == ["new.txt"]                     # replaced, not merged
    assert _names(tmp_path) == ["out"]                    # the old folder is gone too


def test_an_empty_folder_is_used_without_overwrite(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with atomic_directory(out) as tmp:
        (tmp / "a").write_text("1")
    assert _names(out) == ["a"]
    assert _names(tmp_path) == ["out"]


def test_a_file_at_the_path_is_refused(tmp_path):
    out = tmp_path / "out"
    out.write_text("a file")
    with pytest.raises(WorkbenchError, match="not a directory"):
        with atomic_directory(out, overwrite=True):
            pass
    assert out.read_text() == "a file"


@pytest.mark.parametrize("where", ["in.obj", "sub/in.obj", "."])
def test_an_input_inside_the_folder_is_refused_even_with_overwrite(tmp_path, where):
    out = tmp_path / "out"
    (out / "sub").mkdir(parents=True)
    inp = out / where
    if where != ".":
        inp.write_text("v 0 0 0\n")
    before = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    for overwrite in (False, True):
        with pytest.raises(WorkbenchError, match="holds an input"):
            with atomic_directory(out, overwrite=overwrite, inputs=[tmp_path / "elsewhere.obj", inp]):
                pass
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == before
    assert _names(tmp_path) == ["out"]


def test_an_input_beside_the_folder_is_fine(tmp_path):
    inp = tmp_path / "out_input.obj"                      # shares the prefix, not the folder
    inp.write_text("v 0 0 0\n")
    out = tmp_path / "out"
    with atomic_directory(out, inputs=[inp]) as tmp:
        (tmp / "a").write_text("1")
    assert _names(out) == ["a"]


def test_an_input_reached_through_a_relative_path_is_refused(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "in.obj").write_text("v 0 0 0\n")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(WorkbenchError, match="holds an input"):
        with atomic_directory("out", overwrite=True, inputs=["./out/../out/in.obj"]):
            pass
    assert (out / "in.obj").exists()


def test_the_folder_gets_the_mode_of_an_ordinary_mkdir(tmp_path):
    """Not mkdtemp's private 0o700: an output folder is as readable as one made by ``mkdir``."""
    plain = tmp_path / "plain"
    plain.mkdir()
    out = tmp_path / "out"
    with atomic_directory(out) as tmp:
        (tmp / "a").write_text("1")
    assert stat.S_IMODE(out.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode)

