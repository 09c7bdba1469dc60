"""BVH (Biovision Hierarchy) motion files: strict reader and writer.

Mapping onto the data model (:mod:`workbench.model`)
----------------------------------------------------
* Every ``ROOT`` / ``JOINT`` becomes a :class:`~workbench.model.Skeleton` joint,
  in file order (pre-order), so a parent always comes before its children.
  Several ``ROOT`` hierarchies in one ``HIERARCHY`` section are supported.
* Every ``End Site`` becomes a joint with ``end_sites[j] = True`` and no
  channels, named ``<parent name>_End`` (``_End_2``, ``_End_3``... if that name
  is taken). On writing, it is written back as ``End Site`` (its name is lost).
* ``offsets`` = ``OFFSET``; ``rest_rotations`` = identity; ``channels`` = the
  joint's channel names in file order: any subset of ``Xposition Yposition
  Zposition Xrotation Yrotation Zrotation`` in any order, without repetition
  (0 to 6 channels, on any joint). A joint may also omit its ``CHANNELS`` line
  (= no channels). A ``JOINT`` without children nor ``End Site`` is a leaf.
* ``Motion.rotations[f, j]`` is the product of the elementary rotations in the
  order the joint's rotation channels appear, in degrees: channels
  ``Zrotation Xrotation Yrotation`` with values ``z, x, y`` give
  ``Rz(z) @ Rx(x) @ Ry(y)`` (scipy ``Rotation.from_euler('ZXY', [z, x, y],
  degrees=True)``, intrinsic). A joint with one or two rotation channels uses
  the ones it has; none = identity.
* ``Motion.translations[f, j]`` is the joint's ``OFFSET`` with each axis that
  has a position channel replaced by that channel's value. This is the common
  convention: position channels are absolute (for a root, its position in the
  world; not added to the offset).

Keywords (``HIERARCHY``, ``ROOT``, ``JOINT``, ``End Site``, ``OFFSET``,
``CHANNELS``, ``MOTION``, ``Frames:``, ``Frame Time:``) and channel names are
read case-insensitively, as Blender does; channel names are stored in their
canonical spelling (``Xrotation``). A joint name is the rest of its
``ROOT``/``JOINT`` line, its words joined by single spaces (a ``{`` at the end
of that line is the opening brace); names are unique and contain no braces.

Reader strictness: tabs, CRLF / CR line ends, runs of spaces, scientific
notation and frames wrapped over any number of lines are fine (the values of
the ``MOTION`` section are counted as tokens, not lines). Anything else raises
:class:`~workbench.errors.WorkbenchError` naming the file, the line and what
was expected: a missing brace, an unknown keyword or channel name, a
``CHANNELS`` count that does not match the names following it, a non-number,
NaN or infinity, a missing ``Frames:``/``Frame Time:``, a frame count < 1, a
frame time <= 0, and values that are not exactly ``frames x channels``.
A skeleton without any channel may declare at most 1,000,000 joint-frames
(frames x joints: there is nothing in the file to back them).

Writer: standard BVH (tab indentation, one line per frame) that Blender reads.
Numbers are written with ``%.{precision}f`` (`precision` digits after the
decimal point; ``-0.000000`` is written ``0.000000``); the frame time with
Python's shortest exact ``repr``, so it reads back bit for bit. Joints are
written depth-first from each root, children in index order: for a skeleton
in pre-order (any skeleton read from BVH) the joint order is kept, otherwise
the file (and the skeleton read back from it) has the pre-order. Channel values
are computed from the motion in each joint's own channel layout (rotations
with scipy ``as_euler`` in that joint's order). The writer never alters the
data silently; it raises WorkbenchError when the BVH file cannot hold the
motion: a non-identity rest rotation (call
:func:`workbench.skinning.bake_rest_rotations` first: the writer does not do it
for you), a rotation that the joint's (fewer than three) rotation channels
cannot represent (to 1e-5 per matrix entry, the tolerance Motion accepts for
rotations), a translation that differs from the offset on an axis without
position channel (beyond 1e-6 times ``max(1, |offset|)``), or a joint name
that would not read back (empty, braces, tabs, line breaks, repeated spaces).
:func:`channels_for_motion` gives a skeleton the channels such a motion needs
(e.g. a Collada animation that also moves non-root joints).
"""

from __future__ import annotations

import dataclasses
import os
import re
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .._files import atomic_write
from ..errors import WorkbenchError
from ..model import POSITION_CHANNELS, ROTATION_CHANNELS, Motion, Skeleton

__all__ = ["read_bvh", "parse_bvh", "write_bvh", "format_bvh", "channels_for_motion"]

