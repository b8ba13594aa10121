"""Give the up-vs-train records that ran before `up` cells stored an identity the identity they ran.

`proctor experiment up-vs-train` marks a cell superseded when its record's identity is not the run
this code makes (proctor/up_vs_train.py). `train` records have stored one since 179c495; `up` and
`up1` records did not (an `up` run is no `proctor train` run), so a changed default (the GAIL-SAC
form) could not mark them. Their learner resolved the same config as the `train` run of their cell
(the same cores), with the default GAIL-SAC form of the commit that ran them, which this script reads
from that commit's `common/learner.py` (`gail_form: str = "…"`; before the field existed: "paper").
It checks the rule against every `train` record that stores an identity, then writes the identity
into each record without one (a record's other fields are untouched).

    .venv/bin/python results/up-vs-train/store_identities.py [--check]
"""
import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from proctor.cells import stored_identity, up_vs_train_config, write_record  # noqa: E402
from proctor.train import run_identity  # noqa: E402


def default_form_at(commit: str) -> str:
    """LearnerConfig.gail_form's default at `commit` ("paper" before the field existed)."""
    source = subprocess.run(["git", "show", f"{commit[:7]}:common/learner.py"], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout
    match = re.search(r'^\s*gail_form: str = "(\w+)"', source, re.M)
    return match.group(1) if match else "paper"


def identity_then(record: dict) -> dict:
    """The identity of the run a record's cell made at the record's commit."""
    cfg = up_vs_train_config(record["cell"])
    if cfg.gail_form is None:
        cfg = dataclasses.replace(cfg, gail_form=default_form_at(record["commit"]))
    return run_identity(cfg)


def main(argv) -> int:
    records = [(path, json.loads(path.read_text())) for path in sorted(ROOT.glob("results/up-vs-train/**/cells/*.json"))]
    checked = 0
    for path, record in records:
        # an adopted record keeps its source's commit but the identity of the run it stands for: no check
        if "identity" in record and record["cell"]["topology"] == "train" and "adopted_from" not in record:
            assert identity_then(record) == stored_identity(record), f"the rule disagrees with {path}"
            checked += 1
    written = []
    for path, record in records:
        if "identity" not in record and record["cell"]["topology"] != "train":
            written.append(path)
            if "--check" not in argv:
                write_record(path, {**record, "identity": identity_then(record)})
    print(f"rule checked against {checked} train record(s); identity {'to write' if '--check' in argv else 'written'}: "
          f"{len(written)} record(s)")
    for path in written:
        print(" ", path.relative_to(ROOT))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
