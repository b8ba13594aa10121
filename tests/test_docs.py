"""The docs and the tree point only inside the repository, and the docs' links resolve.

- No tracked file (`git ls-files`) refers to a place outside the repository that a user of the
  project does not have (a sibling `../shared/` folder, its notes, an absolute `/work/...` path of
  the machine the project was written on), or to an issue number of the project's tracker
  ("issue 12", "#12", "PR 3", "stop 20"): code, comments, docs and records must say what they mean.
- Every relative link in README.md and docs/*.md names a file that exists, and a `#fragment` on a
  Markdown file names one of its headings.
- Every repository path a doc quotes in backticks (`common/learner.py`, `results/ablations/`) exists.
"""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Each pattern starts with a literal (fast over the ~30 MB of tracked records); the character
# before a match is checked separately (`_BEFORE`), a lookbehind would make the scan 50x slower.
_OUTSIDE = [
    (re.compile(r"\.\./shared\b"), None),
    (re.compile(r"/work/shared"), None),
    (re.compile(r"shared/(?:notes|seed)\b"), None),
    (re.compile(r"DESIGN\.md"), None),
    (re.compile(r"notes/[\w.-]+\.md"), r"[\w/.-]"),  # notes/teleop.md, but not results/ablations/notes.md
]
_UNITS = r"(?:s|ms|mm|cm|m|steps?|seconds?|%)\b"
_ISSUE = [  # matched on the lower-cased text
    (re.compile(r"issues?\s*#?\s*\d+"), r"[a-z]"),
    (re.compile(r"(?:pr|pull request)\s*#?\s*\d+"), r"[a-z]"),
    (re.compile(rf"stops?\s+#?\d+\b(?!\s*{_UNITS})"), r"[a-z]"),  # "stop 20", not "stop 2 s after"
    # "#12", but not a CSS colour (#000;, #0002;, #111827) nor an HTML entity (&#8212;)
    (re.compile(r"#\d{1,5}\b(?![0-9a-f;])"), r"[\w&#/]"),
]


def _tracked() -> list[str]:
    if shutil.which("git") is None:
        pytest.skip("needs git (Debian package git)")
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip(f"not a git checkout: {out.stderr.strip()}")
    return [f for f in out.stdout.split("\0") if f]


SELF = Path(__file__).resolve().relative_to(ROOT).as_posix()  # this file spells out what it looks for


def _texts() -> dict[str, str]:
    texts = {}
    for name in _tracked():
        if name == SELF:
            continue
        try:
            data = (ROOT / name).read_bytes()
        except (FileNotFoundError, IsADirectoryError):  # deleted in the work tree, not yet committed
            continue
        if b"\0" not in data[:8192]:  # text files only
            texts[name] = data.decode("utf-8", "replace")
    return texts


def _find(patterns, text: str):
    """(line number, match) of every match whose preceding character is not excluded."""
    for rx, before in patterns:
        for m in rx.finditer(text):
            if before and m.start() > 0 and re.match(before, text[m.start() - 1]):
                continue
            yield text.count("\n", 0, m.start()) + 1, m.group(0)


def _offenders(patterns, lower: bool) -> list[str]:
    found = []
    for name, text in _texts().items():
        for line, hit in _find(patterns, text.lower() if lower else text):
            found.append(f"{name}:{line}: {hit!r}")
    return found


def test_no_tracked_file_points_outside_the_repository():
    found = _offenders(_OUTSIDE, lower=False)
    assert not found, "files that point outside the repository:\n" + "\n".join(found)


def test_no_tracked_file_names_an_issue_number():
    found = _offenders(_ISSUE, lower=True)
    assert not found, "files that name an issue (say what is meant instead):\n" + "\n".join(found)


def test_the_scans_find_what_they_look_for():
    """The patterns catch each kind of reference and pass the look-alikes the tree has."""
    caught = ["see ../shared/notes/surrol.md", "/work/shared/seed/paper.txt", "notes/teleop.md section 7",
              "(issue 11, item 5)", "Issue 8's", "issues 10", "fixed in #12.", "see PR 3", "stop 20 of the run"]
    passed = ["results/ablations/notes.md", "background: #000; color: #0002;", "#111827", "&#8212;",
              "stop 2 s after", "stops 3 mm above", "tissue 4", "# 1. a comment"]
    patterns = _OUTSIDE + _ISSUE
    for text in caught:
        assert list(_find(patterns, text.lower())) or list(_find(_OUTSIDE, text)), text
    for text in passed:
        assert not list(_find(_ISSUE, text.lower())) and not list(_find(_OUTSIDE, text)), text


def _docs() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    return {_slug(m.group(1)) for m in re.finditer(r"^#+\s+(.*)$", path.read_text(encoding="utf-8"), re.M)}


def _outside_code(text: str) -> str:
    """The text without its fenced code blocks (a link-like string in a shell snippet is not a link)."""
    return re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)


def test_relative_links_in_the_docs_resolve():
    broken = []
    for doc in _docs():
        for target in _LINK.findall(_outside_code(doc.read_text(encoding="utf-8"))):
            if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
                continue
            path, _, fragment = target.partition("#")
            dest = (doc.parent / path).resolve() if path else doc
            if not dest.exists():
                broken.append(f"{doc.relative_to(ROOT)}: {target} (no such file)")
            elif fragment and dest.suffix == ".md" and fragment not in _anchors(dest):
                broken.append(f"{doc.relative_to(ROOT)}: {target} (no such heading)")
            elif ROOT not in dest.parents and dest != ROOT:
                broken.append(f"{doc.relative_to(ROOT)}: {target} (outside the repository)")
    assert not broken, "broken links:\n" + "\n".join(broken)


_TOP = ("common", "services", "proctor", "tests", "results", "docs", "deploy")
_QUOTED = re.compile(r"`((?:%s)/[^`\s]*)`" % "|".join(_TOP))
# what a path in the tree looks like: a directory (trailing /) or a file with one of these suffixes;
# `proctor/evaluator/metrics` (a key) and `proctor/ActiveTrack-v0` (a gymnasium id) are not paths
_PATH_LIKE = re.compile(r"(/|\.(?:py|md|ya?ml|json5?|jsonl|png|txt|toml|sh|cfg))$")


def _generated(path: str) -> bool:
    """Under a directory .gitignore names (made by a command, e.g. deploy/secrets/ by proctor secure init)."""
    ignored = [line.strip().rstrip("/") for line in (ROOT / ".gitignore").read_text().splitlines()
               if line.strip().endswith("/")]
    return any(path == d or path.startswith(d + "/") for d in ignored)


def test_repository_paths_quoted_in_the_docs_exist():
    missing = []
    for doc in _docs():
        for quoted in _QUOTED.findall(doc.read_text(encoding="utf-8")):
            path = re.split(r"::|:(?=\d)", quoted)[0]  # file.py::function, file.py:12
            if re.search(r"[<>{}*$|]", path) or not _PATH_LIKE.search(path) or _generated(path):
                continue  # a pattern (results/<task>/effort/), not a path, or made by a command
            if not (ROOT / path).exists():
                missing.append(f"{doc.relative_to(ROOT)}: `{quoted}`")
    assert not missing, "paths the docs quote that do not exist:\n" + "\n".join(missing)
