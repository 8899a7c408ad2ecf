"""Rig builders for the add-on tests (real bpy, no mocks): import with ``from . import rigs``.

Each builder leaves one armature active in the current scene, with the
user's own blocking (an action keyed at a few frames), ready for
``bpy.ops.datapose.auto_map``. Nothing here registers DataPose or enables
Rigify: the caller does (the ``addon`` and ``metarig`` fixtures of
``conftest``).

- Rigify's human metarig (``conftest.metarig``) keeps its own names; its
  blocking is ``test_addon_metarig.key_user_action`` (3 keyframes: 1, 15,
  30; elbows bent, the trunk bending forward). :func:`metarig_turned` turns
  and moves it, :func:`metarig_cm_scene` makes it a centimetre rig in a
  centimetre scene (``test_addon_reach.to_centimetres``), :func:`metarig_ik`
  makes it a hand-made IK rig (IK constraints with and without poles, a
  Copy Rotation, a foot parented to its IK control, a hand that is its own
  IK target), :func:`metarig_hinged` gives it Limit Rotation hinges,
  :func:`metarig_travelling` moves, turns and scales it over time (its own object
  transform keyed, or an animated parent), and :func:`rigify_generated` generates the Rigify control
  rig from it.
- :func:`cmu_rig` is a character made from a CMU BVH (115_10) imported with
  Blender's importer, its bones renamed to Mixamo or Unreal (UE mannequin)
  names (the CMU joints neither naming has are removed in edit mode), in a
  few variants of how such rigs come into Blender (centimetre bones with the
  object scaled 0.01; FBX's Y-up bones inside an object turned +90° about
  X; a ``root`` bone; an A-pose rest). Its blocking is the mocap's own
  posture at :data:`CMU_FRAMES`, re-keyed on the edited rig so every bone
  has the same world orientation as in the clip (and the hips the same
  world position): the pose is the clip's whatever the rest pose, units or
  object transform, so every variant is posed the same in the world.
"""

from __future__ import annotations

import math

from .test_addon_metarig import key_user_action
from .test_addon_reach import to_centimetres

UNIT = 0.056444  # metres per CMU unit
CHARACTER = "cmu_115_10_pickup_box_bend_waist_30fps.bvh"
#: the user's keyframes on CMU-made rigs: 115_10 standing, reaching lowest, holding high, standing again
#: (Blender frames; the BVH importer starts the clip at frame 1)
CMU_FRAMES = (1, 22, 49, 85)
#: CMU joints neither Mixamo nor the UE mannequin has (removed; their children go to their parents)
CMU_EXTRA = ("LHipJoint", "RHipJoint", "Neck1")

_CMU_CENTRE = {"Hips": ("Hips", "pelvis"), "LowerBack": ("Spine", "spine_01"), "Spine": ("Spine1", "spine_02"),
               "Spine1": ("Spine2", "spine_03"), "Neck": ("Neck", "neck_01"), "Head": ("Head", "head")}
_CMU_SIDE = {"Shoulder": ("Shoulder", "clavicle"), "Arm": ("Arm", "upperarm"), "ForeArm": ("ForeArm", "lowerarm"),
             "Hand": ("Hand", "hand"), "FingerBase": ("HandIndex1", "index_metacarpal"),
             "HandIndex1": ("HandIndex2", "index_01"), "Thumb": ("HandThumb1", "thumb_01"),
             "UpLeg": ("UpLeg", "thigh"), "Leg": ("Leg", "calf"), "Foot": ("Foot", "foot"),
             "ToeBase": ("ToeBase", "ball")}


def _names(naming: str) -> dict:
    """CMU joint -> bone name in ``naming`` ("mixamo" or "unreal")."""
    i = {"mixamo": 0, "unreal": 1}[naming]
    out = {}
    for cmu, names in _CMU_CENTRE.items():
        out[cmu] = "mixamorig:" + names[0] if i == 0 else names[1]
    for side, word in (("l", "Left"), ("r", "Right")):
        for part, names in _CMU_SIDE.items():
            cmu = f"{side.upper()}Thumb" if part == "Thumb" else f"{word}{part}"
            out[cmu] = f"mixamorig:{word}{names[0]}" if i == 0 else f"{names[1]}_{side}"
    return out


MIXAMO = _names("mixamo")
UNREAL = _names("unreal")
#: a finger bone of each naming (for the kept-finger-animation checks)
FINGER = {"mixamo": "mixamorig:LeftHandThumb1", "unreal": "thumb_01_l", "metarig": "f_index.01.L",
          "basic": "breast.L"}  # the basic human metarig has no fingers: another bone no role maps
#: the bones that deform a Rigify-generated rig's hands and feet
RIGIFY_DEFORM = {"left_hand": "DEF-hand.L", "right_hand": "DEF-hand.R",
                 "left_foot": "DEF-foot.L", "right_foot": "DEF-foot.R"}


# --- the metarig ---------------------------------------------------------------------------------

