"""Keyboard device: KeyboardMapper and KeyDecoder as units, KeyboardDevice on a pseudo-terminal, and
(if tmux is installed) in a real terminal session driven by `tmux send-keys`."""
import os
import shutil
import subprocess
import sys
import termios
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from services.teleop.keyboard import KeyboardDevice, KeyboardMapper, KeyDecoder

pytestmark = pytest.mark.timeout(20)
REPO = Path(__file__).resolve().parents[3]


def test_nothing_moves_until_engaged():
    m = KeyboardMapper("active_track")
    m.on_key("right", 0.0)
    assert m.action(0.0) is None and m.action(0.1) is None
    m.on_key("space", 0.2)
    assert m.engaged
    np.testing.assert_array_equal(m.action(0.2), [0, 0, 0])  # engaged, no key: one zero command
    assert m.action(0.25) is None  # then silence: the actor holds
    m.on_key("right", 0.3)
    np.testing.assert_allclose(m.action(0.3), [-0.5, 0, 0])  # look right, half speed


def test_hold_to_move_with_autorepeat():
    m = KeyboardMapper("active_track", hold=0.15, first_hold=0.5)
    m.on_key("space", 0.0)
    m.on_key("w", 1.0)  # first press: held through the autorepeat delay
    for t in (1.0, 1.2, 1.45):
        np.testing.assert_allclose(m.action(t), [0, 0.5, 0])
    for t in (1.5, 1.53, 1.56, 1.6):  # autorepeat every ~33 ms
        m.on_key("w", t)
    assert m.action(1.7)[1] == 0.5  # 0.1 s after the last repeat: still held
    np.testing.assert_array_equal(m.action(1.76), [0, 0, 0])  # 0.16 s: released -> one zero command
    assert m.action(1.8) is None and m.action(2.5) is None
    m.on_key("W", 3.0)  # Shift: full speed
    assert m.action(3.0)[1] == 1.0
    m.on_key("UP", 3.1)  # shifted arrow
    m.on_key("e", 3.1)  # zoom in alongside (same component sums are clipped)
    np.testing.assert_allclose(m.action(3.1), [0, 1.0, -0.5])


def test_active_track_key_directions():
    m = KeyboardMapper("active_track")
    m.on_key("space", 0.0)
    expected = {"left": [0.5, 0, 0], "a": [0.5, 0, 0], "right": [-0.5, 0, 0], "d": [-0.5, 0, 0],
                "up": [0, 0.5, 0], "down": [0, -0.5, 0], "s": [0, -0.5, 0], "e": [0, 0, -0.5], "q": [0, 0, 0.5]}
    for i, (key, want) in enumerate(expected.items()):
        t = 10.0 * (i + 1)
        m.on_key(key, t)
        np.testing.assert_allclose(m.action(t), want, err_msg=key)
        m.action(t + 1.0)  # expire (the zero command)
    m.on_key("z", 200.0)  # an unmapped key is no input
    assert m.action(200.0) is None


def test_disengage_gives_one_stop_then_none_and_reset_needs_engage():
    m = KeyboardMapper("active_track")
    m.on_key("space", 0.0)
    m.on_key("d", 0.0)
    assert m.action(0.0)[0] == -0.5
    m.on_key("space", 0.1)  # toggle off while the key is held
    np.testing.assert_array_equal(m.action(0.1), [0, 0, 0])
    assert m.action(0.12) is None
    m.on_key("d", 0.2)
    assert m.action(0.2) is None  # disengaged: keys do nothing
    m.on_key("space", 0.3)
    m.on_key("d", 0.3)
    assert m.action(0.3) is not None
    m.on_key("x", 0.35)  # x (and Esc) disengage
    np.testing.assert_array_equal(m.action(0.35), [0, 0, 0])
    assert m.action(0.36) is None
    m.on_key("space", 0.4)
    m.reset()  # new lease
    assert not m.engaged and m.action(0.4) is None


def test_the_engagement_that_asked_for_a_lease_carries_over():
    m = KeyboardMapper("active_track")
    m.on_key("space", 0.0)
    assert m.engaged and not m.driving(0.0)  # engaged, but no key: not asking to drive yet
    m.on_key("a", 0.0)
    assert m.driving(0.1)  # first press counts as held for first_hold (0.5 s)
    m.reset(keep_engaged=True)  # the lease that key asked for
    assert m.engaged and m.driving(0.2) and m.action(0.2)[0] == 0.5
    assert not m.driving(0.6)  # the key was let go
    m.reset()  # any other lease: space again
    assert not m.engaged and not m.driving(0.6)
    m.on_key("a", 0.7)
    assert m.action(0.7) is None
    m.on_key("space", 0.5)
    m.on_key("d", 0.5)
    m.fault("keyboard error: test")
    np.testing.assert_array_equal(m.action(0.5), [0, 0, 0])
    assert m.action(0.51) is None and "test" in m.status()


def test_gauze_jaw_is_latched():
    m = KeyboardMapper("gauze_retrieve")
    m.set_hold({2: 1.0})  # the device sets it from the observed jaw (open)
    m.on_key("space", 0.0)
    m.on_key("right", 0.0)
    np.testing.assert_allclose(m.action(0.0), [0.5, 0, 1.0])
    m.on_key("e", 1.0)  # close the jaw
    np.testing.assert_allclose(m.action(1.0), [0, 0, -1.0])
    m.on_key("W", 2.0)  # lift, fast; the jaw stays closed
    np.testing.assert_allclose(m.action(2.0), [0, 1.0, -1.0])
    np.testing.assert_allclose(m.action(3.0), [0, 0, -1.0])  # idle: the one stop keeps the jaw closed
    assert m.action(3.1) is None
    m.on_key("space", 4.0)
    np.testing.assert_allclose(m.action(4.0), [0, 0, -1.0])  # disengage stop: jaw still closed
    m.on_key("q", 5.0)  # disengaged: the jaw key does nothing
    assert m.jaw == -1.0


