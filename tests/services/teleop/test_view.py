"""Station view: the half-block renderer on a known image, the state line, the PNG writer, the view
thread, and `proctor attach --view png` against an actor publishing frames over real Zenoh."""
import io
import re
import struct
import time
import zlib

import numpy as np
import pytest

from common.transport import TransportConfig
from services.teleop.main import Station
from services.teleop.view import (UPPER_HALF, PngView, StationView, TerminalView, fit, halfblock_lines,
                                  make_renderer, state_line)

pytestmark = pytest.mark.timeout(20)

RED, GREEN, BLUE, WHITE = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 255)
SGR = re.compile(r"\x1b\[(38|48);2;(\d+);(\d+);(\d+)m")


def quadrants(h=8, w=8):
    """Top-left red, top-right green, bottom-left blue, bottom-right white."""
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 2, : w // 2] = RED
    img[: h // 2, w // 2:] = GREEN
    img[h // 2:, : w // 2] = BLUE
    img[h // 2:, w // 2:] = WHITE
    return img


def cells(line):
    """[(fg, bg)] per half-block character, following the SGR state along the line."""
    out, fg, bg, i = [], None, None, 0
    while i < len(line):
        m = SGR.match(line, i)
        if m:
            colour = tuple(int(v) for v in m.groups()[1:])
            fg, bg = (colour, bg) if m.group(1) == "38" else (fg, colour)
            i = m.end()
        elif line.startswith("\x1b[0m", i):
            i += 4
        else:
            assert line[i] == UPPER_HALF, repr(line[i])
            out.append((fg, bg))
            i += 1
    return out


def test_halfblock_colours_of_a_known_image():
    lines = halfblock_lines(quadrants(), cols=8, rows=4)
    assert len(lines) == 4 and all(line.endswith("\x1b[0m") for line in lines)
    grid = [cells(line) for line in lines]
    assert all(len(row) == 8 for row in grid)
    assert grid[0][0] == (RED, RED) and grid[0][7] == (GREEN, GREEN)
    assert grid[3][0] == (BLUE, BLUE) and grid[3][7] == (WHITE, WHITE)
    # upper and lower pixel of one cell differ: fg = upper, bg = lower
    img = np.zeros((2, 1, 3), np.uint8)
    img[0], img[1] = (10, 20, 30), (200, 100, 50)
    assert cells(halfblock_lines(img, 1, 1)[0]) == [((10, 20, 30), (200, 100, 50))]
    # colours are only re-sent on change
    assert lines[0].count("\x1b[38;2;") == 2


def test_downsampled_to_fit_keeping_aspect():
    assert fit(128, 128, 80, 20) == (40, 40)  # 20 rows = 40 pixels high
    assert fit(128, 256, 64, 40) == (32, 64)
    assert fit(100, 100, 200, 100) == (200, 200)  # upscales too
    lines = halfblock_lines(quadrants(128, 128), cols=80, rows=20)
    assert len(lines) == 20
    grid = [cells(line) for line in lines]
    assert len(grid[0]) == 40
    assert grid[0][0] == (RED, RED) and grid[0][39] == (GREEN, GREEN) and grid[19][39] == (WHITE, WHITE)
    assert grid[9][0] == (RED, RED) and grid[10][0] == (BLUE, BLUE)
    with pytest.raises(ValueError):
        halfblock_lines(np.zeros((4, 4), np.uint8), 4, 4)


def at_state(**kw):
    return {"actor": "a1", "seq": 3, "task": "active_track", "mode": "human", "station": "s1", "epoch": 4,
            "episode": 2, "step": 17, "env_steps": 99,
            "info": {"image_position": [0.25, -0.5], "in_view": True, "camera_lost": False, "human_steps": 5}, **kw}


def test_state_line():
    line = state_line(at_state(), "joystick engaged")
    for part in ("a1 active_track", "human by s1 epoch 4", "ep 2 step 17", "cube (0.25, -0.50) in view",
                 "human steps 5", "joystick engaged"):
        assert part in line, (part, line)
    gauze = state_line(at_state(task="gauze_retrieve", info={"tool_position": [1.0, 0.0, 2.5], "grasped": True,
                                                            "is_success": True}))
    assert "tool x 1.0 z 2.5 cm" in gauze and "GRASPED" in gauze and "SUCCESS" in gauze
    assert "LOST" in state_line(at_state(info={"image_position": [9, 9], "camera_lost": True}))
    assert "waiting" in state_line(None)


def test_terminal_view_without_screen_management():
    buf = io.StringIO()
    view = TerminalView(buf, cols=8, rows=4, manage_screen=False)
    view.show(quadrants(), "the caption")
    text = buf.getvalue().rstrip("\n").split("\n")
    assert len(text) == 5 and text[-1] == "the caption" and cells(text[0])[0] == (RED, RED)
    view.show(None, "no frame")
    assert "--frames" in buf.getvalue()
    with pytest.raises(RuntimeError, match="terminal"):
        TerminalView(io.StringIO(), manage_screen=True)


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    length, kind = struct.unpack(">I4s", data[8:16])
    assert kind == b"IHDR" and zlib.crc32(data[12:16 + length]) == struct.unpack(">I", data[16 + length:20 + length])[0]
    return struct.unpack(">II", data[16:24])


def test_png_writer(tmp_path):
    path = tmp_path / "sub" / "view.png"
    view = PngView(path, width_px=300)
    view.show(quadrants(64, 64), state_line(at_state(), "keyboard idle"))
    w, h = png_size(path)
    assert (w, h) == (300, 354)
    import matplotlib.image

    img = matplotlib.image.imread(path)
    assert img.shape[:2] == (354, 300)
    # the frame is drawn: the image area's top-left quadrant is red
    top = img[: int(354 * 0.85)]
    assert np.allclose(top[int(top.shape[0] * 0.25), int(300 * 0.3), :3], (1, 0, 0), atol=0.05)
    view.show(None, "waiting")
    png_size(path)
    assert not list(path.parent.glob("*.tmp*"))  # written atomically


def test_view_thread_rate_limit():
    frames = [{"image": quadrants(), "seq": 0}]
    shown = []

    class Recorder:
        def show(self, image, caption):
            shown.append((image is not None, caption))

        def close(self):
            shown.append("closed")

    seq = [0]

    def state():
        seq[0] += 1  # a new state on every poll
        return at_state(seq=seq[0])

    view = StationView(Recorder(), lambda: frames.pop() if frames else None, state, lambda: "ok", max_rate=20)
    view.start()
    time.sleep(0.5)
    view.stop()
    draws = [s for s in shown if s != "closed"]
    assert 5 <= len(draws) <= 12 and shown[-1] == "closed"  # ~20/s at most
    assert all(has_image for has_image, _ in draws) and "ok" in draws[0][1]
    assert make_renderer("none") is None


def test_attach_with_png_view(router, session, supervisor, actor_factory, tmp_path):
    """An actor with frames, `proctor attach --view png`: the PNG shows the actor's frame and state."""
    path = tmp_path / "station.png"
    with actor_factory(deadline=1.0, step_rate_hz=100, publish_frames=True, frame_every=2, frame_size=32):
        st = Station("s1", "a1", "scripted", TransportConfig(router=router), duration=1.5, reengage=0,
                     view="png", view_png=str(path))
        assert st.run() == 0
    assert st.view is not None and st.view.frames > 0 and st.view.renderer.draws >= 1
    assert st.view.frame["image"].shape == (32, 32, 3)
    assert "a1 active_track" in st.view.caption and "s1: " in st.view.caption
    assert png_size(path) == (480, 566)


def test_attach_options():
    import argparse

    from services.teleop import main as teleop_main

    parser = argparse.ArgumentParser()
    teleop_main.add_arguments(parser)
    args = parser.parse_args(["--actor", "a1", "--device", "joystick", "--js-path", "js0", "--view-png", "v.png"])
    assert (args.device, args.js_path, args.view, args.view_png) == ("joystick", "js0", "none", "v.png")
    args = parser.parse_args(["--actor", "a1", "--device", "keyboard", "--view", "terminal"])
    assert args.view == "terminal" and args.js_config is None
    with pytest.raises(SystemExit):
        parser.parse_args(["--actor", "a1", "--view", "x11"])
