"""Episode videos: H.264 MP4s that browsers play, decoded back to the frames written."""

from __future__ import annotations

import numpy as np
import pytest

from rimbench.sim import views

imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="the `video` extra is not installed")


class _FlatMap:
    """A stand-in for MapFrame: a grey top-down panel with the path's length as a white bar."""

    def with_path(self, points, heading=0.0, finished=False):
        img = np.full((120, 90, 3), 80, np.uint8)
        img[:, : 3 * len(points)] = 255
        return img


def _frames(path):
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    return meta, [np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in reader]


def test_an_episode_video_is_h264_and_decodes_to_the_frames_written(tmp_path):
    assert views.video_codec() == "h264"
    path = tmp_path / "videos" / "ep.mp4"
    rec = views.VideoRecorder(path, _FlatMap())
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, :, 0] = 200                       # a red camera image
    for t in range(12):
        rec.add(rgb, [(0.0, 0.0)] * (t + 1), heading=0.0, finished=t == 11)
        assert not path.exists()             # nothing under the final name until it is complete
    rec.finish()
    meta, frames = _frames(path)
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert len(frames) == 12
    h = views.VIDEO_HEIGHT
    assert frames[0].shape[0] == h and frames[0].shape[1] % 2 == 0
    eye_w = round(64 * h / 48)
    # the camera half is red, and the map's bar grows by 3 px of map (x3 scale) a step
    eye = frames[5][:, : eye_w - 4].astype(int)
    assert eye[..., 0].mean() > 150 and eye[..., 1].mean() < 60
    bar = frames[-1][h // 2, eye_w:].astype(int).mean(-1)
    assert (bar > 200).sum() > (frames[0][h // 2, eye_w:].astype(int).mean(-1) > 200).sum() + 50


def test_an_aborted_video_leaves_no_file(tmp_path):
    path = tmp_path / "ep.mp4"
    rec = views.VideoRecorder(path, _FlatMap())
    rec.add(np.zeros((48, 64, 3), np.uint8), [(0.0, 0.0)], heading=0.0)
    rec.abort()
    assert list(tmp_path.iterdir()) == []


def test_a_bar_chart_draws_a_long_subtitle_whole_on_more_lines():
    """A camera study's groups differ only at the end of their camera line (the tilt): a
    subtitle cut to the first line would draw two variants the same."""
    stats = {"sr": {"mean": 20.0, "ci_low": 15.0, "ci_high": 25.0}}

    def chart(subtitle):
        return views.metric_bar_chart("t", [("a", subtitle, stats, {})], [("sr", "SR")])

    short, long = chart("1.20 m 55x42"), chart("1.20 m 55x42 160x120 tilt -20")
    second_line = slice(50 + 300 + 38, 50 + 300 + 52)      # below the first subtitle line
    assert (short[second_line] == 255).all()
    assert (long[second_line] < 200).any()
