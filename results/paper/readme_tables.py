"""Print the README's and docs/results.md's tables from the checked-in results.

    python results/paper/readme_tables.py [--readme | --results] [--paper DIR] [--plan DIR] \
        [--bench FILE] [--compare OLD_DIR]

``--readme`` (default): the three compact tables of the README: Tables I-III (paper | poe |
follow | the physics engine with a wrong or an identified friction | outcome agreement), speed
(one step against MuJoCo's 0.1 s, from ``bench.json``) and planning (success per suite and model,
from ``results/plan/<suite>.json``).

``--results``: docs/results.md's tables: for each of table1, table2, table3, fig6 and rod the
main table (every learnt method and ``follow``), the physics table and one verdict per row
against ``follow`` and the engine rows; E per true outcome class; the planning suites in full.
``--compare OLD_DIR`` adds, per row, ``poe`` and its outcome agreement in another run's folder.
A difference within ``poe``'s standard error is "level".
"""

from __future__ import annotations

import argparse
import json
import os

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

MAIN = ("poe", "poe-paper", "global", "local", "regression", "static", "follow")
PHYSICS = (("physics-friction-x0.5", "friction x0.5"), ("physics-friction-x2", "friction x2"),
           ("physics-mass-x2", "mass x2"), ("physics-com-1cm", "CoM +1 cm"),
           ("physics-identified", "friction identified"))
COMPACT_PHYSICS = (("physics-friction-x0.5", "engine, friction ×0.5"),
                   ("physics-friction-x2", "engine, friction ×2"),
                   ("physics-identified", "engine, friction identified"))
EXPERIMENTS = ("table1", "table2", "table3", "fig6", "rod")
TITLES = {"table1": "Table I: learn the polyflap, predict it and its modifications",
          "table2": "Table II: learn the box, predict it and its modifications",
          "table3": "Table III: learn one object, predict the other",
          "fig6": "Fig. 6: the polyflap's error against the learning samples",
          "rod": "A rod pusher: learn the box pushed by a rod, predict it"}
SUITES = ("box-planar", "polyflap-planar", "novel-planar", "polyflap-tip")
PLAN_MODELS = ("learnt", "oracle", "friction-x0.5", "friction-x2", "mass-x2", "follow", "random")
CLASSES = ("none", "slide", "tilt", "topple")
BY_CLASS = ("poe", "follow", "static", "physics-identified")


def load_rows(folder: str, name: str) -> list[dict] | None:
    path = os.path.join(folder, f"{name}.json")
    if not os.path.exists(path):
        return None
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)["rows"]


def cell(res: dict, m: str) -> str:
    r = res.get(m)
    return f"{r['error_cm']:.2f} ± {r['error_sem_cm']:.2f}" if r else "-"


def key(row: dict) -> tuple:
    return (row["learned"], row["predicted"], row["n_learning_samples"])


def verdict(row: dict) -> str:
    res = row["results"]
    p = res["poe"]
    e, se = p["error_cm"], p["error_sem_cm"]
    f = res["follow"]["error_cm"]
    if abs(e - f) <= se:
        vs = f"level with `follow` ({f:.2f}, within one standard error)"
    elif e < f:
        vs = f"beats `follow` ({f:.2f}) by {f - e:.2f} cm"
    else:
        vs = f"loses to `follow` ({f:.2f}) by {e - f:.2f} cm"
    eng = [(label, res[m]["error_cm"]) for m, label in PHYSICS if m in res]
    if not eng:
        return f"`poe` {e:.2f} {vs}."
    lose = [(lab, v) for lab, v in eng if v < e]
    win = [(lab, v) for lab, v in eng if v >= e]
    text = f"`poe` {e:.2f} {vs}"
    if lose:
        vals = [v for _, v in lose]
        gaps = [e - v for v in vals]
        text += (f"; it loses to {len(lose)} of the {len(eng)} engine rows "
                 f"({min(vals):.2f}-{max(vals):.2f} cm), by {min(gaps):.2f} to {max(gaps):.2f} cm")
    if win:
        text += (", and beats " if lose else "; it beats ") + ", ".join(
            f"`{lab}` ({v:.2f})" for lab, v in win)
    return text + "."