_CHANNEL_BY_UPPER = {c.upper(): c for c in POSITION_CHANNELS + ROTATION_CHANNELS}
_AXIS = {"X": 0, "Y": 1, "Z": 2}
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_INTEGER = re.compile(r"[+-]?\d+")
_NOT_NUMBER_CHAR = re.compile(r"[^0-9eE+\-.\s]")
_NEG_ZERO = re.compile(r"(?<!\S)-(0(?:\.0*)?)(?!\S)")
_KEYWORDS = {"HIERARCHY", "ROOT", "JOINT", "END", "SITE", "OFFSET", "CHANNELS", "MOTION", "{", "}"}
_MAX_EMPTY_JOINT_FRAMES = 1_000_000
_REP_TOL = 1e-5          # max |R - R_rebuilt| for joints with < 3 rotation channels (Motion's own tolerance)
_TRANS_TOL = 1e-6        # relative tolerance of a translation vs the offset


# ----------------------------------------------------------------------- reading
class _Tokens:
    """Whitespace-separated tokens of a list of lines, with 1-based line numbers."""

    def __init__(self, lines: list[str], path):
        self.lines = lines
        self.path = path
        self.li = -1             # index of the current line
        self.toks: list[str] = []
        self.ti = 0              # index of the next token in self.toks
        self.last_line = 1       # line of the last token returned

    def _fill(self) -> bool:
        while self.ti >= len(self.toks):
            self.li += 1
            if self.li >= len(self.lines):
                self.toks, self.ti = [], 0
                return False
            self.toks, self.ti = self.lines[self.li].split(), 0
        return True

    def peek(self) -> tuple[str | None, int]:
        if not self._fill():
            return None, self.last_line
        return self.toks[self.ti], self.li + 1

    def next(self) -> tuple[str | None, int]:
        tok, line = self.peek()
        if tok is not None:
            self.ti += 1
            self.last_line = line
        return tok, line

    def rest_of_line(self) -> list[str]:
        """The tokens after the last one returned, on the same line (consumed)."""
        if self.li < 0 or self.li + 1 != self.last_line:
            return []
        rest = self.toks[self.ti:]
        self.ti = len(self.toks)
        return rest

    def error(self, message: str, line: int | None = None) -> WorkbenchError:
        return WorkbenchError(message, path=self.path, where=f"line {self.last_line if line is None else line}")


def _show(tok: str | None) -> str:
    if tok is None:
        return "end of file"
    return repr(tok if len(tok) <= 40 else tok[:37] + "...")


def _number(tokens: _Tokens, what: str) -> float:
    tok, line = tokens.next()
    if tok is None:
        raise tokens.error(f"expected {what}, got end of file")
    if not _NUMBER.fullmatch(tok):
        try:
            float(tok)
        except ValueError:
            raise tokens.error(f"expected {what}, got {_show(tok)}", line) from None
        raise tokens.error(f"expected {what}, got {_show(tok)} (NaN and infinity are not allowed)", line)
    value = float(tok)
    if not np.isfinite(value):
        raise tokens.error(f"expected {what}, got {_show(tok)}, which is out of range", line)
    return value


def _integer(tokens: _Tokens, what: str) -> int:
    tok, line = tokens.next()
    if tok is None or not _INTEGER.fullmatch(tok):
        raise tokens.error(f"expected {what}, got {_show(tok)}", line)
    return int(tok)


class _Block:
    __slots__ = ("index", "kind", "name", "line", "has_offset", "has_channels", "has_children")

    def __init__(self, index: int, kind: str, name: str, line: int):
        self.index, self.kind, self.name, self.line = index, kind, name, line
        self.has_offset = self.has_channels = self.has_children = False

    def label(self) -> str:
        return "End Site" if self.kind == "End Site" else f"{self.kind} {self.name!r}"


