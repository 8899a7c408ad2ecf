"""Reading and writing BVH motion-capture files (our own small, strict reader).

Units are the file's: OFFSETs and position channels in file units (CMU units,
centimetres, ...), rotation channels in degrees, frame time in seconds. Nothing
in this module uses radians.

Conventions:

* Joint order is file order (depth first). An ``End Site`` becomes a joint
  flagged ``end_site``, named ``<parent>_End`` (``_End2``, ``_End3``, ... if
  that name is taken), without channels.
* Rotation channels compose as intrinsic rotations in file order:
  ``Zrotation Yrotation Xrotation`` gives ``Rz @ Ry @ Rx``.
* Position channels, on any joint and wherever they sit in its channel list,
  are read one of two ways, per joint (``BvhClip.position_mode``):

  - ``"add"``: a translation in the parent's frame added to the OFFSET
    (joint position = OFFSET + values; e.g. the CC base root, OFFSET y ≈ 105,
    Yposition ≈ 40: the hips stand at ≈ 145);
  - ``"replace"``: the values *are* the joint's position in the parent's frame
    on their axes, instead of the OFFSET (axes without a channel keep the
    OFFSET); e.g. files with position channels on every joint, whose values
    equal the OFFSET in every frame. Blender's importer reads every position
    channel this way (and puts 0 on axes without a channel).

  The file does not say which. ``position_channels="auto"`` (the default)
  decides per joint from the data (:func:`detect_position_modes`): the reading
  under which the joint comes nearer its rest position. Along the OFFSET ``o``
  (the only direction in which the readings differ) the joint's translation is
  ``a`` under "add" and ``a - |o|`` under "replace", ``a`` = values · o/|o|;
  each reading is scored by the 10th percentile over frames of the absolute
  translation (how near rest the joint gets in its most rest-like tenth of the
  clip: a constant value equal to the OFFSET scores 0 for "replace"; a CC root
  whose Yposition returns near 0 now and then, when the actor stands, scores
  ≈ 0 for "add", even in a clip that climbs far above it), and the lower score
  wins; a tie, such as a
  joint whose OFFSET is zero on its position axes (both readings agree), or
  a clip without frames, gives "replace". The pose translation
  (``Motion.translations``) is the values under "add" and values − OFFSET
  under "replace"; writing turns it back the same way, so a file keeps its
  own convention.
* Several ROOTs are allowed; their channels follow each other in file order.
* Keywords are case-insensitive; tabs, spaces, CRLF and blank lines are fine.
  Each frame is one line of the MOTION section (rows may not be wrapped).

Malformed input raises :class:`BvhError` naming the 1-based line and the problem;
so does input beyond ``config.LimitsConfig`` (more than ``max_joints`` joints,
more than ``max_joint_frames`` frames x joints, a number larger than
``max_magnitude`` in absolute value). Reading and writing take time linear in
the size of the file, and nesting depth is not limited by Python's recursion.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from itertools import chain
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .config import LIMITS
from .errors import DataPoseError, short
from .skeleton import Motion, Skeleton, identity_rotations

# lower-case channel name -> (is_rotation, axis)
_CHANNELS = {f"{a}{kind}": (kind == "rotation", i)
             for i, a in enumerate("xyz") for kind in ("position", "rotation")}
_FRAMES = re.compile(r"frames\s*:\s*(\S*)", re.IGNORECASE)
_FRAME_TIME = re.compile(r"frame\s*time\s*:\s*(\S*)", re.IGNORECASE)
_INT = re.compile(r"[0-9]+")
_MAX_TRANSLATION = 1e-9  # file units; larger translations need position channels
_POSITION_MODES = ("add", "replace")
#: percentile of the per-frame |translation| that scores a position-channel reading (module docstring)
_REST_PERCENTILE = 10


class BvhError(DataPoseError):
    """Malformed BVH input; ``str()`` is ``"<source>:<line>: <problem>"`` (line 1-based)."""

    def __init__(self, source: str, line: int, problem: str):
        super().__init__(f"{source}:{line}: {problem}")
        self.source, self.line, self.problem = source, line, problem


@dataclass
class BvhClip:
    """The contents of a BVH file.

    Attributes:
        skeleton: joints in file order, offsets in file units, identity rest rotations.
        channels: per joint, channel names as written in the file, e.g.
            ``("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")``;
            ``()`` for End Sites.
        values: (N, C) float64 channel values in file order (positions in file
            units, rotations in degrees), C = total channel count.
        frame_time: seconds per frame.
        position_mode: per joint, how its position channels are read: ``"add"``
            (to the OFFSET) or ``"replace"`` (the OFFSET), None for a joint without
            position channels (see the module docstring). Given as ``"auto"`` (the
            default: detected from the values, :func:`detect_position_modes`),
            ``"add"`` or ``"replace"`` (every joint with position channels), or one
            entry per joint; always stored per joint.
    """

    skeleton: Skeleton
    channels: tuple[tuple[str, ...], ...]
    values: np.ndarray
    frame_time: float
    position_mode: tuple[str | None, ...] | str = "auto"

    def __post_init__(self):
        self.channels = tuple(tuple(c) for c in self.channels)
        self.values = np.asarray(self.values, dtype=np.float64)
        layout = _layout(self.channels)  # validates the names
        if len(self.channels) != len(self.skeleton):
            raise ValueError(f"{len(self.channels)} channel lists for {len(self.skeleton)} joints")
        for j in np.flatnonzero(self.skeleton.end_site):
            if self.channels[j]:
                raise ValueError(f"end site {self.skeleton.names[j]!r} cannot have channels")
        n_channels = sum(map(len, self.channels))
        if self.values.ndim != 2 or self.values.shape[1] != n_channels:
            raise ValueError(f"values must be (N, {n_channels}), got {self.values.shape}")
        if isinstance(self.position_mode, str) and self.position_mode == "auto":
            self.position_mode = detect_position_modes(self.skeleton, self.channels, self.values)
        else:
            self.position_mode = _position_modes(self.skeleton, layout, self.position_mode)

    def to_motion(self) -> Motion:
        """Pose rotations (N, J, 3, 3) and translations (N, J, 3, file units) of every frame.

        A translation is the position channels' values for an ``"add"`` joint and
        the values minus the OFFSET for a ``"replace"`` joint (on the channels' axes).
        """
        n, nj = len(self.values), len(self.skeleton)
        rotations = identity_rotations(n, nj)
        translations = np.zeros((n, nj, 3))
        by_sequence: dict[str, tuple[list, list]] = {}
        for j, (seq, rot_cols, pos_axes, pos_cols) in enumerate(_layout(self.channels)):
            translations[:, j, pos_axes] = self.values[:, pos_cols]
            if self.position_mode[j] == "replace":
                translations[:, j, pos_axes] -= self.skeleton.offsets[j, pos_axes]
            if seq:
                joints, cols = by_sequence.setdefault(seq, ([], []))
                joints.append(j)
                cols.append(rot_cols)
        for seq, (joints, cols) in by_sequence.items():
            angles = self.values[:, np.array(cols)].reshape(-1, len(seq))  # (N * joints, axes)
            matrices = Rotation.from_euler(seq, angles, degrees=True).as_matrix()
            rotations[:, joints] = matrices.reshape(n, len(joints), 3, 3)
        return Motion(self.skeleton, rotations, translations, self.frame_time)


def joint_name(written: str) -> str:
    """A joint's name as read from the name a file writes: its words joined by "_", as Blender's importer
    joins them (3ds Max Biped: 'Bip01 L Thigh' -> Bip01_L_Thigh)."""
    return "_".join(written.split())


def detect_position_modes(skeleton: Skeleton, channels, values) -> tuple[str | None, ...]:
    """Per joint, ``"add"`` or ``"replace"`` as the values suggest, None without position channels.

    The rule is the module docstring's: along the joint's OFFSET ``o`` (on its
    position axes) the translation is ``a`` ("add") or ``a - |o|`` ("replace"),
    ``a = values · o / |o|`` (file units); the reading whose 10th percentile of
    ``|translation|`` over the frames is smaller wins, ties (``o`` = 0, no frames)
    give "replace".

    Args:
        skeleton: the clip's skeleton (OFFSETs in file units).
        channels: per joint, channel names, as in ``BvhClip.channels``.
        values: (N, C) channel values in file order.
    """
    values = np.asarray(values, dtype=np.float64)
    out = []
    for j, (_, _, pos_axes, pos_cols) in enumerate(_layout(channels)):
        if not pos_axes:
            out.append(None)
            continue
        offset = skeleton.offsets[j, pos_axes]
        length = float(np.linalg.norm(offset))
        if length == 0 or len(values) == 0:
            out.append("replace")
            continue
        along = values[:, pos_cols] @ (offset / length)
        add = np.percentile(np.abs(along), _REST_PERCENTILE)
        replace = np.percentile(np.abs(along - length), _REST_PERCENTILE)
        out.append("replace" if replace <= add else "add")
    return tuple(out)


def _position_modes(skeleton: Skeleton, layout, mode) -> tuple[str | None, ...]:
    """``mode`` ("add", "replace" or one entry per joint) checked against the channel layout."""
    has_position = [bool(pos_axes) for _, _, pos_axes, _ in layout]
    if isinstance(mode, str):
        if mode not in _POSITION_MODES:
            raise ValueError(f"position channel mode must be 'auto', 'add' or 'replace', got {mode!r}")
        return tuple(mode if p else None for p in has_position)
    mode = tuple(mode)
    if len(mode) != len(has_position):
        raise ValueError(f"{len(mode)} position channel modes for {len(has_position)} joints")
    for name, p, m in zip(skeleton.names, has_position, mode):
        if p and m not in _POSITION_MODES:
            raise ValueError(f"joint {name!r}: position channel mode must be 'add' or 'replace', got {m!r}")
        if not p and m is not None:
            raise ValueError(f"joint {name!r} has no position channels: its mode must be None, got {m!r}")
    return mode


def _layout(channels) -> list[tuple[str, list[int], list[int], list[int]]]:
    """Per joint: rotation axis sequence (e.g. "ZYX", upper case = intrinsic), its
    value columns, position axes (0..2) and their value columns."""
    out, col = [], 0
    for j, names in enumerate(channels):
        seq, rot_cols, pos_axes, pos_cols = "", [], [], []
        for name in names:
            if not isinstance(name, str) or name.lower() not in _CHANNELS:
                raise ValueError(f"joint {j}: unknown channel {name!r}")
            is_rotation, axis = _CHANNELS[name.lower()]
            if is_rotation:
                seq += "XYZ"[axis]
                rot_cols.append(col)
            else:
                pos_axes.append(axis)
                pos_cols.append(col)
            col += 1
        if len(set(seq)) < len(seq) or len(set(pos_axes)) < len(pos_axes):
            raise ValueError(f"joint {j}: duplicate channel in {names}")
        out.append((seq, rot_cols, pos_axes, pos_cols))
    return out


def motion_to_clip(motion: Motion, channels, position_mode="add") -> BvhClip:
    """Channel values reproducing ``motion`` (the inverse of :meth:`BvhClip.to_motion`).

    Rotation channels come from an Euler decomposition (degrees) in each joint's own
    channel order; a joint with fewer than 3 rotation channels is decomposed with the
    missing axes appended in X, Y, Z order and those angles are dropped, so only
    rotations about its own axes survive. Position channels take the translations
    (file units) for an ``"add"`` joint, OFFSET + translation for a ``"replace"``
    joint; a translation component without a position channel must be zero
    (|t| <= 1e-9), else ValueError naming the joint. At gimbal lock (middle angle
    ±90°, e.g. the CC eye joints) the angles are one of the valid decompositions.

    Args:
        motion: motion on a BVH skeleton (identity rest rotations).
        channels: per joint, channel names (``()`` for end sites), as in ``BvhClip.channels``.
        position_mode: ``"add"`` or ``"replace"`` for every joint with position
            channels, or one entry per joint as in ``BvhClip.position_mode`` (e.g.
            the clip the channels come from, to keep its convention).
    """
    skeleton = motion.skeleton
    channels = tuple(tuple(c) for c in channels)
    if len(channels) != len(skeleton):
        raise ValueError(f"{len(channels)} channel lists for {len(skeleton)} joints")
    if not np.allclose(skeleton.rest_rotations, np.eye(3)):
        raise ValueError("motion_to_clip needs a BVH skeleton (identity rest rotations)")
    layout = _layout(channels)
    modes = _position_modes(skeleton, layout, position_mode)
    rotations = np.asarray(motion.rotations, dtype=float)
    translations = np.asarray(motion.translations, dtype=float)
    n = len(rotations)
    values = np.zeros((n, sum(map(len, channels))))
    by_sequence: dict[str, tuple[list, list]] = {}
    for j, (seq, rot_cols, pos_axes, pos_cols) in enumerate(layout):
        for axis in sorted({0, 1, 2} - set(pos_axes)):
            if np.any(np.abs(translations[:, j, axis]) > _MAX_TRANSLATION):
                raise ValueError(f"joint {skeleton.names[j]!r} has a translation along "
                                 f"{'XYZ'[axis]} but no {'XYZ'[axis]}position channel")
        values[:, pos_cols] = translations[:, j, pos_axes]
        if modes[j] == "replace":
            values[:, pos_cols] += skeleton.offsets[j, pos_axes]
        if seq:
            joints, cols = by_sequence.setdefault(seq, ([], []))
            joints.append(j)
            cols.extend(rot_cols)
    for seq, (joints, cols) in by_sequence.items():
        full = seq + "".join(a for a in "XYZ" if a not in seq)
        matrices = rotations[:, joints].reshape(-1, 3, 3)
        with warnings.catch_warnings():  # at gimbal lock any of the valid decompositions will do
            warnings.filterwarnings("ignore", "Gimbal lock detected", UserWarning)
            angles = Rotation.from_matrix(matrices).as_euler(full, degrees=True)[:, :len(seq)]
        values[:, cols] = angles.reshape(n, len(joints) * len(seq))
    return BvhClip(skeleton, channels, values, motion.frame_time, modes)


def with_position_channels(clip: BvhClip) -> BvhClip:
    """``clip`` with position channels on every joint, the kind MotionBuilder or Motive write.

    Every joint without position channels (End Sites excepted) gets
    ``Xposition Yposition Zposition`` before its other channels, valued its
    OFFSET in every frame and read as ``"replace"``; joints that have position
    channels (the root) keep them, their values and their mode. The motion is
    the same: ``to_motion()`` gives exactly the same rotations and translations.
    """
    starts = np.cumsum([0, *map(len, clip.channels)])
    n = len(clip.values)
    channels, blocks, modes = [], [np.zeros((n, 0))], []
    for j, (names, mode) in enumerate(zip(clip.channels, clip.position_mode)):
        block = clip.values[:, starts[j]:starts[j + 1]]
        if mode is None and not clip.skeleton.end_site[j]:
            names = ("Xposition", "Yposition", "Zposition", *names)
            block = np.hstack([np.tile(clip.skeleton.offsets[j], (n, 1)), block])
            mode = "replace"
        channels.append(names)
        blocks.append(block)
        modes.append(mode)
    values = np.hstack(blocks)
    return BvhClip(clip.skeleton, channels, values, clip.frame_time, tuple(modes))


# --------------------------------------------------------------------- reading

class _Tokens:
    """Whitespace-separated hierarchy tokens with their 1-based line numbers."""

    def __init__(self, items: list[tuple[str, int]], source: str, end_line: int):
        self.items, self.k, self.source, self.end_line = items, 0, source, end_line

    def error(self, line: int, problem: str) -> BvhError:
        return BvhError(self.source, line, problem)

    def at_end(self) -> bool:
        return self.k == len(self.items)

    def next(self, expected: str) -> tuple[str, int]:
        if self.at_end():
            raise self.error(self.end_line, f"unexpected end of hierarchy (cut off?): expected {expected}")
        self.k += 1
        return self.items[self.k - 1]

    def expect(self, keyword: str) -> int:
        """Consume ``keyword`` (case-insensitive); return its line."""
        tok, line = self.next(repr(keyword))
        if tok.upper() != keyword.upper():
            raise self.error(line, f"expected {keyword!r}, found {tok!r}")
        return line

    def rest_of_line(self, line: int) -> list[str]:
        start = self.k
        while self.k < len(self.items) and self.items[self.k][1] == line:
            self.k += 1
        return [tok for tok, _ in self.items[start:self.k]]


#: a number as a BVH file writes it: ASCII digits, a sign, a point, an exponent (Python's float() also
#: takes ``1_000``, ``inf``, other scripts' digits and surrounding space)
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_PLAIN = b"0123456789eE+-. \t\r\n"


def _plain(text: str) -> bool:
    """Whether ``text`` has only the characters of ``_NUMBER``'s numbers and ASCII white space (float()
    also takes ``1_000`` and other scripts' digits); a bytes translation (measured: 9 ms on a 3.9 MB
    MOTION section, a regex search 37 ms)."""
    try:
        return not text.encode("ascii").translate(None, _PLAIN)
    except UnicodeEncodeError:
        return False


def _numbers(words: list[str], source: str, line: int, what: str) -> np.ndarray:
    """``words`` as float64, or BvhError naming the first token that is no finite number
    of at most ``LIMITS.max_magnitude`` in absolute value."""
    try:
        values = np.array(words, dtype=np.float64)
    except ValueError:
        values = None
    if values is None or not all(map(_NUMBER.fullmatch, words)) or not (np.abs(values) <= LIMITS.max_magnitude).all():
        for word in words:
            _number(word, source, line, what)
    return values


def _number(word: str, source: str, line: int, what: str) -> float:
    """One number of the file, checked as :func:`_numbers` does."""
    try:
        value = float(word) if _NUMBER.fullmatch(word) else None
    except ValueError:
        value = None
    if value is None or not np.isfinite(value):
        raise BvhError(source, line, f"{what}: {word[:40]!r} is not a finite number")
    if abs(value) > LIMITS.max_magnitude:
        raise BvhError(source, line, f"{what}: {word[:40]!r} is larger than {LIMITS.max_magnitude:g} "
                                     "in absolute value (config.LimitsConfig.max_magnitude)")
    return value


def _parse_hierarchy(tokens: _Tokens):
    """Joint names (None for End Sites), parents, offsets and channels, in file order."""
    names, parents, offsets, channels = [], [], [], []
    seen = {}  # joint name -> line
    stack = []  # open joints

    def label(j: int) -> str:
        return f"joint {names[j]!r}" if names[j] is not None else f"End Site of {names[parents[j]]!r}"

    line = tokens.expect("HIERARCHY")
    if tokens.rest_of_line(line):
        raise tokens.error(line, "unexpected text after HIERARCHY")
    while not tokens.at_end():
        tok, line = tokens.next("a joint")
        kw = tok.upper()
        if kw == "}":
            if not stack:
                raise tokens.error(line, "unbalanced braces: '}' without an open joint")
            stack.pop()
            continue
        if kw not in ("ROOT", "JOINT", "END"):
            where = f"in {label(stack[-1])}" if stack else "between ROOTs"
            raise tokens.error(line, f"unexpected {tok!r} {where}")
        if (kw == "ROOT") == bool(stack):
            raise tokens.error(line, f"{tok} {'inside a joint' if stack else 'outside any ROOT'}")
        if stack and names[stack[-1]] is None:
            raise tokens.error(line, "an End Site cannot have children")
        words = tokens.rest_of_line(line)
        if words[-1:] == ["{"]:
            tokens.k -= 1  # leave the brace for expect()
            words.pop()
        if kw == "END":
            if [w.upper() for w in words[:1]] != ["SITE"]:  # a name after it ("End Site LeftToe") is ignored,
                raise tokens.error(line, f"expected 'End Site', found {' '.join([tok, *words])!r}")  # as Blender does
            name = None
        elif not words:
            raise tokens.error(line, f"{tok} needs a name")
        else:
            name = joint_name(" ".join(words))
            if name in seen:
                raise tokens.error(line, f"duplicate joint name {name!r} (first on line {seen[name]})")
            seen[name] = line
        if len(names) == LIMITS.max_joints:
            raise tokens.error(line, f"more than {LIMITS.max_joints} joints (config.LimitsConfig.max_joints)")
        tokens.expect("{")
        line = tokens.expect("OFFSET")
        offset = _numbers(tokens.rest_of_line(line), tokens.source, line, "OFFSET")
        if offset.shape != (3,):
            raise tokens.error(line, f"OFFSET needs 3 numbers, found {len(offset)}")
        chans = ()
        if name is not None:
            line = tokens.expect("CHANNELS")
            words = tokens.rest_of_line(line)
            if not words or not _INT.fullmatch(words[0]):
                raise tokens.error(line, f"CHANNELS needs a channel count, found {' '.join(words[:1])!r}")
            chans = tuple(words[1:])
            if len(chans) != int(words[0]):
                raise tokens.error(line, f"CHANNELS count {words[0]} but {len(chans)} channel names")
            for c in chans:
                if c.lower() not in _CHANNELS:
                    raise tokens.error(line, f"unknown channel {c!r}")
            if len({c.lower() for c in chans}) < len(chans):
                raise tokens.error(line, "duplicate channel in CHANNELS")
        parents.append(stack[-1] if stack else -1)
        stack.append(len(names))
        names.append(name)
        offsets.append(offset)
        channels.append(chans)
    if stack:
        raise tokens.error(tokens.end_line, f"unbalanced braces: {label(stack[-1])} is not closed "
                                            "(hierarchy cut off?)")
    if not names:
        raise tokens.error(tokens.end_line, "no ROOT in HIERARCHY")
    return names, parents, offsets, channels


def _end_site_names(names: list, parents: list) -> tuple[str, ...]:
    """Fill in End Site names ``<parent>_End``, avoiding every other joint name (linear time:
    each base name resumes its suffix count where it stopped, names are only ever added)."""
    taken = {n for n in names if n is not None}
    out, tried = list(names), {}  # base -> last suffix tried
    for j, name in enumerate(names):
        if name is None:
            base = candidate = f"{out[parents[j]]}_End"
            k = tried.get(base, 1)
            if k > 1:
                candidate = f"{base}{k}"
            while candidate in taken:
                k += 1
                candidate = f"{base}{k}"
            tried[base] = k
            taken.add(candidate)
            out[j] = candidate
    return tuple(out)


def parse_bvh(text: str, source: str = "<string>", position_channels: str = "auto") -> BvhClip:
    """Parse BVH text; ``source`` names it in error messages.

    ``position_channels``: ``"auto"`` (detect per joint), ``"add"`` or ``"replace"``
    (every joint), how position channels combine with the OFFSET (module docstring).
    """
    if position_channels not in ("auto", *_POSITION_MODES):
        raise ValueError(f"position_channels must be 'auto', 'add' or 'replace', got {position_channels!r}")
    if "\r" in text:  # Windows (CRLF) and old Mac OS (CR alone) line ends; line numbers stay the file's
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    if lines[-1] == "":
        lines.pop()
    if not text.strip():
        raise BvhError(source, 1, "empty file")
    end_line = len(lines)
    motion_at = next((i for i, ln in enumerate(lines) if [w.upper() for w in ln.split()[:1]] == ["MOTION"]),
                     None)
    head = lines if motion_at is None else lines[:motion_at]
    items = [(w, i + 1) for i, ln in enumerate(head) for w in ln.split()]
    tokens = _Tokens(items, source, end_line if motion_at is None else motion_at + 1)
    names, parents, offsets, channels = _parse_hierarchy(tokens)
    if motion_at is None:
        raise BvhError(source, end_line, "missing MOTION section")
    if len(lines[motion_at].split()) != 1:
        raise BvhError(source, motion_at + 1, "unexpected text after MOTION")

    # MOTION: "Frames:", "Frame Time:", then one line per frame; blank lines skipped.
    rows = [(i + 1, ln) for i, ln in enumerate(lines[motion_at + 1:], motion_at + 1) if ln.strip()]

    def header(k: int, pattern: re.Pattern, label: str) -> tuple[str, int]:
        if k >= len(rows):
            raise BvhError(source, end_line, f"missing '{label}' line (file cut off?)")
        line, content = rows[k]
        match = pattern.fullmatch(content.strip())
        if not match:
            raise BvhError(source, line, f"expected '{label}', found {short(content.strip())}")
        return match.group(1), line

    word, line = header(0, _FRAMES, "Frames: <count>")
    if not _INT.fullmatch(word):
        raise BvhError(source, line, f"invalid Frames count {word!r}")
    n_frames = int(word)
    if n_frames * len(names) > LIMITS.max_joint_frames:
        raise BvhError(source, line, f"Frames: {word[:20]} x {len(names)} joints is more than "
                                     f"{LIMITS.max_joint_frames} joint-frames (config.LimitsConfig.max_joint_frames)")
    word, line = header(1, _FRAME_TIME, "Frame Time: <seconds>")
    frame_time = _number(word, source, line, "Frame Time") if word else 0.0
    if not frame_time > 0:
        raise BvhError(source, line, f"invalid Frame Time {word!r}: must be a positive number of seconds")

    rows = rows[2:]
    n_channels = sum(map(len, channels))
    words = [content.split() for _, content in rows]
    for (line, _), row in zip(rows, words):
        if len(row) != n_channels:
            raise BvhError(source, line, f"frame row has {len(row)} values, expected {n_channels}")
    if len(rows) < n_frames:
        raise BvhError(source, end_line, f"Frames: {n_frames} but found only {len(rows)} frame rows "
                                         "(file cut off?)")
    if len(rows) > n_frames:
        raise BvhError(source, rows[n_frames][0], f"more than Frames: {n_frames} frame rows "
                                                  f"({len(rows)} found)")
    try:  # Python's float() is several times faster than numpy's string conversion
        values = np.fromiter(map(float, chain.from_iterable(words)), dtype=np.float64, count=n_frames * n_channels)
    except ValueError:
        values = None
    plain = _plain("\n".join(content for _, content in rows))
    if values is None or not plain or not (np.abs(values) <= LIMITS.max_magnitude).all():
        for (line, _), row in zip(rows, words):
            _numbers(row, source, line, "MOTION")
    values = values.reshape(n_frames, n_channels)

    skeleton = Skeleton(_end_site_names(names, parents), np.array(parents, dtype=int),
                        np.array(offsets).reshape(-1, 3), end_site=[n is None for n in names])
    return BvhClip(skeleton, tuple(channels), values, frame_time, position_channels)


def require_frames(clip: BvhClip, what: str, where: str = "") -> None:
    """Raise DataPoseError when ``clip`` has no frame of motion (``what``: its role, named in the message,
    after ``where``, e.g. its path: a file with ``Frames: 0`` holds a skeleton only)."""
    if not len(clip.values):
        raise DataPoseError(f"{where}{': ' if where else ''}Frames: 0: the {what} needs at least one frame of motion")


def read_bvh(path, position_channels: str = "auto") -> BvhClip:
    """Read a BVH file (UTF-8 or ASCII); errors name the file path.

    ``position_channels`` as in :func:`parse_bvh` ("auto", "add" or "replace").
    """
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise DataPoseError(f"{path}: cannot read the BVH file ({e.strerror or e})") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise BvhError(str(path), data.count(b"\n", 0, e.start) + 1,
                       f"not UTF-8 text (byte {data[e.start]:#04x})") from None
    return parse_bvh(text, str(path), position_channels)


# --------------------------------------------------------------------- writing

def _fmt(numbers: list[float]) -> str:
    """Shortest round-trip form of each number (read back exactly)."""
    return " ".join(map(repr, numbers))


def format_bvh(clip: BvhClip) -> str:
    """BVH text of ``clip``: tab-indented hierarchy, one line per frame, numbers
    written so that parsing gives back exactly the same offsets, values and frame
    time. Joints are written depth first (value columns reordered to match), so a
    skeleton not in depth-first order reads back in that order. The values are
    written as they are (in the clip's ``position_mode``); the file cannot say how
    to read them, and :func:`detect_position_modes` on them tells what "auto"
    will read back."""
    skeleton, channels = clip.skeleton, clip.channels
    if not (np.isfinite(clip.values).all() and np.isfinite(skeleton.offsets).all() and clip.frame_time > 0):
        raise ValueError("BVH needs finite values and offsets and a positive frame time")
    children = [[] for _ in skeleton.names]
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            children[p].append(j)
    starts = np.cumsum([0, *map(len, channels)])
    out, order = ["HIERARCHY"], []
    # depth first with an explicit stack (no recursion limit): (joint, depth) to open, or (-1, depth) to close
    stack = [(int(root), 0) for root in reversed(np.flatnonzero(skeleton.parents < 0))]
    while stack:
        j, depth = stack.pop()
        tab = "\t" * depth
        if j < 0:
            out.append(f"{tab}}}")
            continue
        name = skeleton.names[j]
        if skeleton.end_site[j]:
            if depth == 0 or children[j]:
                raise ValueError(f"end site {name!r} must have a parent and no children")
            out.extend([f"{tab}End Site", f"{tab}{{", f"{tab}\tOFFSET {_fmt(skeleton.offsets[j].tolist())}",
                        f"{tab}}}"])
            continue
        if name.split() != [name]:
            raise ValueError(f"joint name {name!r} must be one word without spaces")
        order.append(j)
        out.extend([f"{tab}{'JOINT' if depth else 'ROOT'} {name}", f"{tab}{{",
                    f"{tab}\tOFFSET {_fmt(skeleton.offsets[j].tolist())}",
                    f"{tab}\tCHANNELS {' '.join([str(len(channels[j])), *channels[j]])}"])
        stack.append((-1, depth))
        stack.extend((c, depth + 1) for c in reversed(children[j]))
    columns = np.concatenate([np.arange(starts[j], starts[j + 1]) for j in order]).astype(int)
    out.extend(["MOTION", f"Frames: {len(clip.values)}", f"Frame Time: {float(clip.frame_time)!r}"])
    out.extend(map(_fmt, clip.values[:, columns].tolist()))
    return "\n".join(out) + "\n"


def write_bvh(path, clip: BvhClip) -> None:
    """Write ``clip`` to ``path`` as BVH (LF line endings); an I/O error names the file, and so does a
    value the reader would refuse (beyond ``LIMITS.max_magnitude``: a pose reaching for a target at the
    limit), before anything is written."""
    big = np.abs(clip.values) > LIMITS.max_magnitude
    if big.any():
        row, column = np.argwhere(big)[0]
        joint, channel = [(name, c) for name, chans in zip(clip.skeleton.names, clip.channels, strict=True)
                          for c in chans][column]
        raise DataPoseError(f"{path}: not written: {joint} {channel} would be {clip.values[row, column]:.7g} at row "
                            f"{row}, beyond the {LIMITS.max_magnitude:g} a BVH value may be here "
                            "(config.LimitsConfig.max_magnitude): move the targets nearer the origin")
    text = format_bvh(clip)
    try:
        with open(path, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
    except OSError as e:
        raise DataPoseError(f"{path}: cannot write the BVH file ({e.strerror or e})") from None