def compact_paper(folder: str) -> str:
    """The README's table: every row of Tables I-III, paper | poe | follow | three engines."""
    lines = ["| learned → predicted | paper | `poe` | `follow` | "
             + " | ".join(lab for _, lab in COMPACT_PHYSICS) + " | `poe` outcome agreement |",
             "|---" * (5 + len(COMPACT_PHYSICS)) + "|"]
    for name in ("table1", "table2", "table3"):
        for r in load_rows(folder, name) or []:
            res = r["results"]
            best = min(("poe", "follow"), key=lambda m: res[m]["error_cm"])
            cells = [f"**{cell(res, m)}**" if m == best else cell(res, m)
                     for m in ("poe", "follow")]
            paper = r.get("paper_cm")
            lines.append(f"| {r['learned']} → {r['predicted']} | "
                         f"{'-' if paper is None else f'{paper:.2f}'} | " + " | ".join(cells)
                         + " | " + " | ".join(cell(res, m) for m, _ in COMPACT_PHYSICS)
                         + f" | {100 * res['poe']['outcome_agreement']:.0f}% |")
    return "\n".join(lines)


def speed(bench: str) -> str:
    """The README's speed table from a ``python -m pushrs.bench --json`` file."""
    with open(bench, encoding="utf-8") as fh:
        b = json.load(fh)
    mujoco = b["mujoco"]["median_s"] * 1e3
    lines = [("| samples per expert | Newton, 1 thread | DE, 1 thread | NumPy/SciPy (DE) | "
             "MuJoCo, 0.1 s | Newton / MuJoCo | translation error, Newton / NumPy |"),
             "|---|---|---|---|---|---|---|"]
    for s in b["sizes"]:
        nt, de, ref = s["newton_1t"], s["rust_1t"], s["reference"]
        lines.append(f"| {s['n']:,} | {nt['median_s'] * 1e3:.2f} ms | {de['median_s'] * 1e3:.2f} ms"
                     f" | {ref['median_s'] * 1e3:.1f} ms | {mujoco:.2f} ms | "
                     f"{nt['median_s'] * 1e3 / mujoco:.2f}x | {nt['t_err_mm']:.2f} / "
                     f"{ref['t_err_mm']:.2f} mm |")
    r = b["rollout"]
    lines.append("")
    lines.append(f"A rollout of {r['steps']} steps: {r['total_s'] * 1e3:.1f} ms with Newton, "
                 f"{r['de']['total_s'] * 1e3:.0f} ms with DE; `predict_trajectories` over "
                 f"{r['batch']['trials']} trials: {r['batch']['t1_s'] / r['batch']['t2_s']:.2f}x "
                 "faster on two threads than on one.")
    return "\n".join(lines)


def plan_summary(folder: str, suite: str) -> dict[str, dict]:
    path = os.path.join(folder, f"{suite}.json")
    if not os.path.exists(path):
        return {}
    with open(path, encoding="utf-8") as fh:
        return {s["model"]: s for s in json.load(fh)["summary"]}


def compact_plan(folder: str) -> str:
    """The README's planning table: success per suite and model, and the learnt model's time."""
    lines = ["| suite | tasks | " + " | ".join(f"`{m}`" for m in PLAN_MODELS)
             + " | planning, learnt [s/push] |", "|---" * (3 + len(PLAN_MODELS)) + "|"]
    for suite in SUITES:
        s = plan_summary(folder, suite)
        if not s:
            continue
        tasks = max(x["tasks"] for x in s.values())
        rate = [f"{100 * s[m]['success_rate']:.0f}%" if m in s else "-" for m in PLAN_MODELS]
        t = s.get("learnt", {}).get("plan_seconds_per_push")
        lines.append(f"| {suite} | {tasks} | " + " | ".join(rate)
                     + f" | {'-' if t is None else f'{t:.1f}'} |")
    return "\n".join(lines)


def full_plan(folder: str) -> str:
    """docs/results.md's planning table: every suite and model."""
    lines = [("| suite | model | tasks | success | mean pushes | final error [cm] | "
             "final error [deg] | planning [s/push] | planning CPU [s/push] |"),
             "|---" * 9 + "|"]
    for suite in SUITES:
        for m, s in plan_summary(folder, suite).items():
            lines.append(f"| {suite} | {m} | {s['tasks']} | {100 * s['success_rate']:.0f}% | "
                         f"{s['mean_pushes']:.1f} | {100 * s['final_translation']:.1f} | "
                         f"{s['final_rotation'] * 57.29577951308232:.0f} | "
                         f"{s['plan_seconds_per_push']:.1f} | "
                         f"{s['plan_cpu_seconds_per_push']:.1f} |")
    return "\n".join(lines)


