"""Command line: ``python -m core inspect|retarget|generate ...`` (a stable contract).

Every failure the user can cause (unreadable or malformed BVH, unmappable
rig, bad mapping JSON) exits with status 2 and one line on stderr naming the
problem, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .bvh import BvhClip, BvhError, detect_position_modes, motion_to_clip, read_bvh, write_bvh
from .mapping import MappingError, load_mapping, resolve_mapping
from .model import BodyModel
from .pipeline import Generator, Options
from .retarget import retarget
from .search import Settings
from .skeleton import Motion
from .targets import TargetsError, load_targets
from .units import LEG_RANGE_M, UnitGuess, guess_unit

_POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")


def character_model(clip: BvhClip, mapping_path: str | None = None) -> tuple[BodyModel, tuple]:
    """The body model of a BVH character and the channel layout to write it with.

    Root motion is carried by the nearest joint at or above the pelvis with
    position channels; where several have them (a file with position channels
    on every joint), by the nearest one whose channels translate it in some
    frame (|translation| > 1e-9 file units), if any. A file without any gets
    them added to its root.
    """
    sk = clip.skeleton
    mapping = resolve_mapping(sk, load_mapping(mapping_path) if mapping_path else None)
    pelvis = sk.index(mapping["pelvis"])
    channels = list(clip.channels)
    candidates = [j for j in [pelvis, *sk.ancestors(pelvis)] if set(_POSITION_CHANNELS) <= set(channels[j])]
    if len(candidates) > 1:
        moves = (np.abs(clip.to_motion().translations[:, candidates]) > 1e-9).any(axis=(0, 2))
        candidates = [j for j, m in zip(candidates, moves) if m] or candidates
    carrier = candidates[0] if candidates else None
    if carrier is None:
        carrier = ([pelvis, *sk.ancestors(pelvis)])[-1]
        channels[carrier] = _POSITION_CHANNELS + tuple(channels[carrier])
    return BodyModel(sk, mapping, translation_joint=sk.names[carrier]), tuple(channels)


def output_position_modes(clip: BvhClip, channels) -> tuple:
    """Position-channel modes to write ``channels`` (from :func:`character_model`) with:
    the clip's own, and "replace" where ``character_model`` added position channels
    (values = OFFSET + translation, as Blender's importer reads them)."""
    return tuple("replace" if mode is None and set(names) & set(_POSITION_CHANNELS) else mode
                 for mode, names in zip(clip.position_mode, channels))


def _position_summary(clip: BvhClip, mode: str) -> dict:
    """``inspect``'s account of how position channels were read: the mode asked for
    and the joints read each way."""
    out = {"mode": mode}
    for m in ("add", "replace"):
        out[m] = [name for name, got in zip(clip.skeleton.names, clip.position_mode) if got == m]
    return out


def _write_character_bvh(path: str, clip: BvhClip) -> None:
    """Write ``clip``; warn (one line) if reading it back with "auto" would take
    some position channels the other way than they were written."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_bvh(path, clip)
    detected = detect_position_modes(clip.skeleton, clip.channels, clip.values)
    differ = [f"{name} ({mode})" for name, mode, got in zip(clip.skeleton.names, clip.position_mode, detected)
              if mode != got]
    if differ:
        print(f"warning: {path}: read back with --position-channels auto, {len(differ)} joint(s) would take "
              f"their position channels the other way than written ({', '.join(differ[:3])}"
              f"{', ...' if len(differ) > 3 else ''})", file=sys.stderr)


def cmd_inspect(args) -> int:
    clip = read_bvh(args.character, args.position_channels)
    model, _ = character_model(clip, args.mapping)
    info = {"mapping": {r: (model.skeleton.names[j]) for r, j in model.joint.items()}}
    info.update(model.describe())
    info["position_channels"] = _position_summary(clip, args.position_channels)
    print(json.dumps(info, indent=2))
    return 0


def cmd_retarget(args) -> int:
    source_clip = read_bvh(args.source, args.source_position_channels)
    character_clip = read_bvh(args.character, args.position_channels)
    source, _ = character_model(source_clip, args.source_mapping)
    target, channels = character_model(character_clip, args.mapping)
    result = retarget(source_clip.to_motion(), source, target)
    rot, trans = target.to_pose(result.q)
    out = motion_to_clip(Motion(target.skeleton, rot, trans, source_clip.frame_time), channels,
                         output_position_modes(character_clip, channels))
    _write_character_bvh(args.out, out)
    summary = result.error_summary()
    print(f"wrote {args.out}: {len(result.q)} frames, frame time {source_clip.frame_time:g} s, "
          f"scale {result.scale:.4f}")
    print(f"{'link':<16}{'median°':>9}{'p95°':>9}{'max°':>9}")
    for name, s in [*summary["links"].items(), ("all", summary["all"])]:
        print(f"{name:<16}{s['median']:9.3f}{s['p95']:9.3f}{s['max']:9.3f}")
    if args.report:
        Path(args.report).write_text(json.dumps({"scale": result.scale, "direction_error_deg": summary}, indent=2))
    return 0


def cmd_generate(args) -> int:
    start = time.perf_counter()
    if args.unit is not None:
        _positive(str(args.unit), "--unit")
    if args.load is not None and not (math.isfinite(args.load) and args.load >= 0):
        raise ValueError(f"--load must be a mass in kg, finite and >= 0, got {args.load}")
    if not (math.isfinite(args.body_mass) and args.body_mass > 0):
        raise ValueError(f"--body-mass must be a positive mass in kg, finite, got {args.body_mass}")
    character_clip = read_bvh(args.character, args.position_channels)
    character, channels = character_model(character_clip, args.mapping)
    keyframes = load_targets(args.targets)
    unit = UnitGuess.given(args.unit) if args.unit is not None else guess_unit(character.leg_length)
    if not unit.exact:
        print(f"warning: {args.character}: the leg is {character.leg_length:.4g} units long, a human leg "
              f"({LEG_RANGE_M[0]}-{LEG_RANGE_M[1]} m) in {'no known unit' if unit.name == 'unknown' else unit.name}; "
              f"assuming {unit.metres_per_unit:.4g} m per unit ({unit.min_metres_per_unit:.4g}-"
              f"{unit.max_metres_per_unit:.4g}); give --unit", file=sys.stderr)
    reference_q = None
    if args.mu == "zero" and args.reference:
        print("warning: --reference is not used with --mu zero (the paper's baseline sees no reference)",
              file=sys.stderr)
    if args.mu == "estimated":
        if not args.reference:
            raise ValueError("--mu estimated needs --reference")
        reference_clip = read_bvh(args.reference, args.reference_position_channels)
        source, _ = character_model(reference_clip, args.reference_mapping)
        for key in keyframes:
            if key.reference_frame is not None and key.reference_frame >= len(reference_clip.values):
                raise ValueError(f"{args.targets}: keyframe at frame {key.frame}: reference_frame "
                                 f"{key.reference_frame} is out of range (the reference has "
                                 f"{len(reference_clip.values)} frames)")
        reference_q = retarget(reference_clip.to_motion(), source, character).q
    retarget_time = time.perf_counter() - start
    sigma = args.sigma if args.sigma == "estimated" else _positive(args.sigma, "--sigma")
    load = {"mass": args.load, "body_mass": args.body_mass} if args.load else None
    options = Options(mu=args.mu, sigma=sigma, metres_per_unit=unit.metres_per_unit,
                      max_metres_per_unit=None if unit.exact else unit.max_metres_per_unit,
                      settings=Settings(solver=args.solver, load=load))
    generator = Generator(character, keyframes, reference_q, options)
    result = generator.run()
    rot, trans = character.to_pose(result.frames_q)
    out = motion_to_clip(Motion(character.skeleton, rot, trans, character_clip.frame_time), channels,
                         output_position_modes(character_clip, channels))
    _write_character_bvh(args.out, out)
    report = result.report
    report["timings"] = {"retarget": retarget_time, **report["timings"]}
    report["timings"]["total"] = time.perf_counter() - start
    report["metres_per_unit"] = unit.metres_per_unit
    report["unit"] = asdict(unit)
    report["frames"] = {"first": keyframes[0].frame, "last": keyframes[-1].frame, "rows": len(result.frames_q)}
    Path(args.report).parent.mkdir(parents=True, exist_ok=True)
    Path(args.report).write_text(json.dumps(report, indent=2))
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(f"wrote {args.out}: {len(result.frames_q)} frames; max effector error "
          f"{report['max_effector_error_mm']:.3f} mm; {report['timings']['total']:.2f} s")
    return 0


def _positive(text: str, name: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{name} must be a positive number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be positive and finite, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m core", description="DataPose core tools")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("inspect", help="print the role mapping, DOF and parts of a BVH character as JSON")
    p.add_argument("character")
    p.add_argument("--mapping", help="JSON {role: bone} overriding automatic detection")
    _position_option(p, "--position-channels", "the character")
    p.set_defaults(func=cmd_inspect)
    p = sub.add_parser("retarget", help="retarget a BVH clip onto another BVH skeleton")
    p.add_argument("source")
    p.add_argument("--character", required=True, help="BVH whose hierarchy and rest pose are used")
    p.add_argument("--out", required=True)
    p.add_argument("--mapping", help="JSON {role: bone} for the character")
    p.add_argument("--source-mapping", help="JSON {role: bone} for the source")
    p.add_argument("--report", help="also write the error statistics as JSON here")
    _position_option(p, "--position-channels", "the character")
    _position_option(p, "--source-position-channels", "the source")
    p.set_defaults(func=cmd_retarget)
    p = sub.add_parser("generate", help="natural keyframe poses reaching hand/foot targets, interpolated, as BVH")
    p.add_argument("--character", required=True, help="BVH whose hierarchy and rest pose are used")
    p.add_argument("--reference", help="a similar mocap clip (BVH) the rewards are estimated from")
    p.add_argument("--targets", required=True, help="TARGETS.json (keyframes with hand/foot targets)")
    p.add_argument("--out", required=True)
    p.add_argument("--report", required=True)
    p.add_argument("--mu", choices=("estimated", "zero"), default=Options().mu)
    p.add_argument("--sigma", default=Options().sigma, help="'estimated' or a constant σ in radians")
    p.add_argument("--solver", choices=("dp", "qlearning"), default=Settings().solver)
    p.add_argument("--mapping", help="JSON {role: bone} for the character")
    p.add_argument("--reference-mapping", help="JSON {role: bone} for the reference")
    _position_option(p, "--position-channels", "the character")
    _position_option(p, "--reference-position-channels", "the reference")
    p.add_argument("--unit", type=float, help="metres per file unit of the character (default: recognised "
                   "from its leg length: m, cm, mm, inch, foot or CMU units, see core/units.py)")
    p.add_argument("--load", type=float, help="mass (kg) carried at the hands, for balance")
    p.add_argument("--body-mass", type=float, default=70.0, help="the character's mass (kg), with --load")
    p.set_defaults(func=cmd_generate)
    return parser


def _position_option(parser: argparse.ArgumentParser, flag: str, whose: str) -> None:
    parser.add_argument(flag, choices=("auto", "add", "replace"), default="auto",
                        help=f"how position channels of {whose} combine with the OFFSET: added to it, "
                        "replacing it, or auto: detected per joint (default; see core/bvh.py)")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with np.errstate(invalid="ignore"):
            return args.func(args)
    except (BvhError, MappingError, TargetsError, ValueError, OSError, KeyError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"error: {message}", file=sys.stderr)
        return 2
