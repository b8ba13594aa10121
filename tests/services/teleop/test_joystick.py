"""Joystick bridge: recorded js_event bytes through JoystickMapper, then JoystickDevice over a real
FIFO, a callable reader and a recorded file. No hardware."""
import json
import os
import struct
import threading
import time

import numpy as np
import pytest

from services.teleop.registry import make_device
from services.teleop.joystick import (JS_EVENT_AXIS, JS_EVENT_BUTTON, JS_EVENT_INIT, AxisMap, ButtonMap,
                                      JoystickConfig, JoystickDevice, JoystickMapper, Xbox, normalise)

pytestmark = pytest.mark.timeout(20)

RB, LX, LY, RY, RT = Xbox.RB, Xbox.LEFT_X, Xbox.LEFT_Y, Xbox.RIGHT_Y, Xbox.RT


def ev(value, type_, number, t=0):
    return struct.pack("<IhBB", t, value, type_, number)


def axis(n, v, init=False):
    return ev(v, JS_EVENT_AXIS | (JS_EVENT_INIT if init else 0), n)


def button(n, v, init=False):
    return ev(v, JS_EVENT_BUTTON | (JS_EVENT_INIT if init else 0), n)


def init_burst(n_axes=8, n_buttons=11, pressed=(), axes=None):
    """What joydev sends on open: the state of every axis and button, ORed with JS_EVENT_INIT."""
    axes = {Xbox.LT: -32767, Xbox.RT: -32767, **(axes or {})}
    return (b"".join(axis(i, axes.get(i, 0), init=True) for i in range(n_axes))
            + b"".join(button(i, int(i in pressed), init=True) for i in range(n_buttons)))


def at_mapper(task="active_track", **overrides):
    return JoystickMapper(JoystickConfig.for_task(task, overrides or None))


def test_record_format_and_normalisation():
    assert len(ev(1, 1, 0)) == 8 and struct.unpack("<IhBB", ev(-5, 2, 3, t=77)) == (77, -5, 2, 3)
    dz = 0.05
    assert normalise(0, dz) == 0.0 and normalise(int(0.05 * 32767), dz) == 0.0  # inside the deadzone
    assert normalise(32767, dz) == 1.0 and normalise(-32767, dz) == -1.0 and normalise(-32768, dz) == -1.0
    # the ROS joy formula: (v - dz*32767) / ((1 - dz) * 32767), continuous at the deadzone edge
    v = 20000
    assert normalise(v, dz) == pytest.approx((v - dz * 32767) / ((1 - dz) * 32767))
    assert normalise(-v, dz) == pytest.approx(-normalise(v, dz))
    assert normalise(int(0.05 * 32767) + 33, dz) == pytest.approx(33 / (0.95 * 32767), rel=0.05)
    assert normalise(v, 0.0) == pytest.approx(v / 32767)


def test_init_events_are_state_not_input_and_deadman_gates_motion():
    m = at_mapper()
    # the pad opened with RB already held and the left stick pushed right: no motion
    assert m.feed(init_burst(pressed=(RB,), axes={LX: 32767}), now=0.0) == 19
    assert m.axes[LX] == 32767 and m.buttons[RB] == 1
    assert m.action(0.01) is None and m.need_release
    m.feed(button(RB, 1), now=0.02)  # a repeated press without a release: still not fresh
    assert m.action(0.03) is None and m.counts["press_ignored"] == 1
    m.feed(button(RB, 0) + button(RB, 1), now=0.04)  # release, then a real press
    a = m.action(0.05)
    np.testing.assert_allclose(a, [-1.0, 0.0, 0.0])  # stick right -> a_x = -1 (look right)


