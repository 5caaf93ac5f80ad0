"""Top-down frames of the robot, its corridor and the crowd, and GIF / MP4 writers.

Rendering is plain Pillow drawing on a fixed world-to-pixel transform, supersampled and
downscaled so that circles and thick lines look smooth without anti-aliasing primitives.
Only Pillow and numpy are needed to draw and to write GIFs; MP4 needs imageio and
imageio-ffmpeg, which are imported only when an MP4 is written.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from PIL import Image, ImageDraw, ImageFilter, ImageFont

FloatArray = NDArray[np.float64]
RGB = tuple[int, int, int]

BACKGROUND: RGB = (250, 250, 247)
CORRIDOR_FILL: RGB = (222, 232, 242)
CORRIDOR_EDGE: RGB = (120, 150, 185)
PATH_COLOUR: RGB = (90, 90, 90)
GOAL_COLOUR: RGB = (40, 150, 70)
ROBOT_COLOUR: RGB = (30, 100, 200)
HUMAN_COLOUR: RGB = (230, 120, 40)
STATIC_HUMAN_COLOUR: RGB = (140, 80, 180)
TEXT_COLOUR: RGB = (30, 30, 30)
OUTCOME_COLOURS: dict[str, RGB] = {
    "success": (20, 150, 50),
    "safety_human": (210, 30, 30),
    "safety_corridor": (210, 30, 30),
    "end_deviation": (215, 130, 0),
    "actuation": (215, 130, 0),
    "timeout": (110, 110, 110),
}
MARKER_COLOURS: dict[str, RGB] = {"OOD": (0, 165, 165), "override": (210, 30, 30)}
MARKER_LABELS: dict[str, str] = {
    "OOD": "OOD: CVMM check passed",
    "override": "heuristic override (CVMM: unsafe)",
}

# Drawing at twice the size and downscaling gives smooth edges at a small cost.
_SUPERSAMPLE = 2
# Metres of empty space around the path and corridor when the view is fitted automatically.
_VIEW_MARGIN = 0.5
# Opacity of the oldest and the newest trail segment.
_TRAIL_ALPHA = (25, 200)


@dataclass
class RenderFrame:
    """Everything one frame shows, in world coordinates (metres, radians).

    Attributes:
        path_nodes: ``(N, 2)`` nodes of the path being followed.
        corridor_half_width: corridor half-width in metres (paper: 1.6).
        robot_pose: robot ``(x, y, theta)``.
        robot_radius: robot radius in metres.
        robot_trail: ``(T, 2)`` past robot positions, oldest first.
        human_positions: ``(n, 2)`` human positions (one row per slot).
        human_active: ``(n,)`` which rows hold a human; inactive rows are not drawn.
        human_trails: one ``(T_i, 2)`` array of past positions per row, oldest first.
        human_radius: human radius in metres.
        human_static: ``(n,)`` which humans stand still (drawn in another colour), or
            ``None`` for none.
        step: step index shown in the caption.
        time: simulated time in seconds shown in the caption.
        outcome: the current outcome (``"success"``, ``"safety_human"``, ...) or ``None``.
        title: a title line (scenario name, for example), or ``None``.
        policy: the policy's name, shown after the title, or ``None``.
        annotation: a per-step note such as the chosen action, shown at the bottom.
        episode: an episode counter such as ``"episode 2/10"``, shown under the title.
        marker: a safety-pipeline event of this step (``"OOD"``: out of distribution, the
            CVMM check let the action through; ``"override"``: the heuristic replaced it),
            drawn as a ring around the robot and named in the caption, or ``None``.
        legend: draw the legend of the symbols (bottom right).

    """

    path_nodes: FloatArray
    corridor_half_width: float
    robot_pose: tuple[float, float, float]
    robot_radius: float = 0.3
    robot_trail: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    human_positions: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    human_active: NDArray[np.bool_] | None = None
    human_trails: list[FloatArray] = field(default_factory=list)
    human_radius: float = 0.3
    human_static: NDArray[np.bool_] | None = None
    step: int = 0
    time: float = 0.0
    outcome: str | None = None
    title: str | None = None
    policy: str | None = None
    annotation: str | None = None
    episode: str | None = None
    marker: str | None = None
    legend: bool = True


def fit_view_bounds(
    path_nodes: ArrayLike, corridor_half_width: float, margin: float = _VIEW_MARGIN
) -> tuple[float, float, float, float]:
    """Return the world rectangle ``(xmin, ymin, xmax, ymax)`` holding the corridor.

    Use the result as ``view_bounds`` for every frame of a video so that the view does not
    jump when the path changes.
    """
    pts = np.asarray(path_nodes, dtype=np.float64).reshape(-1, 2)
    grow = corridor_half_width + margin
    lo = pts.min(axis=0) - grow
    hi = pts.max(axis=0) + grow
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


class _View:
    """Uniform-scale world-to-pixel map with the world rectangle centred in the image."""

    def __init__(self, bounds: tuple[float, float, float, float], width: int, height: int):
        xmin, ymin, xmax, ymax = bounds
        if not (xmax > xmin and ymax > ymin):
            raise ValueError(f"view_bounds must have xmin < xmax and ymin < ymax, got {bounds}")
        self.scale = min(width / (xmax - xmin), height / (ymax - ymin))
        # Centre the world rectangle; y is flipped because image rows grow downward.
        self.ox = width / 2.0 - self.scale * (xmin + xmax) / 2.0
        self.oy = height / 2.0 + self.scale * (ymin + ymax) / 2.0

    def px(self, xy: ArrayLike) -> FloatArray:
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.column_stack([self.ox + self.scale * p[:, 0], self.oy - self.scale * p[:, 1]])

    def length(self, metres: float) -> float:
        return metres * self.scale


def _points(p: FloatArray) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in p]


def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError, ImportError):  # Pillow without FreeType: fixed bitmap font
        return ImageFont.load_default()


def _draw_corridor(img: Image.Image, view: _View, nodes: FloatArray, half_width: float) -> None:
    """Fill the corridor band and outline it.

    The corridor is every point within ``half_width`` of the path (the deviation that the
    corridor raise measures): the union of one rectangle per segment and one disc per node.
    Drawing that union exactly avoids the slivers a thick polyline leaves at its joints, and
    the outline is taken from the filled mask so that it follows the union's true boundary.
    """
    mask = Image.new("L", img.size, 0)
    draw = ImageDraw.Draw(mask)
    pts = view.px(nodes)
    r = view.length(half_width)
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    for a, d, ln in zip(pts[:-1], seg, seg_len, strict=True):
        if ln <= 1e-9:
            continue
        nrm = np.array([-d[1], d[0]]) * (r / ln)
        b = a + d
        quad = [a + nrm, b + nrm, b - nrm, a - nrm]
        draw.polygon([(float(q[0]), float(q[1])) for q in quad], fill=255)
    for x, y in pts:
        draw.ellipse((x - r, y - r, x + r, y + r), fill=255)
    inner = mask.filter(ImageFilter.MinFilter(2 * _SUPERSAMPLE + 1))
    img.paste(CORRIDOR_FILL, mask=mask)
    edge = Image.fromarray(
        ((np.asarray(mask) > 127) & (np.asarray(inner) <= 127)).astype(np.uint8) * 255
    )
    img.paste(CORRIDOR_EDGE, mask=edge)


def _static_layer(
    nodes: FloatArray, half_width: float, bounds: tuple[float, float, float, float], W: int, H: int
) -> Image.Image:
    """Background, corridor, path and goal: what stays the same over a video's frames."""
    key = (nodes.tobytes(), nodes.shape, half_width, bounds, W, H)
    cached = _STATIC_CACHE.get(key)
    if cached is not None:
        return cached.copy()
    view = _View(bounds, W, H)
    img = Image.new("RGB", (W, H), BACKGROUND)
    if len(nodes):
        _draw_corridor(img, view, nodes, half_width)
        draw = ImageDraw.Draw(img)
        ss = _SUPERSAMPLE
        if len(nodes) > 1:
            draw.line(_points(view.px(nodes)), fill=PATH_COLOUR, width=2 * ss, joint="curve")
        gx, gy = view.px(nodes[-1])[0]
        g = 5 * ss
        draw.rectangle((gx - g, gy - g, gx + g, gy + g), outline=GOAL_COLOUR, width=2 * ss)
    # A video alternates between a few paths at most (the paper cycles four).
    if len(_STATIC_CACHE) >= 8:
        _STATIC_CACHE.pop(next(iter(_STATIC_CACHE)))
    _STATIC_CACHE[key] = img
    return img.copy()