def metarig_blocking(bpy, ob):
    """The metarig's blocking (``test_addon_metarig.key_user_action``); returns the user's action."""
    bpy.context.view_layer.objects.active = ob
    return key_user_action(bpy, ob)


def metarig_unread_constraint(bpy, ob, kind: str):
    """The metarig with a constraint or driver the body model does not read, then blocked: "damped"
    (a Damped Track on ``upper_arm.R`` towards an empty, influence 0.5), "driver" (``spine.002``'s X
    rotation driven by the frame, ``0.3 * sin(frame / 5)``), "copy" (``forearm.L`` copying
    ``forearm.R``'s local rotation), "head" (a Damped Track on ``upper_arm.L`` towards the rig's own
    head, influence 0.5: no aim may get round it everywhere), "chest" (a Damped Track on ``spine.003``
    towards an empty, influence 0.3: it moves both hands), "ik_goal" (an IK on ``forearm.L`` towards an
    empty of the user's, chain 2: the rig holds the hand wherever it is aimed). The user's blocking meets its targets
    through them, so the targets are reachable on this rig."""
    bones = ob.pose.bones
    tracks = {"chest": ("spine.003", (0.3, -1.0, 1.6), 0.3), "damped": ("upper_arm.R", (1.0, -1.0, 1.5), 0.5)}
    if kind in tracks:  # a Damped Track towards an empty: (bone, the empty's location, influence)
        bone, at, influence = tracks[kind]
        look = bpy.data.objects.new("look", None)
        bpy.context.scene.collection.objects.link(look)
        look.location = at
        c = bones[bone].constraints.new('DAMPED_TRACK')
        c.target, c.influence = look, influence
    elif kind == "head":  # the left upper arm half turned towards the rig's own head (it moves with the pose)
        c = bones["upper_arm.L"].constraints.new('DAMPED_TRACK')
        c.target, c.subtarget, c.influence = ob, "spine.006", 0.5
    elif kind == "ik_goal":  # the left forearm's IK (chain 2) to an empty of the user's: the rig holds the hand
        goal = bpy.data.objects.new("ik_goal", None)
        bpy.context.scene.collection.objects.link(goal)
        goal.location = (0.55, -0.15, 1.15)
        c = bones["forearm.L"].constraints.new('IK')
        c.target, c.chain_count = goal, 2
    elif kind == "driver":
        bones["spine.002"].rotation_mode = 'XYZ'
        drv = bones["spine.002"].driver_add("rotation_euler", 0).driver
        drv.type, drv.expression = 'SCRIPTED', "0.3 * sin(frame / 5)"
    elif kind == "copy":
        c = bones["forearm.L"].constraints.new('COPY_ROTATION')
        c.target, c.subtarget, c.mix_mode = ob, "forearm.R", 'REPLACE'
        c.owner_space = c.target_space = 'LOCAL'
    else:
        raise ValueError(kind)
    metarig_blocking(bpy, ob)
    return ob


def metarig_turned(bpy, ob, *, degrees=90.0, location=(2.0, -1.0, 0.0)):
    """The metarig turned ``degrees`` about the vertical and moved to ``location``, then blocked."""
    ob.rotation_mode = 'XYZ'
    ob.rotation_euler = (0.0, 0.0, math.radians(degrees))
    ob.location = location
    bpy.context.view_layer.update()
    metarig_blocking(bpy, ob)
    return ob


def metarig_cm_scene(bpy, ob):
    """The metarig ×100 (scale applied: bones in centimetres) in a scene whose unit scale is 0.01
    (``test_addon_reach.to_centimetres``), then blocked."""
    to_centimetres(bpy, ob)
    metarig_blocking(bpy, ob)
    return ob