def _parse_hierarchy(tokens: _Tokens):
    """Walk HIERARCHY ... MOTION with an explicit stack; return the joint lists."""
    names: list[str | None] = []       # None for end sites, named afterwards
    parents: list[int] = []
    offsets: list[tuple] = []
    channels: list[tuple] = []
    name_lines: dict[str, int] = {}

    tok, line = tokens.next()
    if tok is None:
        raise WorkbenchError("empty file, expected 'HIERARCHY'", path=tokens.path, where="line 1")
    if tok.upper() != "HIERARCHY":
        raise tokens.error(f"expected 'HIERARCHY', got {_show(tok)}", line)

    def open_joint(kind: str, parent: int, line: int) -> _Block:
        rest = tokens.rest_of_line()
        brace = bool(rest) and rest[-1] == "{"
        if brace:
            rest = rest[:-1]
        if not rest:
            raise tokens.error(f"expected a joint name after {kind}", line)
        if any("{" in t or "}" in t for t in rest):
            raise tokens.error(f"expected a joint name after {kind}, got {_show(' '.join(rest))} "
                               "(a name may not contain braces)", line)
        name = " ".join(rest)
        if name in name_lines:
            raise tokens.error(f"duplicate joint name {name!r} (first defined at line {name_lines[name]})", line)
        name_lines[name] = line
        block = _Block(len(names), kind, name, line)
        names.append(name)
        parents.append(parent)
        offsets.append((0.0, 0.0, 0.0))
        channels.append(())
        if not brace:
            expect_brace(block)
        return block

    def expect_brace(block: _Block) -> None:
        tok, line = tokens.next()
        if tok != "{":
            raise tokens.error(f"expected '{{' after {block.label()}, got {_show(tok)}", line)

    def read_channels(block: _Block, line: int) -> None:
        n = _integer(tokens, "the number of channels after CHANNELS")
        if not 0 <= n <= 6:
            raise tokens.error(f"expected 0 to 6 channels after CHANNELS, got {n}")
        found: list[str] = []
        while True:
            nxt, nline = tokens.peek()
            if nxt is None or nxt.upper() not in _CHANNEL_BY_UPPER:
                break
            tokens.next()
            found.append(_CHANNEL_BY_UPPER[nxt.upper()])
        if len(found) < n:
            if nxt is not None and nxt.upper() not in _KEYWORDS and not _NUMBER.fullmatch(nxt):
                raise tokens.error(f"unknown channel name {_show(nxt)}, expected one of "
                                   f"{', '.join(POSITION_CHANNELS + ROTATION_CHANNELS)}", nline)
            raise tokens.error(f"CHANNELS {n} is followed by {len(found)} channel names, "
                               f"then {_show(nxt)}", line)
        if len(found) > n:
            raise tokens.error(f"CHANNELS {n} is followed by {len(found)} channel names", line)
        for k, c in enumerate(found):
            if c in found[:k]:
                raise tokens.error(f"channel {c!r} appears twice in CHANNELS of {block.label()}", line)
        channels[block.index] = tuple(found)

    def read_offset(block: _Block) -> None:
        offsets[block.index] = tuple(_number(tokens, f"3 numbers after OFFSET of {block.label()}")
                                     for _ in range(3))
        block.has_offset = True

    stack: list[_Block] = []
    while True:
        tok, line = tokens.next()
        up = None if tok is None else tok.upper()
        if not stack:
            if up == "ROOT":
                stack.append(open_joint("ROOT", -1, line))
                continue
            if up == "MOTION" and names:
                break
            want = "'ROOT'" if not names else "'ROOT' or 'MOTION'"
            raise tokens.error(f"expected {want}, got {_show(tok)}", line)
        top = stack[-1]
        if tok is None or up == "MOTION":
            raise tokens.error(f"missing '}}': {top.label()} (opened at line {top.line}) is not closed "
                               f"before {_show(tok)}", line)
        if top.kind == "End Site":
            if up == "OFFSET" and not top.has_offset:
                read_offset(top)
            elif tok == "}" and top.has_offset:
                stack.pop()
            else:
                want = "'}' closing End Site" if top.has_offset else "OFFSET"
                raise tokens.error(f"expected {want} (opened at line {top.line}), got {_show(tok)}", line)
            continue
        if up == "OFFSET":
            if top.has_offset or top.has_children:
                raise tokens.error(f"unexpected OFFSET in {top.label()}: "
                                   + ("it has one already" if top.has_offset else "it comes after a child"), line)
            read_offset(top)
        elif up == "CHANNELS":
            if top.has_channels or top.has_children:
                raise tokens.error(f"unexpected CHANNELS in {top.label()}: "
                                   + ("it has them already" if top.has_channels else "it comes after a child"),
                                   line)
            read_channels(top, line)
            top.has_channels = True
        elif up in ("JOINT", "END", "}"):
            if not top.has_offset:
                raise tokens.error(f"expected OFFSET in {top.label()} (opened at line {top.line}), "
                                   f"got {_show(tok)}", line)
            if up == "}":
                stack.pop()
            elif up == "JOINT":
                top.has_children = True
                stack.append(open_joint("JOINT", top.index, line))
            else:
                site, sline = tokens.next()
                if site is None or site.upper() != "SITE":
                    raise tokens.error(f"expected 'Site' after 'End', got {_show(site)}", sline)
                top.has_children = True
                block = _Block(len(names), "End Site", "", line)
                names.append(None)
                parents.append(top.index)
                offsets.append((0.0, 0.0, 0.0))
                channels.append(())
                expect_brace(block)
                stack.append(block)
        else:
            raise tokens.error(f"unknown keyword {_show(tok)} in {top.label()}, expected OFFSET, CHANNELS, "
                               f"JOINT, End Site or '}}'", line)

    ends = [n is None for n in names]
    taken = {n for n in names if n is not None}
    for j, n in enumerate(names):
        if ends[j]:
            base = f"{names[parents[j]]}_End"
            name, k = base, 1
            while name in taken:
                k += 1
                name = f"{base}_{k}"
            taken.add(name)
            names[j] = name
    return names, parents, offsets, channels, ends


