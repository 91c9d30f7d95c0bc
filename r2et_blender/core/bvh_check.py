"""A BVH file checked before Blender's importer sees it (bpy-free).

Why: Blender's BVH importer trusts its input. A truncated, empty or binary file ends in an
``IndexError`` / ``UnicodeDecodeError`` traceback, NaN channels reach the maths as
``LinAlgError``, a ``Frame Time: 0`` plays at the scene's rate, a ``Frames`` header that
disagrees with the data is ignored, and a 100,001-frame clip is only refused after a full import
(about a minute and 3 GB). :func:`check_bvh` reads the file as the importer would and raises one
:class:`FileFormatError` / :class:`MotionError` line naming the file, the place (line numbers
count from 1) and the cause; the header's frame count is read first, so an over-long clip is
refused in well under a second without reading its data.

What is accepted is what the importer reads: ``HIERARCHY``, ``ROOT`` / ``JOINT`` blocks with
``{``, ``OFFSET x y z``, ``CHANNELS n name...`` (``End Site`` blocks with an ``OFFSET``), ``}``,
then ``MOTION``, ``Frames: n``, ``Frame Time: dt`` and one line of ``sum(n)`` numbers per frame.
"""
from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import FileFormatError, MotionError

MAX_FRAMES = 100_000
"""Longest motion read in one go (frames); also the scene reader's limit."""
CHANNEL_NAMES = ("xposition", "yposition", "zposition", "xrotation", "yrotation", "zrotation")
_LINE_SPLIT = re.compile(r"\r\n|\r|\n")


@dataclass
class BvhInfo:
    """What :func:`check_bvh` found. Frames are rows of the MOTION data (the first is frame 1)."""

    joints: list[str]
    """Joint names (ROOT and JOINT), in file order."""
    parents: list[int]
    """Parent index of each joint (-1 for a root)."""
    offsets: np.ndarray
    """(J, 3) OFFSET of each joint (file units)."""
    channels: list[tuple[str, str]]
    """(joint, channel name) of each column of the MOTION data."""
    header_frames: int
    """The ``Frames:`` header's count."""
    frames: int
    """Frame lines in the data (what the importer reads)."""
    frame_time: float
    """Seconds per frame (``Frame Time:``)."""
    notes: list[str] = field(default_factory=list)
    """Things the user should know that do not stop the import (e.g. a Frames header that
    disagrees with the data)."""

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


def _bad(path: Path, why: str) -> FileFormatError:
    return FileFormatError(f"{path.name}: not a BVH file ({why})")