def metarig_ik(bpy, ob, left: str = "forearm"):
    """The metarig made a hand-made IK rig, then blocked, in the ways such rigs are built: IK targets
    under a new ``ik_root`` (a master that only carries them); IK on the forearms (2 bones, no pole)
    reaching for ``hand_ik.L``, a copy of the hand that the hand copies the rotation of (world space),
    and on the right for ``hand.R`` itself, unparented; flat ``foot_ik.*`` at the ankles
    and ``knee_pole.*`` in front of the knees, IK on the shins (2 bones, pole, angle -90°), with
    ``foot.R`` parented to ``foot_ik.R`` (left deforming, as a new bone is). The user's blocking keys
    the FK bones only, so the IK holds the hands and feet where the targets rest (the trunk bends
    under them). ``left``: the left arm's IK as described ("forearm"), with its Rotation option on
    ("rotation": the forearm turns to ``hand_ik.L``'s orientation), or on the hand itself ("hand": 3
    bones, the hand's tail reaching for ``hand_ik.L`` placed at that tail, no Copy Rotation)."""
    def add_bones(eb):
        root = eb.new("ik_root")
        root.head, root.tail, root.use_deform = (0.0, 0.0, 0.0), (0.0, 0.3, 0.0), False
        hand = eb["hand.L"]
        target = eb.new("hand_ik.L")
        target.head, target.tail, target.roll = hand.head.copy(), hand.tail.copy(), hand.roll
        if left == "hand":
            target.head, target.tail = hand.tail.copy(), hand.tail + (hand.tail - hand.head)
        target.parent, target.use_deform = root, False
        eb["hand.R"].use_connect = False
        eb["hand.R"].parent = None
        for side in ("L", "R"):
            foot, shin = eb[f"foot.{side}"], eb[f"shin.{side}"]
            fik = eb.new(f"foot_ik.{side}")
            fik.head = foot.head.copy()
            fik.tail = foot.head.copy()
            fik.tail.y -= 0.15
            pole = eb.new(f"knee_pole.{side}")
            pole.head = shin.head.copy()
            pole.head.y -= 0.5
            pole.tail = pole.head.copy()
            pole.tail.z += 0.1
            fik.parent = pole.parent = root
            pole.use_deform = False
            fik.use_deform = side == "R"
        eb["foot.R"].use_connect = False
        eb["foot.R"].parent = eb["foot_ik.R"]

    _edit(bpy, ob, add_bones)
    bones = ob.pose.bones
    for side, target in (("L", "hand_ik.L"), ("R", "hand.R")):
        owner, chain = ("hand", 3) if side == "L" and left == "hand" else ("forearm", 2)
        arm = bones[f"{owner}.{side}"].constraints.new('IK')
        arm.target, arm.subtarget, arm.chain_count = ob, target, chain
        arm.use_rotation = side == "L" and left == "rotation"
    if left != "hand":
        turn = bones["hand.L"].constraints.new('COPY_ROTATION')
        turn.target, turn.subtarget = ob, "hand_ik.L"
    for side in ("L", "R"):
        leg = bones[f"shin.{side}"].constraints.new('IK')
        leg.target, leg.subtarget, leg.chain_count = ob, f"foot_ik.{side}", 2
        leg.pole_target, leg.pole_subtarget, leg.pole_angle = ob, f"knee_pole.{side}", math.radians(-90.0)
    metarig_blocking(bpy, ob)
    return ob


#: the prefix of :func:`metarig_copy_controls`' control bones (Auto-Rig Pro's)
CONTROL_PREFIX = "c_"


def metarig_copy_controls(bpy, ob, *, flat: bool = False, ik: bool = False, follow: str = "world"):
    """The metarig made a game rig whose deforming skeleton follows a control skeleton, as Auto-Rig Pro
    and export rigs are built: every bone gets a non-deforming twin ``c_<name>`` (the same rest, the
    twins parented as their bones are), and each bone follows its twin (world space), so its own pose
    does nothing: by a Copy Transforms, or on the arms and legs by a Copy Location and a Copy Rotation.
    ``flat``: the deforming bones are flattened under a new ``root`` bone (the controls keep the
    hierarchy, under ``c_root``). ``ik``: the control limbs are IK chains, as Auto-Rig Pro's are (an IK
    on each ``c_forearm``/``c_shin`` reaching for an unparented ``c_hand_ik``/``c_foot_ik``, the legs
    with a pole ``c_knee_pole``). ``follow``: "world" as above; "rotation", every bone with a parent by a
    Copy Rotation alone (its parent chain puts its head on its twin's), the root by a Copy Transforms;
    "local", every bone by a Copy Transforms in local space; "armature" (with ``flat``: then without a
    ``root``, every deforming bone without a parent), every bone bound to its twin by an Armature
    constraint, as flattened export skeletons are. The user's blocking keys the twins."""
    def add_twins(eb):
        if flat:
            root = eb.new("root")
            root.head, root.tail = (0.0, 0.0, 0.0), (0.0, 0.2, 0.0)
            for b in eb:
                if b.parent is None and b != root:
                    b.parent = root
        bones = list(eb)
        twins = {}
        for b in bones:
            t = eb.new(CONTROL_PREFIX + b.name)
            t.head, t.tail, t.roll, t.use_deform = b.head.copy(), b.tail.copy(), b.roll, False
            twins[b.name] = t
        for b in bones:
            if b.parent is not None:
                twins[b.name].parent = twins[b.parent.name]
                twins[b.name].use_connect = b.use_connect
        for b in bones if flat else ():
            if b != root:
                b.use_connect, b.parent = False, (None if follow == "armature" else root)
        for side in ("L", "R") if ik else ():
            for end in ("hand", "foot"):
                t = eb.new(f"{CONTROL_PREFIX}{end}_ik.{side}")
                src = twins[f"{end}.{side}"]
                t.head, t.tail, t.roll, t.use_deform = src.head.copy(), src.tail.copy(), src.roll, False
            pole = eb.new(f"{CONTROL_PREFIX}knee_pole.{side}")
            pole.head = twins[f"shin.{side}"].head.copy()
            pole.head.y -= 0.5
            pole.tail = pole.head.copy()
            pole.tail.z += 0.1
            pole.use_deform = False

    _edit(bpy, ob, add_twins)
    limbs = ("shoulder", "upper_arm", "forearm", "hand", "thigh", "shin", "foot", "toe")
    for pb in ob.pose.bones:
        if not pb.name.startswith(CONTROL_PREFIX):
            kinds = ('COPY_LOCATION', 'COPY_ROTATION') if pb.name.split(".")[0] in limbs else ('COPY_TRANSFORMS',)
            if follow == "armature":
                c = pb.constraints.new('ARMATURE')
                twin = c.targets.new()
                twin.target, twin.subtarget, twin.weight = ob, CONTROL_PREFIX + pb.name, 1.0
                continue
            if follow != "world":
                kinds = ('COPY_ROTATION',) if follow == "rotation" and pb.parent is not None else ('COPY_TRANSFORMS',)
            for kind in kinds:
                c = pb.constraints.new(kind)
                c.target, c.subtarget = ob, CONTROL_PREFIX + pb.name
                if follow == "local":
                    c.owner_space = c.target_space = 'LOCAL'
    for side in ("L", "R") if ik else ():
        bones = ob.pose.bones
        for limb, end in (("forearm", "hand"), ("shin", "foot")):
            c = bones[f"{CONTROL_PREFIX}{limb}.{side}"].constraints.new('IK')
            c.target, c.subtarget, c.chain_count = ob, f"{CONTROL_PREFIX}{end}_ik.{side}", 2
            if limb == "shin":
                c.pole_target, c.pole_subtarget = ob, f"{CONTROL_PREFIX}knee_pole.{side}"
                c.pole_angle = math.radians(-90.0)
            turn = bones[f"{CONTROL_PREFIX}{end}.{side}"].constraints.new('COPY_ROTATION')
            turn.target, turn.subtarget = ob, f"{CONTROL_PREFIX}{end}_ik.{side}"
    bpy.context.view_layer.objects.active = ob
    key_user_action(bpy, ob, bone=lambda name: CONTROL_PREFIX + name)
    return ob