def _parse_motion_header(tokens: _Tokens) -> tuple[int, int, float]:
    tok, line = tokens.next()
    if tok is None or tok.upper() != "FRAMES:":
        raise tokens.error(f"expected 'Frames:' after MOTION, got {_show(tok)}", line)
    n_frames = _integer(tokens, "the number of frames after 'Frames:'")
    frames_line = tokens.last_line
    if n_frames < 1:
        raise tokens.error(f"expected a positive number of frames after 'Frames:', got {n_frames}")
    tok, line = tokens.next()
    tok2, _ = tokens.next() if tok is not None and tok.upper() == "FRAME" else (tok, line)
    if tok is None or tok.upper() != "FRAME" or tok2 is None or tok2.upper() != "TIME:":
        raise tokens.error(f"expected 'Frame Time:' after the frame count, got {_show(tok)}", line)
    frame_time = _number(tokens, "the frame time in seconds after 'Frame Time:'")
    if frame_time <= 0:
        raise tokens.error(f"expected a positive frame time after 'Frame Time:', got {frame_time:g}")
    return n_frames, frames_line, frame_time


def _motion_values(tokens: _Tokens, n_frames: int, channel_labels: list[str]) -> np.ndarray:
    """The MOTION values as a ``(n_frames, C)`` float64 array, counted as tokens."""
    C = len(channel_labels)
    expected = n_frames * C
    head_line = tokens.last_line                    # 1-based line of the frame time
    head = tokens.rest_of_line()
    tail_lines = tokens.lines[head_line:]
    blob = "\n".join(tail_lines)
    toks = head + blob.split()

    def line_of(k: int) -> int:
        counts = np.cumsum([len(head)] + [len(s.split()) for s in tail_lines])
        return head_line + int(np.searchsorted(counts, k, side="right"))

    def where_in_frame(k: int) -> str:
        if k >= expected:
            return "after the last frame"
        return f"frame {k // C}, {channel_labels[k % C]}"

    def bad_token(k: int, tok: str) -> WorkbenchError:
        try:
            float(tok)
            why = "NaN and infinity are not allowed"
        except ValueError:
            why = None
        msg = f"expected a number ({where_in_frame(k)}), got {_show(tok)}"
        return WorkbenchError(msg + (f" ({why})" if why else ""), path=tokens.path, where=f"line {line_of(k)}")

    def slow_check() -> None:
        for k, tok in enumerate(toks):
            if not _NUMBER.fullmatch(tok):
                raise bad_token(k, tok)

    if any(_NOT_NUMBER_CHAR.search(t) for t in head) or _NOT_NUMBER_CHAR.search(blob):
        slow_check()
    try:
        values = np.array(toks, dtype=np.float64)
    except ValueError:
        slow_check()
        raise tokens.error("expected numbers in the MOTION section") from None   # not reached
    finite = np.isfinite(values)
    if not finite.all():
        k = int(np.argmin(finite))
        raise WorkbenchError(f"expected a number ({where_in_frame(k)}), got {_show(toks[k])}, which is out of range",
                             path=tokens.path, where=f"line {line_of(k)}")
    got = len(values)
    if got != expected:
        what = f"expected {n_frames} frames x {C} channels = {expected} values, got {got}"
        if got < expected:
            where = line_of(got - 1) if got else head_line
            raise WorkbenchError(what + " (truncated file, or wrong 'Frames:')", path=tokens.path,
                                 where=f"line {where}")
        raise WorkbenchError(what + " (the first extra value is here)", path=tokens.path,
                             where=f"line {line_of(expected)}")
    return values.reshape(n_frames, C)


def _rotations_from_channels(values: np.ndarray, layout: list[tuple[int, str, list[int]]],
                             n_joints: int) -> np.ndarray:
    """``(F, J, 3, 3)`` rotations; `layout` lists (joint, seq, value columns) per rotated joint."""
    F = values.shape[0]
    R = np.empty((F, n_joints, 3, 3))
    R[:] = np.eye(3)
    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    for j, seq, cols in layout:
        g = groups.setdefault(seq, ([], []))
        g[0].append(j)
        g[1].append(cols)
    for seq, (joints, cols) in groups.items():
        angles = values[:, np.array(cols)]                    # (F, k, len(seq))
        mats = Rotation.from_euler(seq, angles.reshape(-1, len(seq)), degrees=True).as_matrix()
        R[:, joints] = mats.reshape(F, len(joints), 3, 3)
    return R


