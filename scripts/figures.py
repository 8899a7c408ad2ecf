"""Dependency-free stick-figure grids (like Fig. 3 of Mukai et al. 2003) written as PNG.

Rows are methods ("reference", "μ = 0", "estimated", "truth"), columns keyframes;
every cell is one pose seen from the side (default) or the front, all cells at one
scale so poses compare. Only numpy and the standard library (zlib, struct).

    python scripts/figures.py CLIP.bvh --frames 0 24 56 -o /tmp/fig.png

API:

* :func:`render_grid` draws the grid and writes a PNG; :func:`draw_grid` returns
  the image and the :class:`Layout` (pixel position of any world point per cell).
* :func:`write_png` writes an (H, W), (H, W, 3) or (H, W, 4) uint8 array.
* :func:`sides_from_names` guesses right/centre/left (-1/0/1) from joint names.

A cell is a dict (or None for an empty cell):
``positions`` (J, 3) world joint positions (Y up), ``parents`` (J,) parent index
(-1 root), optional ``side`` (J,) -1/0/1 = right/centre/left, optional ``colors``
(J, 3) RGB of the bone ending at each joint (overrides ``side``), optional
``targets`` (K, 3) drawn as filled circles, optional ``ground`` height (world Y).

Views: ``"side"`` (= ``"right"``) looks at the character from its right side,
from -X towards +X, so the screen's horizontal axis is world +Z (forward, to the
right) and vertical is world +Y; ``"left"`` looks from +X; ``"front"`` looks from
+Z towards -Z (horizontal = world +X); ``"back"`` from -Z. Any 3-vector is taken
as the viewing direction (its Y part is ignored). ``"auto"`` is the side view of
the character itself: looking from its right, along its right-to-left axis
estimated from the first cell with a ``side`` array (see :func:`side_view_direction`).
Nearer bones are drawn last.
"""

from __future__ import annotations

import argparse
import re
import struct
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BACKGROUND = (255, 255, 255)
SIDE_COLORS = {-1: (205, 45, 40), 0: (70, 70, 70), 1: (40, 90, 205)}  # right, centre, left
TARGET_COLOR = (240, 150, 0)
GROUND_COLOR = (150, 150, 150)
GRID_COLOR = (215, 215, 215)
TEXT_COLOR = (0, 0, 0)
VIEWS = {"side": (1.0, 0.0, 0.0), "right": (1.0, 0.0, 0.0), "left": (-1.0, 0.0, 0.0),
         "front": (0.0, 0.0, -1.0), "back": (0.0, 0.0, 1.0)}

# 5x7 font: 7 rows per glyph, 2 hex digits each, bit 4 = leftmost column.
_FONT_HEX = {
    " ": "00000000000000", "0": "0E11131519110E", "1": "040C040404040E", "2": "0E11010204081F",
    "3": "1F02040201110E", "4": "02060A121F0202", "5": "1F101E0101110E", "6": "0608101E11110E",
    "7": "1F010204080808", "8": "0E11110E11110E", "9": "0E11110F01020C", "A": "0E1111111F1111",
    "B": "1E11111E11111E", "C": "0E11101010110E", "D": "1C12111111121C", "E": "1F10101E10101F",
    "F": "1F10101E101010", "G": "0E11101711110F", "H": "1111111F111111", "I": "0E04040404040E",
    "J": "0702020202120C", "K": "11121418141211", "L": "1010101010101F", "M": "111B1515111111",
    "N": "11111915131111", "O": "0E11111111110E", "P": "1E11111E101010", "Q": "0E11111115120D",
    "R": "1E11111E141211", "S": "0F10100E01011E", "T": "1F040404040404", "U": "1111111111110E",
    "V": "11111111110A04", "W": "1111111515150A", "X": "11110A040A1111",
    "Y": "1111110A040404", "Z": "1F01020408101F", "=": "00001F001F0000", "-": "0000001F000000",
    ".": "00000000000C0C", ":": "000C0C000C0C00", "μ": "00111111131D10", "+": "0004041F040400",
    "(": "02040808080402", ")": "08040202020408", "/": "00010204081000", ",": "000000000C0408",
    "_": "0000000000001F", "?": "0E110102040004", "%": "18190204081303", "'": "0C040800000000",
}
FONT = {ch: np.array([[(int(h[2 * r:2 * r + 2], 16) >> (4 - c)) & 1 for c in range(5)] for r in range(7)],
                     dtype=bool) for ch, h in _FONT_HEX.items()}
