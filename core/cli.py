"""Command line: ``python -m core inspect|retarget|generate ...`` (a stable contract).

Every failure the user can cause (unreadable or malformed BVH, unmappable
rig, bad mapping JSON) exits with status 2 and one line on stderr naming the
problem, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from .bvh import BvhClip, BvhError, motion_to_clip, read_bvh, write_bvh
from .mapping import MappingError, load_mapping, resolve_mapping
from .model import BodyModel
from .pipeline import Generator, Options
from .retarget import retarget
from .search import Settings
from .skeleton import Motion
from .targets import TargetsError, load_targets

_POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")


def character_model(clip: BvhClip, mapping_path: str | None = None) -> tuple[BodyModel, tuple]:
    """The body model of a BVH character and the channel layout to write it with.

    Root motion is carried by the nearest joint at or above the pelvis with
    position channels; a file without any gets them added to its root.
    """
    sk = clip.skeleton
    mapping = resolve_mapping(sk, load_mapping(mapping_path) if mapping_path else None)
    pelvis = sk.index(mapping["pelvis"])
    channels = list(clip.channels)
    carrier = next((j for j in [pelvis, *sk.ancestors(pelvis)]
                    if set(_POSITION_CHANNELS) <= set(channels[j])), None)
    if carrier is None:
        carrier = ([pelvis, *sk.ancestors(pelvis)])[-1]
        channels[carrier] = _POSITION_CHANNELS + tuple(channels[carrier])
    return BodyModel(sk, mapping, translation_joint=sk.names[carrier]), tuple(channels)


def cmd_inspect(args) -> int:
    clip = read_bvh(args.character)
    model, _ = character_model(clip, args.mapping)
    info = {"mapping": {r: (model.skeleton.names[j]) for r, j in model.joint.items()}}
    info.update(model.describe())
    print(json.dumps(info, indent=2))
    return 0


def cmd_retarget(args) -> int:
    source_clip, character_clip = read_bvh(args.source), read_bvh(args.character)
    source, _ = character_model(source_clip, args.source_mapping)
    target, channels = character_model(character_clip, args.mapping)
    result = retarget(source_clip.to_motion(), source, target)
    rot, trans = target.to_pose(result.q)
    out = motion_to_clip(Motion(target.skeleton, rot, trans, source_clip.frame_time), channels)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_bvh(args.out, out)
    summary = result.error_summary()
    print(f"wrote {args.out}: {len(result.q)} frames, frame time {source_clip.frame_time:g} s, "
          f"scale {result.scale:.4f}")
    print(f"{'link':<16}{'median°':>9}{'p95°':>9}{'max°':>9}")
    for name, s in [*summary["links"].items(), ("all", summary["all"])]:
        print(f"{name:<16}{s['median']:9.3f}{s['p95']:9.3f}{s['max']:9.3f}")
    if args.report:
        Path(args.report).write_text(json.dumps({"scale": result.scale, "direction_error_deg": summary}, indent=2))
    return 0


#: assumed adult hip-to-ankle length (metres), to guess a BVH's unit when --unit is not given
_LEG_LENGTH_M = 0.85


def cmd_generate(args) -> int:
    start = time.perf_counter()
    character_clip = read_bvh(args.character)
    character, channels = character_model(character_clip, args.mapping)
    keyframes = load_targets(args.targets)
    if args.unit is not None:
        _positive(str(args.unit), "--unit")
    if args.load is not None and args.load < 0:
        raise ValueError(f"--load must be a mass in kg >= 0, got {args.load}")
    if args.body_mass <= 0:
        raise ValueError(f"--body-mass must be a positive mass in kg, got {args.body_mass}")
    reference_q = None
    if args.mu == "zero" and args.reference:
        print("warning: --reference is not used with --mu zero (the paper's baseline sees no reference)",
              file=sys.stderr)
    if args.mu == "estimated":
        if not args.reference:
            raise ValueError("--mu estimated needs --reference")
        reference_clip = read_bvh(args.reference)
        source, _ = character_model(reference_clip, args.reference_mapping)
        for key in keyframes:
            if key.reference_frame is not None and key.reference_frame >= len(reference_clip.values):
                raise ValueError(f"{args.targets}: keyframe at frame {key.frame}: reference_frame "
                                 f"{key.reference_frame} is out of range (the reference has "
                                 f"{len(reference_clip.values)} frames)")
        reference_q = retarget(reference_clip.to_motion(), source, character).q
    retarget_time = time.perf_counter() - start
    sigma = args.sigma if args.sigma == "estimated" else _positive(args.sigma, "--sigma")
    unit = args.unit if args.unit is not None else _LEG_LENGTH_M / character.leg_length
    load = {"mass": args.load, "body_mass": args.body_mass} if args.load else None
    options = Options(mu=args.mu, sigma=sigma, metres_per_unit=unit, settings=Settings(solver=args.solver, load=load))
    generator = Generator(character, keyframes, reference_q, options)
    result = generator.run()
    rot, trans = character.to_pose(result.frames_q)
    out = motion_to_clip(Motion(character.skeleton, rot, trans, character_clip.frame_time), channels)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_bvh(args.out, out)
    report = result.report
    report["timings"] = {"retarget": retarget_time, **report["timings"]}
    report["timings"]["total"] = time.perf_counter() - start
    report["metres_per_unit"] = unit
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
    if not value > 0:
        raise ValueError(f"{name} must be positive, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m core", description="DataPose core tools")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("inspect", help="print the role mapping, DOF and parts of a BVH character as JSON")
    p.add_argument("character")
    p.add_argument("--mapping", help="JSON {role: bone} overriding automatic detection")
    p.set_defaults(func=cmd_inspect)
    p = sub.add_parser("retarget", help="retarget a BVH clip onto another BVH skeleton")
    p.add_argument("source")
    p.add_argument("--character", required=True, help="BVH whose hierarchy and rest pose are used")
    p.add_argument("--out", required=True)
    p.add_argument("--mapping", help="JSON {role: bone} for the character")
    p.add_argument("--source-mapping", help="JSON {role: bone} for the source")
    p.add_argument("--report", help="also write the error statistics as JSON here")
    p.set_defaults(func=cmd_retarget)
    p = sub.add_parser("generate", help="natural keyframe poses reaching hand/foot targets, interpolated, as BVH")
    p.add_argument("--character", required=True, help="BVH whose hierarchy and rest pose are used")
    p.add_argument("--reference", help="a similar mocap clip (BVH) the rewards are estimated from")
    p.add_argument("--targets", required=True, help="TARGETS.json (keyframes with hand/foot targets)")
    p.add_argument("--out", required=True)
    p.add_argument("--report", required=True)
    p.add_argument("--mu", choices=("estimated", "zero"), default="estimated")
    p.add_argument("--sigma", default="estimated", help="'estimated' or a constant σ in radians")
    p.add_argument("--solver", choices=("dp", "qlearning"), default="dp")
    p.add_argument("--mapping", help="JSON {role: bone} for the character")
    p.add_argument("--reference-mapping", help="JSON {role: bone} for the reference")
    p.add_argument("--unit", type=float, help="metres per file unit of the character (default: guessed from "
                   f"its leg length, taken as {_LEG_LENGTH_M} m)")
    p.add_argument("--load", type=float, help="mass (kg) carried at the hands, for balance")
    p.add_argument("--body-mass", type=float, default=70.0, help="the character's mass (kg), with --load")
    p.set_defaults(func=cmd_generate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with np.errstate(invalid="ignore"):
            return args.func(args)
    except (BvhError, MappingError, TargetsError, ValueError, OSError, KeyError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"error: {message}", file=sys.stderr)
        return 2