def parse_bvh(text: str, *, path: str | os.PathLike | None = None) -> tuple[Skeleton, Motion]:
    """Parse the text of a BVH file.

    Parameters
    ----------
    text : str
        The whole file (``bytes`` are decoded as UTF-8).
    path : str or os.PathLike, optional, keyword-only
        Only used in error messages and as the motion's name.

    Returns
    -------
    skeleton : Skeleton
        ``J`` joints (end sites included) in file order.
    motion : Motion
        ``rotations : (frames, J, 3, 3) float64``, ``translations : (frames, J, 3) float64``,
        ``frame_time`` from ``Frame Time:``.

    Raises
    ------
    WorkbenchError
        On any malformed input, naming `path`, the line and what was expected.

    Examples
    --------
    >>> s, m = parse_bvh('''HIERARCHY
    ... ROOT hip
    ... {
    ...   OFFSET 0 1 0
    ...   CHANNELS 4 Yposition Zrotation Xrotation Yrotation
    ...   End Site
    ...   {
    ...     OFFSET 0 0.5 0
    ...   }
    ... }
    ... MOTION
    ... Frames: 2
    ... Frame Time: 0.5
    ... 1.5 90 0 0
    ... 2.0 0 0 0
    ... ''')
    >>> s.names, s.channels[0], m.n_frames, m.translations[0, 0].tolist()
    (('hip', 'hip_End'), ('Yposition', 'Zrotation', 'Xrotation', 'Yrotation'), 2, [0.0, 1.5, 0.0])
    """
    if isinstance(text, (bytes, bytearray)):
        text = _decode(bytes(text), path)
    if not isinstance(text, str):
        raise WorkbenchError(f"parse_bvh: expected the file's text as str, got {type(text).__name__}", path=path)
    if text.startswith("\ufeff"):
        text = text[1:]
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    tokens = _Tokens(lines, path)
    names, parents, offsets, channels, end_sites = _parse_hierarchy(tokens)
    n_frames, frames_line, frame_time = _parse_motion_header(tokens)

    labels, layout, pos_joint, pos_axis, pos_col = [], [], [], [], []
    col = 0
    for j, ch in enumerate(channels):
        rot_cols, seq = [], ""
        for c in ch:
            labels.append(f"{names[j]} {c}")
            if c.endswith("rotation"):
                rot_cols.append(col)
                seq += c[0]
            else:
                pos_joint.append(j)
                pos_axis.append(_AXIS[c[0]])
                pos_col.append(col)
            col += 1
        if seq:
            layout.append((j, seq, rot_cols))
    J = len(names)
    if not labels and n_frames * J > _MAX_EMPTY_JOINT_FRAMES:
        raise tokens.error(f"'Frames: {n_frames}' on a skeleton of {J} joints without channels: expected at most "
                           f"{_MAX_EMPTY_JOINT_FRAMES // J} frames (nothing in the file backs them)", frames_line)
    values = _motion_values(tokens, n_frames, labels)
    R = _rotations_from_channels(values, layout, J)
    T = np.empty((n_frames, J, 3))
    T[:] = np.asarray(offsets, dtype=np.float64)
    if pos_col:
        T[:, np.array(pos_joint), np.array(pos_axis)] = values[:, np.array(pos_col)]
    name = "" if path is None else Path(path).stem
    try:
        skeleton = Skeleton(tuple(names), parents, offsets, channels=channels, end_sites=end_sites)
    except WorkbenchError as exc:
        raise WorkbenchError(exc.message, path=path, where=exc.where or "HIERARCHY") from exc
    try:
        motion = Motion(frame_time, R, T, name=name)
    except WorkbenchError as exc:
        raise WorkbenchError(exc.message, path=path, where=exc.where or "MOTION") from exc
    return skeleton, motion


def _decode(data: bytes, path) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        before = data[:exc.start].replace(b"\r\n", b"\n").replace(b"\r", b"\n")
        line = before.count(b"\n") + 1
        raise WorkbenchError(f"expected UTF-8 text, got byte 0x{data[exc.start]:02x}, which is not",
                             path=path, where=f"line {line}") from None


def read_bvh(path: str | os.PathLike) -> tuple[Skeleton, Motion]:
    """Read a BVH file (the file is only opened for reading).

    Parameters
    ----------
    path : str or os.PathLike
        A ``.bvh`` file, UTF-8 or ASCII.

    Returns
    -------
    skeleton : Skeleton
        ``J`` joints (end sites included) in file order, identity rest rotations.
    motion : Motion
        ``rotations : (frames, J, 3, 3) float64``, ``translations : (frames, J, 3) float64``;
        named after the file's stem.

    Raises
    ------
    WorkbenchError
        On malformed content (see :func:`parse_bvh`), naming the file and the line.
    OSError
        If the file cannot be read.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "one.bvh"
    >>> _ = p.write_text("HIERARCHY\\nROOT a\\n{\\n OFFSET 0 0 0\\n CHANNELS 1 Zrotation\\n}\\n"
    ...                  "MOTION\\nFrames: 1\\nFrame Time: 0.04\\n90\\n")
    >>> s, m = read_bvh(p)
    >>> s.names, m.name, m.rotations[0, 0].round(6).tolist()
    (('a',), 'one', [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    """
    data = Path(path).read_bytes()
    return parse_bvh(_decode(data, path), path=path)