_STATIC_CACHE: dict[tuple[Any, ...], Image.Image] = {}


def _draw_trail(
    layer: ImageDraw.ImageDraw, view: _View, trail: FloatArray, colour: RGB, width: int
) -> None:
    """Draw a trail whose segments fade from faint (oldest) to strong (newest)."""
    pts = view.px(trail)
    n = len(pts) - 1
    if n < 1:
        return
    lo, hi = _TRAIL_ALPHA
    for i in range(n):
        alpha = int(lo + (hi - lo) * (i + 1) / n)
        seg = [(float(pts[i, 0]), float(pts[i, 1])), (float(pts[i + 1, 0]), float(pts[i + 1, 1]))]
        layer.line(seg, fill=(*colour, alpha), width=width)


def _disc(
    draw: ImageDraw.ImageDraw, centre: FloatArray, r: float, fill: RGB, outline: RGB, width: int
) -> None:
    x, y = float(centre[0]), float(centre[1])
    draw.ellipse((x - r, y - r, x + r, y + r), fill=fill, outline=outline, width=width)


def _darker(c: RGB, f: float = 0.6) -> RGB:
    return (int(c[0] * f), int(c[1] * f), int(c[2] * f))


def _text_box(
    draw: ImageDraw.ImageDraw,
    xy: tuple[float, float],
    text: str,
    font: Any,
    colour: RGB,
    pad: int,
    anchor: str = "la",
) -> float:
    """Write text on a light box so it stays readable; return the box's bottom edge."""
    box = draw.textbbox(xy, text, font=font, anchor=anchor)
    draw.rectangle(
        (box[0] - pad, box[1] - pad, box[2] + pad, box[3] + pad), fill=(255, 255, 255, 200)
    )
    draw.text(xy, text, font=font, fill=(*colour, 255), anchor=anchor)
    return float(box[3] + pad)


