"""The one start-up shell of the services: `python -m services.run ROLE [flags]` (and `proctor ROLE`).

Each role is a module with `add_arguments(parser)` and `run(args) -> exit code`; the module is
imported only when its role runs, so a learner never pays for the teleop devices and `proctor train`
never pays for zenoh. `proctor up` starts every service of compose.yaml through this shell, and the
compose file's `proctor ROLE ...` commands reach it through the `proctor` command.
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: role -> (module, description)
SERVICE_COMMANDS = {
    "up": ("services.up", "run the services of compose.yaml as local processes with an embedded router"),
    "router": ("services.router.main", "an embedded Zenoh router"),
    "actor": ("services.actor.main", "an actor: runs a simulated task, streams transitions"),
    "learner": ("services.learner.main", "the learner: trains, broadcasts weights, checkpoints"),
    "supervisor": ("services.supervisor.main", "the supervisor: leases, safety oracle, intervention budget"),
    "evaluator": ("services.evaluator.main", "the evaluator: evaluates new policies, publishes metrics"),
    "attach": ("services.teleop.main", "attach a teleop station (device) to an actor"),
    "watch": ("services.evaluator.watch", "live view of the evaluator's metrics and the leases"),
    "dashboard": ("services.dashboard.main", "the live web dashboard with a browser teleop station"),
}


def run_service(name: str, argv: list[str], prog: str | None = None) -> int:
    """Parse `argv` with the role's own flags and run it; returns its exit code."""
    module_name, description = SERVICE_COMMANDS[name]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=prog or f"proctor {name}", description=description)
    module.add_arguments(parser)
    return int(module.run(parser.parse_args(argv)) or 0)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SERVICE_COMMANDS:
        print(f"usage: python -m services.run {{{','.join(SERVICE_COMMANDS)}}} [flags]", file=sys.stderr)
        return 2
    return run_service(argv[0], argv[1:])


if __name__ == "__main__":
    sys.exit(main())
