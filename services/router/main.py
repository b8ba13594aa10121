"""`proctor router`: an embedded Zenoh router (the `eclipse/zenoh` image's role, for one machine)."""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from common.transport import DEFAULT_ENDPOINT


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", default=DEFAULT_ENDPOINT, help="endpoint to listen on (default %(default)s)")
    parser.add_argument("--config", help="a zenohd JSON5 config file (auth, access control); --listen overrides its endpoints")


def build_config(listen: str, config_file: str | None):
    import zenoh

    from common.transport import router_config

    if not config_file:
        return router_config(listen)
    conf = zenoh.Config.from_file(config_file)
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps([listen]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def run(args) -> int:
    import zenoh

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with zenoh.open(build_config(args.listen, args.config)) as session:
        print(f"[router] listening on {args.listen} (zid {session.zid()})", flush=True)
        stop.wait()
    print("[router] stopped", flush=True)
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    add_arguments(p)
    sys.exit(run(p.parse_args()))