# ----------------------------------------------------------------------- writing
def _preorder(skeleton: Skeleton) -> list[int]:
    children: list[list[int]] = [[] for _ in range(skeleton.n_joints)]
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            children[p].append(j)
    order: list[int] = []
    stack = [int(r) for r in skeleton.roots[::-1]]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(children[j][::-1])
    return order


def _check_name(name: str) -> None:
    if not name or " ".join(name.split()) != name or "{" in name or "}" in name:
        raise WorkbenchError(f"write_bvh: joint name {name!r} cannot be written to BVH: expected a non-empty "
                             "name without braces, line breaks, tabs, or leading, trailing or repeated spaces")


def _elementary(axis: str, radians: np.ndarray) -> np.ndarray:
    return Rotation.from_euler(axis, radians[:, None]).as_matrix()


def _partial_euler(R: np.ndarray, seq: str) -> np.ndarray:
    """Angles ``(F, len(seq))`` in degrees with ``R ~ R_seq[0](a) [@ R_seq[1](b)]`` (1 or 2 axes)."""
    i = _AXIS[seq[0]]
    if len(seq) == 1:
        u, w = (i + 1) % 3, (i + 2) % 3             # e_i x e_u = e_w
        v = R[:, :, u]
        return np.degrees(np.arctan2(v[:, w], v[:, u]))[:, None]
    k = _AXIS[seq[1]]
    m = 3 - i - k
    sign = 1.0 if (k - i) % 3 == 1 else -1.0        # e_i x e_k = sign e_m
    v = R[:, :, k]                                  # = R_i(a) e_k
    a = np.arctan2(sign * v[:, m], v[:, k])
    Q = np.swapaxes(_elementary(seq[0], a), 1, 2) @ R   # ~ R_k(b)
    v = Q[:, :, i]                                  # = R_k(b) e_i, e_k x e_i = -sign e_m
    b = np.arctan2(-sign * v[:, m], v[:, i])
    return np.degrees(np.stack([a, b], axis=1))


def _euler(Rj: np.ndarray, seq: str) -> tuple[np.ndarray, np.ndarray]:
    """Angles ``(F, len(seq))`` in degrees for rotations ``Rj : (F, 3, 3)``, and the
    ``(F,)`` max error of the rebuilt matrices (zero for three axes: always representable)."""
    if len(seq) == 3:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Gimbal lock")
            return Rotation.from_matrix(Rj).as_euler(seq, degrees=True), np.zeros(len(Rj))
    if seq:
        angles = _partial_euler(Rj, seq)
        rebuilt = Rotation.from_euler(seq, angles, degrees=True).as_matrix()
    else:
        angles, rebuilt = np.zeros((len(Rj), 0)), np.eye(3)
    return angles, np.abs(rebuilt - Rj).max(axis=(1, 2))


def _translation_error(skeleton: Skeleton, motion: Motion, j: int) -> tuple[np.ndarray, float]:
    """``(F, 3)`` |translation - offset| of joint `j`, and the tolerance beyond which it counts."""
    off = skeleton.offsets[j]
    return np.abs(motion.translations[:, j] - off), _TRANS_TOL * max(1.0, float(np.linalg.norm(off)))


def _channel_values(skeleton: Skeleton, motion: Motion, order: list[int]) -> np.ndarray:
    """``(F, C) float64``: the channel values of the joints in `order`, each in its own layout."""
    T = motion.translations
    columns: list[np.ndarray] = []
    for j in order:
        name, ch = skeleton.names[j], skeleton.channels[j]
        seq = "".join(c[0] for c in ch if c.endswith("rotation"))
        angles, err = _euler(motion.rotations[:, j], seq)
        bad = np.flatnonzero(err > _REP_TOL)
        if len(bad):
            f = int(bad[0])
            what = f"rotation channels {' '.join(c for c in ch if c.endswith('rotation'))}" if seq \
                else "no rotation channel"
            raise WorkbenchError(f"write_bvh: joint {name!r}, frame {f}: the rotation cannot be written with "
                                 f"{what} (off by {err[f]:.2g}); give the joint three rotation channels "
                                 "(see channels_for_motion)")
        pos_axes = {_AXIS[c[0]] for c in ch if c.endswith("position")}
        off = skeleton.offsets[j]
        terr, tol = _translation_error(skeleton, motion, j)
        for axis in sorted({0, 1, 2} - pos_axes):
            bad = np.flatnonzero(terr[:, axis] > tol)
            if len(bad):
                f = int(bad[0])
                raise WorkbenchError(f"write_bvh: joint {name!r}, frame {f}: translation {T[f, j].tolist()} differs "
                                     f"from the offset {off.tolist()} on {'XYZ'[axis]}, which has no position "
                                     "channel; BVH cannot store it (see channels_for_motion)")
        k = 0
        for c in ch:
            if c.endswith("rotation"):
                columns.append(angles[:, k])
                k += 1
            else:
                columns.append(T[:, j, _AXIS[c[0]]])
    if not columns:
        return np.zeros((motion.n_frames, 0))
    return np.stack(columns, axis=1)


