"""core.bvh: reading, writing and converting BVH files (real CMU clips and small hand-made ones)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from core.bvh import BvhClip, BvhError, format_bvh, motion_to_clip, parse_bvh, read_bvh, write_bvh
from core.skeleton import Motion, Skeleton

# file -> (joints without End Sites, End Sites, frames, channels, frame time) per the data README
CLIPS = {
    "cmu_115_02_pickup_box_bend_waist_30fps.bvh": (31, 7, 100, 96, 0.0333333),
    "cmu_115_10_pickup_box_bend_waist_30fps.bvh": (31, 7, 92, 96, 0.0333333),
    "cmu_115_06_pickup_box_bend_knees_30fps.bvh": (31, 7, 90, 96, 0.0333333),
    "cmu_002_01_walk_ccbase_60fps.bvh": (101, 41, 171, 306, 0.016667),
    "cmu_007_01_walk_ccbase_60fps.bvh": (101, 41, 157, 306, 0.016667),
    "cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh": (100, 41, 215, 303, 0.016667),
    "cmu_001_08_playground_climb_sit_dangle_lower_to_ground_ccbase_60fps.bvh": (100, 41, 1305, 303, 0.016667),
    "cmu_002_04_jump_balance_ccbase_60fps.bvh": (100, 41, 241, 303, 0.016667),
    "cmu_005_04_dance_arabesque_folding_arms_bending_back_ccbase_60fps.bvh": (100, 41, 600, 303, 0.016667),
    "cmu_006_15_basketball_dribble_shoot_ccbase_60fps.bvh": (100, 41, 273, 303, 0.016667),
}
BIG = "cmu_001_08_playground_climb_sit_dangle_lower_to_ground_ccbase_60fps.bvh"

# A small valid file; the malformed cases below edit it by line number (1-based).
SMALL = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
\tJOINT Chest
\t{
\t\tOFFSET 0 5 0
\t\tCHANNELS 3 Zrotation Yrotation Xrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 3 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.0333333
1 2 3 10 20 30 5 6 7
-1 -2 -3 -10 -20 -30 -5 -6 -7
"""


def rx(a):
    c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def columns(clip: BvhClip, name: str) -> slice:
    j = clip.skeleton.index(name)
    start = sum(len(c) for c in clip.channels[:j])
    return slice(start, start + len(clip.channels[j]))


def assert_same_clip(a: BvhClip, b: BvhClip) -> None:
    assert a.skeleton.names == b.skeleton.names
    assert np.array_equal(a.skeleton.parents, b.skeleton.parents)
    assert np.array_equal(a.skeleton.offsets, b.skeleton.offsets)
    assert np.array_equal(a.skeleton.end_site, b.skeleton.end_site)
    assert a.channels == b.channels
    assert a.values.shape == b.values.shape and np.array_equal(a.values, b.values)
    assert a.frame_time == b.frame_time
    assert a.position_mode == b.position_mode


@pytest.fixture(scope="module")
def clips(shared_data):
    """Every real clip, read once."""
    return {name: read_bvh(shared_data / name) for name in CLIPS}


# --- real files ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name", CLIPS)
def test_real_clip_matches_readme(clips, name):
    joints, end_sites, frames, n_channels, frame_time = CLIPS[name]
    clip = clips[name]
    skel = clip.skeleton
    assert int((~skel.end_site).sum()) == joints and int(skel.end_site.sum()) == end_sites
    assert clip.values.shape == (frames, n_channels) and clip.values.dtype == np.float64
    assert clip.frame_time == frame_time
    assert all(clip.channels[j] == () for j in np.flatnonzero(skel.end_site))
    assert all(skel.names[j] == skel.names[skel.parents[j]] + "_End" for j in np.flatnonzero(skel.end_site))
    # only the first joint carries position channels, written before its ZYX rotations
    assert clip.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    assert all(c == ("Zrotation", "Yrotation", "Xrotation") for c, e in zip(clip.channels[1:], skel.end_site[1:])
               if not e)
    assert skel.names[0] == {31: "Hips", 100: "CC_Base_Hip", 101: "RL_BoneRoot"}[joints]


