"""The `proctor` command line."""
import sys


def main(argv=None):
    print("proctor: not yet", file=sys.stderr)
    return 1
