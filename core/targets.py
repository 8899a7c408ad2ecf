"""Keyframes and their hand/foot targets, and the TARGETS.json format.

A hand target is the wrist (head of the hand bone), a foot target the ankle
(head of the foot bone); positions are in the character's units and axes
(Y up); a direction, when given, is the hand's or foot's link direction
(wrist to knuckles, ankle to toes). An effector left out is unconstrained.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

EFFECTORS = ("left_hand", "right_hand", "left_foot", "right_foot")


class TargetsError(ValueError):
    """Malformed TARGETS.json; the message names the keyframe and the field."""


@dataclass(frozen=True)
class Target:
    position: np.ndarray                # (3,) file units
    direction: np.ndarray | None = None  # (3,) unit vector or None


@dataclass
class Keyframe:
    frame: int
    targets: dict[str, Target] = field(default_factory=dict)
    reference_frame: int | None = None


def _vector(value, where: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise TargetsError(f"{where}: expected a list of 3 numbers, got {value!r}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        raise TargetsError(f"{where}: not a finite number in {value!r}")
    return np.array(value, dtype=float)


def parse_targets(data, source: str = "targets") -> list[Keyframe]:
    """Keyframes from the decoded TARGETS.json object, validated, sorted by frame."""
    if not isinstance(data, dict) or not isinstance(data.get("keyframes"), list):
        raise TargetsError(f"{source}: expected an object with a list 'keyframes'")
    keys = []
    for i, entry in enumerate(data["keyframes"]):
        where = f"{source}: keyframe {i}"
        if not isinstance(entry, dict):
            raise TargetsError(f"{where}: expected an object")
        frame = entry.get("frame")
        if not isinstance(frame, int) or isinstance(frame, bool) or frame < 0:
            raise TargetsError(f"{where}: 'frame' must be a non-negative integer, got {frame!r}")
        ref = entry.get("reference_frame")
        if ref is not None and (not isinstance(ref, int) or isinstance(ref, bool) or ref < 0):
            raise TargetsError(f"{where}: 'reference_frame' must be a non-negative integer, got {ref!r}")
        targets = {}
        for name, spec in (entry.get("targets") or {}).items():
            if name not in EFFECTORS:
                raise TargetsError(f"{where}: unknown effector {name!r} (expected one of {', '.join(EFFECTORS)})")
            if not isinstance(spec, dict) or "position" not in spec:
                raise TargetsError(f"{where}: {name} needs a 'position'")
            direction = spec.get("direction")
            if direction is not None:
                direction = _vector(direction, f"{where}: {name}.direction")
                norm = np.linalg.norm(direction)
                if norm == 0:
                    raise TargetsError(f"{where}: {name}.direction is the zero vector")
                direction = direction / norm
            targets[name] = Target(_vector(spec["position"], f"{where}: {name}.position"), direction)
        keys.append(Keyframe(frame, targets, ref))
    keys.sort(key=lambda k: k.frame)
    if len(keys) < 2:
        raise TargetsError(f"{source}: at least 2 keyframes are needed, got {len(keys)}")
    frames = [k.frame for k in keys]
    if len(set(frames)) != len(frames):
        raise TargetsError(f"{source}: duplicate keyframe frames {sorted({f for f in frames if frames.count(f) > 1})}")
    return keys


def load_targets(path) -> list[Keyframe]:
    """Read and validate a TARGETS.json file."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise TargetsError(f"{path}: line {exc.lineno}: invalid JSON ({exc.msg})") from None
    return parse_targets(data, str(path))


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
