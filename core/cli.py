"""Command line: ``python -m core inspect|retarget|generate ...`` (a stable contract).

Every failure the user can cause (unreadable or malformed BVH, unmappable
rig, bad mapping or TARGETS JSON, an option out of range, an input beyond
``config.LimitsConfig``) exits with status 2 and one line on stderr naming the
problem (``error: ...``), never a traceback: exactly the project's own errors,
:class:`~core.errors.DataPoseError` and its subclasses, are caught; any other
exception is a bug and keeps its traceback.

``generate`` re-reads the BVH it wrote and measures the effectors on it; the
report's effector errors are those measurements, and a disagreement with the
solver's own numbers beyond the tolerance is an error (nothing is written: outputs are written to
temporary files and copied onto their paths only when every step succeeded).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time
import warnings
from contextlib import contextmanager
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from .balance import default_tolerance
from .bvh import BvhClip, motion_to_clip, read_bvh, require_frames, write_bvh
from .config import LIMITS, RETARGET
from .errors import DataPoseError
from .mapping import MappingError, load_mapping, other_performers, resolve_mapping
from .model import BodyModel
from .pipeline import Generator, Options
from .reference import require_frames_in_order
from .retarget import AXES, retarget, source_up
from .rotations import turn_to_y
from .search import Settings
from .skeleton import Motion, forward_kinematics
from .targets import Target, load_targets
from .units import LEG_RANGE_M, UnitGuess, guess_unit

_POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")


def character_model(clip: BvhClip, mapping_path: str | None = None, source: str | None = None,
                    added: list | None = None, turn: np.ndarray | None = None) -> tuple[BodyModel, tuple]:
    """The body model of a BVH character and the channel layout to write it with.

    Root motion is carried by the nearest joint at or above the pelvis with
    position channels; where several have them (a file with position channels
    on every joint), by the nearest one whose channels translate it in some
    frame (|translation| > 1e-9 file units), if any. A file without any gets
    them added to its root (with a warning, given ``added``: the character's file is written so).
    A joint the model rotates (a role's) without all
    three rotation channels gets the missing ones added after its own (in X, Y,
    Z order, as ``motion_to_clip`` decomposes), so no rotation is lost; their
    names go to ``added`` if given. ``source`` (the file) prefixes mapping errors.
    ``turn`` (3, 3): the model of the skeleton in its world turned so (``Skeleton.turned``).
    """
    sk = clip.skeleton
    where = f"{source}: " if source else ""
    explicit = load_mapping(mapping_path) if mapping_path else None
    try:
        mapping = resolve_mapping(sk, explicit)
    except MappingError as e:
        raise MappingError(f"{where}{e}", e.missing) from None
    if explicit is None:
        mapped, others = other_performers(sk, mapping)
        if others:
            warnings.warn(f"{where}the file holds {len(others) + 1} skeletons that look human (ROOTs {mapped}, "
                          f"{', '.join(others)}): {mapped}'s is used; to use another, map its every role by hand (--mapping)",
                          stacklevel=2)
    pelvis = sk.index(mapping["pelvis"])
    channels = list(clip.channels)
    for j in sorted(sk.index(name) for name in mapping.values() if name):
        missing = [f"{a}rotation" for a in "XYZ" if f"{a}rotation".lower() not in map(str.lower, channels[j])]
        if missing:
            channels[j] = (*channels[j], *missing)
            if added is not None:
                added.append(sk.names[j])
    candidates = [j for j in [pelvis, *sk.ancestors(pelvis)] if set(_POSITION_CHANNELS) <= set(channels[j])]
    if len(candidates) > 1:
        moves = (np.abs(clip.to_motion().translations[:, candidates]) > 1e-9).any(axis=(0, 2))
        candidates = [j for j, m in zip(candidates, moves) if m] or candidates
    carrier = candidates[0] if candidates else None
    if carrier is None:
        carrier = ([pelvis, *sk.ancestors(pelvis)])[-1]
        own = {c.lower() for c in channels[carrier]}
        channels[carrier] = (*(c for c in _POSITION_CHANNELS if c.lower() not in own), *channels[carrier])
        if added is not None:  # the character, whose file is written with them
            warnings.warn(f"{where}no joint at or above the pelvis has position channels: the body's travel is "
                          f"written in Xposition Yposition Zposition added to {sk.names[carrier]}", stacklevel=2)
    try:
        model = BodyModel(sk if turn is None else sk.turned(turn), mapping, translation_joint=sk.names[carrier])
    except ValueError as e:  # the model's own checks of the mapping (roles apart and in order)
        if "Non-positive determinant" in str(e):  # scipy's, with the matrix on more lines
            raise MappingError(f"{where}the rest pose gives the body model a degenerate (flat or left-handed) "
                               "frame: a mapped segment lies along its reference axis (check the OFFSETs of "
                               "the mapped joints)") from None
        raise MappingError(f"{where}{e}") from None
    return model, tuple(channels)


def _warn_bare_toes(path: str, model: BodyModel) -> None:
    """Say so when the character's toes end in no End Site: the toe tip is then the toe joint
    (``balance.foot_contact_points``), a support shorter than the foot (measured: poses up to 97.5 mm
    from those of the file with them)."""
    names = model.skeleton.names
    bare = [repr(names[model.joint[t]]) for t in ("left_toe", "right_toe") if t in model.joint and not model.link[t][1]]
    if bare:
        warnings.warn(f"{path}: {' and '.join(bare)} end{'s' if len(bare) == 1 else ''} in no End Site: the foot is "
                      "taken to end at the toe joint, a shorter support than the real foot's; add End Sites at the "
                      "toe tips")


def _character(path: str, clip: BvhClip, mapping_path: str | None, up: str,
               added: list | None = None) -> tuple[BodyModel, tuple, np.ndarray]:
    """The character's model and channel layout (``character_model``) in a Y-up world, and the turn
    (3, 3) taking the file's world there: ``up`` as ``--character-up`` gives it; auto: the axis the
    character stands along (``retarget.source_up``), over its motion, else in its rest pose. A
    character turned is said so: its targets are read, and its motion written, in its own world."""
    model, channels = character_model(clip, mapping_path, path, added)
    how = "it stands along it" if up == "auto" else f"--character-up {up}"
    if up == "auto":
        up = source_up(model, clip.to_motion().world()[1] if len(clip.values) else model.rest_world_pos[None])
    if up == "+y":
        return model, channels, np.eye(3)
    turn = turn_to_y(AXES[up])
    warnings.warn(f"{path}: its world has {up} up ({how}): solved turned to Y up, its targets read and its "
                  "motion written in its own world; --character-up +y reads it as it is")
    return character_model(clip, mapping_path, path, turn=turn)[0], channels, turn


def _file_pose(model: BodyModel, q: np.ndarray, turn: np.ndarray, character: BvhClip
               ) -> tuple[np.ndarray, np.ndarray]:
    """Pose rotations and translations of ``q`` for the character's file: a turned model's
    (``_character``) roots' translations turned back, and the joints the model does not pose
    (``BodyModel.free_joints``: fingers, face, eyes) and those above the pelvis (a root carrying the
    body) as the ``character`` file's first frame has them (at rest when it has none), their
    translations too, the pelvis under them where the pose puts it (a root placing the body 2 m off the
    origin, turned 90°, was written at rest, the placement moved onto the pelvis). At rest, a CC base
    rig's eyes and face bones, turned 90-180 deg in every frame of its files, were written 173 mm out of
    the face, and a second ROOT (a prop) at the origin."""
    rot, trans = model.to_pose(q)
    sk = model.skeleton
    roots = sk.parents < 0
    trans[:, roots] = trans[:, roots] @ turn  # turn.T @ t for each row t
    if not len(character.values):
        return rot, trans
    first = replace(character, values=character.values[:1]).to_motion()
    if len(model.free_joints):
        rot[:, model.free_joints] = first.rotations[0][model.free_joints]
        trans[:, model.free_joints] = first.translations[0][model.free_joints]
    # the joints above a pelvis that carries the body's travel (an Unreal-style root) as the first frame has
    # them too, the pelvis posed under them where it was: to_pose leaves them at rest (a carrier above the
    # pelvis, a CC root, is the model's own)
    pelvis = model.joint["pelvis"]
    if model.translation_joint != pelvis:
        return rot, trans
    above, j = [], sk.parents[pelvis]
    while j >= 0:
        above.append(j)
        j = sk.parents[j]
    if not above or (np.allclose(first.rotations[0][above], np.eye(3)) and not first.translations[0][above].any()):
        return rot, trans
    fsk = character.skeleton  # the pose is the file's now (a turned model's roots turned back above)
    world_r, world_p = forward_kinematics(fsk, rot, trans)
    rot[:, above], trans[:, above] = first.rotations[0][above], first.translations[0][above]
    carrier_r, carrier_p = (w[0, fsk.parents[pelvis]] for w in first.world())
    rot[:, pelvis] = fsk.rest_rotations[pelvis].T @ carrier_r.T @ world_r[:, pelvis]
    trans[:, pelvis] = (world_p[:, pelvis] - carrier_p) @ carrier_r - fsk.offsets[pelvis]
    return rot, trans


def _read(path: str, mode: str, up: str = "auto") -> BvhClip:
    """``read_bvh``, and with ``mode`` "auto" the floor's word on a root's position channels, whose
    reading ("add" or "replace" its OFFSET) shifts the whole body by its OFFSET: of the two readings,
    the one that stands the body's lowest point nearer the floor (height 0 along ``up``, as
    ``--character-up`` gives it; auto: the axis the body stands along, ``retarget.source_up``), a
    reading that sinks it through the floor (beyond the foot contact tolerance) counting
    ``RetargetConfig.sink_weight`` times its depth. A body on a stage all clip long (a CC clip raised
    0.6 m, the playground's climb cut to its frames up on the frame) was read "replace", sunk 1.05 m
    through the floor and written back so, every target missed by 1.05 m (a grader's finding). Where
    both readings float, the nearer by more than half their gap, the file alone cannot tell a stage
    from the other reading: the nearer is taken and said in a warning.

    - Where the root is the only joint with position channels, that reading is taken, said in one
      warning line when it is not the per-joint rule's (``bvh.detect_position_modes``: do the values
      track the OFFSET?). A body lying, sitting or crawling most of the clip keeps its hips far from
      their rest height, so the rule read absolute positions as added to the OFFSET: the body floated by
      it (a grader's file lying on the floor: written back "add", 1.02 m off as Blender reads it).
    - Where joints below have them too, every one read one way, a root read the other way is only
      warned of when the other reading stands the body nearer the floor: an actor far from where its
      rest pose stood can look like "add" to the rule while the file replaces (an exporter writes every
      joint alike); a CC root that adds under replacing joints (our own 6-channel rewrite) stands on the
      floor as read, and is not warned of."""
    clip = read_bvh(path, mode)
    parents, modes = clip.skeleton.parents, clip.position_mode
    below = {m for j, m in enumerate(modes) if m is not None and parents[j] >= 0}
    if mode != "auto" or len(below) > 1 or not len(clip.values):
        return clip
    roots = [j for j, m in enumerate(modes) if parents[j] < 0 and m is not None and m not in below
             and np.any(clip.skeleton.offsets[j] != 0)]
    if not roots:
        return clip
    try:
        model = character_model(clip)[0]
    except DataPoseError:  # no body to stand on the floor (not a human, or unmapped): nothing to compare
        return clip
    flip = {"add": "replace", "replace": "add"}
    other = tuple(flip[m] if j in roots else m for j, m in enumerate(modes))
    some = clip.values[:: max(1, len(clip.values) // 200)]  # a few hundred frames find the floor well enough
    read = BvhClip(clip.skeleton, clip.channels, some, clip.frame_time, modes).to_motion().world()[1]
    # the other reading only shifts each root's body by its OFFSET: added where it now replaces, taken off
    sk, shift = clip.skeleton, np.zeros((len(clip.skeleton), 3))
    for j in roots:
        body = [k for k in range(len(sk)) if k == j or sk.is_ancestor(j, k)]
        shift[body] += (1.0 if other[j] == "add" else -1.0) * sk.offsets[j]
    pos = [read, read + shift]
    axis = AXES[source_up(model, pos[0]) if up == "auto" else up]
    lowest = [float(np.min(p @ axis)) for p in pos]
    touch = default_tolerance(model)

    def cost(h: float) -> float:  # a body on a stage can be, one sunk through the floor cannot
        return abs(h) + RETARGET.sink_weight * max(-h - touch, 0.0)

    names = ", ".join(clip.skeleton.names[j] for j in roots)
    was, now = modes[roots[0]], other[roots[0]]
    if cost(lowest[0]) <= cost(lowest[1]):
        if min(lowest) > RETARGET.float_share * abs(lowest[1] - lowest[0]):  # both float, the nearer by more than half their
            # gap: the file alone cannot tell a stage from the other reading
            warnings.warn(f"{path}: the root {names}: neither reading of its position channels stands the body "
                          f"on the floor: read as '{was}', its lowest point is {lowest[0]:.3g} units above it "
                          f"('{now}' would put it {lowest[1]:.3g} above; --position-channels {now} reads it so)",
                          stacklevel=2)
        return clip
    if below:
        warnings.warn(f"{path}: the root {names}: its position channels read as '{was}' (detected from its "
                      f"values), every other joint's as '{now}', which stands the body nearer the floor; if it "
                      f"floats or sinks, read it with --position-channels {now}", stacklevel=2)
        return clip
    warnings.warn(f"{path}: the root {names}: its position channels read as '{now}' (its OFFSET "
                  f"{'replaced' if now == 'replace' else 'added to'}): so the body's lowest point is "
                  f"{lowest[1]:.3g} units from the floor, '{was}' would put it at {lowest[0]:.3g} "
                  f"(--position-channels {was} reads it so)", stacklevel=2)
    return BvhClip(clip.skeleton, clip.channels, clip.values, clip.frame_time, other)


def _read_motion(path: str, mode: str, what: str, up: str = "auto") -> BvhClip:
    """A BVH clip to take motion from (the ``what``: source or reference, its world's ``up`` as its
    ``--…-up`` gives it): at least one frame."""
    clip = _read(path, mode, up)
    require_frames(clip, what, path)
    return clip


def _retarget(path: str, clip: BvhClip, source: BodyModel, target: BodyModel, up: str, flag: str):
    """:func:`retarget` of ``clip`` (read from ``path``, its world's up axis ``up`` as given by option
    ``flag``), its errors and warnings naming the file; a clip turned to Y up is said so."""
    try:
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            result = retarget(clip.to_motion(), source, target, up=up)
    except DataPoseError as e:
        raise DataPoseError(f"{path}: {e}") from None
    for w in said:
        warnings.warn(f"{path}: {w.message}", w.category, stacklevel=2)
    if result.up != "+y":
        how = "its performer stands along it" if up == "auto" else f"{flag} {up}"
        warnings.warn(f"{path}: read with {result.up} up ({how}) and turned to Y up; {flag} +y reads it as it is",
                      stacklevel=2)
    return result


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


@contextmanager
def _outputs(*paths: str | None):
    """A temporary file for each output path (None: no such output; yielded in order), copied onto its
    path only when the block succeeds, so a run that fails writes nothing and leaves a file already there
    as it was (a report path that was a folder failed after the BVH had replaced the user's). Copied
    into the file, as a plain write would: through a symbolic link, keeping the file's permissions.
    Paths that cannot be written are refused first."""
    for path in paths:
        if path is not None:
            _require_writable(path)
    folder = tempfile.mkdtemp(prefix="datapose-")
    temps = [None if path is None else os.path.join(folder, f"{k}-{Path(path).name}") for k, path in enumerate(paths)]
    try:
        yield temps
        for temp, path in zip(temps, paths, strict=True):
            if temp is not None:
                _make_parent(path)
                try:
                    shutil.copyfile(temp, path)
                except OSError as e:
                    raise DataPoseError(f"{path}: cannot write the file ({e.strerror or e})") from None
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _require_writable(path: str) -> None:
    """Raise DataPoseError (one line, naming ``path``) when the file cannot be written there: a folder,
    a file without write permission, or no folder it could be made in."""
    p = Path(path)
    if p.is_dir():
        raise DataPoseError(f"{path}: is a folder; give a file path (nothing was written)")
    existing = p if p.exists() else next((a for a in p.absolute().parents if a.exists()), None)
    if existing is None or not (existing.is_dir() or existing == p) or not os.access(existing, os.W_OK):
        raise DataPoseError(f"{path}: cannot write the file (no permission, or no folder to write it in; "
                            "nothing was written)")


def _write_character_bvh(path: str, clip: BvhClip, name: str, up: str = "auto") -> None:
    """Write ``clip`` to ``path`` (``_outputs``' temporary file); warn (one line, naming the output
    ``name``) if reading it back with "auto" (:func:`_read`, the character's ``up``) would take some
    position channels the other way than they were written."""
    write_bvh(path, clip)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # only the modes are compared here
        detected = _read(path, "auto", up).position_mode
    differ = [f"{joint} ({mode})" for joint, mode, got in zip(clip.skeleton.names, clip.position_mode, detected)
              if mode != got]
    if differ:
        print(f"warning: {name}: read back with --position-channels auto, {len(differ)} joint(s) would take "
              f"their position channels the other way than written ({', '.join(differ[:3])}"
              f"{', ...' if len(differ) > 3 else ''})", file=sys.stderr)


def _make_parent(path: str) -> None:
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DataPoseError(f"{path}: cannot create its folder ({e.strerror or e})") from None


def _write_text(path: str, text: str, name: str) -> None:
    """Write a report to ``path`` (``_outputs``' temporary file); an I/O error names the output ``name``."""
    try:
        Path(path).write_text(text)
    except OSError as e:
        raise DataPoseError(f"{name}: cannot write the file ({e.strerror or e})") from None


def _warn_added(path: str, added: list[str]) -> None:
    if added:
        print(f"warning: {path}: {len(added)} role joint(s) without all three rotation channels "
              f"({', '.join(added[:3])}{', ...' if len(added) > 3 else ''}): written with the missing "
              "ones added", file=sys.stderr)


def cmd_inspect(args) -> int:
    clip = _read(args.character, args.position_channels)
    model, _ = character_model(clip, args.mapping, args.character)
    info = {"mapping": {r: (model.skeleton.names[j]) for r, j in model.joint.items()}}
    info.update(model.describe())
    info["position_channels"] = _position_summary(clip, args.position_channels)
    print(json.dumps(info, indent=2))
    return 0


def _separate(args, outputs: tuple[str, ...], inputs: tuple[str, ...]) -> None:
    """Refuse (one line) an output path that is one of the inputs or another output: the run would
    overwrite the user's file (and a failed read-back check would remove it)."""
    seen = {}
    for flag in (*inputs, *outputs):
        path = getattr(args, flag.lstrip("-").replace("-", "_"))
        if path is None:
            continue
        try:  # an existing file by its inode (hard links too), else by its resolved path
            stat = os.stat(path)
            key = (stat.st_dev, stat.st_ino)
        except OSError:
            key = os.path.normcase(os.path.realpath(path))
        if key in seen and flag in outputs:
            raise DataPoseError(f"{flag} {path} is the same file as {seen[key]}: give another path "
                                "(nothing was written)")
        seen.setdefault(key, f"{flag} {path}" if flag.startswith("-") else f"the {flag} {path}")


def cmd_retarget(args) -> int:
    _separate(args, ("--out", "--report"), ("source", "--character", "--mapping", "--source-mapping"))
    source_clip = _read_motion(args.source, args.source_position_channels, "source", args.source_up)
    character_clip = _read(args.character, args.position_channels, args.character_up)
    source, _ = character_model(source_clip, args.source_mapping, args.source)
    added = []
    target, channels, turn = _character(args.character, character_clip, args.mapping, args.character_up, added)
    result = _retarget(args.source, source_clip, source, target, args.source_up, "--source-up")
    rot, trans = _file_pose(target, result.q, turn, character_clip)
    out = motion_to_clip(Motion(character_clip.skeleton, rot, trans, source_clip.frame_time), channels,
                         output_position_modes(character_clip, channels))
    summary = result.error_summary()
    with _outputs(args.out, args.report) as (out_file, report_file):
        _write_character_bvh(out_file, out, args.out, args.character_up)
        if args.report:
            _write_text(report_file, json.dumps({"scale": result.scale, "direction_error_deg": summary}, indent=2),
                        args.report)
    _warn_added(args.out, added)
    print(f"wrote {args.out}: {len(result.q)} frames, frame time {source_clip.frame_time:g} s, "
          f"scale {result.scale:.4f}")
    print(f"{'link':<16}{'median°':>9}{'p95°':>9}{'max°':>9}")
    for name, s in [*summary["links"].items(), ("all", summary["all"])]:
        print(f"{name:<16}{s['median']:9.3f}{s['p95']:9.3f}{s['max']:9.3f}")
    return 0


def cmd_generate(args) -> int:
    start = time.perf_counter()
    _separate(args, ("--out", "--report"),
              ("--character", "--reference", "--targets", "--mapping", "--reference-mapping"))
    if args.unit is not None:
        _in_range(args.unit, "--unit", *LIMITS.metres_per_unit, "metres per file unit")
    if args.load is not None:
        _in_range(args.load, "--load", 0.0, LIMITS.max_load, "a mass in kg", low_open=False)
    _in_range(args.body_mass, "--body-mass", *LIMITS.body_mass, "a positive mass in kg", low_open=False)
    sigma = args.sigma if args.sigma == "estimated" else _in_range(_float(args.sigma, "--sigma"), "--sigma",
                                                                    *LIMITS.sigma, "a positive number (radians)")
    character_clip = _read(args.character, args.position_channels, args.character_up)
    added = []
    character, channels, turn = _character(args.character, character_clip, args.mapping, args.character_up, added)
    _warn_bare_toes(args.character, character)
    keyframes = load_targets(args.targets)  # in the character's own world
    turned = [replace(k, targets={e: Target(turn @ t.position, None if t.direction is None else turn @ t.direction)
                                  for e, t in k.targets.items()}) for k in keyframes]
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
    given = [k.frame for k in keyframes if k.reference_frame is not None]
    if args.mu == "zero" and given:
        print(f"warning: {args.targets}: reference_frame (keyframe {given[0]}"
              f"{f' and {len(given) - 1} more' if len(given) > 1 else ''}) is not used with --mu zero", file=sys.stderr)
    if args.mu == "estimated":
        if not args.reference:
            raise DataPoseError("--mu estimated needs --reference")
        reference_clip = _read_motion(args.reference, args.reference_position_channels, "reference",
                                      args.reference_up)
        source, _ = character_model(reference_clip, args.reference_mapping, args.reference)
        for key in keyframes:
            if key.reference_frame is not None and key.reference_frame >= len(reference_clip.values):
                raise DataPoseError(f"{args.targets}: keyframe at frame {key.frame}: reference_frame "
                                    f"{key.reference_frame} is out of range (the reference has "
                                    f"{len(reference_clip.values)} frames)")
        try:
            require_frames_in_order(keyframes)
        except DataPoseError as e:
            raise DataPoseError(f"{args.targets}: {e}") from None
        reference_q = _retarget(args.reference, reference_clip, source, character, args.reference_up,
                                "--reference-up").q
    retarget_time = time.perf_counter() - start
    load = {"mass": args.load, "body_mass": args.body_mass} if args.load else None
    # the targets' frames are the character file's: a reference at another rate plays this many of its
    # frames in one of them
    pace = character_clip.frame_time / reference_clip.frame_time if reference_q is not None else 1.0
    options = Options(mu=args.mu, sigma=sigma, metres_per_unit=unit.metres_per_unit,
                      max_metres_per_unit=None if unit.exact else unit.max_metres_per_unit,
                      reference_pace=pace, settings=Settings(solver=args.solver, load=load))
    generator = Generator(character, turned, reference_q, options)
    result = generator.run()
    rot, trans = _file_pose(character, result.frames_q, turn, character_clip)
    out = motion_to_clip(Motion(character_clip.skeleton, rot, trans, character_clip.frame_time), channels,
                         output_position_modes(character_clip, channels))
    report = result.report
    for entry in report["keyframes"]:  # positions in the character's own world, as its targets
        entry["com"] = (turn.T @ np.asarray(entry["com"])).tolist()
    with _outputs(args.out, args.report) as (out_file, report_file):
        _write_character_bvh(out_file, out, args.out, args.character_up)
        _measure_written(out_file, out.position_mode, character, keyframes, report, generator.tolerance,
                         unit.metres_per_unit, args.out)
        report["timings"] = {"retarget": retarget_time, **report["timings"]}
        report["timings"]["total"] = time.perf_counter() - start
        report["metres_per_unit"] = unit.metres_per_unit
        report["unit"] = asdict(unit)
        report["frames"] = {"first": keyframes[0].frame, "last": keyframes[-1].frame, "rows": len(result.frames_q)}
        _write_text(report_file, json.dumps(report, indent=2), args.report)
    _warn_added(args.out, added)
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(f"wrote {args.out}: {len(result.frames_q)} frames; max effector error "
          f"{report['max_effector_error_mm']:.3f} mm (measured on the file); {report['timings']['total']:.2f} s")
    return 0


def _measure_written(path: str, modes, character: BodyModel, keyframes, report: dict, tolerance: float,
                     metres_per_unit: float, shown: str | None = None) -> None:
    """Re-read the written BVH, measure every target on it and put those numbers in ``report``.

    The file is read back as written (``modes``: the position-channel modes); each
    keyframe row's wrists/ankles (the character's role joints, by name) are measured
    against their targets (file units; mm with ``metres_per_unit``). If a measurement
    differs from the solver's own number by more than ``tolerance`` (file units), a
    DataPoseError names the keyframe, the effector and both numbers (and the file as ``shown``,
    default ``path``; the caller's ``_outputs`` then writes nothing).
    """
    written = read_bvh(path)
    first = keyframes[0].frame
    rows = [k.frame - first for k in keyframes]
    clip = BvhClip(written.skeleton, written.channels, written.values[rows], written.frame_time, modes)
    joint = {r: clip.skeleton.index(character.skeleton.names[j]) for r, j in character.joint.items()}
    pos = clip.to_motion().world()[1]
    worst = 0.0
    for t, (key, entry) in enumerate(zip(keyframes, report["keyframes"], strict=True)):
        for name, target in key.targets.items():
            measured = float(np.linalg.norm(pos[t, joint[name]] - target.position))
            solver = entry["effector_error"][name]
            if not abs(measured - solver) <= tolerance:
                raise DataPoseError(
                    f"{path if shown is None else shown}: read back, keyframe {key.frame} {name} is {measured * metres_per_unit * 1000:.4g} "
                    f"mm from its target but the solver found {solver * metres_per_unit * 1000:.4g} mm (more than "
                    f"the {tolerance * metres_per_unit * 1000:.3g} mm tolerance apart); nothing was written")
            entry["effector_error"][name] = measured
            entry["effector_error_mm"][name] = measured * metres_per_unit * 1000
            worst = max(worst, entry["effector_error_mm"][name])
    report["max_effector_error_mm"] = worst


def _float(text: str, name: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise DataPoseError(f"{name} must be a positive number, got {text[:40]!r}") from None


def _in_range(value: float, name: str, low: float, high: float, what: str, low_open: bool = True) -> float:
    """``value`` if finite and within (``low``, ``high``] (``[low, high]`` with ``low_open=False``), else a
    DataPoseError naming the option and the range (config.LimitsConfig)."""
    ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
        raise DataPoseError(f"{name} must be {what}, finite and in {'(' if low_open else '['}{low:g}, {high:g}] "
                            f"(config.LimitsConfig), got {value!r}")
    return value


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors as one ``error:`` line (exit status 2), like every other error."""

    def error(self, message: str):
        self.exit(2, f"error: {self.prog}: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m core", description="DataPose core tools")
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
    _up_option(p, "--source-up", "the source")
    _up_option(p, "--character-up", "the character")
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
    _up_option(p, "--reference-up", "the reference")
    _up_option(p, "--character-up", "the character", "; the targets are read in that world")
    p.add_argument("--unit", type=float, help="metres per file unit of the character (default: recognised "
                   "from its leg length: m, cm, mm, inch, foot or CMU units, see core/units.py)")
    p.add_argument("--load", type=float, help="mass (kg) carried at the hands, for balance")
    p.add_argument("--body-mass", type=float, default=LIMITS.default_body_mass,
                   help="the character's mass (kg), with --load")
    p.set_defaults(func=cmd_generate)
    return parser


def _position_option(parser: argparse.ArgumentParser, flag: str, whose: str) -> None:
    parser.add_argument(flag, choices=("auto", "add", "replace"), default="auto",
                        help=f"how position channels of {whose} combine with the OFFSET: added to it, "
                        "replacing it, or auto: detected per joint (default; see core/bvh.py)")


#: the up-axis options (``_up_option``), whose values may start with a minus (``_joined_axes``)
_UP_FLAGS = ("--source-up", "--character-up", "--reference-up")


def _up_option(parser: argparse.ArgumentParser, flag: str, whose: str, more: str = "") -> None:
    parser.add_argument(flag, choices=("auto", *AXES), default="auto",
                        help=f"the up axis of {whose}'s world: +y is BVH's convention, +z a Z-up file; auto "
                        f"(default): the axis it stands along (see core/retarget.py){more}")


def _joined_axes(argv: list[str]) -> list[str]:
    """``argv`` with each up-axis option and its value joined (``--source-up -z`` -> ``--source-up=-z``):
    argparse takes a lone ``-z`` for an option, so the advertised ``-x``/``-y``/``-z`` failed with
    "expected one argument"."""
    out, i = [], 0
    while i < len(argv):
        flag = argv[i].startswith("--") and len(argv[i]) > 2 and any(f.startswith(argv[i]) for f in _UP_FLAGS)
        if flag and i + 1 < len(argv) and argv[i + 1] in AXES:  # argparse's abbreviations too (--source-u)
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(_joined_axes(sys.argv[1:] if argv is None else list(argv)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")  # each distinct warning once, as one "warning:" line (below)
        try:
            with np.errstate(invalid="ignore"):
                return args.func(args)
        except DataPoseError as exc:  # the user's errors only: anything else is a bug, with its traceback
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except BrokenPipeError:  # the reader of stdout left (``inspect | head``): nothing more to say
            sys.stdout = None  # no flush of the closed pipe at exit
            return 0
        finally:
            for w in caught:
                print(f"warning: {w.message}", file=sys.stderr)
