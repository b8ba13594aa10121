"""Browser stations: one `services.teleop.main.Station` per page that drives an actor.

A page that picks an actor to drive gets a `BrowserStation`: the station code of `proctor attach`
(its own Zenoh session with the dashboard's credentials, takeover through the supervisor,
heartbeats, commands stamped by `StationCore`, hand-back after the hold grace) in a thread, with a
`BrowserDevice` (services/dashboard/browser.py) reading the page's `BrowserInput`.

When the page closes, its input is disconnected (the device sends one stop command, then nothing:
the actor holds within its deadline) and the station is stopped once the actor was seen holding or
the station no longer holds a lease (at most `close_wait_s` later), which releases the lease to
the agent.
"""
from __future__ import annotations

import logging
import threading
import time

from common.transport import TransportConfig
from services.dashboard.browser import BrowserDevice, BrowserInput
from services.teleop.main import Station

log = logging.getLogger("proctor.dashboard.stations")

#: seconds a closed page's station waits for the actor to hold before it releases anyway
CLOSE_WAIT_S = 3.0


class BrowserStation:
    """The station of one page driving one actor (module docstring)."""

    def __init__(self, station_id: str, actor_id: str, tc: TransportConfig, wait: float = 10.0,
                 close_wait_s: float = CLOSE_WAIT_S):
        self.station_id, self.actor_id = station_id, actor_id
        self.input = BrowserInput()
        self.close_wait_s = close_wait_s
        self.device: BrowserDevice | None = None
        self.station = Station(station_id, actor_id, "browser", tc, device_factory=self._make_device,
                               wait=wait, reengage=0)
        self.exit_code: int | None = None
        self._thread = threading.Thread(target=self._run, name=f"browser-station-{actor_id}", daemon=True)

    def _make_device(self, task: str) -> BrowserDevice:
        self.device = BrowserDevice(task, self.input)
        return self.device

    def _run(self) -> None:
        try:
            self.exit_code = self.station.run()
        except Exception:  # a station that fails must not take the dashboard down
            log.exception("browser station %s on %s failed", self.station_id, self.actor_id)
            self.exit_code = 1

    def start(self) -> "BrowserStation":
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def stop(self) -> None:
        """Stop now: the station releases its lease (the actor goes back to the agent)."""
        self.input.disconnect()
        self.station.stop()

    def close(self) -> None:
        """The page is gone: no input from now on (the actor holds), then stop (module docstring).
        Runs in its own thread; returns at once."""
        self.input.disconnect()
        threading.Thread(target=self._stop_when_held, name=f"close-{self.station_id}", daemon=True).start()

    def _stop_when_held(self) -> None:
        end = time.monotonic() + self.close_wait_s
        core = self.station.core
        while time.monotonic() < end and self.running:
            if core.held or not core.granted or core.lost:
                break
            time.sleep(0.01)
        self.station.stop()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def status(self) -> dict:
        """What the page shows of this station."""
        core, device = self.station.core, self.device
        return {"actor": self.actor_id, "station": self.station_id, "running": self.running,
                "granted": core.granted and not core.lost, "epoch": core.epoch, "cmds": core.cmds_sent,
                "leases": core.leases, "held": core.held, "lost": core.lost,
                "engaged": bool(device is not None and device.engaged and core.active),
                "device": device.status() if device is not None else "waiting for the actor's state",
                "reason": core.lost_reason or core.reason, "exit": self.exit_code,
                "inputs": self.input.messages, "input_age_s": round(min(self.input.read(time.monotonic())["age"], 1e6), 3)}