GLYPH_W, GLYPH_H = 5, 7


# --------------------------------------------------------------------- PNG

def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_bytes(image: np.ndarray) -> bytes:
    """PNG file contents of an (H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA uint8 image."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {image.dtype}")
    if image.ndim == 2:
        image = image[:, :, None]
    if image.ndim != 3 or image.shape[2] not in (1, 3, 4) or 0 in image.shape[:2]:
        raise ValueError(f"image must be (H, W), (H, W, 3) or (H, W, 4) and non-empty, got {image.shape}")
    h, w, c = image.shape
    color_type = {1: 0, 3: 2, 4: 6}[c]
    rows = np.concatenate([np.zeros((h, 1), np.uint8), image.reshape(h, w * c)], axis=1)  # filter 0
    ihdr = struct.pack(">IIBBBBB", w, h, 8, color_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr)
            + _chunk(b"IDAT", zlib.compress(np.ascontiguousarray(rows).tobytes(), 9)) + _chunk(b"IEND", b""))


def write_png(path, image: np.ndarray) -> None:
    """Write ``image`` (uint8, (H, W) / (H, W, 3) / (H, W, 4)) as a PNG file."""
    Path(path).write_bytes(png_bytes(image))


# --------------------------------------------------------------------- raster

class Canvas:
    """A float RGB raster (pixel (r, c) has its centre at x = c, y = r)."""

    def __init__(self, width: int, height: int, background=BACKGROUND):
        self.pixels = np.empty((height, width, 3), np.float32)
        self.pixels[:] = background
        self.antialias = True

    def image(self) -> np.ndarray:
        return np.clip(np.rint(self.pixels), 0, 255).astype(np.uint8)

    def segment(self, p0, p1, radius: float, color, clip=None) -> None:
        """A capsule (thick line with round ends) from p0 to p1 (x, y); p0 == p1 gives a disc."""
        h, w = self.pixels.shape[:2]
        x0, y0, x1, y1 = (0, 0, w, h) if clip is None else clip
        (ax, ay), (bx, by) = p0, p1
        c0 = max(int(np.floor(min(ax, bx) - radius - 1)), x0)
        c1 = min(int(np.ceil(max(ax, bx) + radius + 2)), x1)
        r0 = max(int(np.floor(min(ay, by) - radius - 1)), y0)
        r1 = min(int(np.ceil(max(ay, by) + radius + 2)), y1)
        if c0 >= c1 or r0 >= r1:
            return
        px = np.arange(c0, c1, dtype=np.float64)[None, :] - ax
        py = np.arange(r0, r1, dtype=np.float64)[:, None] - ay
        dx, dy = bx - ax, by - ay
        length2 = dx * dx + dy * dy
        t = np.clip((px * dx + py * dy) / length2, 0.0, 1.0) if length2 > 0 else 0.0
        dist = np.hypot(px - t * dx, py - t * dy)
        if self.antialias:
            alpha = np.clip(radius + 0.5 - dist, 0.0, 1.0)
        else:
            alpha = (dist <= radius).astype(np.float64)
        self.blend(r0, c0, alpha, color)

    def blend(self, r0: int, c0: int, alpha: np.ndarray, color) -> None:
        region = self.pixels[r0:r0 + alpha.shape[0], c0:c0 + alpha.shape[1]]
        a = alpha[:, :, None].astype(np.float32)
        region *= 1 - a
        region += a * np.asarray(color, np.float32)

    def text(self, s: str, x: float, y: float, scale: int = 2, color=TEXT_COLOR, anchor: str = "left") -> None:
        """Bitmap text with its top at row y; x is the left edge, centre or right edge (``anchor``)."""
        lines = s.split("\n")
        for k, line in enumerate(lines):
            width = text_size(line, scale)[0]
            left = {"left": x, "center": x - width / 2, "right": x - width}[anchor]
            left, top = round(left), round(y) + k * (GLYPH_H + 3) * scale
            for i, ch in enumerate(_glyph_chars(line)):
                glyph = FONT.get(ch, FONT["?"])
                mask = np.kron(glyph, np.ones((scale, scale), bool))
                self._stamp(mask, top, left + i * (GLYPH_W + 1) * scale, color)

    def _stamp(self, mask: np.ndarray, r0: int, c0: int, color) -> None:
        h, w = self.pixels.shape[:2]
        rr0, cc0 = max(r0, 0), max(c0, 0)
        rr1, cc1 = min(r0 + mask.shape[0], h), min(c0 + mask.shape[1], w)
        if rr0 < rr1 and cc0 < cc1:
            self.blend(rr0, cc0, mask[rr0 - r0:rr1 - r0, cc0 - c0:cc1 - c0].astype(np.float64), color)


def _glyph_chars(line: str) -> list[str]:
    return [ch if ch in FONT else ch.upper() for ch in line]


def text_size(s: str, scale: int = 2) -> tuple[int, int]:
    """(width, height) in pixels of bitmap text (lines separated by newlines)."""
    lines = s.split("\n") if s else []
    if not lines:
        return 0, 0
    width = max(max(len(line) * (GLYPH_W + 1) - 1, 0) for line in lines) * scale
    return width, (len(lines) * (GLYPH_H + 3) - 3) * scale


# --------------------------------------------------------------------- projection and layout

def view_axes(view) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit (horizontal, vertical, depth) world axes of a view; depth grows away from the viewer."""
    if isinstance(view, str):
        if view not in VIEWS:
            raise ValueError(f"unknown view {view!r}; use one of {sorted(VIEWS)} or a 3-vector")
        view = VIEWS[view]
    d = np.array(view, dtype=np.float64).reshape(3)
    d[1] = 0.0
    norm = np.linalg.norm(d)
    if not np.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"view direction {view!r} must have a horizontal (X/Z) part")
    d /= norm
    up = np.array([0.0, 1.0, 0.0])
    return np.cross(d, up), up, d