def metarig_bone_settings(bpy, ob):
    """The metarig with bone settings hand-made rigs use, then blocked: ``hand.L``, ``shin.R`` and
    ``spine.003`` do not inherit their parent's rotation, and the root bone ``spine`` takes its location
    in its parent's space (*Local Location* off)."""
    for name in ("hand.L", "shin.R", "spine.003"):
        ob.data.bones[name].use_inherit_rotation = False
    ob.data.bones["spine"].use_local_location = False
    metarig_blocking(bpy, ob)
    return ob


#: the hinge limits of :func:`metarig_hinged`: bone -> (free local axis, lower, upper), degrees
HINGES = {"forearm.L": ("x", -10.0, 150.0), "forearm.R": ("x", -10.0, 150.0),
          "shin.L": ("x", -160.0, 160.0), "shin.R": ("x", -160.0, 160.0)}


def metarig_hinged(bpy, ob):
    """The metarig with hand-made hinges, then blocked: a Limit Rotation (local space) on each forearm
    and shin holding the other two axes at zero and its free one within :data:`HINGES`. The metarig's
    forearm X axis lies 12.5° from its arm's plane normal, so a pose bent about that normal is not one
    the rig can take."""
    for bone, (free, lower, upper) in HINGES.items():
        c = ob.pose.bones[bone].constraints.new('LIMIT_ROTATION')
        c.owner_space = 'LOCAL'
        for a in "xyz":
            setattr(c, f"use_limit_{a}", True)
        setattr(c, f"min_{free}", math.radians(lower))
        setattr(c, f"max_{free}", math.radians(upper))
    metarig_blocking(bpy, ob)
    return ob


#: the ball-joint limits of :func:`metarig_limited`: bone -> (Euler order of the constraint, the bone's
#: rotation mode, (lower, upper) degrees on X, Y and Z); every keyed pose of the blocking lies inside them
BALL_LIMITS = {"upper_arm.L": ('AUTO', 'QUATERNION', ((-30, 30), (-30, 30), (-30, 30))),
               "upper_arm.R": ('AUTO', 'ZXY', ((-30, 30), (-30, 30), (-30, 30))),
               "thigh.R": ('YZX', 'QUATERNION', ((-30, 30), (-30, 30), (-30, 30))),
               "spine.003": ('AUTO', 'QUATERNION', ((-5, 25), (-10, 10), (-10, 10)))}


def add_limit(pb, order: str, ranges):
    """A Limit Rotation in local space on pose bone ``pb``: Euler ``order``, ``ranges`` (lower, upper)
    degrees on X, Y and Z, each axis limited."""
    c = pb.constraints.new('LIMIT_ROTATION')
    c.owner_space, c.euler_order = 'LOCAL', order
    for a, (lower, upper) in zip("xyz", ranges, strict=True):
        setattr(c, f"use_limit_{a}", True)
        setattr(c, f"min_{a}", math.radians(lower))
        setattr(c, f"max_{a}", math.radians(upper))
    return c


