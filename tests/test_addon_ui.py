"""The DataPose UI in real Blender (bpy, no mocks): operator polls, the keyframe list, failure reporting.

Headless, a refused poll makes ``bpy.ops`` raise ``RuntimeError("Operator
bpy.ops.<op>.poll() <poll message>")``; panels and lists do not draw (there
is no window region), so the list is tested through its registration and
its ``active_keyframe`` property.
"""

from __future__ import annotations

import pytest

from .conftest import messages, run
from .test_addon_metarig import FRAMES, REFERENCE, key_user_action

OPERATORS = ("auto_map", "import_reference", "setup_targets", "suggest_reference_frames", "generate",
             "regenerate", "next_candidate", "previous_candidate", "restore_action")
#: operators whose poll needs every required role mapped
NEED_MAPPING = ("setup_targets", "suggest_reference_frames", "generate", "regenerate", "next_candidate",
                "previous_candidate")
#: operators whose poll needs the keyframes and the four empties
NEED_TARGETS = ("suggest_reference_frames", "generate", "regenerate", "next_candidate", "previous_candidate")


def refusal(bpy, name: str) -> str | None:
    """The poll message of ``bpy.ops.datapose.<name>`` (None when it polls True), read from the call's error."""
    op = getattr(bpy.ops.datapose, name)
    if op.poll():
        return None
    with pytest.raises(RuntimeError) as info:
        op()
    prefix = f"Operator bpy.ops.datapose.{name}.poll() "
    assert str(info.value).startswith(prefix), str(info.value)
    return str(info.value)[len(prefix):]


@pytest.fixture
def rig(bpy, addon, metarig, shared_data):
    """The metarig with a user action, mapped, targets set up and the reference imported."""
    key_user_action(bpy, metarig)
    assert bpy.ops.datapose.auto_map() == {'FINISHED'}
    assert bpy.ops.datapose.setup_targets() == {'FINISHED'}
    assert bpy.ops.datapose.import_reference(filepath=str(shared_data / REFERENCE)) == {'FINISHED'}
    return metarig


# --- poll ----------------------------------------------------------------------------------------

def test_every_operator_needs_an_active_armature(bpy, addon):
    bpy.ops.object.empty_add()
    for name in OPERATORS:
        assert refusal(bpy, name) == "no active armature: select the character's armature first", name
    # background mode: no buttons are drawn, so a refusal is a script's error and is recorded too
    reports = run(bpy.ops.datapose.generate, addon)[1]
    assert reports == [('ERROR', "no active armature: select the character's armature first")]


def test_unmapped_required_roles_grey_out_what_needs_the_mapping(bpy, addon, rig):
    props = rig.datapose
    assert all(refusal(bpy, name) is None for name in OPERATORS if name != "restore_action")
    next(it for it in props.mapping if it.optional).bone = ""  # an optional role may stay unmapped
    assert refusal(bpy, "generate") is None
    for role in ("left_hand", "chest"):
        next(it for it in props.mapping if it.role == role).bone = ""
    for name in NEED_MAPPING:
        assert refusal(bpy, name) == "metarig: cannot map roles: chest, left_hand (pick their bones in Mapping)", \
            name
    assert refusal(bpy, "auto_map") is None and refusal(bpy, "import_reference") is None


def test_generate_needs_keyframes_and_the_four_empties(bpy, addon, metarig):
    assert bpy.ops.datapose.auto_map() == {'FINISHED'}
    for name in NEED_TARGETS:
        assert refusal(bpy, name) == "at least 2 keyframes are needed, metarig has 0: run Setup Targets", name
    key_user_action(bpy, metarig)
    assert bpy.ops.datapose.setup_targets() == {'FINISHED'}
    metarig.datapose.use_mu = False
    assert refusal(bpy, "generate") is None
    assert refusal(bpy, "suggest_reference_frames").startswith("no reference: ")
    bpy.data.objects.remove(metarig.datapose.left_foot)
    bpy.data.objects.remove(metarig.datapose.right_hand)
    for name in NEED_TARGETS:
        assert refusal(bpy, name) == ("metarig: no target empties for right_hand, left_foot (deleted, or not in "
                                      "this scene): run Setup Targets or pick an empty for each"), name
    assert refusal(bpy, "restore_action") == "metarig: nothing to restore (DataPose has not baked an action yet)"


# --- the keyframe list ---------------------------------------------------------------------------