def test_key_decoder():
    d = KeyDecoder()
    assert d.feed(b"wA \x1b[A\x1b[B\x1b[C\x1b[D\x1bOA\x1b[1;2C\r\x7f", 0.0) == [
        "w", "A", "space", "up", "down", "right", "left", "up", "RIGHT", "enter", "backspace"]
    assert d.feed(b"\x1b[", 0.0) == []  # incomplete sequence: wait
    assert d.feed(b"D", 0.01) == ["left"]
    assert d.feed(b"\x1b", 1.0) == [] and d.flush(1.02) == [] and d.flush(1.06) == ["esc"]
    assert d.feed(b"\x1bx", 2.0) == ["esc", "x"]
    assert d.feed(b"\x1b[5~q", 3.0) == ["q"]  # PageUp: unmapped, ignored
    assert d.feed("é".encode(), 4.0) == []


def test_keyboard_device_needs_a_tty(tmp_path):
    with open(os.devnull) as f, pytest.raises(RuntimeError, match="not a TTY"):
        KeyboardDevice("active_track", f)


def test_keyboard_device_on_a_pty():
    master, slave = os.openpty()
    before = termios.tcgetattr(slave)
    dev = KeyboardDevice("gauze_retrieve", slave, quiet=True)
    try:
        mode = termios.tcgetattr(slave)
        assert not mode[3] & termios.ICANON and not mode[3] & termios.ECHO and mode[3] & termios.ISIG
        state = {"obs": np.zeros(16, np.float32), "episode": 0, "info": {}}  # jaw angle 0: closed
        assert dev.read(state) is None
        os.write(master, b" \x1b[C")  # engage, Right (no newline: cbreak delivers at once)
        end = time.monotonic() + 5
        while time.monotonic() < end and not dev.mapper.held:
            time.sleep(0.005)
        np.testing.assert_allclose(dev.read(state), [0.5, 0, -1.0])  # the jaw kept closed, as observed
        assert dev.engaged and "ENGAGED" in dev.status()
    finally:
        dev.close()
    assert termios.tcgetattr(slave) == before  # restored
    os.close(master)
    os.close(slave)


SCRIPT = textwrap.dedent("""
    import sys, time, termios
    import numpy as np
    sys.path.insert(0, {repo!r})
    from services.teleop.keyboard import KeyboardDevice
    out = open({out!r}, "w", buffering=1)
    before = termios.tcgetattr(0)[3]
    dev = KeyboardDevice("active_track", quiet=True)
    state = {{"obs": np.array([0, 0, 0.05] + [0] * 7, np.float32), "episode": 0, "info": {{}}}}
    out.write("ready\\n")
    end = time.monotonic() + 8
    while time.monotonic() < end:
        a = dev.read(state)
        out.write(("none" if a is None else " ".join("%.1f" % v for v in a)) + "\\n")
        if dev.mapper.keys and not dev.mapper.engaged and dev.mapper.keys >= 4:
            break
        time.sleep(0.02)
    dev.close()
    out.write("restored %s\\n" % (termios.tcgetattr(0)[3] == before))
""")


@pytest.mark.skipif(shutil.which("tmux") is None, reason="needs tmux (Debian package tmux)")
def test_keyboard_device_in_a_real_terminal(tmp_path):
    out, script = tmp_path / "out.txt", tmp_path / "kb.py"
    script.write_text(SCRIPT.format(repo=str(REPO), out=str(out)))
    session = f"proctor-kb-{os.getpid()}"
    sock = ["tmux", "-L", session]
    subprocess.run([*sock, "new-session", "-d", "-s", session, "-x", "80", "-y", "24",
                    f"{sys.executable} {script}; sleep 5"], check=True)
    try:
        end = time.monotonic() + 10
        while time.monotonic() < end and not (out.exists() and "ready" in out.read_text()):
            time.sleep(0.02)
        assert "ready" in out.read_text()
        subprocess.run([*sock, "send-keys", "-t", session, "Space"], check=True)
        for _ in range(10):  # Left held: repeated presses like autorepeat
            subprocess.run([*sock, "send-keys", "-t", session, "Left"], check=True)
            time.sleep(0.03)
        time.sleep(0.8)  # released: one zero command, then none
        subprocess.run([*sock, "send-keys", "-t", session, "Space"], check=True)
        while time.monotonic() < end and "restored" not in out.read_text():
            time.sleep(0.05)
    finally:
        subprocess.run([*sock, "kill-server"], check=False, capture_output=True)
    lines = out.read_text().split("\n")
    assert "restored True" in lines
    actions = [ln for ln in lines[1:] if ln and not ln.startswith("restored")]
    assert "0.5 0.0 0.0" in actions  # Left: look left at half speed
    first = actions.index("0.5 0.0 0.0")
    after = actions[first:]
    moving_end = after.index("0.0 0.0 0.0")  # released: exactly one zero command ...
    assert set(after[:moving_end]) == {"0.5 0.0 0.0"}
    assert after[moving_end + 1] == "none"  # ... then silence
    assert actions[0] == "none"  # before engaging