def metarig_limited(bpy, ob):
    """The metarig with Limit Rotations (local space) on ball joints, :data:`BALL_LIMITS`, narrower than
    the body model's own limits, then blocked (the blocking's poses lie inside them, so its targets are
    reachable on this rig)."""
    for bone, (order, mode, ranges) in BALL_LIMITS.items():
        ob.pose.bones[bone].rotation_mode = mode
        add_limit(ob.pose.bones[bone], order, ranges)
    metarig_blocking(bpy, ob)
    return ob


#: the path of :func:`metarig_travelling`: frame -> (location, heading in degrees about the vertical, scale)
TRAVEL = {1: ((0.0, 0.0, 0.0), 0.0, 1.0), 15: ((1.0, 0.5, 0.0), 30.0, 1.0), 30: ((2.0, 1.0, 0.0), 90.0, 1.2)}


def metarig_travelling(bpy, ob, *, parent: bool):
    """The metarig moving, turning and growing over time (:data:`TRAVEL`, keyed at its blocking's
    frames), then blocked: its own object transform keyed, or (``parent``) carried by an animated empty
    ``mover``."""
    mover = ob
    if parent:
        mover = bpy.data.objects.new("mover", None)
        bpy.context.scene.collection.objects.link(mover)
        ob.parent = mover
    mover.rotation_mode = 'XYZ'
    for frame, (location, heading, scale) in TRAVEL.items():
        mover.location, mover.rotation_euler = location, (0.0, 0.0, math.radians(heading))
        mover.scale = (scale, scale, scale)
        for channel in ("location", "rotation_euler", "scale"):
            mover.keyframe_insert(channel, frame=frame)
    metarig_blocking(bpy, ob)
    bpy.context.scene.frame_set(1)
    return ob


def metarig_on_bone(bpy, ob):
    """The metarig parented to a bone of another armature, ``car``, whose pose moves and turns it over
    the blocking's frames (:data:`TRAVEL`'s locations and headings; parent type Bone), then blocked."""
    from mathutils import Matrix

    car = bpy.data.objects.new("car", bpy.data.armatures.new("car"))
    bpy.context.scene.collection.objects.link(car)
    _edit(bpy, car, lambda bones: setattr(bones.new("seat"), "tail", (0.0, 0.0, 0.5)))
    seat = car.pose.bones["seat"]
    seat.rotation_mode = 'XYZ'
    for frame, (location, heading, _) in TRAVEL.items():
        # the bone points up: its Y is the vertical, its X and Z the ground's
        seat.location, seat.rotation_euler = (location[0], 0.0, location[1]), (0.0, math.radians(heading), 0.0)
        seat.keyframe_insert("location", frame=frame)
        seat.keyframe_insert("rotation_euler", frame=frame)
    bpy.context.scene.frame_set(1)
    ob.parent, ob.parent_type, ob.parent_bone = car, 'BONE', "seat"
    bpy.context.view_layer.update()
    ob.matrix_parent_inverse = (car.matrix_world @ seat.matrix @ Matrix.Translation((0.0, 0.5, 0.0))).inverted()
    bpy.context.view_layer.objects.active = ob
    metarig_blocking(bpy, ob)
    bpy.context.scene.frame_set(1)
    return ob


def metarig_on_path(bpy, ob):
    """The metarig parented to a curve with Path Animation whose evaluation time is keyed: it moves 2 m
    along the curve over the blocking's frames, then blocked."""
    curve = bpy.data.curves.new("path", 'CURVE')
    curve.dimensions = '3D'
    spline = curve.splines.new('POLY')
    spline.points.add(1)
    spline.points[0].co, spline.points[1].co = (0.0, 0.0, 0.0, 1.0), (2.0, 1.0, 0.0, 1.0)
    curve.use_path, curve.path_duration = True, 30
    for frame in (1, 30):
        curve.eval_time = frame - 1
        curve.keyframe_insert("eval_time", frame=frame)
    path = bpy.data.objects.new("path", curve)
    bpy.context.scene.collection.objects.link(path)
    ob.parent = path
    bpy.context.view_layer.objects.active = ob
    metarig_blocking(bpy, ob)
    bpy.context.scene.frame_set(1)
    return ob


def ride(bpy, ob, bones, *, mount: bool = False):
    """Carry ``ob`` on an empty ``vehicle`` that moves and turns over the blocking's frames
    (:data:`TRAVEL`, without the growth): a Child Of to it on each of ``bones``, as a character riding
    a vehicle or a horse is rigged. ``mount``: the influence keyed 0 at the first frame and 1 from the
    second on, as a character mounting."""
    vehicle = bpy.data.objects.new("vehicle", None)
    bpy.context.scene.collection.objects.link(vehicle)
    vehicle.rotation_mode = 'XYZ'
    for frame, (location, heading, _) in TRAVEL.items():
        vehicle.location, vehicle.rotation_euler = location, (0.0, 0.0, math.radians(heading))
        vehicle.keyframe_insert("location", frame=frame)
        vehicle.keyframe_insert("rotation_euler", frame=frame)
    for name in bones:
        c = ob.pose.bones[name].constraints.new('CHILD_OF')
        c.target = vehicle
        for frame in TRAVEL if mount else ():
            c.influence = 0.0 if frame == min(TRAVEL) else 1.0
            c.keyframe_insert("influence", frame=frame)
    bpy.context.scene.frame_set(1)
    bpy.context.view_layer.objects.active = ob