def test_the_keyframe_list_is_registered_and_selecting_a_row_goes_to_its_frame(bpy, addon, metarig):
    assert issubclass(bpy.types.DATAPOSE_UL_keyframes, bpy.types.UIList)
    key_user_action(bpy, metarig)
    assert bpy.ops.datapose.setup_targets() == {'FINISHED'}
    scene, props = bpy.context.scene, metarig.datapose
    scene.frame_current = 7
    props.active_keyframe = 1
    assert scene.frame_current == FRAMES[1]
    props.active_keyframe = 2
    assert scene.frame_current == FRAMES[2]
    props.active_keyframe = 9  # past the list: nothing to go to
    assert scene.frame_current == FRAMES[2]


# --- failures ------------------------------------------------------------------------------------

def test_a_failed_generate_shows_in_the_status_and_marks_the_results_stale(bpy, addon, rig):
    props = rig.datapose
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, reports
    assert props.status.startswith("generated 3 keyframes") and not props.stale
    rig.data.pose_position = 'REST'  # refused when run (poll reads only the stored settings)
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert isinstance(result, RuntimeError) and "Rest Position" in str(result)
    assert props.status.startswith("Generate failed: metarig: the armature is in Rest Position") and props.stale
    assert len(messages(reports, "ERROR")) == 1  # the add-on's own error: one line
    rig.data.pose_position = 'POSE'
    assert bpy.ops.datapose.regenerate() == {'FINISHED'}  # the cached result fits again
    assert not props.stale


def test_a_programming_error_shows_its_traceback_and_the_status_says_it_failed(bpy, addon, rig, monkeypatch):
    from datapose.core.pipeline import Generator

    def broken(self):
        raise TypeError("an add-on bug")

    monkeypatch.setattr(Generator, "run", broken)
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert isinstance(result, RuntimeError)
    assert "Traceback" in str(result) and "TypeError: an add-on bug" in str(result)
    assert not messages(reports, "ERROR")  # not turned into a one-line report
    assert rig.datapose.status == "Generate failed: TypeError: an add-on bug" and rig.datapose.stale


def test_a_linked_or_overridden_armature_is_refused_before_anything_changes(bpy, addon, metarig, tmp_path):
    """A library override keeps none of DataPose's settings through a save (measured on 5.0: a group of
    Python-defined settings dropped on load): every operator is refused by name, and nothing is made."""
    collection = bpy.data.collections.new("Hero")
    bpy.context.scene.collection.children.link(collection)
    for c in metarig.users_collection:
        c.objects.unlink(metarig)
    collection.objects.link(metarig)
    library = tmp_path / "hero.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(library))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with bpy.data.libraries.load(str(library), link=True) as (_, linked):
        linked.collections = ["Hero"]
    instance = bpy.data.objects.new("Hero", None)
    instance.instance_type, instance.instance_collection = 'COLLECTION', linked.collections[0]
    bpy.context.scene.collection.objects.link(instance)
    bpy.context.view_layer.objects.active = instance
    instance.select_set(True)
    assert bpy.ops.object.make_override_library() == {'FINISHED'}
    ob = next(o for o in bpy.data.objects if o.type == 'ARMATURE')
    assert ob.override_library is not None
    bpy.context.view_layer.objects.active = ob
    objects = sorted(o.name for o in bpy.data.objects)
    for name in OPERATORS:
        assert refusal(bpy, name).startswith("metarig is a library override of a linked armature"), name
    assert sorted(o.name for o in bpy.data.objects) == objects
    ob.select_set(True)
    assert bpy.ops.object.make_local(type='SELECT_OBJECT') == {'FINISHED'}  # what the message says to do
    assert bpy.ops.datapose.auto_map() == {'FINISHED'}


def test_a_linked_armature_is_refused_naming_its_library(bpy, addon, metarig, tmp_path):
    library = tmp_path / "hero.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(library))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with bpy.data.libraries.load(str(library), link=True) as (_, linked):
        linked.objects = ["metarig"]
    ob = linked.objects[0]
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    assert ob.library is not None
    for name in OPERATORS:
        assert refusal(bpy, name).startswith(f"metarig is linked from {ob.library.filepath} and cannot be edited"), name


def test_learning_without_a_reference_greys_out_what_would_fail(bpy, addon, rig):
    """Learn From Reference on and no reference: Generate looked available and failed when pressed."""
    rig.datapose.reference = None
    for name in ("generate", "regenerate", "next_candidate", "previous_candidate"):
        assert refusal(bpy, name) == ("no reference: import a BVH or pick an armature with an action as the "
                                      "reference (or turn off Learn From Reference)"), name
    rig.datapose.use_mu = False  # the μ = 0 baseline needs none
    assert refusal(bpy, "generate") is None
