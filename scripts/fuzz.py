"""Fuzz the CLI's input boundary (issue 9, item 6): mutated BVH, TARGETS.json, mapping files and options.

Each case writes mutated input files into a temporary folder and runs the CLI
(``core.cli.main``) in this process, with stdout and stderr captured and a
wall-clock alarm. The inputs start from real data: the character is CMU 115_10
(pick up a box), the reference CMU 115_02, the targets the character's own
wrists and ankles at 4 keyframes, the mapping the one detected on it. Families:

* ``bvh``: the character or the source/reference file mutated (numbers made
  non-finite, huge or odd, lines deleted, duplicated, swapped or cut, channels
  removed (on role joints too, consistently with the motion), joints renamed,
  headers broken, keywords recased, bytes that are not UTF-8, deep chains and
  thousands of End Sites, a joint moved onto its parent by position channels in
  some frames), run through ``inspect``, ``retarget`` or ``generate``;
* ``targets``: TARGETS.json mutated (keys misspelled or dropped, values of
  the wrong type or size, frames and reference frames huge, repeated or going
  backwards, empty targets, duplicate keys, deep nesting, not UTF-8), run
  through ``generate``;
* ``mapping``: the mapping JSON mutated (left and right swapped, roles on End
  Sites or other bones, unknown roles and bones, wrong types, raw-text
  damage), run through ``inspect``, ``retarget`` or ``generate``;
* ``options``: ``--unit``, ``--load``, ``--body-mass``, ``--sigma`` given odd
  values (nan, inf, 0, negative, huge, tiny), run through ``generate``.

A case is one of: ``ok`` (exit 0), ``refused`` (exit 2, stderr one
``error:`` line), ``traceback`` (any exception escaping ``main``), ``hang``
(over ``--timeout`` seconds), ``multi-line`` (exit 2 and a stderr line that is
neither ``error: ...`` nor ``warning: ...``). A successful ``generate`` is also
checked for a silent wrong result: the effectors measured on the written BVH
must be within 0.01 mm of the report's numbers (``wrong``).

Writes the counts per family (and every distinct traceback with a trigger)
between the ``<!-- cli-fuzz:begin -->`` and ``<!-- cli-fuzz:end -->`` lines of
``results/reliability.md``, keeping the rest of the file.

    python scripts/fuzz.py [--cases 10000] [--seed 0] [--timeout 60] [--report results/reliability.md]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import random
import signal
import sys
import tempfile
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from core.bvh import format_bvh, parse_bvh, read_bvh, with_position_channels
from core.cli import character_model, main
from core.mapping import ROLES
from core.targets import EFFECTORS

DATA = REPO.parent / "shared" / "data" / "cmu"
CHARACTER = DATA / "cmu_115_10_pickup_box_bend_waist_30fps.bvh"
REFERENCE = DATA / "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
KEY_FRAMES, REF_FRAMES = (0, 21, 48, 84), (0, 24, 56, 90)
FAMILIES = ("bvh", "targets", "mapping", "options")
#: the share of the cases per family
SHARES = {"bvh": 0.4, "targets": 0.3, "mapping": 0.2, "options": 0.1}
BEGIN, END = "<!-- cli-fuzz:begin -->", "<!-- cli-fuzz:end -->"
#: odd number spellings for BVH files and options
WEIRD_NUMBERS = ("nan", "NaN", "inf", "-inf", "Infinity", "1e400", "-1e400", "1e308", "1e300", "1e-320", "0",
                 "-0", "1e7", "-1e6", "1000001", "0x10", "1_0", "", "abc", "1,5", "1.5.2", "+5", ".5", "5.",
                 "9" * 401, "1e", "--1", "1e-300")
#: odd JSON values
WEIRD_JSON = (None, True, False, "abc", "1", "", 1.5, -1, 0, 10 ** 400, 2 ** 63, -2 ** 63, 10_000_000, 1_048_575,
              1e308, -1e308, [], {}, [1], [0, 0], [0, 0, 0, 0], [[0, 0, 0]], ["a", "b", "c"], {"a": 1},
              [1e300, 0, 0], [True, 0, 0], float("nan"), float("inf"))


class Hang(Exception):
    """Raised by the alarm: a case ran over the timeout."""


@dataclass
class Case:
    family: str
    kind: str          # the mutation's name
    argv: list
    files: dict        # name -> bytes
    check: bool = False  # a successful generate on the unmutated mapping: measure the written file


@dataclass
class Tally:
    cases: int = 0
    outcomes: Counter = field(default_factory=Counter)
    kinds: Counter = field(default_factory=Counter)
    tracebacks: dict = field(default_factory=dict)  # signature -> (count, kind, argv)
    multiline: dict = field(default_factory=dict)   # kind -> example stderr
    wrong: dict = field(default_factory=dict)       # kind -> example
    slowest: float = 0.0
    seconds: float = 0.0


# --------------------------------------------------------------------------- base inputs

class Base:
    """The unmutated inputs (text and objects)."""

    def __init__(self):
        self.character = CHARACTER.read_text()
        self.reference = REFERENCE.read_text()
        clip = read_bvh(CHARACTER)
        self.clip = clip
        model = character_model(clip)[0]
        self.mapping = {r: model.skeleton.names[j] for r, j in model.joint.items()}
        pos = clip.to_motion().world()[1]
        self.targets = {"keyframes": [
            {"frame": f, "reference_frame": r,
             "targets": {e: {"position": [round(float(x), 6) for x in pos[f, model.joint[e]]]} for e in EFFECTORS}}
            for f, r in zip(KEY_FRAMES, REF_FRAMES, strict=True)]}
        self.joints = [n for n, e in zip(clip.skeleton.names, clip.skeleton.end_site) if not e]
        self.end_sites = [n for n, e in zip(clip.skeleton.names, clip.skeleton.end_site) if e]
        self.role_joints = sorted(set(self.mapping.values()))


# --------------------------------------------------------------------------- BVH mutators

def _lines(text: str) -> list[str]:
    return text.split("\n")


def _number_positions(lines: list[str], rng: random.Random, motion: bool | None = None):
    """(line index, token index) of a random number in the file (OFFSET or, with ``motion``, a frame row)."""
    m = next(i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION")
    if motion is None:
        motion = rng.random() < 0.5
    if motion:
        i = rng.randrange(m + 3, len(lines) - 1)
        return i, rng.randrange(len(lines[i].split()))
    offsets = [i for i, ln in enumerate(lines[:m]) if ln.split()[:1] == ["OFFSET"]]
    i = rng.choice(offsets)
    return i, rng.randrange(1, 4)


def _set_token(line: str, k: int, value: str) -> str:
    words = line.split()
    words[k] = value
    indent = line[:len(line) - len(line.lstrip())]
    return indent + " ".join(words)


def _joint_columns(text: str):
    """Per joint (file order, End Sites left out): (name, CHANNELS line index, first column, channel count)."""
    lines = _lines(text)
    out, col, name = [], 0, None
    for i, ln in enumerate(lines):
        words = ln.split()
        if words[:1] and words[0].upper() in ("ROOT", "JOINT"):
            name = words[1] if len(words) > 1 else "?"
        elif words[:1] and words[0].upper() == "CHANNELS":
            count = len(words) - 2
            out.append((name, i, col, count))
            col += count
        elif words[:1] and words[0].upper() == "MOTION":
            break
    return out


def _drop_channels(text: str, joint: str, keep: list[str] | None) -> str:
    """``joint`` with only the channels ``keep`` (names), the motion columns removed to match."""
    lines = _lines(text)
    _name, i, col, count = next(c for c in _joint_columns(text) if c[0] == joint)
    words = lines[i].split()[2:]
    keep = [w for w in words if keep is not None and w in keep]
    kept_cols = [col + words.index(w) for w in keep]
    indent = lines[i][:len(lines[i]) - len(lines[i].lstrip())]
    lines[i] = indent + " ".join(["CHANNELS", str(len(keep)), *keep])
    m = next(k for k, ln in enumerate(lines) if ln.strip().upper() == "MOTION")
    for k in range(m + 3, len(lines)):
        row = lines[k].split()
        if not row:
            continue
        lines[k] = " ".join(row[:col] + [row[c] for c in kept_cols] + row[col + count:])
    return "\n".join(lines)


def chain_text(base: str, n: int, end_sites: int = 1, frames: int | None = None) -> str:
    """``base`` with a chain of ``n`` nested 3-channel joints below the head, ending in ``end_sites`` End Sites
    (motion columns zero); ``frames`` rows kept (all if None)."""
    lines = _lines(base)
    head = next(i for i, ln in enumerate(lines) if ln.strip() == "JOINT Head")
    block = []
    for k in range(n):
        block += [f"JOINT Chain{k}", "{", "OFFSET 0 0.01 0", "CHANNELS 3 Zrotation Yrotation Xrotation"]
    block += ["End Site", "{", "OFFSET 0 0.01 0", "}"] * end_sites + ["}"] * n
    _name, _, col, count = next(c for c in _joint_columns(base) if c[0] == "Head")
    lines = lines[:head + 4] + block + lines[head + 4:]
    m = next(i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION")
    rows = [ln for ln in lines[m + 3:] if ln.strip()][:frames]
    rows = [" ".join(r.split()[:col + count] + ["0"] * (3 * n) + r.split()[col + count:]) for r in rows]
    lines = lines[:m + 1] + [f"Frames: {len(rows)}", lines[m + 2]] + rows
    return "\n".join(lines) + "\n"


def mutate_bvh(text: str, rng: random.Random, base: Base) -> tuple[str, bytes]:
    """One mutation of BVH ``text``: (its name, the file's bytes)."""
    lines = _lines(text)
    m = next(i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION")
    kind = rng.choice(("number", "number", "number", "delete", "duplicate", "swap", "truncate", "channels",
                       "role_channels", "role_channels", "rename", "frames", "frame_time", "case", "whitespace",
                       "bytes", "braces", "big", "empty", "motion", "row", "collapse"))
    if kind == "number":
        i, k = _number_positions(lines, rng)
        lines[i] = _set_token(lines[i], k, rng.choice(WEIRD_NUMBERS) or "x")
    elif kind == "delete":
        del lines[rng.randrange(len(lines))]
    elif kind == "duplicate":
        i = rng.randrange(len(lines))
        lines.insert(i, lines[i])
    elif kind == "swap":
        i = rng.randrange(len(lines) - 1)
        lines[i], lines[i + 1] = lines[i + 1], lines[i]
    elif kind == "truncate":
        return kind, text[:rng.randrange(len(text))].encode()
    elif kind == "channels":
        joints = _joint_columns(text)
        name, i, _, _ = rng.choice(joints)
        words = lines[i].split()
        choice = rng.randrange(5)
        if choice == 0:
            return kind, _drop_channels(text, name, []).encode()
        if choice == 1:
            words[1] = str(int(words[1]) + rng.choice((-1, 1, 7)))
        elif choice == 2:
            words[2] = rng.choice(("Wrotation", "xrotation", "XPOSITION", "rot", ""))
        elif choice == 3:
            words.append(words[-1])
            words[1] = str(len(words) - 2)
        else:
            words[1] = rng.choice(("-1", "x", "3.0", "99999999999999999999"))
        lines[i] = " ".join(words)
    elif kind == "role_channels":
        joint = rng.choice(base.role_joints)
        keep = rng.choice(([], ["Xrotation"], ["Zrotation"], ["Zrotation", "Xrotation"], ["Yrotation"]))
        if joint == "Hips":
            keep = ["Xposition", "Yposition", "Zposition", *keep]
        return f"{kind}:{len(keep)}", _drop_channels(text, joint, keep).encode()
    elif kind == "rename":
        joints = [i for i, ln in enumerate(lines[:m]) if ln.split()[:1] in (["JOINT"], ["ROOT"])]
        i = rng.choice(joints)
        words = lines[i].split()
        new = rng.choice((rng.choice(base.joints), "", "two words", "x" * 5000, "Left:Hand", "LeftHand_End",
                          "é", "{", "}"))
        lines[i] = " ".join([words[0], new])
    elif kind == "frames":
        value = rng.choice(("0", "-1", "1", "x", "1e3", "99999999999999999999", "91", "93", "", "5000000"))
        lines[m + 1] = f"Frames: {value}"
        if value == "0" and rng.random() < 0.7:
            lines = lines[:m + 3]
    elif kind == "frame_time":
        lines[m + 2] = f"Frame Time: {rng.choice(WEIRD_NUMBERS + ('-0.1', '0.0333333'))}"
    elif kind == "case":
        i = rng.randrange(m + 1)
        lines[i] = rng.choice((str.lower, str.upper, str.swapcase))(lines[i])
    elif kind == "whitespace":
        how = rng.randrange(4)
        if how == 0:
            return kind, text.replace("\n", "\r\n").encode()
        if how == 1:
            return kind, text.replace(" ", "\t").encode()
        if how == 2:
            i = rng.randrange(len(lines))
            lines.insert(i, "")
        else:
            return kind, ("\ufeff" + text).encode()
    elif kind == "bytes":
        data = bytearray(text.encode())
        i = rng.randrange(len(data))
        data[i:i] = rng.choice((b"\xff", b"\xc3\x28", b"\x00", b"\x80\x80", "é".encode("latin-1")))
        return kind, bytes(data)
    elif kind == "braces":
        braces = [i for i, ln in enumerate(lines[:m]) if ln.strip() in ("{", "}")]
        i = rng.choice(braces)
        choice = rng.randrange(3)
        if choice == 0:
            del lines[i]
        elif choice == 1:
            lines.insert(i, lines[i])
        else:
            ends = [k for k, ln in enumerate(lines[:m]) if ln.strip() == "End Site"]
            k = rng.choice(ends)
            lines[k + 2:k + 2] = ["JOINT Extra", "{", "OFFSET 0 1 0", "CHANNELS 0", "}"]
    elif kind == "big":
        choice = rng.randrange(4)
        if choice == 0:
            return "big:chain", chain_text(text, rng.randrange(1000, 1500), frames=rng.choice((1, 5))).encode()
        if choice == 1:
            return "big:end_sites", chain_text(text, 1, rng.randrange(5000, 12000), frames=2).encode()
        if choice == 2:
            return "big:chain5000", chain_text(text, 5000, frames=1).encode()
        return "big:joints", chain_text(text, 10_500, frames=1).encode()
    elif kind == "empty":
        return kind, rng.choice((b"", b"   \n\n", b"\x00" * 64, bytes(rng.randrange(256) for _ in range(200)),
                                 b"HIERARCHY\n", b"MOTION\nFrames: 0\nFrame Time: 0.1\n"))
    elif kind == "motion":
        choice = rng.randrange(3)
        if choice == 0:
            del lines[m]
        elif choice == 1:
            lines.insert(m, "MOTION")
        else:
            lines[m] = "MOTION extra"
    elif kind == "collapse":  # position channels on every joint, one joint's moved (onto its parent) in some rows
        clip = with_position_channels(parse_bvh(text))
        j = rng.randrange(1, len(clip.skeleton))
        while clip.skeleton.end_site[j]:
            j = rng.randrange(1, len(clip.skeleton))
        col = sum(len(c) for c in clip.channels[:j])
        start = rng.randrange(len(clip.values))
        rows = slice(start, start + rng.randrange(1, 10))
        clip.values[rows, col:col + 3] *= rng.choice((0.0, 1e-12, -1.0, 3.0))
        return kind, format_bvh(clip).encode()
    elif kind == "row":
        i = rng.randrange(m + 3, len(lines) - 1)
        row = lines[i].split()
        if rng.random() < 0.5:
            row.append("0")
        else:
            row.pop()
        lines[i] = " ".join(row)
    return kind, "\n".join(lines).encode()


# --------------------------------------------------------------------------- JSON mutators

def _typo(word: str, rng: random.Random) -> str:
    if not word:
        return "x"
    i = rng.randrange(len(word))
    op = rng.randrange(4)
    if op == 0:
        return word[:i] + word[i + 1:]
    if op == 1:
        return word[:i] + rng.choice("abcdefghijklmnopqrstuvwxyz_\n") + word[i:]
    if op == 2 and len(word) > 1:
        j = min(i + 1, len(word) - 1)
        return word[:i] + word[j] + word[i] + word[j + 1:]
    return word[:i] + rng.choice("abcdefghijklmnopqrstuvwxyz") + word[i + 1:]


def _paths(obj, prefix=()):
    """Every (container path, key) in a JSON object."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield prefix, k
            yield from _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield prefix, i
            yield from _paths(v, (*prefix, i))


def _at(obj, path):
    for k in path:
        obj = obj[k]
    return obj


def _raw_json(data, rng: random.Random) -> tuple[str, bytes]:
    """Raw-text damage to a JSON document."""
    text = json.dumps(data)
    choice = rng.randrange(8)
    if choice == 0:
        return "raw:deep", ("[" * rng.choice((1000, 100_000)) + "]" * rng.choice((0, 1000))).encode()
    if choice == 1:
        return "raw:deep_object", ('{"keyframes": ' + '{"a": ' * 5000 + "1" + "}" * 5001).encode()
    if choice == 2:
        key = rng.choice([k for _, k in _paths(data) if isinstance(k, str)])
        i = text.index(f'"{key}"')
        j = text.index(",", i) if "," in text[i:] else len(text) - 1
        return "raw:duplicate_key", (text[:j] + ", " + text[i:j] + text[j:]).encode()
    if choice == 3:
        i = rng.randrange(len(text))
        return "raw:not_utf8", (text[:i].encode() + rng.choice((b"\xff", b"\xc3\x28", b"\xe9")) + text[i:].encode())
    if choice == 4:
        return "raw:truncated", text[:rng.randrange(len(text))].encode()
    if choice == 5:
        return "raw:top_level", rng.choice((b"[]", b"null", b"1", b'"keyframes"', b"", b"{}", b"\xef\xbb\xbf{}"))
    if choice == 6:
        return "raw:huge_int", text.replace("0", "9" * 5000, 1).encode()
    return "raw:nan_literal", text.replace("0", "NaN", 1).replace("1", "Infinity", 1).encode()


def mutate_targets(base: Base, rng: random.Random) -> tuple[str, bytes]:
    data = json.loads(json.dumps(base.targets))
    keys = data["keyframes"]
    kind = rng.choice(("typo_key", "typo_key", "drop_key", "value", "value", "value", "reference", "frames",
                       "targets", "position", "direction", "raw", "raw", "many", "valid"))
    if kind == "typo_key":
        paths = [(p, k) for p, k in _paths(data) if isinstance(k, str)]
        p, k = rng.choice(paths)
        container = _at(data, p)
        container[_typo(k, rng) if rng.random() < 0.8 else rng.choice(("target", "keyframe", "refrence_frame",
                                                                       "postion", "directon"))] = container.pop(k)
    elif kind == "drop_key":
        p, k = rng.choice(list(_paths(data)))
        del _at(data, p)[k]
    elif kind == "value":
        p, k = rng.choice(list(_paths(data)))
        _at(data, p)[k] = rng.choice(WEIRD_JSON)
    elif kind == "reference":
        refs = [k["reference_frame"] for k in keys]
        choice = rng.randrange(5)
        if choice == 0:
            refs = refs[::-1]
        elif choice == 1:
            rng.shuffle(refs)
        elif choice == 2:
            refs = [refs[1]] * len(refs)
        elif choice == 3:
            refs = [rng.choice((None, 0, 1, 91, 2000, 10 ** 9)) for _ in refs]
        else:
            refs = [None] * len(refs)
        for key, r in zip(keys, refs, strict=True):
            if r is None:
                key.pop("reference_frame")
            else:
                key["reference_frame"] = r
    elif kind == "frames":
        choice = rng.randrange(5)
        if choice == 0:
            keys[-1]["frame"] = rng.choice((10_000_000, 2 ** 63, 10 ** 30, 100_001, 1_048_574, 1_048_575))
        elif choice == 1:
            keys[1]["frame"] = keys[0]["frame"]
        elif choice == 2:
            keys[rng.randrange(len(keys))]["frame"] = rng.choice((-1, 1.5, "3", None, True, 1e3))
        elif choice == 3:
            for key in keys:
                key["frame"] += 1_000_000
        else:
            keys[-1]["frame"] = keys[0]["frame"] + 100_000 + rng.choice((0, 1))
    elif kind == "targets":
        key = rng.choice(keys)
        key["targets"] = rng.choice(({}, None, [], "abc", 1.5, True, [1], {"nose": {"position": [0, 0, 0]}},
                                     {"left_hnd": key["targets"]["left_hand"]}))
    elif kind == "position":
        key = rng.choice(keys)
        e = rng.choice(list(key["targets"]))
        factor = rng.choice((1e3, 1e6, 1e7, 1e9, -1, 0, 1e-9))
        key["targets"][e]["position"] = [x * factor for x in key["targets"][e]["position"]]
    elif kind == "direction":
        key = rng.choice(keys)
        e = rng.choice(list(key["targets"]))
        key["targets"][e]["direction"] = rng.choice(([0, 0, 0], [1e-300, 0, 0], [0, 1, 0], [1e6, 1e6, 1e6],
                                                     [0, -1, 0], [1, 1], "down", [float("nan"), 0, 0]))
    elif kind == "raw":
        return _raw_json(data, rng)
    elif kind == "many":
        n = rng.choice((1001, 30, 12))
        step = max(1, 84 // n)
        template = keys[0]
        data["keyframes"] = [dict(template, frame=k * step, reference_frame=min(k * step, 91)) for k in range(n)]
    else:  # valid, the targets moved by up to a leg length (reachable or not: a warning)
        for key in keys:
            for t in key["targets"].values():
                t["position"] = [x + rng.uniform(-1, 1) * rng.choice((0.1, 1, 15)) for x in t["position"]]
    return kind, json.dumps(data).encode()


def mutate_mapping(base: Base, rng: random.Random) -> tuple[str, bytes]:
    data = dict(base.mapping)
    kind = rng.choice(("swap_limb", "swap_all", "end_site", "other_bone", "null", "unknown_role", "bone_typo",
                       "type", "raw", "partial", "partial"))
    if kind == "swap_limb":
        kind_name = rng.choice(("upper_arm", "forearm", "hand", "thigh", "shin", "foot", "toe", "shoulder"))
        left, right = f"left_{kind_name}", f"right_{kind_name}"
        if left in data and right in data:
            data[left], data[right] = data[right], data[left]
    elif kind == "swap_all":
        data = {(r.replace("left_", "right_") if r.startswith("left_") else r.replace("right_", "left_")): b
                for r, b in data.items()}
    elif kind == "end_site":
        data[rng.choice(list(data))] = rng.choice(base.end_sites)
    elif kind == "other_bone":
        for _ in range(rng.randrange(1, 4)):
            data[rng.choice(ROLES)] = rng.choice(base.joints)
    elif kind == "null":
        data[rng.choice(ROLES)] = None
    elif kind == "unknown_role":
        data[_typo(rng.choice(ROLES), rng)] = rng.choice(base.joints)
    elif kind == "bone_typo":
        role = rng.choice(list(data))
        data[role] = _typo(data[role], rng)
    elif kind == "type":
        data[rng.choice(list(data))] = rng.choice(WEIRD_JSON)
    elif kind == "raw":
        return _raw_json(data, rng)
    else:  # a few roles given, the rest detected
        data = {r: data[r] for r in rng.sample(list(data), rng.randrange(1, 5))}
    return kind, json.dumps(data).encode()


# --------------------------------------------------------------------------- cases

def make_case(family: str, base: Base, rng: random.Random) -> Case:
    """One random case of ``family``; file names in argv are relative to the case's folder."""
    gen = ["generate", "--character", "char.bvh", "--reference", "ref.bvh", "--targets", "targets.json",
           "--out", "out.bvh", "--report", "report.json"]
    files = {"char.bvh": base.character.encode(), "ref.bvh": base.reference.encode(),
             "targets.json": json.dumps(base.targets).encode()}
    if family == "bvh":
        role = rng.random()
        command = rng.choices(("inspect", "retarget", "generate"), (0.55, 0.25, 0.2))[0]
        which = "char.bvh" if command == "inspect" or role < 0.6 else "ref.bvh"
        kind, files[which] = mutate_bvh(files[which].decode(), rng, base)
        if kind.startswith("big") and command == "generate":
            command = "retarget"  # the writer path, at a fraction of the cost of a search on 1,000+ joints
        argv = {"inspect": ["inspect", which],
                "retarget": ["retarget", "ref.bvh", "--character", "char.bvh", "--out", "out.bvh"],
                "generate": gen}[command]
        return Case(family, f"{kind}@{command}", argv, files, check=command == "generate")
    if family == "targets":
        kind, files["targets.json"] = mutate_targets(base, rng)
        extra = ["--mu", "zero", "--sigma", "0.25"] if rng.random() < 0.1 else []
        return Case(family, kind, gen + extra, files, check=True)
    if family == "mapping":
        kind, files["map.json"] = mutate_mapping(base, rng)
        command = rng.choices(("inspect", "retarget", "generate"), (0.6, 0.15, 0.25))[0]
        argv = {"inspect": ["inspect", "char.bvh", "--mapping", "map.json"],
                "retarget": ["retarget", "ref.bvh", "--character", "char.bvh", "--out", "out.bvh",
                             "--mapping", "map.json"],
                "generate": [*gen, "--mapping", "map.json"]}[command]
        return Case(family, f"{kind}@{command}", argv, files)
    option = rng.choice(("--unit", "--load", "--body-mass", "--sigma"))
    value = rng.choice(WEIRD_NUMBERS + ("0.056444", "10", "70", "0.3", "1e-7", "2000", "-5", "estimated"))
    argv = [*gen, option, value]
    if option == "--body-mass":
        argv += ["--load", "10"]
    return Case(family, option, argv, files)


def _alarm(signum, frame):
    raise Hang()


def run_case(case: Case, folder: Path, timeout: float) -> tuple[str, str, float]:
    """(outcome, detail, seconds) of one case run in ``folder``."""
    for name, data in case.files.items():
        (folder / name).write_bytes(data)
    for name in ("out.bvh", "report.json"):
        (folder / name).unlink(missing_ok=True)
    argv = [str(folder / a) if a in case.files or a in ("out.bvh", "report.json") else a for a in case.argv]
    out, err = io.StringIO(), io.StringIO()
    start = time.perf_counter()
    signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as e:  # argparse: a usage error
                code = e.code
    except Hang:
        return "hang", "", time.perf_counter() - start
    except BaseException as e:  # noqa: BLE001 - a traceback is what we count
        signal.setitimer(signal.ITIMER_REAL, 0)
        frames = traceback.extract_tb(e.__traceback__)
        place = next((f for f in reversed(frames) if "/core/" in f.filename), frames[-1])
        where = f"{Path(place.filename).name}:{place.lineno}"
        return "traceback", f"{type(e).__name__} at {where}: {str(e).splitlines()[0][:120] if str(e) else ''}", \
            time.perf_counter() - start
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    seconds = time.perf_counter() - start
    lines = err.getvalue().splitlines()
    stray = [ln for ln in lines if not ln.startswith(("error: ", "warning: "))]
    if code == 2:
        if stray or sum(ln.startswith("error: ") for ln in lines) != 1:
            return "multi-line", err.getvalue()[:300], seconds
        return "refused", next(ln for ln in lines if ln.startswith("error: ")), seconds
    if code != 0:
        return "traceback", f"exit {code}", seconds
    if case.check and case.argv[0] == "generate":
        wrong = _silent_wrong(folder)
        if wrong:
            return "wrong", wrong, seconds
    return "ok", "", seconds


def _silent_wrong(folder: Path) -> str:
    """'' if the report's effector errors are what the written BVH measures (within 0.01 mm), else a note."""
    from core.targets import load_targets
    report = json.loads((folder / "report.json").read_text())
    keys = load_targets(folder / "targets.json")
    clip = read_bvh(folder / "out.bvh")
    model = character_model(clip)[0]
    first = keys[0].frame
    pos = clip.to_motion().world()[1]
    unit = report["metres_per_unit"]
    for key, entry in zip(keys, report["keyframes"], strict=True):
        for name, target in key.targets.items():
            measured = np.linalg.norm(pos[key.frame - first, model.joint[name]] - target.position) * unit * 1000
            if abs(measured - entry["effector_error_mm"][name]) > 0.01:
                return f"keyframe {key.frame} {name}: measured {measured:.3f} mm, reported " \
                       f"{entry['effector_error_mm'][name]:.3f} mm"
    return ""


def fuzz(cases: int, seed: int, timeout: float = 60.0, families=FAMILIES, progress: bool = False) -> dict:
    """Run ``cases`` seeded cases split over ``families`` (``SHARES``); the tallies per family."""
    base, rng = Base(), random.Random(seed)
    weights = [SHARES[f] for f in families]
    counts = Counter({f: int(cases * w / sum(weights)) for f, w in zip(families, weights)})
    counts[families[0]] += cases - sum(counts.values())
    plan = [f for f in families for _ in range(counts[f])]
    rng.shuffle(plan)
    tallies = {f: Tally() for f in families}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for n, family in enumerate(plan):
            case = make_case(family, base, rng)
            outcome, detail, seconds = run_case(case, folder, timeout)
            t = tallies[family]
            t.cases += 1
            t.outcomes[outcome] += 1
            t.kinds[case.kind.split("@")[0].split(":")[0]] += 1
            t.seconds += seconds
            t.slowest = max(t.slowest, seconds)
            if progress and outcome not in ("ok", "refused"):
                print(f"case {n}: {family} {case.kind}: {outcome}: {' '.join(detail.split())[:300]}", file=sys.stderr,
                      flush=True)
            if outcome == "traceback":
                count, kind, argv = t.tracebacks.get(detail, (0, case.kind, case.argv))
                t.tracebacks[detail] = (count + 1, kind, argv)
            elif outcome == "multi-line":
                t.multiline.setdefault(case.kind, detail)
            elif outcome in ("wrong", "hang"):
                t.wrong.setdefault(f"{outcome}: {case.kind}", detail or " ".join(case.argv))
            if progress and (n + 1) % 500 == 0:
                print(f"{n + 1}/{len(plan)} cases", file=sys.stderr, flush=True)
    return tallies


def markdown(tallies: dict, cases: int, seed: int, timeout: float, seconds: float, times=()) -> str:
    rows = [("| family | cases | ok (exit 0) | refused (exit 2, one line) | tracebacks | hangs | multi-line errors "
            "| silent wrong | slowest case (s) |"), "|---|---|---|---|---|---|---|---|---|"]
    total = Tally()
    for family, t in tallies.items():
        o = t.outcomes
        rows.append(f"| {family} | {t.cases} | {o['ok']} | {o['refused']} | {o['traceback']} | {o['hang']} | "
                    f"{o['multi-line']} | {o['wrong']} | {t.slowest:.2f} |")
        total.cases += t.cases
        total.outcomes.update(o)
        total.slowest = max(total.slowest, t.slowest)
    o = total.outcomes
    rows.append(f"| **all** | {total.cases} | {o['ok']} | {o['refused']} | {o['traceback']} | {o['hang']} | "
                f"{o['multi-line']} | {o['wrong']} | {total.slowest:.2f} |")
    out = [BEGIN, "## CLI fuzz (BVH, TARGETS.json, mapping, options)", "",
           (f"`python scripts/fuzz.py --cases {cases} --seed {seed} --timeout {timeout:g}`: {cases} cases in "
           f"{seconds / 60:.1f} min, run in-process through `core.cli.main` on mutations of CMU 115_10 (the "
           "character), 115_02 (the reference), their 4-keyframe targets and the detected mapping "
           "(the mutators are described in `scripts/fuzz.py`). A hang is a case over the timeout; a "
           "multi-line error an exit 2 whose stderr has a line other than one `error:` and `warning:` lines; "
           "silent wrong a successful generate whose written BVH measures an effector more than 0.01 mm "
           "from the report's number."), "", *rows, "", "Mutations per family:", ""]
    for family, t in tallies.items():
        out.append(f"- {family}: " + ", ".join(f"{k} {v}" for k, v in sorted(t.kinds.items())))
    problems = [(f, sig, v) for f, t in tallies.items() for sig, v in t.tracebacks.items()]
    if problems:
        out += ["", "Tracebacks (signature: count, mutation, argv):", ""]
        out += [f"- {f}: `{sig}`: {count}, {kind}, `{' '.join(map(str, argv))}`"
                for f, sig, (count, kind, argv) in problems]
    notes = [(f, k, v) for f, t in tallies.items() for k, v in [*t.multiline.items(), *t.wrong.items()]]
    if notes:
        out += ["", "Other failures (mutation: example):", ""]
        out += [f"- {f}: {k}: `{' '.join(str(v).split())[:200]}`" for f, k, v in notes]
    if times:
        out += ["", ("No hang: `inspect` of large files, CPU seconds in this process after (wall in brackets), "
                "before = e572a4e:"), "", "| input | before | after |", "|---|---|---|"]
        out += [f"| {label} | {before} | {after} |" for label, before, after in times]
        out += ["", ("Limits (`core/config.py`, `LimitsConfig`): 10,000 joints, 5,000,000 joint-frames, 1,000 "
                "keyframes, a span of 100,000 frames, frame numbers up to 1,048,574, numbers up to 1e6 in "
                "absolute value; beyond them, one line naming the limit.")]
    out += ["", "Former tracebacks and unclear or silent results, and their fixes:", "",
            "| before | fix |", "|---|---|"]
    out += [f"| {before} | {fix} |" for before, fix in FIXES]
    out.append(END)
    return "\n".join(out)


#: issue 9's failures of the CLI and core input, each with its fix (the tests are tests/test_cli_reliability.py)
FIXES = (
    ("`IndexError` retarget.py:45 / pipeline.py:95: `Frames: 0` as the source or the reference",
     "refused naming the file (`cli._read_motion`; `retarget` itself refuses an empty source)"),
    ("`RecursionError` bvh.py: the recursive writer on 1,100 nested joints",
     "an iterative writer (explicit stack); the reader was already iterative"),
    ("`RecursionError` in json: `\"[\" * 100000` as TARGETS or mapping",
     "`targets.read_json` (both files): 'invalid JSON (nested too deeply)' naming the file"),
    (("`AttributeError` targets.py:62: `\"targets\": \"abc\"`, `1.5`, `true`, `[1]` (and `[]`, `null`, `{}` "
     "ignored)"), "'targets' must be an object with at least one effector"),
    ("`TypeError` pipeline.py:150: fixed reference frames going backwards (90, 56, 24, 0)",
     ("`reference.suggest_reference_frames` refuses given frames that go backwards, naming both keyframes "
     "(the add-on gets the same one-line DataPoseError)")),
    ("`OverflowError` targets.py:41: a 401-digit coordinate",
     "coordinates checked exactly (ints too) against `LimitsConfig.max_magnitude` (1e6)"),
    ("`MemoryError` interpolate.py:142: a keyframe at frame 10,000,000; `IndexError` at 2^63",
     ("frame numbers up to `max_frame` (1,048,574, Blender's), spans up to `max_span` (100,000 frames), "
     "in targets.py and again in `interpolate`")),
    ("`KeyError` 'left_foot' hierarchy.py:436 (found by this fuzz): a zero OFFSET under a limb joint",
     "`cli.character_model` refuses a limb segment without a rest direction, naming the role and bone"),
    ("`ValueError` refine.py:163 'Residuals are not finite' (found by this fuzz): `--body-mass 1e-320`",
     "`--body-mass` within [1, 1000] kg"),
    ("scipy's multi-line 'Non-positive determinant ... rotation matrix N: [[...]]'",
     ("a source link without length in some frame names the frame, the role and its joints (`retarget`); a "
     "degenerate rest frame of the body model is one line naming the file (`cli.character_model`)")),
    ("`error: left_upper_arm` and other KeyErrors shown as messages; ValueError/OSError caught wholesale",
     ("the CLI catches only `DataPoseError` (core/errors.py: the base of BvhError, MappingError, "
     "TargetsError and the add-on's); every I/O error names its file")),
    ("`--load nan`, `--load inf`, `--unit inf` reached least_squares",
     "options range-checked: --unit (1e-6, 1000] m, --load [0, 1000] kg, --sigma (1e-4, 10] rad"),
    ("a non-UTF-8 TARGETS or mapping file: a decode error without the file", "'<file>: not UTF-8 text'"),
    ("`CHANNELS 0` on a role joint (LeftUpLeg): exit 0, report 0.0001 mm, the written foot 205-935 mm off",
     ("the joint is written with its rotation channels added (a warning names it); generate re-reads its "
     "BVH, reports the errors measured on it and fails if they differ from the solver's by more than the "
     "tolerance")),
    (("misspelled TARGETS keys ignored (`refrence_frame`, `postion`, `directon`, `target`, `keyframe`); a "
     "duplicate key"), ("unknown keys refused with a suggestion ('unknown key 'postion' in keyframe 3 "
     "left_hand, did you mean 'position'?'); duplicate keys refused (object_pairs_hook)")),
    ("a mapping that swaps left and right, or maps a role to an End Site, was accepted",
     "`mapping.resolve_mapping` refuses both (the side from the bone's name, else from the rest pose)"),
    ("argparse usage errors: two lines (usage + error)", "one `error:` line"),
    (("`KeyError` 'neck' retarget.py:93, then a matmul `ValueError` (found by this fuzz): the optional neck "
     "unmapped on one rig only"), "`retarget.common_segment` bounds a torso segment by roles both rigs map"),
)
#: (input, before, after) of the hang table: before measured on e572a4e (inspect as a subprocess on the
#: 2-core machine shared with other jobs; the issue's own numbers in brackets)
BEFORE = {"chain2000": "19.0 s (15 s)", "chain5000": "297 s (231 s)", "ends20000": "40.3 s (~30 s)",
          "chain1100": "4.4 s; retarget/generate: RecursionError"}


def timings(base: Base, folder: Path) -> list[tuple[str, str, str]]:
    """(input, before, after) for the hang table: ``inspect`` in this process (CPU seconds, wall in brackets)."""
    cases = {"chain2000": ("2,000-joint chain", chain_text(base.character, 2000, frames=1)),
             "chain5000": ("5,000-joint chain", chain_text(base.character, 5000, frames=1)),
             "ends20000": ("20,000 End Sites (beyond max_joints: refused)",
                           chain_text(base.character, 1, 20_000, frames=1)),
             "ends9000": ("9,000 End Sites", chain_text(base.character, 1, 9000, frames=1)),
             "chain1100": ("1,100-joint chain", chain_text(base.character, 1100, frames=1))}
    out = []
    for key, (label, text) in cases.items():
        path = folder / f"{key}.bvh"
        path.write_text(text)
        cpu, wall = time.process_time(), time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            code = main(["inspect", str(path)])
        after = f"{time.process_time() - cpu:.2f} s ({time.perf_counter() - wall:.2f} s wall), exit {code}"
        if key == "chain1100":
            cpu, wall = time.process_time(), time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                code = main(["retarget", str(REFERENCE), "--character", str(path), "--out", str(folder / "o.bvh")])
            after += f"; retarget onto it {time.process_time() - cpu:.2f} s, exit {code}"
        out.append((label, BEFORE.get(key, "-"), after))
    return out


def write_section(path: Path, section: str) -> None:
    """Replace the fuzz section of ``path`` (create the file with a heading if missing), keeping the rest."""
    text = path.read_text() if path.exists() else "# Reliability\n"
    if BEGIN in text and END in text:
        before, rest = text.split(BEGIN, 1)
        after = rest.split(END, 1)[1]
        text = before + section + after
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    path.write_text(text)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds before a case counts as a hang")
    parser.add_argument("--report", type=Path, default=REPO / "results" / "reliability.md")
    return parser.parse_args(argv)


if __name__ == "__main__":
    args = parse_args()
    start = time.perf_counter()
    tallies = fuzz(args.cases, args.seed, args.timeout, progress=True)
    seconds = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as tmp:
        times = timings(Base(), Path(tmp))
    section = markdown(tallies, args.cases, args.seed, args.timeout, seconds, times)
    write_section(args.report, section)
    print(section)