def render_frame(
    frame: RenderFrame,
    size: tuple[int, int] = (480, 480),
    view_bounds: tuple[float, float, float, float] | None = None,
) -> NDArray[np.uint8]:
    """Draw one top-down frame.

    Args:
        frame: what to draw.
        size: image ``(width, height)`` in pixels.
        view_bounds: world rectangle ``(xmin, ymin, xmax, ymax)`` to show, kept at a uniform
            scale and centred. ``None`` fits the path and its corridor with a margin; pass a
            fixed rectangle (for example from :func:`fit_view_bounds`) for every frame of a
            video so the view stays still.

    Returns:
        ``(height, width, 3)`` uint8 RGB image.

    """
    width, height = int(size[0]), int(size[1])
    if width < 1 or height < 1:
        raise ValueError(f"size must be positive, got {size}")
    nodes = np.asarray(frame.path_nodes, dtype=np.float64).reshape(-1, 2)
    bounds = _frame_bounds(frame, nodes, view_bounds)
    ss = _SUPERSAMPLE
    W, H = width * ss, height * ss
    view = _View(bounds, W, H)
    img = _static_layer(nodes, frame.corridor_half_width, bounds, W, H)
    active, static = _human_flags(frame)
    img = _draw_trails(img, view, (W, H), frame, active, static, ss)
    draw = ImageDraw.Draw(img)
    _draw_humans(draw, view, frame, active, static, ss)
    _draw_robot(draw, view, frame, ss)
    _draw_captions(img, frame, ss)
    if frame.legend:
        _draw_legend(img, ss)
    small = img.resize((width, height), Image.Resampling.LANCZOS) if ss > 1 else img
    return np.asarray(small, dtype=np.uint8)