class _Lines:
    """Non-blank lines of a text, split into words, with their 1-based line numbers."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.rows = [(i + 1, ln.split()) for i, ln in enumerate(_LINE_SPLIT.split(text)) if ln.strip()]
        self.last_line = len(_LINE_SPLIT.split(text))
        self.pos = 0

    def next(self, section: str) -> tuple[int, list[str]]:
        if self.pos >= len(self.rows):
            raise _bad(self.path, f"truncated in {section} at line {self.last_line}")
        row = self.rows[self.pos]
        self.pos += 1
        return row


def _float(path: Path, word: str, line: int, what: str) -> float:
    try:
        return float(word)
    except ValueError:
        raise _bad(path, f"{what} '{word[:20]}' at line {line} is not a number") from None


def _decode(path: Path, data: bytes) -> str:
    if b"\x00" in data[:4096]:
        raise _bad(path, "binary data, not text")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise _bad(path, f"not UTF-8 text at line {line}") from None


def _read_header(path: Path) -> tuple[str, int]:
    """The text up to and including the ``Frame Time`` line (read in pieces, so a long file's
    data is not read) and the number of bytes it spans."""
    chunks, size = [], 0
    with open(path, "rb") as f:
        while True:
            chunk = f.read(1 << 16)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            head = b"".join(chunks)
            m = re.search(rb"\bMOTION\b.*?frame\s+time:[^\r\n]*", head, re.IGNORECASE | re.DOTALL)
            if m:
                return _decode(path, head[:m.end()]), m.end()
            if size > (64 << 20):  # no MOTION section in 64 MB of hierarchy: not a BVH
                break
    head = b"".join(chunks)
    return _decode(path, head), len(head)


def _hierarchy(lines: _Lines, path: Path):
    joints, parents, offsets, channels = [], [], [], []
    line, words = lines.next("HIERARCHY")
    if words[0].lower() != "hierarchy":
        raise _bad(path, f"no HIERARCHY at line {line}")
    stack: list[int | None] = []  # joint index, or None for an End Site
    while True:
        line, words = lines.next("HIERARCHY")
        key = words[0].lower()
        if key in ("root", "joint"):
            if len(words) < 2:
                raise _bad(path, f"{words[0]} without a name at line {line}")
            if key == "root" and stack:
                raise _bad(path, f"ROOT inside a joint at line {line}")
            if key == "joint" and (not stack or stack[-1] is None):
                raise _bad(path, f"JOINT outside a joint at line {line}")
            joints.append("_".join(words[1:]))
            parents.append(stack[-1] if stack else -1)
            block = "joint"
        elif key == "end" and len(words) >= 2 and words[1].lower() == "site":
            if not stack or stack[-1] is None:
                raise _bad(path, f"End Site outside a joint at line {line}")
            block = "end"
        elif key == "}":
            if not stack:
                raise _bad(path, f"unmatched '}}' at line {line}")
            stack.pop()
            continue
        elif key == "motion":
            if stack:
                raise _bad(path, f"MOTION at line {line} inside an open joint block")
            if not joints:
                raise _bad(path, "no joints in the HIERARCHY")
            return joints, parents, np.array(offsets, dtype=np.float64).reshape(-1, 3), channels
        else:
            raise _bad(path, f"unexpected '{words[0][:20]}' at line {line}")
        line, words = lines.next("HIERARCHY")
        if words != ["{"]:
            raise _bad(path, f"expected '{{' at line {line}")
        line, words = lines.next("HIERARCHY")
        if words[0].lower() != "offset" or len(words) != 4:
            raise _bad(path, f"expected 'OFFSET x y z' at line {line}")
        xyz = [_float(path, w, line, "OFFSET value") for w in words[1:]]
        if not all(math.isfinite(v) for v in xyz):
            raise _bad(path, f"OFFSET at line {line} is not finite")
        if block == "end":
            stack.append(None)
            continue
        offsets.append(xyz)
        line, words = lines.next("HIERARCHY")
        if words[0].lower() != "channels" or len(words) < 2:
            raise _bad(path, f"expected 'CHANNELS n ...' at line {line}")
        try:
            n = int(words[1])
        except ValueError:
            raise _bad(path, f"CHANNELS count '{words[1][:20]}' at line {line} is not a whole number") from None
        names = [w.lower() for w in words[2:]]
        if n != len(names) or not 0 <= n <= 6 or len(set(names)) != n or any(c not in CHANNEL_NAMES for c in names):
            raise _bad(path, f"bad CHANNELS at line {line} (a count then up to six of "
                             "Xposition Yposition Zposition Xrotation Yrotation Zrotation)")
        rotations = sum(c.endswith("rotation") for c in names)
        if rotations not in (0, 3):
            raise _bad(path, f"CHANNELS at line {line} has {rotations} rotation channels; "
                             "a joint needs all three or none")
        channels.extend((joints[-1], w) for w in words[2:])
        stack.append(len(joints) - 1)


def _motion_header(lines: _Lines, path: Path) -> tuple[int, float]:
    line, words = lines.next("MOTION")
    if len(words) != 2 or words[0].lower() != "frames:":
        raise _bad(path, f"expected 'Frames: n' at line {line}")
    try:
        frames = int(words[1])
    except ValueError:
        raise _bad(path, f"Frames '{words[1][:20]}' at line {line} is not a whole number") from None
    if frames < 0:
        raise _bad(path, f"Frames {frames} at line {line} is negative")
    line, words = lines.next("MOTION")
    if len(words) != 3 or [w.lower() for w in words[:2]] != ["frame", "time:"]:
        raise _bad(path, f"expected 'Frame Time: seconds' at line {line}")
    dt = _float(path, words[2], line, "Frame Time")
    if not (math.isfinite(dt) and dt > 0):
        raise MotionError(f"{path.name}: Frame Time {words[2]} at line {line} is not a positive duration; "
                          "set the seconds per frame (e.g. 0.0333333 for 30 fps)")
    if 1.0 / dt > 1000.0:
        raise MotionError(f"{path.name}: Frame Time {words[2]} at line {line} means {1.0 / dt:.0f} fps; "
                          "give the seconds per frame (e.g. 0.0333333 for 30 fps)")
    return frames, dt


def check_bvh(path, *, read_data: bool = True) -> BvhInfo:
    """Check a BVH file (see the module docstring); returns its :class:`BvhInfo`.

    Raises :class:`FileFormatError` for a file the importer cannot read, :class:`MotionError`
    for one it would read into an unusable motion (no frames, more than :data:`MAX_FRAMES`,
    ``Frame Time`` not positive, a value that is not finite: named by joint, channel and frame).
    ``read_data`` False: the header only (the data's frame count is then the header's).
    """
    path = Path(path)
    if path.stat().st_size == 0:
        raise _bad(path, "the file is empty")
    size = path.stat().st_size
    head, head_size = _read_header(path)
    lines = _Lines(path, head)
    section = "HIERARCHY"
    try:
        joints, parents, offsets, channels = _hierarchy(lines, path)
        section = "MOTION"
        header_frames, dt = _motion_header(lines, path)
    except FileFormatError as exc:
        cut = head_size == size and not head.endswith(("\n", "\r")) and lines.pos >= len(lines.rows)
        if cut and "truncated" not in str(exc):  # the file ends inside the line that is wrong
            raise _bad(path, f"truncated in {section} at line {lines.last_line}") from None
        raise
    if header_frames > MAX_FRAMES:
        raise MotionError(f"{path.name}: the clip has {header_frames} frames (Frames header); at most "
                          f"{MAX_FRAMES} frames can be retargeted at once: cut it into shorter clips")
    info = BvhInfo(joints, parents, offsets, channels, header_frames, header_frames, dt)
    if not read_data:
        return info
    frame_time_line = len(_LINE_SPLIT.split(head))  # the data starts after this line
    with open(path, "rb") as f:
        f.seek(head_size)
        rest = _decode(path, f.read())
    _motion_data(path, rest, frame_time_line, info)
    return info


def _numbers(path: Path, rows: list[tuple[int, str]], info: BvhInfo) -> np.ndarray:
    """(frames, channels) values of the frame lines: numpy's C parser first, Python's float()
    (what the importer uses) where it stops, so that the first bad word is named."""
    n = len(info.channels)
    if n == 0:
        return np.zeros((len(rows), 0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            fast = np.fromstring(" ".join(ln for _, ln in rows), dtype=np.float64, sep=" ")
        except (DeprecationWarning, ValueError):
            fast = None
    if fast is not None and fast.size == len(rows) * n:
        return fast.reshape(len(rows), n)
    values = np.empty((len(rows), n))
    for k, (line, ln) in enumerate(rows):
        for c, w in enumerate(ln.split()):
            values[k, c] = _float(path, w, line, f"{info.channels[c][0]} {info.channels[c][1]} value")
    return values


def _motion_data(path: Path, text: str, line0: int, info: BvhInfo) -> None:
    """Frame lines after the header (``text`` starts with the end of the Frame Time line
    ``line0``): counted, parsed, checked for finite values."""
    rows = [(line0 + i, ln) for i, ln in enumerate(_LINE_SPLIT.split(text)) if ln.strip()]
    n = len(info.channels)
    if len(rows) > MAX_FRAMES:
        raise MotionError(f"{path.name}: the clip has {len(rows)} frame lines; at most {MAX_FRAMES} "
                          "frames can be retargeted at once: cut it into shorter clips")
    counts = [len(ln.split()) for _, ln in rows]
    for k, (line, _) in enumerate(rows):
        if counts[k] != n:
            if k == len(rows) - 1 and counts[k] < n and not text.endswith(("\n", "\r")):
                raise _bad(path, f"truncated in MOTION at line {line}")
            raise _bad(path, f"line {line} has {counts[k]} values; the HIERARCHY has {n} channels")
    if not rows:
        raise MotionError(f"{path.name}: no frames of motion (the MOTION section is empty)")
    values = _numbers(path, rows, info)
    finite = np.isfinite(values)
    if not finite.all():
        k, c = map(int, np.argwhere(~finite)[0])
        joint, channel = info.channels[c]
        raise MotionError(f"{path.name}: {joint} {channel} is {values[k, c]} at frame {k + 1} (line {rows[k][0]}); "
                          "every channel must be a finite number")
    info.frames = len(rows)
    if info.frames != info.header_frames:
        info.notes.append(f"the Frames header says {info.header_frames} frames, the data has {info.frames}; "
                          f"using the {info.frames} frames of data")