def metarig_carried(bpy, ob, *, ik: bool = False, mount: bool = False):
    """The metarig :func:`ride`-ing, then blocked: every bone without a parent (its root ``spine``)
    rides. ``ik``: made the hand-made IK rig of :func:`metarig_ik` first (its unparented ``ik_root``
    and ``hand.R`` ride too)."""
    if ik:
        metarig_ik(bpy, ob)
    ride(bpy, ob, [pb.name for pb in ob.pose.bones if pb.parent is None], mount=mount)
    metarig_blocking(bpy, ob)
    bpy.context.scene.frame_set(1)
    return ob


def remove_face(bpy, ob):
    """Remove the metarig's face (``face`` and every bone under it): Rigify's face rig takes ~4.8 s of a
    ~5 s generate and has nothing to do with the hands and feet."""
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode='EDIT')
    bones = ob.data.edit_bones
    if "face" in bones:
        for b in [bones["face"], *bones["face"].children_recursive]:
            bones.remove(b)
    bpy.ops.object.mode_set(mode='OBJECT')


def rigify_generated(bpy, metarig, *, ik: bool):
    """The Rigify rig generated from the metarig (face removed first), active, with a blocking on its
    controls at frames 1, 15 and 30 (torso, chest, FK forearms, IK hands).

    ``ik``: the arms and legs on IK (``IK_FK`` = 0.0 on ``upper_arm_parent.*`` / ``thigh_parent.*``),
    else on FK (1.0). Rigify's convention (``rigs/limbs/limb_rigs.py``, ``rig_org_bone``): each ORG bone
    copies the FK control, then the IK chain with influence ``1 - IK_FK``, so 0.0 is IK and 1.0 FK; the
    generated default is 0.0.
    """
    remove_face(bpy, metarig)
    bpy.context.view_layer.objects.active = metarig
    before = set(bpy.data.objects)
    assert bpy.ops.pose.rigify_generate() == {'FINISHED'}
    rig = next(o for o in bpy.data.objects if o not in before and o.type == 'ARMATURE')
    metarig.hide_set(True)
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = rig
    rig.select_set(True)
    value = 0.0 if ik else 1.0
    for bone in ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L", "thigh_parent.R"):
        rig.pose.bones[bone]["IK_FK"] = value
    poses = {1: {"forearm_fk.L": 0.5, "forearm_fk.R": 0.5},
             15: {"chest": 0.35, "forearm_fk.L": 0.9, "forearm_fk.R": 0.9},
             30: {"chest": 0.15, "forearm_fk.L": 0.6, "forearm_fk.R": 0.7}}
    for frame, pose in poses.items():
        for name in ("torso", "chest", "forearm_fk.L", "forearm_fk.R", "hand_ik.L", "hand_ik.R"):
            pb = rig.pose.bones[name]
            pb.rotation_mode = 'QUATERNION'
            pb.rotation_quaternion = (math.cos(pose.get(name, 0.0) / 2), math.sin(pose.get(name, 0.0) / 2), 0, 0)
            pb.keyframe_insert("rotation_quaternion", frame=frame)
            pb.keyframe_insert("location", frame=frame)
    rig.animation_data.action.name = "UserAction"
    bpy.context.view_layer.update()
    return rig



#: Limit Rotations (local space) on a Rigify rig's FK controls, as :data:`BALL_LIMITS`: (control, Euler
#: order, (lower, upper) degrees on X, Y and Z); two of two orders on one, and one on an ORG bone beside its
#: control's; the blocking of :func:`rigify_generated` lies inside them
RIGIFY_CONTROL_LIMITS = (("upper_arm_fk.L", 'XYZ', ((-30, 30), (-30, 30), (-30, 30))),
                         ("upper_arm_fk.L", 'ZYX', ((-40, 40), (-20, 20), (-40, 40))),
                         ("upper_arm_fk.R", 'ZXY', ((-30, 30), (-30, 30), (-30, 30))),
                         ("ORG-upper_arm.R", 'XYZ', ((-25, 35), (-20, 20), (-35, 25))),
                         ("thigh_fk.R", 'YZX', ((-30, 30), (-30, 30), (-30, 30))))


def rigify_limited(bpy, rig):
    """A Rigify-generated rig with Limit Rotations on FK controls (:data:`RIGIFY_CONTROL_LIMITS`): the
    ORG bones the body model is built from copy those controls, so the limits bind the model's joints."""
    for bone, order, ranges in RIGIFY_CONTROL_LIMITS:
        add_limit(rig.pose.bones[bone], order, ranges)
    bpy.context.view_layer.update()
    return rig

# --- rigs made from a CMU BVH --------------------------------------------------------------------