def side_view_direction(positions, side) -> np.ndarray:
    """Viewing direction (3,) that sees a pose from its right side: the mean left joint
    minus the mean right joint, made horizontal. A character facing +Z gives +X (= "side")."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    side = np.sign(np.asarray(side)).astype(int)
    if not (np.any(side > 0) and np.any(side < 0)):
        raise ValueError("side_view_direction needs left (1) and right (-1) joints")
    d = pos[side > 0].mean(axis=0) - pos[side < 0].mean(axis=0)
    d[1] = 0.0
    if np.linalg.norm(d) < 1e-12:
        raise ValueError("left and right joints coincide in the horizontal plane")
    return d / np.linalg.norm(d)


def _auto_view(cells) -> np.ndarray | str:
    for row in cells:
        for cell in row:
            if cell is not None and cell.get("side") is not None:
                side = np.asarray(cell["side"])
                if np.any(side > 0) and np.any(side < 0):
                    return side_view_direction(cell["positions"], side)
    return "side"


@dataclass
class Layout:
    """Where things are in a rendered grid (pixel coordinates: x = column, y = row)."""

    width: int
    height: int
    left: int  # x of the first cell column
    top: int  # y of the first cell row
    cell_w: int
    cell_h: int
    scale: float  # pixels per world unit, shared by all cells
    y_mid: float  # world height drawn at each cell's vertical centre
    h_mids: list  # per row, per column: world horizontal coordinate at the cell's centre
    axes: tuple  # (horizontal, vertical, depth) world axes

    def cell_rect(self, row: int, col: int) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) of a cell, end exclusive."""
        x0, y0 = self.left + col * self.cell_w, self.top + row * self.cell_h
        return x0, y0, x0 + self.cell_w, y0 + self.cell_h

    def row_of(self, row: int, world_height: float) -> float:
        """Pixel y of a world height (along the view's vertical axis) in grid row ``row``."""
        y0 = self.top + row * self.cell_h
        return y0 + (self.cell_h - 1) / 2 - (world_height - self.y_mid) * self.scale

    def to_pixel(self, row: int, col: int, points) -> np.ndarray:
        """(..., 2) pixel (x, y) of world points (..., 3) in cell (row, col)."""
        p = np.asarray(points, dtype=np.float64)
        x0 = self.left + col * self.cell_w
        hx = (p @ self.axes[0] - self.h_mids[row][col]) * self.scale + x0 + (self.cell_w - 1) / 2
        vy = self.row_of(row, p @ self.axes[1])
        return np.stack([hx, vy], axis=-1)