def _frame_bounds(
    frame: RenderFrame,
    nodes: FloatArray,
    view_bounds: tuple[float, float, float, float] | None,
) -> tuple[float, float, float, float]:
    """``view_bounds`` as floats; by default the path's fit, or 10 m around a path-less robot."""
    if view_bounds is None:
        if len(nodes):
            view_bounds = fit_view_bounds(nodes, frame.corridor_half_width)
        else:
            x, y = frame.robot_pose[0], frame.robot_pose[1]
            view_bounds = (x - 5.0, y - 5.0, x + 5.0, y + 5.0)
    xmin, ymin, xmax, ymax = (float(v) for v in view_bounds)
    return (xmin, ymin, xmax, ymax)


def _human_flags(frame: RenderFrame) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Which humans are active (drawn) and which static, one flag each (defaults: all, none)."""
    n_humans = len(frame.human_positions)
    active = (
        np.ones(n_humans, dtype=bool)
        if frame.human_active is None
        else np.asarray(frame.human_active, dtype=bool)
    )
    static = (
        np.zeros(n_humans, dtype=bool)
        if frame.human_static is None
        else np.asarray(frame.human_static, dtype=bool)
    )
    return active, static


def _draw_trails(
    img: Image.Image,
    view: _View,
    size: tuple[int, int],
    frame: RenderFrame,
    active: NDArray[np.bool_],
    static: NDArray[np.bool_],
    ss: int,
) -> Image.Image:
    """``img`` (RGB, ``size`` pixels) with the active humans' and the robot's trails over it."""
    # Trails and captions are translucent, so they go on an overlay composited at the end.
    overlay = Image.new("RGBA", size, (0, 0, 0, 0))
    odraw = ImageDraw.Draw(overlay)
    n_humans = len(frame.human_positions)
    for i, trail in enumerate(frame.human_trails):
        if i < n_humans and not active[i]:
            continue
        colour = STATIC_HUMAN_COLOUR if i < n_humans and static[i] else HUMAN_COLOUR
        _draw_trail(odraw, view, np.asarray(trail, dtype=np.float64), colour, 2 * ss)
    _draw_trail(odraw, view, np.asarray(frame.robot_trail, dtype=np.float64), ROBOT_COLOUR, 3 * ss)
    return Image.alpha_composite(img.convert("RGBA"), overlay).convert("RGB")


def _draw_humans(
    draw: ImageDraw.ImageDraw,
    view: _View,
    frame: RenderFrame,
    active: NDArray[np.bool_],
    static: NDArray[np.bool_],
    ss: int,
) -> None:
    """Draw each active human as a disc, static ones in their own colour."""
    hr = view.length(frame.human_radius)
    for i, p in enumerate(view.px(frame.human_positions) if len(frame.human_positions) else []):
        if not active[i]:
            continue
        colour = STATIC_HUMAN_COLOUR if static[i] else HUMAN_COLOUR
        _disc(draw, p, hr, colour, _darker(colour), ss)


def _draw_robot(draw: ImageDraw.ImageDraw, view: _View, frame: RenderFrame, ss: int) -> None:
    """Draw the robot: a disc, a heading line and, with a marker, a coloured ring."""
    rx, ry, rth = (float(v) for v in frame.robot_pose)
    rc = view.px((rx, ry))[0]
    rr = view.length(frame.robot_radius)
    _disc(draw, rc, rr, ROBOT_COLOUR, _darker(ROBOT_COLOUR), ss)
    tip = view.px((rx + frame.robot_radius * np.cos(rth), ry + frame.robot_radius * np.sin(rth)))
    draw.line(
        [(float(rc[0]), float(rc[1])), (float(tip[0, 0]), float(tip[0, 1]))],
        fill=(255, 255, 255),
        width=max(2, round(rr / 5)),
    )

    if frame.marker:
        ring = MARKER_COLOURS.get(frame.marker, TEXT_COLOUR)
        r_out = rr + 4 * ss
        draw.ellipse(
            [rc[0] - r_out, rc[1] - r_out, rc[0] + r_out, rc[1] + r_out],
            outline=ring,
            width=3 * ss,
        )


def _draw_captions(img: Image.Image, frame: RenderFrame, ss: int) -> None:
    """Title at the top left, time and outcome at the top right, annotation at the bottom."""
    W, H = img.size
    font = _font(13 * ss)
    bold = _font(15 * ss)
    pad = 3 * ss
    edge = 6 * ss
    overlay = Image.new("RGBA", img.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(overlay)
    heading = " | ".join(t for t in (frame.title, frame.policy) if t)
    below: float = edge
    if heading:
        below = _text_box(draw, (edge, edge), heading, font, TEXT_COLOUR, pad) + 2 * pad
    if frame.episode:
        below = _text_box(draw, (edge, below), frame.episode, font, TEXT_COLOUR, pad) + 2 * pad
    if frame.marker:
        colour = MARKER_COLOURS.get(frame.marker, TEXT_COLOUR)
        label = MARKER_LABELS.get(frame.marker, frame.marker)
        _text_box(draw, (edge, below), label, bold, colour, pad)
    clock = f"t = {frame.time:6.2f} s   step {frame.step}"
    bottom = _text_box(draw, (W - edge, edge), clock, font, TEXT_COLOUR, pad, anchor="ra")
    if frame.outcome:
        colour = OUTCOME_COLOURS.get(frame.outcome, TEXT_COLOUR)
        y = bottom + 2 * pad
        _text_box(draw, (W - edge, y), frame.outcome, bold, colour, pad, anchor="ra")
    if frame.annotation:
        _text_box(draw, (edge, H - edge), frame.annotation, font, TEXT_COLOUR, pad, anchor="ld")
    img.paste(Image.alpha_composite(img.convert("RGBA"), overlay).convert("RGB"))


def _draw_legend(img: Image.Image, ss: int) -> None:
    """Symbols and their meaning, bottom right."""
    W, H = img.size
    font = _font(11 * ss)
    items = [  # (text, colour, ring): rings mark the robot at safety-pipeline events
        ("robot", ROBOT_COLOUR, False),
        ("person", HUMAN_COLOUR, False),
        ("standing person", STATIC_HUMAN_COLOUR, False),
        ("OOD, CVMM check passed", MARKER_COLOURS["OOD"], True),
        ("heuristic override", MARKER_COLOURS["override"], True),
    ]
    overlay = Image.new("RGBA", img.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(overlay)
    line = 15 * ss
    r = 4 * ss
    x0 = W - 6 * ss - max(int(draw.textlength(t, font=font)) for t, _, _ in items) - 4 * r
    y = H - 6 * ss - line * len(items)
    draw.rectangle([x0 - 4 * ss, y - 4 * ss, W - 3 * ss, H - 3 * ss], fill=(255, 255, 255, 200))
    for text, colour, ring in items:
        cy = y + line // 2
        box = [x0, cy - r, x0 + 2 * r, cy + r]
        if ring:
            draw.ellipse(box, outline=(*colour, 255), width=max(2, ss))
        else:
            draw.ellipse(box, fill=(*colour, 255))
        draw.text((x0 + 3 * r, cy), text, font=font, fill=(*TEXT_COLOUR, 255), anchor="lm")
        y += line
    img.paste(Image.alpha_composite(img.convert("RGBA"), overlay).convert("RGB"))


# ---------------------------------------------------------------------------------------------
# Video writers


def _check_frames(frames: Sequence[NDArray[np.uint8]]) -> list[NDArray[np.uint8]]:
    if len(frames) == 0:
        raise ValueError("no frames to save")
    out = [np.ascontiguousarray(f, dtype=np.uint8) for f in frames]
    shape = out[0].shape
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"frames must be (H, W, 3) RGB arrays, got shape {shape}")
    for i, f in enumerate(out):
        if f.shape != shape:
            raise ValueError(f"frame {i} has shape {f.shape}, frame 0 has {shape}")
    return out


def _check_fps(fps: float) -> float:
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    return float(fps)


def save_gif(frames: Sequence[NDArray[np.uint8]], path: str | os.PathLike[str], fps: float) -> None:
    """Write frames as an animated GIF that loops forever.

    One palette is built from a sample of the frames and shared by all of them, so
    colours do not flicker from frame to frame and Pillow can store only what changes.

    Args:
        frames: ``(H, W, 3)`` uint8 RGB images of one size.
        path: output file.
        fps: frames per second (GIF stores delays in 10 ms units, so it is rounded).

    """
    arrays = _check_frames(frames)
    fps = _check_fps(fps)
    sample = arrays[:: max(1, len(arrays) // 12)][:12]
    mosaic = Image.fromarray(np.concatenate(sample, axis=0))
    palette = mosaic.quantize(colors=255, method=Image.Quantize.MEDIANCUT)
    images = [
        Image.fromarray(a).quantize(palette=palette, dither=Image.Dither.NONE) for a in arrays
    ]
    duration = max(20, int(round(1000.0 / fps / 10.0)) * 10)
    images[0].save(
        os.fspath(path),
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=duration,
        loop=0,
        optimize=True,
        disposal=1,
    )


def _ffmpeg_exe() -> str:
    """Locate imageio-ffmpeg's ffmpeg, or fail with a message naming what is missing."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise RuntimeError(
            "saving .mp4 needs the imageio-ffmpeg package (pip install imageio-ffmpeg); "
            "save a .gif instead"
        ) from None
    try:
        return str(imageio_ffmpeg.get_ffmpeg_exe())
    except RuntimeError as err:
        raise RuntimeError(
            f"saving .mp4 needs an ffmpeg binary, and imageio-ffmpeg found none ({err}); "
            "save a .gif instead"
        ) from None