@pytest.mark.parametrize("name", CLIPS)
def test_real_clip_write_read_is_exact(clips, name, tmp_path):
    clip = clips[name]
    write_bvh(tmp_path / name, clip)
    assert_same_clip(read_bvh(tmp_path / name), clip)
    text = (tmp_path / name).read_text()
    assert text.count("End Site") == int(clip.skeleton.end_site.sum())
    assert "\n\tJOINT " in text and "\n    " not in text  # tab indentation


@pytest.mark.parametrize("name", CLIPS)
def test_real_clip_motion_round_trip(clips, name):
    clip = clips[name]
    motion = clip.to_motion()
    back = motion_to_clip(motion, clip.channels, clip.position_mode)
    assert back.channels == clip.channels and back.frame_time == clip.frame_time
    assert back.position_mode == clip.position_mode
    again = back.to_motion()
    assert np.abs(again.rotations - motion.rotations).max() < 1e-9
    assert np.array_equal(again.translations, motion.translations)
    assert np.array_equal(back.values[:, :3], clip.values[:, :3])  # root positions copied as is


def test_to_motion_by_hand_for_a_cmu_joint(clips):
    clip = clips["cmu_115_02_pickup_box_bend_waist_30fps.bvh"]
    motion = clip.to_motion()
    j = clip.skeleton.index("LeftUpLeg")
    angles = clip.values[:, columns(clip, "LeftUpLeg")]  # Z, Y, X in degrees
    assert np.abs(angles).max() > 10  # a joint that really moves
    for f in range(len(clip.values)):
        z, y, x = angles[f]
        assert np.allclose(motion.rotations[f, j], rz(z) @ ry(y) @ rx(x), atol=1e-12)
    # the root's position channels are its translation; no other joint translates
    assert np.array_equal(motion.translations[:, 0], clip.values[:, :3])
    assert not motion.translations[:, 1:].any()
    assert motion.rotations.shape == (100, 38, 3, 3)


def test_cc_hip_offset_is_added_to_its_position(clips):
    clip = clips["cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh"]
    assert 105 < clip.skeleton.offsets[0, 1] < 106
    _, positions = clip.to_motion().world()
    assert np.allclose(positions[:, 0], clip.skeleton.offsets[0] + clip.values[:, :3])


