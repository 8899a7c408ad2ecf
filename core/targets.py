"""Keyframes and their hand/foot targets, and the TARGETS.json format.

A hand target is the wrist (head of the hand bone), a foot target the ankle
(head of the foot bone); positions are in the character's units and axes
(its file's world: Y up, or Z up for a Z-up file, see ``cli --character-up``);
a direction, when given, is the hand's or foot's link direction
(wrist to knuckles, ankle to toes). An effector left out is unconstrained.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path

import numpy as np

from .config import LIMITS
from .errors import DataPoseError, closest, short

EFFECTORS = ("left_hand", "right_hand", "left_foot", "right_foot")


class TargetsError(DataPoseError):
    """Malformed TARGETS.json; the message names the keyframe and the field."""

    def with_source(self, source: str) -> TargetsError:
        """The same error with the file named first."""
        return TargetsError(f"{source}: {self}")


@dataclass(frozen=True)
class Target:
    position: np.ndarray                # (3,) file units
    direction: np.ndarray | None = None  # (3,) unit vector or None


@dataclass
class Keyframe:
    frame: int
    targets: dict[str, Target] = field(default_factory=dict)
    reference_frame: int | None = None


#: the keys each object of TARGETS.json may have
_TOP_KEYS = ("keyframes",)
_KEYFRAME_KEYS = ("frame", "targets", "reference_frame")
_TARGET_KEYS = ("position", "direction")


#: the body words of effector names written another way (``left_wrist`` -> ``left_hand``)
_EFFECTOR_WORDS = {"wrist": "hand", "ankle": "foot", "feet": "foot", "hands": "hand", "palm": "hand", "toe": "foot"}


def _unknown(key: str, allowed, where: str, kind: str = "key") -> TargetsError:
    """The error for an unknown ``key`` (truncated), with the closest allowed one as a suggestion (an
    effector's body word read as ours first: ``left_wrist`` suggests ``left_hand``)."""
    word = str(key).lower()
    if kind == "effector":
        for other, ours in _EFFECTOR_WORDS.items():
            word = word.replace(other, ours)
    close = closest(word, allowed)
    hint = f", did you mean {close!r}?" if close else f" (expected {', '.join(map(repr, allowed))})"
    return TargetsError(f"unknown {kind} {str(key)[:60]!r} {where}{hint}")


def _check_keys(obj: dict, allowed, source: str, where: str) -> None:
    for key in obj:
        if key not in allowed:
            raise _unknown(key, allowed, where).with_source(source)


def _number_ok(v) -> bool:
    """A JSON number (not a bool) finite and within ``LIMITS.max_magnitude`` (exact for huge ints)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) <= LIMITS.max_magnitude


def _vector(value, where: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise TargetsError(f"{where}: expected a list of 3 numbers, got {short(value)}")
    for v in value:
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and (isinstance(v, int) or math.isfinite(v))):
            raise TargetsError(f"{where}: not a finite number in {short(value)}")
        if not _number_ok(v):
            raise TargetsError(f"{where}: {short(v)} is larger than {LIMITS.max_magnitude:g} in absolute "
                               "value (config.LimitsConfig.max_magnitude)")
    return np.array(value, dtype=float)


def _frame_number(value, where: str, name: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise TargetsError(f"{where}: {name!r} must be a non-negative integer, got {short(value)}")
    if value > LIMITS.max_frame:
        raise TargetsError(f"{where}: {name!r} {short(value)} is beyond frame {LIMITS.max_frame} "
                           "(config.LimitsConfig.max_frame)")
    return value


def parse_targets(data, source: str = "targets") -> list[Keyframe]:
    """Keyframes from the decoded TARGETS.json object, validated, sorted by frame.

    Every object may have only its own keys (top level ``keyframes``; a keyframe
    ``frame``, ``targets``, ``reference_frame``; a target ``position``,
    ``direction``): any other key is an error naming it, with the closest known
    key as a suggestion. Each keyframe needs at least one target. The limits of
    ``config.LimitsConfig`` hold: at most ``max_keyframes`` keyframes, frame
    numbers up to ``max_frame``, at most ``max_span`` frames from the first to the
    last keyframe, coordinates within ``max_magnitude``.
    """
    if not isinstance(data, dict) or not isinstance(data.get("keyframes"), list):
        raise TargetsError(f"{source}: expected an object with a list 'keyframes'")
    _check_keys(data, _TOP_KEYS, source, "at the top level")
    if len(data["keyframes"]) > LIMITS.max_keyframes:
        raise TargetsError(f"{source}: {len(data['keyframes'])} keyframes, more than {LIMITS.max_keyframes} "
                           "(config.LimitsConfig.max_keyframes)")
    keys = []
    for i, entry in enumerate(data["keyframes"]):
        where = f"{source}: keyframe {i}"
        if not isinstance(entry, dict):
            raise TargetsError(f"{where}: expected an object")
        _check_keys(entry, _KEYFRAME_KEYS, source, f"in keyframe {i}")
        if "frame" not in entry:
            raise TargetsError(f"{where}: 'frame' is missing")
        frame = _frame_number(entry["frame"], where, "frame")
        ref = entry.get("reference_frame")
        if ref is not None:
            ref = _frame_number(ref, where, "reference_frame")
        spec_all = entry.get("targets")
        if not isinstance(spec_all, dict) or not spec_all:
            raise TargetsError(f"{where}: 'targets' must be an object with at least one of "
                               f"{', '.join(EFFECTORS)}, got {short(spec_all)}")
        targets = {}
        for name, spec in spec_all.items():
            if name not in EFFECTORS:
                raise _unknown(name, EFFECTORS, f"in keyframe {i}", "effector").with_source(source)
            if isinstance(spec, dict):
                _check_keys(spec, _TARGET_KEYS, source, f"in keyframe {i} {name}")
            if not isinstance(spec, dict) or "position" not in spec:
                raise TargetsError(f"{where}: {name} needs a 'position'")
            direction = spec.get("direction")
            if direction is not None:
                direction = _vector(direction, f"{where}: {name}.direction")
                norm = np.linalg.norm(direction)
                if not norm > 1e-12:
                    raise TargetsError(f"{where}: {name}.direction is the zero vector")
                direction = direction / norm
            targets[name] = Target(_vector(spec["position"], f"{where}: {name}.position"), direction)
        keys.append(Keyframe(frame, targets, ref))
    keys.sort(key=lambda k: k.frame)
    if len(keys) < 2:
        raise TargetsError(f"{source}: at least 2 keyframes are needed, got {len(keys)}")
    frames = [k.frame for k in keys]
    if len(set(frames)) != len(frames):
        dup = sorted({f for f, g in pairwise(frames) if f == g})
        raise TargetsError(f"{source}: duplicate keyframe frames {short(dup)}")
    if frames[-1] - frames[0] > LIMITS.max_span:
        raise TargetsError(f"{source}: the keyframes span {frames[-1] - frames[0]} frames ({frames[0]} to "
                           f"{frames[-1]}), more than {LIMITS.max_span} (config.LimitsConfig.max_span)")
    return keys


def read_json(path, error=None):
    """A JSON file decoded, or ``error`` (a DataPoseError class) naming the file and the problem:
    unreadable, not UTF-8, invalid JSON, nested too deeply, a duplicate key in an object."""
    error = error or TargetsError
    try:
        text = Path(path).read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise error(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.object[exc.start]:#04x} at offset {exc.start})") from None

    def no_duplicates(pairs):
        seen = set()
        for key, _ in pairs:
            if key in seen:
                raise error(f"{path}: duplicate key {short(key)} in a JSON object")
            seen.add(key)
        return dict(pairs)

    try:
        return json.loads(text, object_pairs_hook=no_duplicates)
    except json.JSONDecodeError as exc:
        raise error(f"{path}: line {exc.lineno}: invalid JSON ({exc.msg})") from None
    except RecursionError:
        raise error(f"{path}: invalid JSON (nested too deeply)") from None
    except ValueError as exc:  # e.g. an integer of more than 4,300 digits
        if isinstance(exc, DataPoseError):
            raise
        raise error(f"{path}: invalid JSON ({str(exc).splitlines()[0][:100]})") from None


def load_targets(path) -> list[Keyframe]:
    """Read and validate a TARGETS.json file (errors name the file)."""
    return parse_targets(read_json(path, TargetsError), str(path))


def dump_targets(keyframes: list[Keyframe]) -> dict:
    """The TARGETS.json object of ``keyframes``."""
    out = []
    for k in keyframes:
        entry = {"frame": k.frame, "targets": {}}
        if k.reference_frame is not None:
            entry["reference_frame"] = k.reference_frame
        for name, t in k.targets.items():
            spec = {"position": [float(v) for v in t.position]}
            if t.direction is not None:
                spec["direction"] = [float(v) for v in t.direction]
            entry["targets"][name] = spec
        out.append(entry)
    return {"keyframes": out}


def targets_key(keyframe: Keyframe) -> tuple:
    """Everything of a keyframe's targets a pose depends on, exactly (effector, position and direction
    bytes), in effector order: equal keys, equal targets."""
    return tuple((n, x.position.tobytes(), None if x.direction is None else x.direction.tobytes())
                 for n, x in sorted(keyframe.targets.items()))


def same_targets(a: Keyframe, b: Keyframe) -> bool:
    """Whether two keyframes have exactly the same targets (dict order aside)."""
    return targets_key(a) == targets_key(b)