def test_active_track_mapping_scale_and_deadzone():
    m = at_mapper()
    m.feed(init_burst() + button(RB, 1), now=0.0)
    np.testing.assert_array_equal(m.action(0.0), [0, 0, 0])  # engaged, sticks centred
    m.feed(axis(LX, 1000) + axis(LY, -1500) + axis(RY, 1200), now=0.01)  # all inside the 5 % deadzone
    np.testing.assert_array_equal(m.action(0.01), [0, 0, 0])
    m.feed(axis(LX, -32767) + axis(LY, -20000) + axis(RY, -32767), now=0.02)  # left, up, right stick up
    a = m.action(0.02)
    up = (20000 - 0.05 * 32767) / (0.95 * 32767)
    np.testing.assert_allclose(a, [1.0, up, -1.0])  # look left, look up, zoom in
    # per-axis scale and sign from a config
    m2 = at_mapper(axes=[{"axis": LX, "component": 0, "sign": -1.0, "scale": 0.5},
                         {"axis": LY, "component": 1, "sign": 1.0, "scale": 2.0, "deadzone": 0.0}])
    m2.feed(button(RB, 1) + axis(LX, 32767) + axis(LY, 8192), now=0.0)
    np.testing.assert_allclose(m2.action(0.0), [-0.5, 2 * 8192 / 32767, 0.0])
    m2.feed(axis(LY, 32767), now=0.01)
    assert m2.action(0.01)[1] == 1.0  # clipped to the action space


def test_split_and_partial_records():
    m = at_mapper()
    stream = init_burst() + button(RB, 1) + axis(LX, 32767) + axis(RY, 32767)
    fed = 0
    for i in range(0, len(stream), 3):  # 3-byte pieces: records straddle every boundary
        fed += m.feed(stream[i:i + 3], now=0.0)
    assert fed == len(stream) // 8 and not m._buf
    np.testing.assert_allclose(m.action(0.0), [-1.0, 0.0, 1.0])
    assert m.feed(axis(LX, 0)[:5], now=0.01) == 0  # half a record: buffered, not applied
    np.testing.assert_allclose(m.action(0.01), [-1.0, 0.0, 1.0])
    assert m.feed(axis(LX, 0)[5:], now=0.02) == 1
    np.testing.assert_allclose(m.action(0.02), [0.0, 0.0, 1.0])


def test_release_gives_exactly_one_zero_command_then_none():
    m = at_mapper()
    m.feed(init_burst() + button(RB, 1) + axis(LX, 32767), now=0.0)
    assert m.engaged and m.action(0.0) is not None
    m.feed(button(RB, 0), now=0.1)
    assert not m.engaged
    np.testing.assert_array_equal(m.action(0.1), [0, 0, 0])
    assert [m.action(0.1 + 0.01 * i) for i in range(5)] == [None] * 5
    m.feed(axis(LX, -32767), now=0.2)  # the stick moves without the deadman: nothing
    assert m.action(0.2) is None
    m.feed(button(RB, 1), now=0.3)  # a fresh press: the current stick, at once
    np.testing.assert_allclose(m.action(0.3), [1.0, 0.0, 0.0])
    assert m.counts["stops"] == 1


def test_gauze_jaw_trigger_and_latched_jaw_in_the_stop_command():
    m = at_mapper("gauze_retrieve")
    m.feed(init_burst() + button(RB, 1), now=0.0)
    np.testing.assert_allclose(m.action(0.0), [0.0, 0.0, 1.0])  # RT released (-32767): jaw open
    m.feed(axis(LX, 32767) + axis(RY, -32767) + axis(RT, 32767), now=0.01)  # right, up, RT pulled
    np.testing.assert_allclose(m.action(0.01), [1.0, 1.0, -1.0])  # dx +, dz +, jaw closed
    m.feed(axis(RT, 10000), now=0.02)  # past half: still closing
    assert m.action(0.02)[2] < 0
    m.feed(button(RB, 0), now=0.03)
    # one stop command: no motion, but the jaw stays closed (a zero jaw would open it and drop the gauze)
    stop = m.action(0.03)
    assert stop[0] == 0 and stop[1] == 0 and stop[2] < 0
    assert m.action(0.04) is None
    # a stop before any engaged action keeps the jaw as observed (set by the device from the state)
    m2 = at_mapper("gauze_retrieve")
    m2.set_hold({2: -1.0})
    m2.feed(button(RB, 1), now=0.0)
    m2.fault("device error: test", 0.0)
    np.testing.assert_array_equal(m2.action(0.0), [0.0, 0.0, -1.0])