def import_bvh(bpy, path, scale=UNIT):
    """A BVH through Blender's importer (as ``test_addon_bvh``); the new armature, active."""
    before = set(bpy.data.objects)
    assert bpy.ops.import_anim.bvh(filepath=str(path), global_scale=scale, rotate_mode='NATIVE',
                                   axis_forward='-Z', axis_up='Y') == {'FINISHED'}
    ob = next(o for o in bpy.data.objects if o not in before and o.type == 'ARMATURE')
    bpy.context.view_layer.objects.active = ob
    return ob


def record_world_pose(bpy, ob, frames) -> dict:
    """frame -> bone -> (world rotation (Quaternion), world head (Vector)), evaluated after frame_set."""
    scene = bpy.context.scene
    out = {}
    for f in frames:
        scene.frame_set(f)
        ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
        world = ev.matrix_world
        rot = world.to_quaternion()
        out[f] = {pb.name: ((rot @ pb.matrix.to_quaternion()).normalized(), world @ pb.head)
                  for pb in ev.pose.bones}
    return out


def _edit(bpy, ob, fn):
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        fn(ob.data.edit_bones)
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')


def key_world_pose(bpy, ob, recorded: dict, *, mover: str, world_scale: float = 1.0):
    """Key, at each recorded frame, the pose that gives every recorded bone its recorded world rotation
    (and ``mover``, the bone carrying the root motion, its world head × ``world_scale``); bones with no
    record stay at rest. Bases are computed from the rest matrices (no depsgraph round trips); only
    ``mover`` gets a location. Rotations are keyed in each bone's own rotation mode."""
    from mathutils import Matrix

    world = ob.matrix_world
    obj_rot = world.to_quaternion()
    obj_inv = world.inverted()
    scene = bpy.context.scene
    order = sorted(ob.data.bones, key=lambda b: len(b.parent_recursive))
    previous: dict = {}
    for f, bones in recorded.items():
        target = {}  # bone -> armature-space pose matrix (orthonormal)
        for b in order:  # parents before children
            if b.name in bones:
                rot, head = bones[b.name]
                m = (obj_rot.inverted() @ rot).to_matrix().to_4x4()
                m.translation = obj_inv @ (head * world_scale)
            else:
                m = (target[b.parent.name] @ b.parent.matrix_local.inverted() @ b.matrix_local
                     if b.parent else b.matrix_local.copy())
            target[b.name] = m
        for b in order:
            rel = b.matrix_local if b.parent is None else b.parent.matrix_local.inverted() @ b.matrix_local
            parent = Matrix.Identity(4) if b.parent is None else target[b.parent.name]
            basis = rel.inverted() @ parent.inverted() @ target[b.name]
            pb = ob.pose.bones[b.name]
            pb.location = basis.translation if b.name == mover else (0.0, 0.0, 0.0)
            pb.scale = (1.0, 1.0, 1.0)
            q = basis.to_quaternion()
            if pb.rotation_mode == 'QUATERNION':
                if b.name in previous and previous[b.name].dot(q) < 0:
                    q.negate()
                pb.rotation_quaternion = q
                path = "rotation_quaternion"
            elif pb.rotation_mode == 'AXIS_ANGLE':
                axis, angle = q.to_axis_angle()
                pb.rotation_axis_angle = (angle, *axis)
                path = "rotation_axis_angle"
            else:
                e = q.to_euler(pb.rotation_mode, previous[b.name].to_euler(pb.rotation_mode)) \
                    if b.name in previous else q.to_euler(pb.rotation_mode)
                pb.rotation_euler = e
                path = "rotation_euler"
            previous[b.name] = q
            pb.keyframe_insert(path, frame=f)
            if b.name == mover:
                pb.keyframe_insert("location", frame=f)
    scene.frame_set(next(iter(recorded)))


def transform_bones(bones, matrix, names=None):
    """Edit bones (all, or ``names`` and everything under them) transformed by ``matrix`` (4x4), roll
    included. Connected children are released first: a connected child's head is its parent's tail, so
    transforming one bone after the other would move it twice."""
    if names is None:
        chosen = list(bones)
    else:
        chosen = {b.name: b for n in names for b in (bones[n], *bones[n].children_recursive)}.values()
    connected = [b for b in chosen if b.use_connect]
    for b in connected:
        b.use_connect = False
    for b in chosen:
        b.transform(matrix)
    for b in connected:
        b.use_connect = True


def _a_pose(bones, upper_arms, angle):
    """Turn each upper arm (and everything under it) ``angle`` down about the body's forward axis, around
    the shoulder joint (the arm's head)."""
    from mathutils import Matrix, Vector

    for name in upper_arms:
        arm = bones[name]
        head = arm.head.copy()
        axis = (arm.tail - arm.head).cross(Vector((0.0, 0.0, -1.0))).normalized()
        transform_bones(bones, Matrix.Translation(head) @ Matrix.Rotation(angle, 4, axis)
                        @ Matrix.Translation(-head), names=[name])


