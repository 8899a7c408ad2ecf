"""scripts/figures.py: PNG writer, stick-figure grid rendering, labels, shared scale, real BVH."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from core.bvh import read_bvh

from .conftest import script_module

figures = script_module("figures", as_name="datapose_figures")

SIGNATURE = b"\x89PNG\r\n\x1a\n"
CMU_CLIP = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"


def decode_png(data: bytes) -> np.ndarray:
    """A tiny 8-bit, non-interlaced, filter-type-0-only PNG decoder (checks every CRC)."""
    assert data[:8] == SIGNATURE
    k, ihdr, idat = 8, None, b""
    while k < len(data):
        (length,) = struct.unpack(">I", data[k:k + 4])
        kind, body = data[k + 4:k + 8], data[k + 8:k + 8 + length]
        (crc,) = struct.unpack(">I", data[k + 8 + length:k + 12 + length])
        assert crc == zlib.crc32(kind + body) & 0xFFFFFFFF, f"bad CRC in {kind}"
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        elif kind == b"IEND":
            assert k + 12 + length == len(data)
        k += 12 + length
    w, h, depth, color_type, _, _, interlace = ihdr
    assert depth == 8 and interlace == 0
    channels = {0: 1, 2: 3, 6: 4}[color_type]
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + w * channels)
    assert np.all(raw[:, 0] == 0), "only filter type 0 is supported"
    return raw[:, 1:].reshape(h, w, channels)


def ihdr_size(data: bytes) -> tuple[int, int]:
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def stick(height=1.0, x=0.0):
    """A 3-joint vertical stick (root at the ground, centre joint, head), in world Y."""
    return {"positions": np.array([[x, 0.0, 0.0], [x, height / 2, 0.0], [x, height, 0.0]]),
            "parents": np.array([-1, 0, 1]), "side": np.array([0, 0, 0]), "targets": None, "ground": None}


def is_background(px) -> bool:
    return tuple(int(v) for v in px) == figures.BACKGROUND


def test_write_png_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    for shape in [(7, 13, 3), (5, 4), (3, 9, 4), (1, 1, 3)]:
        image = rng.integers(0, 256, shape, dtype=np.uint8)
        path = tmp_path / "a.png"
        figures.write_png(path, image)
        data = path.read_bytes()
        assert data.startswith(SIGNATURE)
        assert ihdr_size(data) == (shape[1], shape[0])
        back = decode_png(data)
        assert back.tobytes() == image.tobytes()
        assert back.reshape(image.shape).shape == image.shape


def test_write_png_rejects_bad_images(tmp_path):
    with pytest.raises(ValueError, match="uint8"):
        figures.write_png(tmp_path / "a.png", np.zeros((2, 2, 3)))
    with pytest.raises(ValueError):
        figures.write_png(tmp_path / "a.png", np.zeros((2, 2, 2), np.uint8))


def test_bone_pixels_and_background(tmp_path):
    path = tmp_path / "g.png"
    cells = [[stick()]]
    figures.render_grid(cells, path, row_labels=None, col_labels=None, cell_size=(100, 120))
    image = decode_png(path.read_bytes())
    drawn, layout = figures.draw_grid(cells, cell_size=(100, 120))
    assert np.array_equal(image, drawn)
    assert image.shape == (layout.height, layout.width, 3)
    # the middle of the bone root -> centre joint, from the layout and independently (cell centre column)
    x, y = layout.to_pixel(0, 0, [0.0, 0.25, 0.0])
    x0, y0, x1, y1 = layout.cell_rect(0, 0)
    assert abs(x - (x0 + x1 - 1) / 2) < 1e-9
    assert tuple(image[round(y), round(x)]) == figures.SIDE_COLORS[0]
    # the stick fills the cell height less the padding (8% top and bottom)
    top, bottom = layout.to_pixel(0, 0, [[0, 1, 0], [0, 0, 0]])[:, 1]
    assert bottom - top == pytest.approx(120 * (1 - 2 * 0.08))
    assert (top - y0) == pytest.approx(y1 - 1 - bottom)
    # far from the bone: background, inside the same cell
    assert is_background(image[round(y), x0 + 8])
    assert is_background(image[round(y), x1 - 8])


def test_side_colours_targets_and_ground(tmp_path):
    # a "T": centre spine, a right arm (-X) and a left arm (+X), seen from the front
    pos = np.array([[0, 0, 0], [0, 1, 0], [-0.5, 1, 0], [0.5, 1, 0]], float)
    cell = {"positions": pos, "parents": np.array([-1, 0, 1, 1]), "side": np.array([0, 0, -1, 1]),
            "targets": np.array([[0.0, 0.5, 0.0]]), "ground": -0.1}
    image, layout = figures.draw_grid([[cell]], view="front", cell_size=(160, 160))
    # looking at the front (from +Z), the character's right (-X) is on the screen's left
    xr, yr = layout.to_pixel(0, 0, [-0.25, 1, 0])
    xl, yl = layout.to_pixel(0, 0, [0.25, 1, 0])
    assert xr < xl
    assert tuple(image[round(yr), round(xr)]) == figures.SIDE_COLORS[-1]
    assert tuple(image[round(yl), round(xl)]) == figures.SIDE_COLORS[1]
    xt, yt = layout.to_pixel(0, 0, [0.0, 0.5, 0.0])
    assert tuple(image[round(yt), round(xt)]) == figures.TARGET_COLOR
    gy = layout.row_of(0, -0.1)
    assert tuple(image[round(gy), round(xt) + 30]) == figures.GROUND_COLOR
    # the side view from the right (default) puts world Z to the right, X collapses
    axes = figures.view_axes("side")
    assert np.allclose(axes[0], [0, 0, 1]) and np.allclose(axes[1], [0, 1, 0])
    assert np.allclose(figures.view_axes("front")[0], [1, 0, 0])
    # per-bone colours override sides
    colored = dict(cell, colors=np.tile([10, 200, 10], (4, 1)))
    image2, _ = figures.draw_grid([[colored]], view="front", cell_size=(160, 160))
    assert tuple(image2[round(yr), round(xr)]) == (10, 200, 10)


def test_labels_are_dark_in_the_label_area():
    cells = [[stick(), stick()], [stick(), stick()]]
    kw = {"cell_size": (100, 120)}
    labelled, lay = figures.draw_grid(cells, row_labels=["REFERENCE", "μ = 0"], col_labels=["0", "1.5"], **kw)
    plain, lay0 = figures.draw_grid(cells, **kw)
    assert lay.left > lay0.left and lay.top > lay0.top
    # row labels: left of the cells, within each row; column labels: above the cells
    for r in range(2):
        x0, y0, x1, y1 = lay.cell_rect(r, 0)
        area = labelled[y0:y1, :x0]
        assert (area.max(axis=2) < 60).sum() > 20
    for c in range(2):
        x0, y0, x1, y1 = lay.cell_rect(0, c)
        area = labelled[:y0, x0:x1]
        assert (area.max(axis=2) < 60).sum() > 5
    x0, y0, _, _ = lay0.cell_rect(0, 0)
    assert (plain[:y0].max(axis=2) < 60).sum() == 0 and (plain[:, :x0].max(axis=2) < 60).sum() == 0
    # every character used has a glyph; lower case maps to upper case
    assert all(ch in figures.FONT for ch in "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789=-.:μ ")
    assert figures.text_size("abc") == figures.text_size("ABC") == (2 * (3 * 6 - 1), 14)


def test_all_cells_share_one_scale():
    cells = [[stick(1.0), stick(2.0, x=5.0)]]
    image, layout = figures.draw_grid(cells, view="front", cell_size=(120, 200))
    figure_rows = []
    for c in range(2):
        x0, y0, x1, y1 = layout.cell_rect(0, c)
        inner = image[y0 + 1:y1 - 1, x0 + 1:x1 - 1]
        figure_rows.append(int(np.any(inner.max(axis=2) < 200, axis=1).sum()))
    assert figure_rows[1] / figure_rows[0] == pytest.approx(2.0, rel=0.08)
    # ... and both stand on the same pixel row (shared vertical placement)
    assert layout.to_pixel(0, 0, [0, 0, 0])[1] == layout.to_pixel(0, 1, [5, 0, 0])[1]


def test_center_column_lines_up_rows():
    cells = [[stick(1.0, x=0.0)], [stick(1.0, x=0.2)]]
    kw = {"view": "front", "cell_size": (120, 120)}
    _, per_cell = figures.draw_grid(cells, **kw)
    _, per_column = figures.draw_grid(cells, center="column", **kw)
    p = [0.0, 0.5, 0.0]
    assert per_cell.to_pixel(0, 0, p)[0] == per_cell.to_pixel(1, 0, [0.2, 0.5, 0.0])[0]
    assert per_column.to_pixel(0, 0, p)[0] == pytest.approx(per_column.to_pixel(1, 0, p)[0])
    assert per_column.scale == pytest.approx(per_cell.scale)  # the height still sets the scale
    with pytest.raises(ValueError, match="center"):
        figures.draw_grid(cells, center="row")


def test_sides_from_names():
    names = ["Hips", "LHipJoint", "LeftUpLeg", "RHipJoint", "RightArm", "Spine", "upper_arm.L",
             "CC_Base_R_Calf", "LowerBack", "Head"]
    assert figures.sides_from_names(names).tolist() == [0, 1, 1, -1, -1, 0, 1, -1, 0, 0]


def test_real_bvh_pickup_box(shared_data, tmp_path):
    clip = read_bvh(shared_data / CMU_CLIP)
    _, world = clip.to_motion().world()
    parents = np.asarray(clip.skeleton.parents)
    side = figures.sides_from_names(clip.skeleton.names)
    frames = [0, 24, 56]
    cells = [[{"positions": world[f], "parents": parents, "side": side, "targets": None, "ground": 0.0}
              for f in frames]]
    path = tmp_path / "pickup.png"
    labels = {"row_labels": ["TRUTH"], "col_labels": [f"F{f}" for f in frames]}
    figures.render_grid(cells, path, view="auto", **labels)
    data = path.read_bytes()
    _, layout = figures.draw_grid(cells, view="auto", **labels)
    assert ihdr_size(data) == (layout.width, layout.height)
    assert layout.width > 3 * 220 and layout.height > 260
    image = decode_png(data)
    assert image.shape == (layout.height, layout.width, 3)
    # this clip faces world +X (its left is world -Z): seen from its right we look along -Z
    d = figures.side_view_direction(world[0], side)
    assert d[2] < -0.9
    # the character bends down at frame 24: its head is lower than at frame 0
    head = clip.skeleton.names.index("Head")
    y0 = layout.to_pixel(0, 0, world[0][head])[1]
    y24 = layout.to_pixel(0, 1, world[24][head])[1]
    assert y24 > y0 + 30