def test_stale_input_is_a_fault_needing_a_fresh_press():
    m = at_mapper()
    m.feed(init_burst() + button(RB, 1) + axis(LX, 32767), now=0.0)
    for t in (0.1, 0.2, 0.3):
        m.feed(b"", now=t)  # polled: fine, nothing new (a stick held still sends nothing)
        assert m.action(t)[0] == -1.0
    assert m.action(0.75) is not None  # 0.45 s since the last poll: still fresh
    np.testing.assert_array_equal(m.action(0.81), [0, 0, 0])  # 0.51 s: stale -> one stop command
    assert m.action(0.82) is None and "stale" in m.status()
    m.feed(b"", now=1.0)  # the reader is back, RB still held: no motion without a fresh press
    assert m.action(1.0) is None and m.need_release
    m.feed(button(RB, 1), now=1.1)
    assert m.action(1.1) is None
    m.feed(button(RB, 0) + button(RB, 1), now=1.2)
    assert m.action(1.2)[0] == -1.0


def test_a_gap_between_feeds_is_stale_even_unread():
    m = at_mapper()
    m.feed(button(RB, 1), now=0.0)
    m.feed(axis(LX, 32767), now=2.0)  # the device came back after 2 s: a fault happened meanwhile
    np.testing.assert_array_equal(m.action(2.0), [0, 0, 0])
    assert m.action(2.01) is None


def test_init_while_engaged_is_a_fault_and_device_loss_resets_state():
    m = at_mapper()
    m.feed(button(RB, 1), now=0.0)
    assert m.engaged
    m.feed(init_burst(pressed=(RB,)), now=0.01)  # queue overflow: the kernel resends the state
    np.testing.assert_array_equal(m.action(0.01), [0, 0, 0])
    assert m.action(0.02) is None and m.need_release and "overflow" in m.last_fault
    m.feed(button(RB, 1), now=0.1)
    m.fault("device error: unplugged", 0.1, device_lost=True)
    assert m.axes == {} and m.buttons == {}
    m.feed(init_burst(), now=0.2)  # replugged, RB up in the new INIT state
    assert not m.need_release
    m.feed(button(RB, 1), now=0.3)
    assert m.engaged and m.action(0.3) is not None


def test_reset_requires_a_fresh_press_and_buttons_map():
    m = JoystickMapper(JoystickConfig(enable_button=4, axes=[], buttons=[ButtonMap(0, 2, -2.0)],
                                      base=[0.0, 0.0, 1.0], latched=[2]))
    m.feed(button(4, 1), now=0.0)
    np.testing.assert_array_equal(m.action(0.0), [0, 0, 1])
    m.feed(button(0, 1), now=0.01)  # A pressed: jaw +1 - 2 = -1
    np.testing.assert_array_equal(m.action(0.01), [0, 0, -1])
    m.reset(keep_engaged=True)  # the lease this press asked for: the engagement carries over
    assert m.engaged and not m.need_release
    np.testing.assert_array_equal(m.action(0.015), [0, 0, -1])
    m.reset()  # a new lease with the enable button still held
    assert m.action(0.02) is None and m.need_release
    m.reset(keep_engaged=True)  # nothing to carry over once disengaged
    assert not m.engaged
    m.feed(button(4, 1), now=0.03)  # still held: no fresh press
    assert m.action(0.03) is None
    m.feed(button(4, 0) + button(4, 1), now=0.04)  # released and pressed again
    assert m.engaged
    with pytest.raises(ValueError):
        JoystickConfig(axes=[AxisMap(0, 3)])
    with pytest.raises(ValueError):
        JoystickConfig.for_task("active_track", {"no_such_key": 1})


def test_config_json_file_overrides(tmp_path):
    path = tmp_path / "pad.json"
    path.write_text(json.dumps({"enable_button": Xbox.LB, "deadzone": 0.1}))
    cfg = JoystickConfig.load("active_track", path)
    assert cfg.enable_button == Xbox.LB and cfg.deadzone == 0.1 and len(cfg.axes) == 3
    assert JoystickConfig.load("proctor/GauzeRetrieve-v0").latched == [2]
    assert JoystickConfig(**json.loads(json.dumps(cfg.to_dict()))) == cfg