def test_crlf_tabs_and_blank_lines_parse_identically(clips, shared_data):
    name = "cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh"  # indented with spaces
    lines = (shared_data / name).read_text().splitlines()
    messy = []
    for i, line in enumerate(lines):
        words = line.split()
        indent = "\t" * ((len(line) - len(line.lstrip())) // 4)
        messy.append(indent + "\t  ".join(words) + (" \t" if i % 2 else ""))
        if i % 7 == 0:
            messy.append(" \t")
    text = "\r\n".join(messy) + "\r\n"
    assert "\r\n" in text and "Frame\t  Time:\t  0.016667" in text
    assert_same_clip(parse_bvh(text), clips[name])
    # old Mac OS line ends (CR alone): read alike (was "file:1: unexpected text after HIERARCHY")
    assert_same_clip(parse_bvh(text.replace("\r\n", "\r")), clips[name])


def test_big_file_values_spot_check(clips, shared_data):
    clip = clips[BIG]
    last = (shared_data / BIG).read_text().rstrip("\n").rsplit("\n", 1)[1].split()
    assert np.array_equal(clip.values[-1], [float(w) for w in last])


# --- small hand-made files -----------------------------------------------------------------------

def test_small_file_contents():
    clip = parse_bvh(SMALL)
    assert clip.skeleton.names == ("Hips", "Chest", "Chest_End")
    assert clip.skeleton.parents.tolist() == [-1, 0, 1]
    assert clip.skeleton.end_site.tolist() == [False, False, True]
    assert clip.skeleton.offsets.tolist() == [[0, 0, 0], [0, 5, 0], [0, 3, 0]]
    assert clip.values[1].tolist() == [-1, -2, -3, -10, -20, -30, -5, -6, -7]
    assert clip.frame_time == 0.0333333


def test_any_channel_order_subset_and_positions_on_any_joint():
    text = """HIERARCHY
    ROOT A
    {
      OFFSET 1e-5 0 -2.5E+1
      CHANNELS 3 Xrotation Yrotation Zrotation
      JOINT B
      {
        OFFSET 0 1 0
        CHANNELS 3 Yrotation Zposition Xrotation
        JOINT C
        {
          OFFSET 0 1 0
          CHANNELS 0
        }
      }
    }

    MOTION
    Frames:1
    Frame   Time :0.5

    10 20 30 40 7 50
    """
    clip = parse_bvh(text)
    assert clip.skeleton.offsets[0].tolist() == [1e-5, 0, -25]
    assert clip.channels == (("Xrotation", "Yrotation", "Zrotation"), ("Yrotation", "Zposition", "Xrotation"), ())
    assert clip.frame_time == 0.5
    motion = clip.to_motion()
    assert np.allclose(motion.rotations[0, 0], rx(10) @ ry(20) @ rz(30), atol=1e-12)
    assert np.allclose(motion.rotations[0, 1], ry(40) @ rx(50), atol=1e-12)
    assert np.array_equal(motion.rotations[0, 2], np.eye(3))
    assert motion.translations[0].tolist() == [[0, 0, 0], [0, 0, 7], [0, 0, 0]]
    back = motion_to_clip(motion, clip.channels)
    assert np.allclose(back.values, clip.values, atol=1e-9)  # 2-axis joint: its angles survive


def test_fewer_rotation_channels_keep_only_their_axes():
    skel = Skeleton(("root",), [-1], [[0, 0, 0]])
    rotation = (rz(30) @ rx(20))[None, None]
    clip = motion_to_clip(Motion(skel, rotation, np.zeros((1, 1, 3)), 0.1), [("Zrotation",)])
    assert np.allclose(clip.values, [[30]])  # decomposed as ZXY, X and Y dropped
    clip = motion_to_clip(Motion(skel, rotation, np.zeros((1, 1, 3)), 0.1), [("Xrotation", "Zrotation")])
    assert not np.allclose(clip.to_motion().rotations, rotation)  # Rz @ Rx is not Rx @ Rz


def test_motion_to_clip_rejects_translation_without_position_channel():
    clip = parse_bvh(SMALL)
    motion = clip.to_motion()
    motion.translations[1, 1, 2] = 0.5
    with pytest.raises(ValueError, match="'Chest'.*Zposition"):
        motion_to_clip(motion, clip.channels)
    rest = Skeleton(clip.skeleton.names, clip.skeleton.parents, clip.skeleton.offsets,
                    rest_rotations=np.tile(rz(90), (3, 1, 1)))
    with pytest.raises(ValueError, match="rest rotations"):
        motion_to_clip(Motion(rest, motion.rotations, np.zeros((2, 3, 3)), 0.1), clip.channels)


def test_several_roots():
    text = SMALL.replace("MOTION", "ROOT Prop\n{\n\tOFFSET 1 2 3\n\tCHANNELS 1 Yposition\n}\nMOTION")
    text = text.replace("5 6 7\n", "5 6 7 0.25\n").replace("-7\n", "-7 -0.25\n")
    clip = parse_bvh(text)
    assert clip.skeleton.names == ("Hips", "Chest", "Chest_End", "Prop")
    assert clip.skeleton.parents.tolist() == [-1, 0, 1, -1]
    assert clip.to_motion().translations[:, 3].tolist() == [[0, 0.25, 0], [0, -0.25, 0]]
    assert_same_clip(parse_bvh(format_bvh(clip)), clip)


def test_names_with_spaces_are_joined_as_blender_joins_them():
    """3ds Max Biped writes 'Bip01 L Thigh'; Blender's importer names the bone Bip01_L_Thigh."""
    clip = parse_bvh(SMALL.replace("JOINT Chest", "JOINT Bip01  L Thigh"))
    assert clip.skeleton.names == ("Hips", "Bip01_L_Thigh", "Bip01_L_Thigh_End")
    assert_same_clip(parse_bvh(format_bvh(clip)), clip)


def test_end_site_names_are_made_unique():
    clip = parse_bvh(SMALL.replace("Hips", "Chest_End"))
    assert clip.skeleton.names == ("Chest_End", "Chest", "Chest_End2")


def test_writer_orders_joints_depth_first():
    # root, a, b, a's child: not depth first, so the writer reorders joints and value columns
    skel = Skeleton(("root", "a", "b", "a1"), [-1, 0, 0, 1], np.arange(12.0).reshape(4, 3))
    channels = [("Xposition", "Zrotation"), ("Xrotation",), ("Yrotation",), ("Zrotation",)]
    clip = BvhClip(skel, channels, [[1.5, 2, 3, 4, 5]], 1 / 3)
    back = parse_bvh(format_bvh(clip))
    assert back.skeleton.names == ("root", "a", "a1", "b")
    assert back.values.tolist() == [[1.5, 2, 3, 5, 4]]
    assert back.frame_time == 1 / 3
    assert np.array_equal(back.skeleton.offsets[2], [9, 10, 11])


def test_writer_output_is_exact_for_awkward_numbers():
    clip = parse_bvh(SMALL)
    clip.values[0] = [0.1, 1e-17, -0.0, 1 / 3, 123456.789, 2 ** -30, -1e6, 5e-324, 179.99999999999997]  # 1e6: the limit
    assert_same_clip(parse_bvh(format_bvh(clip)), clip)
    clip.values[1, 0] = np.inf
    with pytest.raises(ValueError, match="finite"):
        format_bvh(clip)


# --- malformed input -----------------------------------------------------------------------------

def edit(*changes) -> str:
    """SMALL with (line, new text) replacements; new text None deletes the line."""
    lines = SMALL.split("\n")
    for line, new in sorted(changes, reverse=True):
        if new is None:
            del lines[line - 1]
        else:
            lines[line - 1] = new
    return "\n".join(lines)


def cut(last_line: int) -> str:
    return "\n".join(SMALL.split("\n")[:last_line]) + "\n"


MALFORMED = [
    ("", 1, "empty file"),
    (" \n\t\n", 1, "empty file"),
    (cut(7), 7, "end of hierarchy"),
    (cut(9), 9, "unbalanced braces.*'Chest'.*cut off"),
    (cut(15), 15, "missing MOTION"),
    (cut(16), 16, "missing 'Frames"),
    (cut(17), 17, "missing 'Frame Time"),
    (cut(18), 18, "Frames: 2 but found only 0"),
    (cut(19), 19, "Frames: 2 but found only 1"),
    (edit((17, "Frames: 3")), 20, "Frames: 3 but found only 2"),
    (SMALL + "0 0 0 0 0 0 0 0 0\n", 21, "more than Frames: 2"),
    (edit((1, "HIERARCH")), 1, "expected 'HIERARCHY'"),
    (edit((2, "JOINT Hips")), 2, "outside any ROOT"),
    (edit((6, "JOINT")), 6, "JOINT needs a name"),
    (edit((6, "JOINT Hips")), 6, "duplicate joint name 'Hips' \\(first on line 2\\)"),
    (edit((8, "\t\tCHANNELS 3 Zrotation Yrotation Xrotation"), (9, "\t\tOFFSET 0 5 0")), 8,
     "expected 'OFFSET', found 'CHANNELS'"),
    (edit((8, "\t\tOFFSET 0 abc 0")), 8, "OFFSET: 'abc' is not a finite number"),
    (edit((8, "\t\tOFFSET 0 5")), 8, "OFFSET needs 3 numbers, found 2"),
    (edit((9, "\t\tCHANNELS 3 Zrotation Yrotation")), 9, "count 3 but 2 channel names"),
    (edit((9, "\t\tCHANNELS x Zrotation")), 9, "channel count"),
    (edit((9, "\t\tCHANNELS 3 Zrotation Yrotation Wrotation")), 9, "unknown channel 'Wrotation'"),
    (edit((9, "\t\tCHANNELS 3 Zrotation Zrotation Xrotation")), 9, "duplicate channel"),
    (edit((12, "\t\t\tOFFSET 0 3 0\n\t\t\tCHANNELS 1 Xrotation")), 13, "unexpected 'CHANNELS' in End Site"),
    (edit((12, "\t\t\tOFFSET 0 3 0\n\t\t\tJOINT Tip")), 13, "End Site cannot have children"),
    (edit((14, "\t}\n}")), 16, "unbalanced braces: '}' without an open joint"),
    (edit((14, None)), 15, "unbalanced braces: joint 'Hips' is not closed"),
    (edit((16, "MOTION 2")), 16, "after MOTION"),
    (edit((17, "Frame: 2")), 17, "expected 'Frames: <count>'"),
    (edit((17, "Frames: abc")), 17, "invalid Frames count 'abc'"),
    (edit((17, "Frames: -1")), 17, "invalid Frames count '-1'"),
    (edit((17, "Frames: 2.5")), 17, "invalid Frames count '2.5'"),
    (edit((18, "Frame Time: 0")), 18, "invalid Frame Time '0'"),
    (edit((18, "Frame Time:")), 18, "invalid Frame Time ''"),
    (edit((18, "Frame Time: abc")), 18, "Frame Time: 'abc' is not a finite number"),
    (edit((18, None)), 18, "expected 'Frame Time"),
    (edit((19, "1 2 3 10 20 30 5 6")), 19, "has 8 values, expected 9"),
    (edit((20, "1 2 3 10 20 30 5 6 7 8")), 20, "has 10 values, expected 9"),
    (edit((19, "1 2 3 10\n20 30 5 6 7")), 19, "has 4 values, expected 9"),  # wrapped row
    (edit((20, "-1 -2 x3 -10 -20 -30 -5 -6 -7")), 20, "MOTION: 'x3' is not a finite number"),
    (edit((20, "-1 -2 -3 -10 -20 -30 -5 nan -7")), 20, "'nan' is not a finite number"),
    # Python's float() takes these: a digit separator, other scripts' digits (Arabic-Indic, full-width)
    (edit((20, "-1 -2 -3 1_000 -20 -30 -5 -6 -7")), 20, "MOTION: '1_000' is not a finite number"),
    (edit((20, "-1 -2 -3 \u0661\u0662 -20 -30 -5 -6 -7")), 20, "MOTION: '\u0661\u0662' is not a finite number"),
    (edit((8, "\t\tOFFSET 0 \uff11\uff12 0")), 8, "OFFSET: '\uff11\uff12' is not a finite number"),
    (edit((18, None), (19, " ".join(["1.25"] * 9) + " 2" * 40)), 18, r"found '1\.25 1\.25 [0-9. ]{40,60}\.\.\.$"),
]


@pytest.mark.parametrize(("text", "line", "problem"), MALFORMED)
def test_malformed_input_names_line_and_problem(text, line, problem):
    with pytest.raises(BvhError, match=f"^<string>:{line}: .*{problem}") as info:
        parse_bvh(text)
    assert info.value.line == line and info.value.source == "<string>"


def test_no_internal_exception_escapes():
    """Cut SMALL at every character, drop or spoil every token: always a clip or a BvhError."""
    spans = [m.span() for m in re.finditer(r"\S+", SMALL)]
    variants = {
        "cut": [SMALL[:k] for k in range(len(SMALL) + 1)],
        "drop": [SMALL[:a] + SMALL[b:] for a, b in spans],
        "spoil": [SMALL[:a] + "#" + SMALL[b:] for a, b in spans],
    }
    parsed = dict.fromkeys(variants, 0)
    for kind, texts in variants.items():
        for text in texts:
            try:
                parse_bvh(text)
                parsed[kind] += 1
            except BvhError as e:
                assert re.match(r"<string>:\d+: \S", str(e)), str(e)
    # valid: the whole file with or without its last newline; "#" as either joint name
    assert parsed == {"cut": 2, "drop": 0, "spoil": 2}


def test_read_errors_name_the_file(tmp_path):
    path = tmp_path / "bad.bvh"
    path.write_text(edit((8, "\t\tOFFSET 0 abc 0")))
    with pytest.raises(BvhError, match=f"^{re.escape(str(path))}:8: OFFSET: 'abc'"):
        read_bvh(path)
    path.write_bytes(SMALL.replace("Chest", "Ch\xe9st").encode("latin-1"))
    with pytest.raises(BvhError, match=f"^{re.escape(str(path))}:6: not UTF-8"):
        read_bvh(path)


def test_an_end_site_with_a_name_reads_as_blender_reads_it():
    """"End Site LeftToe" was refused (expected 'End Site'); Blender's importer reads it, the name ignored."""
    named = parse_bvh(SMALL.replace("\t\tEnd Site\n", "\t\tEnd Site Chest_tip\n"))
    assert_same_clip(named, parse_bvh(SMALL))
    with pytest.raises(BvhError, match="expected 'End Site'"):
        parse_bvh(SMALL.replace("\t\tEnd Site\n", "\t\tEnd Chest_tip\n"))
