from __future__ import annotations

import importlib.util
import pathlib
import sys

import numpy as np
import pytest
from PIL import Image

from drmpc.scenario.path import ReferencePath
from drmpc.sim.render import (
    BACKGROUND,
    RenderFrame,
    fit_view_bounds,
    render_frame,
    save_gif,
    save_mp4,
    save_video,
)

VIEW = (-6.0, -6.0, 6.0, 6.0)
SIZE = (240, 200)


def world_to_pixel(xy: tuple[float, float], size: tuple[int, int] = SIZE) -> tuple[int, int]:
    """Independent copy of the documented transform: uniform scale, centred, y up."""
    w, h = size
    xmin, ymin, xmax, ymax = VIEW
    scale = min(w / (xmax - xmin), h / (ymax - ymin))
    col = w / 2 + scale * (xy[0] - (xmin + xmax) / 2)
    row = h / 2 - scale * (xy[1] - (ymin + ymax) / 2)
    return int(row), int(col)


def make_frame(step: int = 0, **kw: object) -> RenderFrame:
    path = ReferencePath([[-4.0, -4.0], [4.0, -4.0]])
    x = -4.0 + 0.2 * step
    fields: dict[str, object] = dict(
        path_nodes=path.nodes,
        corridor_half_width=1.6,
        robot_pose=(x, -4.0, 0.0),
        robot_radius=0.3,
        robot_trail=np.column_stack([np.linspace(-4.0, x, step + 1), np.full(step + 1, -4.0)]),
        human_positions=np.array([[2.0, 3.0], [-3.0, 2.0], [0.0, 0.0]]),
        human_active=np.array([True, True, False]),
        human_trails=[np.array([[2.0, 2.0], [2.0, 2.5], [2.0, 3.0]]), np.zeros((1, 2))],
        human_radius=0.3,
        human_static=np.array([False, True, False]),
        step=step,
        time=0.25 * step,
        outcome=None,
        title="test",
        policy="mpc",
        annotation="v=0.50 w=0.00",
    )
    fields.update(kw)
    return RenderFrame(**fields)  # type: ignore[arg-type]


def test_shape_and_dtype() -> None:
    img = render_frame(make_frame(), size=SIZE, view_bounds=VIEW)
    assert img.shape == (SIZE[1], SIZE[0], 3)
    assert img.dtype == np.uint8


def test_default_view_fits_the_corridor() -> None:
    img = render_frame(make_frame())
    assert img.shape == (480, 480, 3)
    assert fit_view_bounds(np.array([[0.0, 0.0], [4.0, 0.0]]), 1.6, margin=0.5) == (
        pytest.approx((-2.1, -2.1, 6.1, 2.1))
    )


def test_robot_and_humans_are_drawn_where_they_are() -> None:
    frame = make_frame()
    img = render_frame(frame, size=SIZE, view_bounds=VIEW).astype(int)
    bg = np.array(BACKGROUND)
    robot = img[world_to_pixel((-4.0, -4.0 - 0.15))]  # inside the disc, off the heading line
    assert np.abs(robot - bg).sum() > 60
    assert robot[2] - robot[0] > 80  # robot blue, not the pale corridor under it
    moved = render_frame(make_frame(robot_pose=(0.0, -4.0, 0.0)), size=SIZE, view_bounds=VIEW)
    assert np.abs(moved[world_to_pixel((-4.0, -4.15))].astype(int) - robot).sum() > 60
    roaming = img[world_to_pixel((2.0, 3.0))]
    standing = img[world_to_pixel((-3.0, 2.0))]
    assert np.abs(roaming - bg).sum() > 60
    assert np.abs(standing - bg).sum() > 60
    assert np.abs(roaming - standing).sum() > 60  # static humans are a distinct colour
    assert roaming[0] - roaming[2] > 80  # orange
    # The inactive human at the origin is not drawn: only background there.
    assert np.abs(img[world_to_pixel((0.0, 0.0))] - bg).sum() < 10
    # Far outside the corridor and away from everyone: background.
    assert np.abs(img[world_to_pixel((5.5, 0.5))] - bg).sum() < 10
    # On the corridor band but off the path: corridor colour, not background.
    assert np.abs(img[world_to_pixel((0.0, -4.0 + 1.2))] - bg).sum() > 10


def test_outcome_changes_the_caption() -> None:
    plain = render_frame(make_frame(), size=SIZE, view_bounds=VIEW)
    success = render_frame(make_frame(outcome="success"), size=SIZE, view_bounds=VIEW)
    raised = render_frame(make_frame(outcome="safety_human"), size=SIZE, view_bounds=VIEW)
    assert not np.array_equal(plain, success)
    # Success text is green, a raise red.
    diff_s = np.any(plain != success, axis=2)
    diff_r = np.any(plain != raised, axis=2)
    green = success[diff_s].astype(int)
    red = raised[diff_r].astype(int)
    assert np.any(green[:, 1] - green[:, 0] > 60)
    assert np.any(red[:, 0] - red[:, 1] > 60)


def test_empty_crowd_and_bad_bounds() -> None:
    frame = make_frame(
        human_positions=np.zeros((0, 2)), human_active=None, human_trails=[], human_static=None
    )
    assert render_frame(frame, size=SIZE).shape == (SIZE[1], SIZE[0], 3)
    with pytest.raises(ValueError, match="view_bounds"):
        render_frame(frame, view_bounds=(1.0, 0.0, 0.0, 1.0))


def frames(n: int = 5) -> list[np.ndarray]:
    return [render_frame(make_frame(i), size=(160, 120), view_bounds=VIEW) for i in range(n)]


def test_gif_is_a_looping_multi_frame_file(tmp_path: pathlib.Path) -> None:
    out = tmp_path / "run.gif"
    save_video(frames(5), out, fps=4)
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == 5  # type: ignore[attr-defined]
        assert im.size == (160, 120)
        assert im.info.get("loop") == 0
        assert im.info.get("duration") == 250


def test_gif_rejects_bad_input(tmp_path: pathlib.Path) -> None:
    with pytest.raises(ValueError, match="no frames"):
        save_gif([], tmp_path / "x.gif", fps=4)
    with pytest.raises(ValueError, match="shape"):
        save_gif(
            [np.zeros((10, 10, 3), np.uint8), np.zeros((12, 10, 3), np.uint8)],
            tmp_path / "x.gif",
            fps=4,
        )


def test_video_suffix_is_checked(tmp_path: pathlib.Path) -> None:
    with pytest.raises(ValueError, match=r"run\.avi"):
        save_video(frames(1), tmp_path / "run.avi", fps=4)


@pytest.mark.skipif(importlib.util.find_spec("imageio_ffmpeg") is None, reason="no imageio-ffmpeg")
def test_mp4(tmp_path: pathlib.Path) -> None:
    import imageio.v2 as imageio

    out = tmp_path / "run.mp4"
    # Odd sides must be padded, not rejected.
    odd = [render_frame(make_frame(i), size=(161, 121), view_bounds=VIEW) for i in range(6)]
    save_video(odd, out, fps=4)
    assert out.stat().st_size > 0
    reader = imageio.get_reader(out)
    try:
        assert reader.count_frames() == 6  # type: ignore[attr-defined]
    finally:
        reader.close()


def test_mp4_without_imageio_ffmpeg(
    tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import now raises ImportError
    with pytest.raises(RuntimeError, match="imageio-ffmpeg"):
        save_mp4(frames(1), tmp_path / "run.mp4", fps=4)
