#!/usr/bin/env python3
"""The stand-in router's entrypoint: zenohd's command line (`-c FILE`, `--config FILE`, `-l ENDPOINT`,
`--listen ENDPOINT`) turned into `proctor router --config FILE --listen ENDPOINT`. The endpoint is the
config file's first listen endpoint unless one is given; zenohd's default is tcp/[::]:7447, the
stand-in's tcp/0.0.0.0:7447 (the containers here have IPv4 only)."""
import argparse
import os
import sys


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="zenohd (stand-in)")
    parser.add_argument("-c", "--config")
    parser.add_argument("-l", "--listen", action="append")
    args, rest = parser.parse_known_args(argv)
    if rest:
        print(f"[zenohd stand-in] ignoring {rest}", file=sys.stderr, flush=True)
    listen = args.listen[0] if args.listen else None
    if listen is None and args.config:
        import zenoh

        import json

        endpoints = json.loads(zenoh.Config.from_file(args.config).get_json("listen/endpoints") or "[]")
        if isinstance(endpoints, dict):  # zenohd also takes {router: [...], peer: [...]}
            endpoints = endpoints.get("router", [])
        listen = endpoints[0] if endpoints else None
    command = ["proctor", "router", "--listen", listen or "tcp/0.0.0.0:7447"]
    if args.config:
        command += ["--config", args.config]
    print(f"[zenohd stand-in] exec {' '.join(command)}", flush=True)
    os.execvp(command[0], command)


if __name__ == "__main__":
    main(sys.argv[1:])