def wait_for(pred, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(0.005)
    raise AssertionError("timed out")


def at_state(episode=0):
    obs = np.zeros(10, np.float32)
    obs[2] = 0.05  # inserted: the zoom-out guard leaves room
    return {"obs": obs, "episode": episode, "info": {}}


def test_device_reads_a_real_fifo(tmp_path):
    fifo = tmp_path / "js0"
    os.mkfifo(fifo)
    dev = make_device("joystick", "active_track", js_path=str(fifo))
    assert isinstance(dev, JoystickDevice)
    try:
        assert dev.read(at_state()) is None  # no writer yet
        fd = os.open(fifo, os.O_WRONLY)  # the reader has the FIFO open, so this does not block
        try:
            os.write(fd, init_burst()[:13])  # a partial record first
            os.write(fd, init_burst()[13:] + button(RB, 1) + axis(LX, 32767)[:3])
            os.write(fd, axis(LX, 32767)[3:])
            wait_for(lambda: dev.engaged and dev.mapper.axes.get(LX) == 32767)
            np.testing.assert_allclose(dev.read(at_state()), [-1.0, 0.0, 0.0])
            assert dev.engaged and "engaged" in dev.status()
            assert dev.mapper.counts["faults"] == 0  # no writer before is not a fault
            time.sleep(0.6)  # silence on the FIFO is not staleness: the reader keeps polling
            assert dev.read(at_state())[0] == -1.0
            os.write(fd, button(RB, 0))
            wait_for(lambda: not dev.engaged)
            np.testing.assert_array_equal(dev.read(at_state()), [0, 0, 0])
            assert dev.read(at_state()) is None
            os.write(fd, button(RB, 1))
            wait_for(lambda: dev.engaged)
        finally:
            os.close(fd)  # the writer goes: end of stream = a device fault
        wait_for(lambda: dev.mapper.last_fault == "end of stream")
        np.testing.assert_array_equal(dev.read(at_state()), [0, 0, 0])
        assert dev.read(at_state()) is None
        # a new writer (the reader reopened the FIFO): its press engages; state came with INIT
        fd = os.open(fifo, os.O_WRONLY)
        try:
            os.write(fd, init_burst() + button(RB, 1))
            wait_for(lambda: dev.engaged)
        finally:
            os.close(fd)
    finally:
        dev.close()
    assert not dev._thread.is_alive()


def test_device_stuck_reader_is_stale_and_recorded_file_plays_once(tmp_path):
    gate, sent = threading.Event(), []

    def reader():
        if not sent:
            sent.append(1)
            return button(RB, 1) + axis(LX, -32767)
        gate.wait()  # the device hangs
        return None

    dev = JoystickDevice("active_track", reader, poll=0.005)
    try:
        wait_for(lambda: dev.engaged)
        assert dev.read(at_state())[0] == 1.0
        time.sleep(0.6)
        np.testing.assert_array_equal(dev.read(at_state()), [0, 0, 0])  # stale: one stop
        assert dev.read(at_state()) is None
        gate.set()
        time.sleep(0.05)
        assert dev.read(at_state()) is None  # back, but RB was held through the fault
    finally:
        gate.set()
        dev.close()

    rec = tmp_path / "rec.js"
    rec.write_bytes(init_burst() + button(RB, 1) + axis(LY, -32767))
    dev = JoystickDevice("gauze_retrieve", str(rec), reopen_delay=0.05)
    try:
        wait_for(lambda: dev.mapper.last_fault == "end of stream")
        time.sleep(0.2)
        assert dev.mapper.counts["engaged"] == 1  # read once, not replayed
        state = {"obs": np.zeros(16, np.float32), "episode": 0, "info": {"grasped": True}}
        np.testing.assert_array_equal(dev.read(state), [0, 0, -1])  # the stop keeps the observed grasp
    finally:
        dev.close()


def test_zoom_out_capped_at_the_insertion_limit():
    dev = JoystickDevice("active_track", lambda: None, start=False)
    dev.mapper.feed(button(RB, 1) + axis(RY, 32767), now=dev.clock())
    retracted = {"obs": np.zeros(10, np.float32), "episode": 0, "info": {}}  # q3 = 0: fully out
    assert dev.read(retracted)[2] == 0.0
    assert dev.read(at_state())[2] == 1.0