def _format_rows(values: np.ndarray, precision: int) -> str:
    """One line per row of ``values : (n, C)``, ``%.{precision}f``, no negative zeros."""
    if values.shape[1] == 0:
        return "\n" * len(values)
    fmt = " ".join([f"%.{precision}f"] * values.shape[1]) + "\n"
    text = "".join(fmt % tuple(row) for row in values.tolist())
    return _NEG_ZERO.sub(r"\1", text)


def _bvh_chunks(skeleton: Skeleton, motion: Motion, precision: int):
    """Yield the file's text in pieces; everything is validated before the first piece."""
    if not isinstance(skeleton, Skeleton):
        raise WorkbenchError(f"write_bvh: expected a Skeleton, got {type(skeleton).__name__}")
    if not isinstance(motion, Motion):
        raise WorkbenchError(f"write_bvh: expected a Motion, got {type(motion).__name__}")
    if isinstance(precision, bool) or not isinstance(precision, (int, np.integer)) or not 0 <= precision <= 17:
        raise WorkbenchError(f"write_bvh: precision: expected an integer from 0 to 17, got {precision!r}")
    precision = int(precision)
    motion.check_skeleton(skeleton)
    rest_err = np.abs(skeleton.rest_rotations - np.eye(3)).max(axis=(1, 2))
    if rest_err.max() > 1e-9:
        j = int(np.argmax(rest_err > 1e-9))
        raise WorkbenchError(f"write_bvh: joint {skeleton.names[j]!r} has a rest rotation, which BVH cannot store; "
                             "call workbench.skinning.bake_rest_rotations(skeleton, motion) first")
    for j, name in enumerate(skeleton.names):
        if not skeleton.end_sites[j]:
            _check_name(name)
    order = _preorder(skeleton)
    values = _channel_values(skeleton, motion, order)

    parents = skeleton.parents
    depth = np.zeros(skeleton.n_joints, dtype=int)
    for j in order:
        if parents[j] >= 0:
            depth[j] = depth[parents[j]] + 1
    num = f"%.{precision}f"
    out = ["HIERARCHY"]
    n_open = 0
    for j in order:
        d = int(depth[j])
        while n_open > d:
            n_open -= 1
            out.append("\t" * n_open + "}")
        ind = "\t" * d
        if skeleton.end_sites[j]:
            out.append(ind + "End Site")
        else:
            out.append(ind + ("ROOT " if parents[j] < 0 else "JOINT ") + skeleton.names[j])
        out.append(ind + "{")
        out.append(ind + "\tOFFSET " + _NEG_ZERO.sub(r"\1", " ".join(num % x for x in skeleton.offsets[j])))
        if not skeleton.end_sites[j]:
            ch = skeleton.channels[j]
            out.append(ind + f"\tCHANNELS {len(ch)}" + "".join(" " + c for c in ch))
        n_open = d + 1
    while n_open > 0:
        n_open -= 1
        out.append("\t" * n_open + "}")
    out += ["MOTION", f"Frames: {motion.n_frames}", f"Frame Time: {motion.frame_time!r}", ""]
    yield "\n".join(out)
    step = 1024
    for start in range(0, motion.n_frames, step):
        yield _format_rows(values[start:start + step], precision)


def format_bvh(skeleton: Skeleton, motion: Motion, *, precision: int = 6) -> str:
    """The text of a BVH file holding `skeleton` and `motion`.

    Parameters
    ----------
    skeleton : Skeleton
        ``J`` joints with identity rest rotations; ``end_sites`` become ``End Site``.
    motion : Motion
        ``rotations : (frames, J, 3, 3) float64``, ``translations : (frames, J, 3) float64``.
    precision : int, keyword-only
        Digits after the decimal point (``%.{precision}f``) of offsets and channel values.

    Returns
    -------
    str
        Standard BVH text, ``\\n`` line ends, tab indentation, one line per frame.

    Raises
    ------
    WorkbenchError
        If BVH cannot hold the data: a rest rotation, a rotation that a joint's
        (fewer than 3) rotation channels cannot represent, a translation off the
        offset on an axis without position channel, or an unwritable joint name.

    Examples
    --------
    >>> from workbench.model import Skeleton, Motion
    >>> s = Skeleton(["hip"], [-1], [[0, 1, 0]], channels=[["Yposition"]])
    >>> format_bvh(s, Motion.rest(s, frame_time=0.5), precision=2).splitlines()  # doctest: +NORMALIZE_WHITESPACE
    ['HIERARCHY', 'ROOT hip', '{', '\\tOFFSET 0.00 1.00 0.00', '\\tCHANNELS 1 Yposition', '}',
     'MOTION', 'Frames: 1', 'Frame Time: 0.5', '1.00']
    """
    return "".join(_bvh_chunks(skeleton, motion, precision))


