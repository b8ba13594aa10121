"""The Dockerfile as the image tests read it: its instructions, and what it copies, sets and runs
(a single-stage Dockerfile; tests/deploy/test_image.py and the container harness share it)."""
from __future__ import annotations

import json
import os
import shlex
from dataclasses import dataclass, field
from pathlib import Path


def dockerfile_instructions(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of a Dockerfile, continuation lines joined, comments dropped."""
    out, pending = [], ""
    for line in path.read_text().splitlines():
        if not pending and (not line.strip() or line.lstrip().startswith("#")):
            continue
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        line, pending = pending + line, ""
        word, _, rest = line.strip().partition(" ")
        out.append((word.upper(), rest.strip()))
    return out


def _words(arguments: str) -> list[str]:
    """The words of an instruction in either form: JSON (exec) or shell."""
    return json.loads(arguments) if arguments.startswith("[") else shlex.split(arguments)


@dataclass
class Image:
    """What a Dockerfile makes of a build context, as far as the product is concerned."""

    workdir: str = "/"
    env: dict = field(default_factory=dict)
    copies: list = field(default_factory=list)
    """(sources, destination) of each COPY, in order"""
    installs: list = field(default_factory=list)
    """the RUN lines that pip-install"""
    entrypoint: list = field(default_factory=list)
    cmd: list = field(default_factory=list)


def read_dockerfile(path: Path) -> Image:
    """The WORKDIR, ENV, COPY, pip-install, ENTRYPOINT and CMD lines of a single-stage Dockerfile."""
    image = Image()
    for word, args in dockerfile_instructions(path):
        if word == "WORKDIR":
            image.workdir = os.path.join(image.workdir, args)
        elif word == "ENV":
            parts = shlex.split(args)
            if parts and "=" not in parts[0]:  # the old form: ENV KEY VALUE
                image.env[parts[0]] = args.split(None, 1)[1]
            else:
                image.env.update(p.split("=", 1) for p in parts)
        elif word in ("COPY", "ADD"):
            parts = [p for p in _words(args) if not p.startswith("--")]
            assert not any(p.startswith("--from") for p in _words(args)), "multi-stage builds: teach read_dockerfile"
            image.copies.append((parts[:-1], parts[-1]))
        elif word == "RUN" and "pip install" in args:
            image.installs.append(args)
        elif word in ("ENTRYPOINT", "CMD"):
            setattr(image, word.lower(), _words(args))
    return image


def dockerfile_sources(path: Path) -> list[str]:
    """The repository paths the Dockerfile's COPY lines copy (ADD is refused: it could fetch URLs)."""
    if any(word == "ADD" for word, _ in dockerfile_instructions(path)):
        raise RuntimeError(f"{path} uses ADD: teach tests/deploy/dockerfile.py")
    return [source for sources, _ in read_dockerfile(path).copies for source in sources]