def _cell_points(cell: dict) -> np.ndarray:
    pts = [np.asarray(cell["positions"], dtype=np.float64).reshape(-1, 3)]
    if cell.get("targets") is not None:
        pts.append(np.asarray(cell["targets"], dtype=np.float64).reshape(-1, 3))
    return np.concatenate(pts)


def _check_cell(cell: dict, where: str) -> None:
    pos = np.asarray(cell["positions"], dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3 or not np.isfinite(pos).all():
        raise ValueError(f"{where}: positions must be a finite (J, 3) array, got shape {pos.shape}")
    parents = np.asarray(cell["parents"])
    if parents.shape != (len(pos),) or np.any(parents >= len(pos)) or np.any(parents < -1):
        raise ValueError(f"{where}: parents must be ({len(pos)},) indices in [-1, {len(pos)})")
    for key in ("side", "colors"):
        if cell.get(key) is not None and len(cell[key]) != len(pos):
            raise ValueError(f"{where}: {key} must have {len(pos)} entries")


def _bone_colors(cell: dict) -> np.ndarray:
    n = len(cell["positions"])
    if cell.get("colors") is not None:
        return np.asarray(cell["colors"], dtype=np.float64).reshape(n, 3)
    side = np.zeros(n, int) if cell.get("side") is None else np.sign(np.asarray(cell["side"])).astype(int)
    return np.array([SIDE_COLORS[int(s)] for s in side], dtype=np.float64)


def draw_grid(cells, *, row_labels=None, col_labels=None, cell_size=(220, 260), view="side",
              line_width: float | None = None, font_scale: int = 2, antialias: bool = True,
              padding: float = 0.08, center: str = "cell") -> tuple[np.ndarray, Layout]:
    """The grid image (H, W, 3) uint8 and its layout; see :func:`render_grid`."""
    cells = [list(row) for row in cells]
    n_rows = len(cells)
    n_cols = max((len(row) for row in cells), default=0)
    if n_rows == 0 or n_cols == 0:
        raise ValueError("cells must hold at least one row with one cell")
    cells = [row + [None] * (n_cols - len(row)) for row in cells]
    row_labels = [""] * n_rows if row_labels is None else [str(s) for s in row_labels]
    col_labels = [""] * n_cols if col_labels is None else [str(s) for s in col_labels]
    if len(row_labels) != n_rows or len(col_labels) != n_cols:
        raise ValueError(f"{len(row_labels)} row labels / {len(col_labels)} column labels "
                         f"for {n_rows} rows x {n_cols} columns")
    for r, row in enumerate(cells):
        for c, cell in enumerate(row):
            if cell is not None:
                _check_cell(cell, f"cell ({r}, {c})")
    cell_w, cell_h = (int(v) for v in cell_size)
    axes = view_axes(_auto_view(cells) if isinstance(view, str) and view == "auto" else view)

    # one scale: fit the widest cell (or column) horizontally and all cells' height range vertically
    if center not in ("cell", "column"):
        raise ValueError(f"center must be 'cell' or 'column', got {center!r}")
    heights, spans_h = [], [[None] * n_cols for _ in range(n_rows)]
    for r, row in enumerate(cells):
        for c, cell in enumerate(row):
            if cell is None:
                continue
            pts = _cell_points(cell)
            hs = pts @ axes[0]
            heights.append(pts @ axes[1])
            if cell.get("ground") is not None:
                heights.append(np.array([float(cell["ground"])]))
            spans_h[r][c] = (float(hs.min()), float(hs.max()))
    if center == "column":
        for c in range(n_cols):
            col = [s for s in (spans_h[r][c] for r in range(n_rows)) if s is not None]
            union = (min(s[0] for s in col), max(s[1] for s in col)) if col else None
            for r in range(n_rows):
                spans_h[r][c] = union if spans_h[r][c] is not None else None
    widest = max((s[1] - s[0] for row in spans_h for s in row if s is not None), default=0.0)
    h_mids = [[0.0 if s is None else (s[0] + s[1]) / 2 for s in row] for row in spans_h]
    all_y = np.concatenate(heights) if heights else np.zeros(1)
    y_lo, y_hi = float(all_y.min()), float(all_y.max())
    usable_w, usable_h = cell_w * (1 - 2 * padding), cell_h * (1 - 2 * padding)
    spans = [s for s in ((widest, usable_w), (y_hi - y_lo, usable_h)) if s[0] > 1e-12]
    scale = min(u / s for s, u in spans) if spans else 1.0

    pad = 4 * font_scale
    label_w = max(text_size(s, font_scale)[0] for s in row_labels)
    label_h = max(text_size(s, font_scale)[1] for s in col_labels)
    left = label_w + 2 * pad if label_w else pad
    top = label_h + 2 * pad if label_h else pad
    width, height = left + n_cols * cell_w + pad, top + n_rows * cell_h + pad
    layout = Layout(width, height, left, top, cell_w, cell_h, scale, (y_lo + y_hi) / 2, h_mids, axes)

    canvas = Canvas(width, height)
    canvas.antialias = antialias
    radius = (0.011 * min(cell_w, cell_h) if line_width is None else line_width / 2)
    for r, row in enumerate(cells):
        for c, cell in enumerate(row):
            x0, y0, x1, y1 = layout.cell_rect(r, c)
            canvas.pixels[y0:y1, x0] = GRID_COLOR
            canvas.pixels[y0:y1, x1 - 1] = GRID_COLOR
            canvas.pixels[y0, x0:x1] = GRID_COLOR
            canvas.pixels[y1 - 1, x0:x1] = GRID_COLOR
            if cell is None:
                continue
            inner = (x0 + 1, y0 + 1, x1 - 1, y1 - 1)
            if cell.get("ground") is not None:
                gy = layout.row_of(r, float(cell["ground"]))
                canvas.segment((x0 + 4, gy), (x1 - 5, gy), max(radius * 0.5, 0.75), GROUND_COLOR, inner)
            _draw_pose(canvas, layout, r, c, cell, radius, inner)
    for r, s in enumerate(row_labels):
        if s:
            x0, y0, x1, y1 = layout.cell_rect(r, 0)
            canvas.text(s, left - pad, (y0 + y1) / 2 - text_size(s, font_scale)[1] / 2, font_scale,
                        anchor="right")
    for c, s in enumerate(col_labels):
        if s:
            x0, y0, x1, y1 = layout.cell_rect(0, c)
            canvas.text(s, (x0 + x1) / 2, top - pad - text_size(s, font_scale)[1], font_scale, anchor="center")
    return canvas.image(), layout


def _draw_pose(canvas: Canvas, layout: Layout, r: int, c: int, cell: dict, radius: float, clip) -> None:
    pos = np.asarray(cell["positions"], dtype=np.float64)
    parents = np.asarray(cell["parents"], dtype=int)
    xy = layout.to_pixel(r, c, pos)
    depth = pos @ layout.axes[2]
    colors = _bone_colors(cell)
    bones = [j for j in range(len(pos)) if parents[j] >= 0]
    # farthest first, so nearer limbs cover farther ones
    for j in sorted(bones, key=lambda j: -(depth[j] + depth[parents[j]])):
        canvas.segment(xy[parents[j]], xy[j], radius, colors[j], clip)
    if not bones:
        for j in range(len(pos)):
            canvas.segment(xy[j], xy[j], radius * 1.5, colors[j], clip)
    if cell.get("targets") is not None:
        for p in layout.to_pixel(r, c, np.asarray(cell["targets"], dtype=np.float64).reshape(-1, 3)):
            canvas.segment(p, p, radius * 2.2 + 1, (60, 40, 0), clip)
            canvas.segment(p, p, radius * 2.2, TARGET_COLOR, clip)


def render_grid(cells: list[list[dict]], path, *, row_labels=None, col_labels=None, cell_size=(220, 260),
                view="side", **options) -> None:
    """Draw a grid of stick figures and write it as a PNG.

    Args:
        cells: rows of cell dicts (see the module docstring); None leaves a cell empty,
            short rows are padded with empty cells.
        path: PNG file to write.
        row_labels: one string per row, drawn right-aligned left of the row (or None).
        col_labels: one string per column, drawn centred above it (or None).
        cell_size: (width, height) of a cell in pixels.
        view: "side" (default; horizontal = world Z forward, vertical = world Y up),
            "left", "front", "back", "auto" (the character's own right side) or a
            viewing direction 3-vector.
        **options: ``line_width`` (pixels), ``font_scale`` (int, default 2),
            ``antialias`` (default True), ``padding`` (fraction of a cell kept free),
            ``center``: "cell" (default) centres each pose in its cell, "column" gives
            all cells of a column one horizontal offset (same world point, same pixel
            column, e.g. shared targets line up across methods).
    """
    image, _ = draw_grid(cells, row_labels=row_labels, col_labels=col_labels, cell_size=cell_size,
                         view=view, **options)
    write_png(path, image)


# --------------------------------------------------------------------- helpers

def sides_from_names(names) -> np.ndarray:
    """(J,) -1 right / 0 centre / 1 left, from names like LeftArm, RHipJoint, upper_arm.L, CC_Base_L_Calf."""
    out = np.zeros(len(names), int)
    for j, name in enumerate(names):
        words = {w.lower() for w in re.split(r"[_.:\s-]+", name) if w}
        for side, word in ((1, "left"), (-1, "right")):
            letter = word[0]
            if (word in name.lower() or letter in words
                    or re.match(rf"{letter.upper()}[A-Z][a-z]", name)):  # LHipJoint, RThumb (not ROOT)
                out[j] = side
                break
    return out


def bvh_cells(path, frames, ground: float | None = 0.0) -> list[dict]:
    """One cell per frame of a BVH file (world positions in file units)."""
    repo = Path(__file__).resolve().parents[1]
    if str(repo) not in sys.path:
        sys.path.insert(0, str(repo))
    from core.bvh import read_bvh

    clip = read_bvh(path)
    _, positions = clip.to_motion().world()
    side = sides_from_names(clip.skeleton.names)
    return [{"positions": positions[f], "parents": np.asarray(clip.skeleton.parents), "side": side,
             "ground": ground} for f in frames]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("bvh")
    parser.add_argument("--frames", type=int, nargs="+", default=[0])
    parser.add_argument("--view", default="auto")
    parser.add_argument("--label", default="")
    parser.add_argument("-o", "--output", default="figure.png")
    args = parser.parse_args(argv)
    cells = bvh_cells(args.bvh, args.frames)
    render_grid([cells], args.output, row_labels=[args.label], col_labels=[f"F{f}" for f in args.frames],
                view=args.view)
    print(args.output)


if __name__ == "__main__":
    main()