def write_bvh(path: str | os.PathLike, skeleton: Skeleton, motion: Motion, *, precision: int = 6) -> None:
    """Write `skeleton` and `motion` to a BVH file, atomically.

    Everything is checked before the file is touched; the text goes to a
    temporary file beside `path` that is renamed onto `path` only when complete,
    so a failure leaves `path` as it was and no temporary file behind.

    Parameters
    ----------
    path : str or os.PathLike
        The output file (its folder is created if needed).
    skeleton : Skeleton
        ``J`` joints, identity rest rotations.
    motion : Motion
        ``rotations : (frames, J, 3, 3) float64``, ``translations : (frames, J, 3) float64``.
    precision : int, keyword-only
        Digits after the decimal point, see :func:`format_bvh`.

    Raises
    ------
    WorkbenchError
        See :func:`format_bvh`.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from workbench.model import Skeleton, Motion
    >>> s = Skeleton(["hip", "knee"], [-1, 0], [[0, 1, 0], [0, -0.5, 0]])
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "rest.bvh"
    >>> write_bvh(p, s, Motion.rest(s, n_frames=3))
    >>> read_bvh(p)[1].n_frames
    3
    """
    chunks = _bvh_chunks(skeleton, motion, precision)
    first = next(chunks)                         # validates before the file is opened
    with atomic_write(path, newline="\n") as fh:
        fh.write(first)
        for chunk in chunks:
            fh.write(chunk)


def channels_for_motion(skeleton: Skeleton, motion: Motion, *, rotation_order: str = "ZXY") -> Skeleton:
    """The skeleton with channels added where BVH needs them to hold `motion`.

    A joint whose translation leaves its offset on an axis without position
    channel gets ``Xposition Yposition Zposition``; a joint whose rotations its
    (fewer than three) rotation channels cannot represent gets three rotation
    channels in `rotation_order`. The changed joint's channels become its
    positions, then its rotations; an end site that needs channels becomes a
    plain joint. Every other joint keeps its layout. Nothing is dropped, so
    :func:`write_bvh` then succeeds (given identity rest rotations).

    Parameters
    ----------
    skeleton : Skeleton
        ``J`` joints.
    motion : Motion
        ``rotations : (frames, J, 3, 3) float64``, ``translations : (frames, J, 3) float64``.
    rotation_order : str, keyword-only
        A permutation of ``"XYZ"`` for the joints given three rotation channels.

    Returns
    -------
    Skeleton
        The same joints and offsets with the extended ``channels`` and ``end_sites``.

    Examples
    --------
    >>> import numpy as np
    >>> from workbench.model import Skeleton, Motion
    >>> s = Skeleton(["hip", "knee"], [-1, 0], [[0, 1, 0], [0, -0.5, 0]])
    >>> T = np.array([[[0, 1, 0], [0, -0.6, 0]]])          # the knee slides
    >>> channels_for_motion(s, Motion(1.0, np.tile(np.eye(3), (1, 2, 1, 1)), T)).channels[1]
    ('Xposition', 'Yposition', 'Zposition', 'Zrotation', 'Xrotation', 'Yrotation')
    """
    if not isinstance(rotation_order, str) or sorted(rotation_order.upper()) != ["X", "Y", "Z"]:
        raise WorkbenchError(f"channels_for_motion: rotation_order: expected a permutation of 'XYZ', "
                             f"got {rotation_order!r}")
    motion.check_skeleton(skeleton)
    channels = list(skeleton.channels)
    end_sites = np.array(skeleton.end_sites)
    for j, ch in enumerate(skeleton.channels):
        pos = [c for c in ch if c.endswith("position")]
        rot = [c for c in ch if c.endswith("rotation")]
        terr, tol = _translation_error(skeleton, motion, j)
        moved = np.flatnonzero(terr.max(axis=0) > tol)
        need_pos = any(f"{'XYZ'[a]}position" not in pos for a in moved)
        need_rot = len(rot) < 3 and _euler(motion.rotations[:, j], "".join(c[0] for c in rot))[1].max() > _REP_TOL
        if need_pos or need_rot:
            pos = list(POSITION_CHANNELS) if need_pos else pos
            rot = [f"{a}rotation" for a in rotation_order.upper()] if need_rot else rot
            channels[j] = tuple(pos + rot)
            end_sites[j] = False
    return dataclasses.replace(skeleton, channels=tuple(channels), end_sites=end_sites)