def save_mp4(frames: Sequence[NDArray[np.uint8]], path: str | os.PathLike[str], fps: float) -> None:
    """Write frames as an H.264 MP4 through imageio and imageio-ffmpeg's ffmpeg.

    Args:
        frames: ``(H, W, 3)`` uint8 RGB images of one size.
        path: output file.
        fps: frames per second.

    Raises:
        RuntimeError: imageio, imageio-ffmpeg or an ffmpeg binary is missing.

    """
    arrays = _check_frames(frames)
    fps = _check_fps(fps)
    _ffmpeg_exe()
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise RuntimeError(
            "saving .mp4 needs the imageio package (pip install imageio); save a .gif instead"
        ) from None
    h, w = arrays[0].shape[:2]
    # yuv420p (what players accept) needs even sides; pad with the last row / column
    # rather than let the writer rescale the picture.
    ph, pw = h % 2, w % 2
    writer = imageio.get_writer(
        os.fspath(path),
        format="FFMPEG",
        mode="I",
        fps=fps,
        codec="libx264",
        pixelformat="yuv420p",
        macro_block_size=1,
        ffmpeg_log_level="error",
    )
    try:
        for a in arrays:
            if ph or pw:
                a = np.pad(a, ((0, ph), (0, pw), (0, 0)), mode="edge")
            writer.append_data(a)
    finally:
        writer.close()


def save_video(
    frames: Sequence[NDArray[np.uint8]], path: str | os.PathLike[str], fps: float
) -> None:
    """Write frames as a GIF or an MP4, chosen by the file suffix.

    Raises:
        ValueError: the suffix is neither ``.gif`` nor ``.mp4``.
        RuntimeError: an MP4 was asked for and its dependencies are missing.

    """
    suffix = pathlib.Path(os.fspath(path)).suffix.lower()
    if suffix == ".gif":
        save_gif(frames, path, fps)
    elif suffix == ".mp4":
        save_mp4(frames, path, fps)
    else:
        raise ValueError(f"cannot save video {os.fspath(path)!r}: use a .gif or .mp4 suffix")
