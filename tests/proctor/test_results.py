"""`proctor results`: the tables under results/ are what the records give (proctor/results/)."""
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from proctor import results as R
from proctor.results import claims as C, figures as F, tables as T

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results"


@pytest.fixture(scope="module")
def copy(tmp_path_factory) -> Path:
    """A copy of the committed results/ (records, tables and plots) to edit."""
    dst = tmp_path_factory.mktemp("results") / "results"
    shutil.copytree(RESULTS, dst)
    return dst


def _check(results: Path) -> tuple[int, str]:
    proc = subprocess.run([sys.executable, "-m", "proctor.cli", "results", "--check", "--results", str(results)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    return proc.returncode, proc.stdout + proc.stderr


def test_the_committed_tables_are_what_the_records_give():
    code, out = _check(RESULTS)
    assert code == 0, out
    assert "every generated table matches the records" in out


def _main(results: Path, check: bool) -> int:
    return R.main(type("Args", (), {"results": str(results), "check": check, "plots": False})())


def test_a_hand_edit_of_a_generated_block_fails_the_check(copy, capsys):
    readme = copy / "README.md"
    original = readme.read_text()
    begin = original.index(R.BEGIN.format("claims-active-track"))
    edited = original[:begin] + original[begin:].replace("**yes**", "**no**", 1)
    assert edited != original
    readme.write_text(edited)
    try:
        code = _main(copy, check=True)
    finally:
        readme.write_text(original)
    out = capsys.readouterr().out
    assert code == 1, out
    assert "README.md (committed)" in out and "-| 1 | Methods with a human beat SAC" in out
    assert "1 generated file(s) differ" in out


def test_a_hand_edit_of_a_whole_generated_table_fails_and_proctor_results_mends_it(copy):
    table = copy / "active-track" / "full" / "table.md"
    original = table.read_text()
    table.write_text(original.replace("185.94 ± 0.70", "187.00 ± 0.70"))
    diffs = R.check(copy)
    assert len(diffs) == 1 and "active-track/full/table.md" in diffs[0] and "+| gail_sac | 500 | 3 | 185.94 ± 0.70" in diffs[0]
    assert _main(copy, check=False) == 0
    assert table.read_text() == original


def test_prose_around_a_block_is_kept_and_a_missing_block_is_an_error():
    text = f"hand-written\n{R.BEGIN.format('x')}\nold\n{R.END}\nmore prose\n"
    assert R.replace_blocks(text, {"x": "new"}) == f"hand-written\n{R.BEGIN.format('x')}\nnew\n{R.END}\nmore prose\n"
    with pytest.raises(ValueError, match="no block"):
        R.replace_blocks("no markers here", {"x": "new"}, "README.md")


def test_a_new_record_changes_the_grids_table(copy):
    cells = copy / "gauze-retrieve" / "effort" / "cells"
    victim = sorted(cells.glob("*.json"))[0]
    saved = victim.read_bytes()
    victim.unlink()
    try:
        diffs = R.check(copy)
    finally:
        victim.write_bytes(saved)
    changed = {d.splitlines()[0] for d in diffs}
    assert any("gauze-retrieve/effort/table.md" in line for line in changed)
    assert any("README.md" in line for line in changed)  # the "beyond" block counts the effort cells


def test_the_monotone_rule():
    assert F.strictly_increasing([0.31, 0.62, 0.75])
    assert not F.strictly_increasing([0.92, 0.95, 0.92])
    assert not F.strictly_increasing([0.75, 0.72, 0.99])
    assert not F.strictly_increasing([1.0, 1.0, 1.0])


def _gauze(best, kept, to09):
    """Synthetic GauzeRetrieve figures: method -> per-budget (best, kept, steps) lists of 3 seeds."""
    f = {"sac": []}
    for m in F.HUMAN:
        for i, b in enumerate(F.GR_BUDGETS):
            f[(m, b)] = {"best": [best[m][i]] * 3, "kept": [kept[m][i]] * 3, "to09": [to09[m][i]] * 3, "records": []}
    return f


def test_claim_9_is_judged_on_retention_when_the_best_success_saturates():
    ones = {m: [1.0, 1.0, 1.0] for m in F.HUMAN}
    steps = {m: [3000.0] * 3 for m in F.HUMAN}
    rising = {m: [0.3, 0.6, 0.9] for m in F.HUMAN}
    assert C._rule9(_gauze(ones, rising, steps))[0] == "yes"
    mixed = dict(rising, gail_sac=[0.92, 0.95, 0.92])
    word, why = C._rule9(_gauze(ones, mixed, steps))
    assert word == "partly" and "GAIL-SAC no (0.92 → 0.95 → 0.92)" in why
    assert C._rule9(_gauze({m: [0.2, 0.5, 0.8] for m in F.HUMAN}, mixed, steps))[0] == "yes"
    flat = {m: [0.5, 0.5, 0.5] for m in F.HUMAN}
    assert C._rule9(_gauze(ones, flat, steps))[0] == "no"


def test_claim_10_needs_the_best_retention_at_every_budget_for_a_yes():
    ones = {m: [1.0] * 3 for m in F.HUMAN}
    steps = {"gail_sac": [3000.0] * 3, "ia_sac": [6000.0] * 3, "hi_sac": [7000.0] * 3}
    kept = {"gail_sac": [0.80, 0.95, 0.99], "ia_sac": [0.75, 0.70, 0.80], "hi_sac": [0.3, 0.6, 0.7]}
    assert C._rule10(_gauze(ones, kept, steps))[0] == "yes"
    kept["ia_sac"] = [0.75, 0.70, 0.999]
    word, why = C._rule10(_gauze(ones, kept, steps))
    assert word == "partly" and "at 2,000 it keeps the skill less well" in why and "(2.0× fewer steps" in why


def test_claim_3_level_within_the_spread_is_partly():
    def at(finals):
        return {m: {"final": v} for m, v in finals.items()}

    level = at({"sac": [150, 155, 160], "hi_sac": [170, 172, 174], "ia_sac": [186.5, 186.0, 187.3],
                "gail_sac": [186.7, 185.0, 186.1]})
    assert C._rule3(level)[0] == "partly"
    ahead = at({"sac": [150, 155, 160], "hi_sac": [170, 172, 174], "ia_sac": [180, 181, 182],
                "gail_sac": [186.7, 186.5, 186.1]})
    assert C._rule3(ahead)[0] == "yes"
    behind = at({"sac": [150, 155, 160], "hi_sac": [170, 172, 174], "ia_sac": [186, 187, 188],
                 "gail_sac": [170, 171, 172]})
    assert C._rule3(behind)[0] == "no"


def test_mann_whitney_is_computed_on_the_values_given():
    assert T.mann_whitney([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]) == (0.0, pytest.approx(0.1))
    # rounding ties values the stored ones do not tie, which changes the test
    a, b = [180.04, 181.0], [180.01, 182.0]
    assert T.mann_whitney(a, b) != T.mann_whitney([round(x, 1) for x in a], [round(x, 1) for x in b])


def test_every_generated_table_names_its_commits():
    built = R.build(RESULTS)  # the committed check above compares the same texts with the files
    for path, text in built.items():
        if path.name in ("table.md", "summary.md") or path.parent == RESULTS:
            assert "commit" in text, path
    claims = built[RESULTS / "README.md"]
    assert re.search(r"Cells: `active-track/full/cells/` \(\d+ of 12; commits [0-9a-f]{7}", claims)


def test_number_formatting():
    assert F.n(4400.0) == "4,400" and F.n(math.nan) == "never" and F.n(0.915, 2) == "0.92"
    assert F.ms([1.0, 3.0]) == "2.0 ± 1.0"
    assert F.span([3000.0, 3000.0]) == "3,000" and F.span([3000.0, 32000.0]) == "3,000–32,000"



def test_a_doc_outside_results_gets_the_study_block_only_where_it_has_the_markers(copy):
    doc = copy.parent / "docs" / "method.md"
    doc.parent.mkdir(exist_ok=True)
    doc.write_text("prose without markers\n")
    only = {"../docs/method.md"}
    assert R.build(copy, only) == {}
    doc.write_text(f"prose\n{R.BEGIN.format('study')}\nstale\n{R.END}\nmore prose\n")
    built = {p.resolve(): text for p, text in R.build(copy, only).items()}
    text = built[doc.resolve()]
    assert text.startswith("prose\n") and text.endswith(f"{R.END}\nmore prose\n") and "stale" not in text
    assert "| `share_q_clip` (default) |" in text
    doc.unlink()


@pytest.mark.slow
def test_plots_are_redrawn_and_the_tables_still_match(copy):
    png = copy / "active-track" / "full" / "learning_curves.png"
    png.unlink()
    assert _main_plots(copy) == 0
    assert png.stat().st_size > 0
    assert R.check(copy) == []


def _main_plots(results: Path) -> int:
    return R.main(type("Args", (), {"results": str(results), "check": False, "plots": True})())
