"""The MTM keys' access control: a non-station user publishing MTM presence and motion moves nothing.

A secure router (the generated deny-by-default ACL), the real supervisor, a real actor and a real
MTM station (`Station` with device mtm, logged in as `station`). First an intruder logged in as
`actor` streams presence + pose + gripper on the MTM keys: none of it reaches the station and the
actor makes no human step. Then the same stream from the `bridge` user (the ROS 2 bridge's login)
drives: so the setup can fail, and the ACL lets the real device through.
"""
import threading
import time

import pytest
import zenoh

from common.security import write_deployment_secrets
from common.transport import TransportConfig, free_tcp_endpoint, open_session
from services.actor.core import ActorConfig
from services.actor.main import ActorService
from services.router.main import build_config
from services.supervisor.core import SupervisorConfig
from services.supervisor.main import SupervisorService
from services.teleop.mtm import encode_joint_state, encode_joy, encode_pose_stamped

pytestmark = pytest.mark.timeout(120)


def wait_until(cond, what, timeout):
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.01)


class MtmStream:
    """Presence pressed, then measured_cp rising 1 mm per sample and the gripper, at 100 Hz (bridge layout)."""

    def __init__(self, session):
        self.session, self.sent = session, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        stamp, y = 1000.0, 0.2
        while not self._stop.is_set():
            stamp += 0.01
            y += 0.001
            self.session.put("console/operator_present", encode_joy(stamp, buttons=(1,)))
            self.session.put("MTMR/measured_cp", encode_pose_stamped(stamp, (0.0, y, -0.3)))
            self.session.put("MTMR/gripper/measured_js", encode_joint_state(stamp, (0.0,)))
            self.sent += 1
            time.sleep(0.01)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2)


def start(target, name):
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("rc", target()), daemon=True, name=name)
    thread.start()
    return thread, result


def test_a_non_station_user_on_the_mtm_keys_moves_nothing(tmp_path, monkeypatch):
    from services.teleop.main import Station

    endpoint = free_tcp_endpoint()
    files = write_deployment_secrets(tmp_path / "secrets", stations=("station",), listen=endpoint)
    password = {user: open(path).read().strip() for user, path in files.items()}

    def tc(user):
        return TransportConfig(router=endpoint, user=user, password=password[user])

    # the MTM device opens its own session from the environment: the station's login
    monkeypatch.setenv("PROCTOR_ZENOH_USER", "station")
    monkeypatch.setenv("PROCTOR_ZENOH_PASSWORD_FILE", files["station"])
    router = zenoh.open(build_config(endpoint, str(tmp_path / "secrets" / "router-secure.json5")))
    stop_supervisor = threading.Event()
    supervisor = SupervisorService(SupervisorConfig(budget=10_000, total_steps=100_000), tc("supervisor"),
                                   task="gauze_retrieve", oracle=False)
    sup_thread, _ = start(lambda: supervisor.run(stop_supervisor), "supervisor")
    actor = ActorService(ActorConfig(actor_id="a1", task="gauze_retrieve", seed=1, deadline=1.0, step_rate_hz=20),
                         tc("actor"))
    actor_thread, actor_result = start(actor.run, "actor")
    station = Station("s1", "a1", "mtm", tc("station"), steps=20, reengage=0,
                      options={"mtm_router": endpoint, "mtm_initial_query": 0.2})
    station_thread = None
    try:
        assert supervisor.ready.wait(30) and actor.ready.wait(30)
        with open_session(tc("actor")) as intruder_session, MtmStream(intruder_session) as intruder:
            station_thread, station_result = start(station.run, "station")
            wait_until(lambda: station.device is not None, "the station's MTM device", 30)
            wait_until(lambda: intruder.sent >= 150, "1.5 s of the intruder's stream", 30)
            assert sum(station.device.received.values()) == 0, station.device.received
            assert station.device.rejects.total == 0
            assert station.core.cmds_sent == 0
            assert actor.core.human_steps == 0
        # the same stream from the bridge's login drives the actor
        with open_session(tc("bridge")) as bridge_session, MtmStream(bridge_session):
            station_thread.join(40)
            assert not station_thread.is_alive(), "the station did not finish its 20 steps"
        assert station.core.cmds_sent == 20, station.summary
        assert actor.core.human_steps > 0
    finally:
        if station_thread is not None and station_thread.is_alive():
            station.stop()
            station_thread.join(10)
        actor.stop()
        actor_thread.join(20)
        stop_supervisor.set()
        sup_thread.join(20)
        router.close()
    assert actor_result.get("rc") == 0