def cmu_rig(bpy, shared_data, naming: str, variant: str = "m", *, name: str | None = None):
    """A character from CMU 115_10 with ``naming`` ("mixamo", "unreal") bone names, blocked at CMU_FRAMES.

    ``variant``:
      ``"m"``     bones in metres, the object at identity;
      ``"cm"``    bones in centimetres (edit bones ×100), the object scaled 0.01 (a metre scene);
      ``"fbx"``   as FBX imports come: the object turned +90° about X, the bones counter-turned (Y up
                  inside the object), so the character stands upright;
      ``"root"``  a ``root`` bone at the origin as the pelvis' parent;
      ``"apose"`` the arms turned 45° down from the BVH's T-pose in edit mode (an A-pose rest);
      ``"cm_scene"`` bones in centimetres, the object at identity, the scene's unit scale 0.01.
    """
    from mathutils import Matrix

    ob = import_bvh(bpy, shared_data / CHARACTER)
    recorded = record_world_pose(bpy, ob, CMU_FRAMES)
    action = ob.animation_data.action
    ob.animation_data.action = None
    bpy.data.actions.remove(action)
    names = {"mixamo": MIXAMO, "unreal": UNREAL}[naming]
    recorded = {f: {names[b]: v for b, v in bones.items() if b in names} for f, bones in recorded.items()}
    world_scale = 1.0

    def edit(bones):
        for extra in CMU_EXTRA:
            for child in bones[extra].children:
                child.use_connect = False
            bones.remove(bones[extra])  # its children go to its parent
        if variant in ("cm", "cm_scene"):
            transform_bones(bones, Matrix.Scale(100.0, 4))
        elif variant == "fbx":
            transform_bones(bones, Matrix.Rotation(math.radians(-90.0), 4, 'X'))
        elif variant == "apose":
            _a_pose(bones, ("LeftArm", "RightArm"), math.radians(45.0))
        elif variant == "root":
            root = bones.new("root")
            root.head, root.tail, root.roll = (0.0, 0.0, 0.0), (0.0, 0.2, 0.0), 0.0
            bones["Hips"].parent = root

    _edit(bpy, ob, edit)
    for b in ob.data.bones:
        if b.name in names:
            b.name = names[b.name]
    if variant == "cm":
        ob.scale = (0.01, 0.01, 0.01)
    elif variant == "fbx":
        ob.rotation_mode = 'XYZ'
        ob.rotation_euler = (math.radians(90.0), 0.0, 0.0)
    elif variant == "cm_scene":
        bpy.context.scene.unit_settings.scale_length = 0.01
        world_scale = 100.0
    bpy.context.view_layer.update()
    ob.name = ob.data.name = name or f"{naming}_{variant}"
    key_world_pose(bpy, ob, recorded, mover=names["Hips"], world_scale=world_scale)
    ob.animation_data.action.name = f"{ob.name}_blocking"
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    return ob


def root_motion(bpy, ob, *, step=(0.25, 0.15, 0.0), yaw: float = 0.3, bone: str = "root"):
    """Key ``bone`` (the ``root`` of :func:`cmu_rig`'s ``"root"`` variant, at the origin along +Y, roll 0:
    its local axes are the world's) moving by ``step`` metres and turning by ``yaw`` radians about the
    vertical at each of the user's keyframes, on top of the blocking: root motion, as game rigs carry
    it. Returns frame -> (location, rotation_quaternion) keyed."""
    from mathutils import Quaternion

    pb, keyed = ob.pose.bones[bone], {}
    pb.rotation_mode = 'QUATERNION'
    for i, f in enumerate(CMU_FRAMES):
        pb.location = tuple(i * s for s in step)
        pb.rotation_quaternion = Quaternion((0.0, 0.0, 1.0), i * yaw)
        pb.keyframe_insert("location", frame=f)
        pb.keyframe_insert("rotation_quaternion", frame=f)
        keyed[f] = (tuple(pb.location), tuple(pb.rotation_quaternion))
    bpy.context.scene.frame_set(CMU_FRAMES[0])
    return keyed


def key_finger(bpy, ob, bone: str, frames_angles: dict) -> dict:
    """Key ``bone``'s rotation (about its own X) at each frame of ``frames_angles`` in the user's action;
    returns frame -> the keyed basis rotation (3x3 Matrix)."""
    from mathutils import Quaternion

    pb = ob.pose.bones[bone]
    out = {}
    for f, angle in frames_angles.items():
        q = Quaternion((1.0, 0.0, 0.0), angle)
        if pb.rotation_mode == 'QUATERNION':
            pb.rotation_quaternion = q
            pb.keyframe_insert("rotation_quaternion", frame=f)
        elif pb.rotation_mode == 'AXIS_ANGLE':
            pb.rotation_axis_angle = (angle, 1.0, 0.0, 0.0)
            pb.keyframe_insert("rotation_axis_angle", frame=f)
        else:
            pb.rotation_euler = q.to_euler(pb.rotation_mode)
            pb.keyframe_insert("rotation_euler", frame=f)
        out[f] = q.to_matrix()
    return out