def class_table(folder: str, names=("table1", "table2", "table3")) -> str:
    """E per true outcome class of Tables I-III, with the test trials' class counts."""
    lines = ["| learned | predicted | test trials n/s/t/T | "
             + " | ".join(f"{m} (none / slide / tilt / topple)" for m in BY_CLASS) + " |",
             "|---" * (3 + len(BY_CLASS)) + "|"]
    for name in names:
        for r in load_rows(folder, name) or []:
            counts = "/".join(str(r["true_outcomes"].get(c, 0)) for c in CLASSES)

            def by(m: str, r: dict = r) -> str:
                e = r["results"].get(m, {}).get("error_by_outcome_cm", {})
                return " / ".join("-" if e.get(c) is None else f"{e[c]:.2f}" for c in CLASSES)
            lines.append(f"| {r['learned']} | {r['predicted']} | {counts} | "
                         + " | ".join(by(m) for m in BY_CLASS) + " |")
    return "\n".join(lines)


def full_paper(folder: str, compare: str | None = None) -> str:
    """docs/results.md's tables of each experiment found in ``folder``."""
    out = []
    for name in EXPERIMENTS:
        rows = load_rows(folder, name)
        if rows is None:
            continue
        old = {key(r): r for r in (load_rows(compare, name) or [])} if compare else {}
        methods = [m for m in MAIN if any(m in r["results"] for r in rows)]
        out.append(f"#### {TITLES[name]}\n")
        out.append("| learned | predicted | samples | paper | " + " | ".join(methods)
                   + " | poe outcome agreement |")
        out.append("|---" * (5 + len(methods)) + "|")
        for r in rows:
            paper = r.get("paper_cm")
            out.append(f"| {r['learned']} | {r['predicted']} | {r['n_learning_samples']} | "
                       f"{'-' if paper is None else f'{paper:.2f}'} | "
                       + " | ".join(cell(r["results"], m) for m in methods)
                       + f" | {100 * r['results']['poe']['outcome_agreement']:.0f}% |")
        if any(m in rows[0]["results"] for m, _ in PHYSICS):
            out.append("\n| learned | predicted | poe | " + " | ".join(lab for _, lab in PHYSICS)
                       + " |")
            out.append("|---" * (3 + len(PHYSICS)) + "|")
            for r in rows:
                out.append(f"| {r['learned']} | {r['predicted']} | {cell(r['results'], 'poe')} | "
                           + " | ".join(cell(r["results"], m) for m, _ in PHYSICS) + " |")
        out.append("")
        for r in rows:
            line = (f"- **{r['learned']} → {r['predicted']}** ({r['n_learning_samples']} "
                    f"samples): {verdict(r)}")
            o = old.get(key(r))
            if o:
                po, pn = o["results"]["poe"], r["results"]["poe"]
                line += (f" Before: {po['error_cm']:.2f} ± {po['error_sem_cm']:.2f}, agreement "
                         f"{100 * po['outcome_agreement']:.0f}% → "
                         f"{100 * pn['outcome_agreement']:.0f}%.")
            out.append(line)
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--readme", action="store_true", help="the README's tables (default)")
    which.add_argument("--results", action="store_true", help="docs/results.md's tables")
    ap.add_argument("--paper", default=os.path.join(ROOT, "results", "paper"))
    ap.add_argument("--plan", default=os.path.join(ROOT, "results", "plan"))
    ap.add_argument("--bench", default=os.path.join(ROOT, "bench.json"))
    ap.add_argument("--compare", default=None)
    a = ap.parse_args(argv)
    if a.results:
        print(full_paper(a.paper, a.compare))
        print("#### E per true outcome class\n")
        print(class_table(a.paper))
        print("\n#### Planning\n")
        print(full_plan(a.plan))
        return
    print("#### Tables I-III\n")
    print(compact_paper(a.paper))
    if os.path.exists(a.bench):
        print("\n#### Speed\n")
        print(speed(a.bench))
    print("\n#### Planning\n")
    print(compact_plan(a.plan))


if __name__ == "__main__":
    main()
