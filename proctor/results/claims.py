"""The paper-against-Proctor claims tables (results/README.md): the figures of claims 1-10 and the
rules (`Rule`) their verdicts come from."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from proctor.experiments import steps_to_threshold
from proctor.results.figures import (GR_BUDGETS, HUMAN, METHODS, NAMES, SEEDS, Rule, arrow, commits, first_at, grid,
                                     last10, late_std, level_with, ms, n, paper_form, per_seed, protocol, seeds_text, span, strictly_increasing)


# --- ActiveTrack claims (1-7) ---


def active_track_figures(results: Path) -> dict:
    g = grid(results, "active-track")
    by = {m: g[(m, 0 if m == "sac" else 500)] for m in METHODS}
    by["paper"] = paper_form(results, "active_track")
    f = {}
    for m, recs in by.items():
        f[m] = {"to160": [steps_to_threshold("active_track", r["rows"]) for r in recs],
                "last10": [last10(r["rows"]) for r in recs],
                "final": [float(r["summary"]["final_return"]) for r in recs],
                "losses": [int(r["summary"]["camera_losses_after_half"]) for r in recs],
                "late_std": [late_std(r["rows"]) for r in recs],
                "records": recs}
    return f


def _rule1(f, m="gail_sac"):
    humans = [h if h != "gail_sac" else m for h in HUMAN]
    faster = [h for h in humans if np.nanmean(f[h]["to160"]) < np.nanmean(f["sac"]["to160"])]
    higher = [h for h in humans if np.mean(f[h]["last10"]) > np.mean(f["sac"]["last10"])]
    if len(faster) == len(humans) and len(higher) == len(humans):
        return "yes", "every human method is faster to 160 and ends higher"
    if m == "paper":
        return ("yes" if m in faster and m in higher else "no",
                f"last-10 {ms(f[m]['last10'])} against SAC's {ms(f['sac']['last10'])}")
    return ("partly" if faster or higher else "no",
            f"faster: {', '.join(NAMES[h] for h in faster) or 'none'}; higher: {', '.join(NAMES[h] for h in higher) or 'none'}")


def _rule2(f, m="gail_sac"):
    others = [o for o in METHODS if o != "gail_sac"]
    mine = np.nanmean(f[m]["to160"])
    fastest = all(mine < np.nanmean(f[o]["to160"]) for o in others)
    return ("yes" if fastest else "no"), f"{n(mine)} ± {n(np.nanstd(f[m]['to160']))}" if m == "paper" else ""


def _rule3(f, m="gail_sac"):
    others = [o for o in METHODS if o != "gail_sac"]
    mine = f[m]["final"]
    best_other = max(others, key=lambda o: np.mean(f[o]["final"]))
    if all(np.mean(mine) > np.mean(f[o]["final"]) and not level_with(mine, f[o]["final"]) for o in others):
        return "yes", "highest, beyond the seeds' spread"
    if level_with(mine, f[best_other]["final"]) or np.mean(mine) > np.mean(f[best_other]["final"]):
        below = [NAMES[o] for o in others if np.mean(mine) > np.mean(f[o]["final"]) and not level_with(mine, f[o]["final"])]
        return "partly", (f"level with {NAMES[best_other]} within the seeds' spread, not higher"
                          + (f"; above {' and '.join(below)}" if below else ""))
    return "no", f"{ms(mine)}" + (f" ({NAMES[best_other]} {ms(f[best_other]['final'])})" if m != "paper" else "")


def _rule4(f, m="gail_sac"):
    lost = f[m]["losses"]
    return ("yes", "") if not any(lost) else ("no", per_seed(lost, 0))


def _rule5(f, m=None):
    ia, hi = f["ia_sac"]["losses"], f["hi_sac"]["losses"]
    within = all(0 <= x <= 30 for x in ia + hi)
    if within and sum(ia) < sum(hi):
        return "yes", ""
    if within:
        return "partly", "within 0–30, but HI-SAC has " + ("as few" if sum(ia) == sum(hi) else "fewer")
    return "no", "outside 0–30"


def _rule6(f, m="gail_sac"):
    totals = {o: sum(f[o]["losses"]) for o in METHODS}
    if m == "paper":
        return ("yes" if totals["sac"] > sum(f["paper"]["losses"]) else "no"), f"the paper form's {sum(f['paper']['losses'])}"
    others = {o: t for o, t in totals.items() if o != "sac"}
    if totals["sac"] > max(others.values()):
        return "yes", f"{totals['sac']} against " + ", ".join(f"{NAMES[o]}'s {t}" for o, t in others.items())
    return ("partly" if totals["sac"] == max(others.values()) else "no"), ", ".join(f"{NAMES[o]} {t}" for o, t in totals.items())


def _rule7(f, m="gail_sac"):
    others = [o for o in METHODS if o != "gail_sac"]
    wins = sum(all(f[m]["late_std"][i] < f[o]["late_std"][i] for o in others) for i in range(len(f[m]["late_std"])))
    seeds = len(f[m]["late_std"])
    detail = per_seed(f[m]["late_std"], 1) if m == "paper" else ""
    if wins == seeds:
        return "yes", (detail or "the steadiest curve on every seed")
    return ("partly" if wins else "no"), (detail + "; " if detail else "") + f"the steadiest on {wins} of {seeds} seeds"


RULES_AT = [
    Rule("1", "every human method's mean steps to return ≥ 160 below SAC's and its last-10 mean above SAC's: "
              "yes; some: partly; none: no (the paper form's column: its own against SAC)", _rule1),
    Rule("2", "GAIL-SAC's mean steps to 160 below every other method's: yes, else no", _rule2),
    Rule("3", "GAIL-SAC's mean final return above every other method's by more than the larger std: yes; level with "
              "the highest (means within the larger std): partly; else no", _rule3),
    Rule("4", "no evaluation episode lost after half on any GAIL-SAC seed: yes, else no", _rule4),
    Rule("5", "every IA-SAC and HI-SAC seed within 0–30 losses and IA-SAC's total below HI-SAC's: yes; within "
              "0–30 only: partly; else no", _rule5),
    Rule("6", "SAC's total losses above every other method's: yes; equal to the most: partly; else no", _rule6),
    Rule("7", "GAIL-SAC's std of the return from 5,000 steps on the lowest of all methods on every seed: yes; "
              "on some seeds: partly; on none: no", _rule7),
]


def verdict(rule: Rule, f, m="gail_sac") -> str:
    word, why = rule.apply(f, m)
    if m == "paper":
        return f"{word}: {why}" if why else word
    return f"**{word}**" + (f": {why}" if why else "")


def active_track_claims(results: Path) -> str:
    f = active_track_figures(results)
    p = f["paper"]
    fmt_to160 = lambda m: per_seed(f[m]["to160"], 0)  # noqa: E731
    rows = [
        ("Methods with a human beat SAC, with much faster learning",
         "return ≥ 160 first at " + "; ".join(f"{NAMES[m]} {fmt_to160(m)}" for m in METHODS)
         + ". Last-10 means " + ", ".join(f"{NAMES[m]} {ms(f[m]['last10'])}" for m in METHODS),
         f"GAIL-SAC {fmt_to160('paper')}"),
        ("GAIL-SAC converges fastest",
         ", ".join(f"{NAMES[m]} {n(np.nanmean(f[m]['to160']))} ± {n(np.nanstd(f[m]['to160']))}"
                   for m in sorted(METHODS, key=lambda m: np.nanmean(f[m]["to160"]))) + " steps to 160", None),
        ("GAIL-SAC reaches the highest return after 10,000 steps",
         f"final return GAIL-SAC {per_seed(f['gail_sac']['final'])} ({ms(f['gail_sac']['final'])}), "
         + ", ".join(f"{NAMES[m]} {ms(f[m]['final'])}" for m in ("ia_sac", "hi_sac", "sac")), None),
        ("GAIL-SAC never loses the object in evaluation after 5,000 steps",
         f"evaluation episodes lost after half ({protocol('active-track')[0].eval_episodes} per evaluation): GAIL-SAC "
         + per_seed(f["gail_sac"]["losses"], 0), None),
        ("IA-SAC and HI-SAC lose it 0–30 times, IA-SAC slightly fewer",
         f"IA-SAC {per_seed(f['ia_sac']['losses'], 0)}, HI-SAC {per_seed(f['hi_sac']['losses'], 0)}", "—"),
        ("SAC loses it most often", f"SAC {per_seed(f['sac']['losses'], 0)}", None),
        ("Fewer fluctuations in GAIL-SAC's curve late in training",
         "std of the evaluation return from 5,000 steps on: "
         + ", ".join(f"{NAMES[m]} {per_seed(f[m]['late_std'])}" for m in ("gail_sac", "ia_sac", "hi_sac", "sac")), None),
    ]
    lines = ["| # | paper's claim | Proctor (per seed: " + ", ".join(map(str, SEEDS)) + ") | reproduced? | "
             "the paper's form exactly |", "|---|---|---|---|---|"]
    for i, ((claim, figures, paper_text), rule) in enumerate(zip(rows, RULES_AT), start=1):
        paper_cell = paper_text if paper_text == "—" else (
            (paper_text + "; " if paper_text else "") + verdict(rule, f, "paper"))
        lines.append(f"| {i} | {claim} | {figures} | {verdict(rule, f)} | {paper_cell} |")
    full = [r for m in METHODS for r in f[m]["records"]]
    lines += ["", f"Cells: `active-track/full/cells/` ({len(full)} of {protocol('active-track')[1]}; commits {commits(full)}); the paper's form: "
                  f"`ablations/cells/paper-active_track-s*.json` (commits {commits(p['records'])}). Last-10: the mean "
                  "of the last 10 evaluations (steps 9,100–10,000).", "", "Verdict rules (proctor/results/claims.py):", ""]
    lines += [f"{r.name}. {r.text}." for r in RULES_AT]
    return "\n".join(lines)


# --- GauzeRetrieve claims (8-10) ---


def gauze_figures(results: Path) -> dict:
    g = grid(results, "gauze-retrieve")
    f = {"sac": g.get(("sac", 0), []), "groups": g}
    for m in HUMAN:
        for b in GR_BUDGETS:
            recs = g.get((m, b), [])
            f[(m, b)] = {"best": [r["summary"]["best_success_rate"] for r in recs],
                         "kept": [r["summary"]["success_after_half"] for r in recs],
                         "to09": [r["summary"]["steps_to_threshold"] for r in recs],
                         "first1": [first_at(r["rows"], "success_rate", 1.0) for r in recs],
                         "records": recs}
    return f


def _rule8(f):
    best = [r["summary"]["best_success_rate"] for r in f["sac"]]
    if all(b == 0 for b in best):
        return "yes", "success 0 on every seed"
    low = sum(b <= 0.01 for b in best)
    if low * 2 >= len(best):
        return "partly", f"{low} seeds of {len(best)} stay at ≤ 1 %, the best reaches {n(max(best), 2)}"
    return "no", f"{len(best) - low} seeds of {len(best)} pass 1 %"


def _rule9(f):
    means = {m: [float(np.mean(f[(m, b)]["best"])) for b in GR_BUDGETS] for m in HUMAN}
    if all(strictly_increasing(v) for v in means.values()):
        return "yes", "the best success rises with the budget for every method"
    saturated = all(x == 1.0 for v in means.values() for x in v)
    kept = {m: [float(np.mean(f[(m, b)]["kept"])) for b in GR_BUDGETS] for m in HUMAN}
    rising = [m for m in HUMAN if strictly_increasing(kept[m])]
    if not saturated:
        return "no", "the best success does not rise with the budget for " + ", ".join(
            NAMES[m] for m in HUMAN if not strictly_increasing(means[m]))
    word = "yes" if len(rising) == len(HUMAN) else ("partly" if rising else "no")
    return word, ("not in the paper's measure: the best success is 1.00 at every budget. In the skill kept after half "
                  "(more budget, higher mean at each step): " + "; ".join(
                      f"{NAMES[m]} {'yes' if m in rising else 'no'} ({arrow(kept[m])})" for m in HUMAN))


def _rule10(f):
    kept = {b: {m: float(np.mean(f[(m, b)]["kept"])) for m in HUMAN} for b in GR_BUDGETS}
    best_at = [b for b in GR_BUDGETS if max(kept[b], key=kept[b].get) == "gail_sac"]
    speed = {b: {m: float(np.mean(f[(m, b)]["to09"])) for m in HUMAN} for b in GR_BUDGETS}
    fastest = [b for b in GR_BUDGETS if min(speed[b], key=speed[b].get) == "gail_sac"]
    ratios = [min(v for m, v in speed[b].items() if m != "gail_sac") / speed[b]["gail_sac"] for b in fastest]
    margin = {b: kept[b]["gail_sac"] - max(v for m, v in kept[b].items() if m != "gail_sac") for b in GR_BUDGETS}
    why = []
    if fastest:
        why.append(f"GAIL-SAC is the fastest to 0.9 at {len(fastest)} of {len(GR_BUDGETS)} budgets "
                   f"({span([round(r, 1) for r in ratios], 1)}× fewer steps than the next)")
    for b in GR_BUDGETS:
        other = max((m for m in HUMAN if m != "gail_sac"), key=lambda m: kept[b][m])
        why.append(f"at {n(b)} it keeps the skill {'best' if b in best_at else 'less well'} "
                   f"({n(kept[b]['gail_sac'], 2)} against {NAMES[other]}'s {n(kept[b][other], 2)})")
    if len(best_at) == len(GR_BUDGETS) and margin[GR_BUDGETS[1]] > margin[GR_BUDGETS[0]] \
            and margin[GR_BUDGETS[2]] > margin[GR_BUDGETS[0]]:
        return "yes", "; ".join(why)
    return ("partly" if best_at or fastest else "no"), "; ".join(why)


RULES_GR = [
    Rule("8", "every SAC seed's best success 0: yes; at least half of the seeds at ≤ 0.01: partly; else no", _rule8),
    Rule("9", "the per-budget means of the best success strictly increasing for every human method: yes; if it is "
              "1.00 at every budget (saturated), the same test on the mean success after half: every method yes, "
              "some partly, none no", _rule9),
    Rule("10", "GAIL-SAC's mean success after half the highest at every budget, with a larger margin at 1,500 and "
               "2,000 than at 1,000: yes; highest at some budget or fastest to 0.9 at some: partly; else no", _rule10),
]


def gauze_claims(results: Path) -> str:
    f = gauze_figures(results)
    prof, size = protocol("gauze-retrieve")
    sac = f["sac"]
    parts = []
    for r in sac:
        rows = r["rows"]
        best = r["summary"]["best_success_rate"]
        first = first_at(rows, "success_rate", 0.01)
        parts.append(f"seed {r['cell']['seed']} {n(best, 2)}" + (
            f" (first success at {n(first)} steps, {n(rows[-1]['success_rate'], 2)} at the end)" if best > 0 else ""))
    human = [x for m in HUMAN for b in GR_BUDGETS for x in f[(m, b)]["records"]]
    first1 = [x for m in HUMAN for b in GR_BUDGETS for x in f[(m, b)]["first1"] if not math.isnan(x)]
    ones = sum(x == 1.0 for m in HUMAN for b in GR_BUDGETS for x in f[(m, b)]["best"])
    kept = "; ".join(f"{NAMES[m]} " + arrow([np.mean(f[(m, b)]['kept']) for b in GR_BUDGETS]) for m in HUMAN)
    gail_seeds = " / ".join(", ".join(n(x, 2) for x in f[("gail_sac", b)]["kept"]) for b in GR_BUDGETS)
    to09 = "; ".join(f"{NAMES[m]} " + " / ".join(n(np.mean(f[(m, b)]["to09"])) for b in GR_BUDGETS) for m in
                     ("gail_sac", "ia_sac", "hi_sac"))
    from proctor.evaluate import final_policy_figure

    final = "; ".join(f"{NAMES[m]} " + ", ".join(f"{final_policy_figure(f[(m, b)]['records'], 'success_rate')} at {n(b)}"
                                              for b in GR_BUDGETS if any(r.get("final_policy") for r in f[(m, b)]["records"]))
                      for m in ("gail_sac", "ia_sac", "hi_sac")
                      if any(r.get("final_policy") for b in GR_BUDGETS for r in f[(m, b)]["records"]))
    rows = [
        ("SAC cannot learn the task within 40,000 steps (success 0)",
         f"best success over {prof.steps // prof.eval_every} evaluations of {prof.eval_episodes} episodes: " + "; ".join(parts)
         + f". The human-guided cells first score 1.00 at {n(min(first1))}–{n(max(first1))} steps", RULES_GR[0]),
        ("For every human method, more interventions (1,000 → 1,500 → 2,000) give better success",
         f"{len(human)} human-guided cells, {seeds_text([f[(m, b)]['records'] for m in HUMAN for b in GR_BUDGETS])}; the best "
         f"success is 1.00 in {ones} of them. Mean success "
         f"after half (the interventions are over by then): {kept}. GAIL-SAC per seed: {gail_seeds}", RULES_GR[1]),
        ("GAIL-SAC has a small advantage at 1,000 interventions and a much higher success at 1,500 and 2,000",
         f"steps to success ≥ 0.9 (mean over seeds) at 1,000 / 1,500 / 2,000: {to09}. Final policies scored again, "
         f"as the mean action / sampled (`proctor eval`; the cells that kept them, n): {final}", RULES_GR[2]),
    ]
    lines = ["| # | paper's claim | Proctor | reproduced? |", "|---|---|---|---|"]
    for i, (claim, figures, rule) in enumerate(rows, start=8):
        word, why = rule.apply(f)
        lines.append(f"| {i} | {claim} | {figures} | **{word}**: {why} |")
    allrecs = sac + human
    lines += ["", f"Cells: `gauze-retrieve/full/cells/` ({len(allrecs)} of {size}; commits {commits(allrecs)}). Mean "
                  f"success after half: the mean success rate of the evaluations after {n(prof.steps / 2)} steps.", "",
              "Verdict rules (proctor/results/claims.py):", ""]
    lines += [f"{r.name}. {r.text}." for r in RULES_GR]
    return "\n".join(lines)
