"""Print the README's tables of the paper's experiments from their JSON results.

    python results/paper/readme_tables.py [results/paper] [--compare OLD_DIR]

For each of table1, table2, table3, fig6 and rod found in the folder: the main table (every
learnt method, `follow` and the outcome agreement), the physics table, and one verdict line per
row against `follow` and the engine rows. `--compare` adds, per row, `poe` and its outcome
agreement in the results of another folder (a previous run). A difference within `poe`'s
standard error is "level".
"""

from __future__ import annotations

import argparse
import json
import os

MAIN = ("poe", "poe-paper", "global", "local", "regression", "static", "follow")
PHYSICS = (("physics-friction-x0.5", "friction x0.5"), ("physics-friction-x2", "friction x2"),
           ("physics-mass-x2", "mass x2"), ("physics-com-1cm", "CoM +1 cm"),
           ("physics-identified", "friction identified"))
EXPERIMENTS = ("table1", "table2", "table3", "fig6", "rod")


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


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", nargs="?", default="results/paper")
    ap.add_argument("--compare", default=None)
    a = ap.parse_args(argv)
    for name in EXPERIMENTS:
        path = os.path.join(a.folder, f"{name}.json")
        if not os.path.exists(path):
            continue
        with open(path) as fh:
            rows = json.load(fh)["rows"]
        old = {}
        if a.compare and os.path.exists(os.path.join(a.compare, f"{name}.json")):
            with open(os.path.join(a.compare, f"{name}.json")) as fh:
                old = {key(r): r for r in json.load(fh)["rows"]}
        methods = [m for m in MAIN if any(m in r["results"] for r in rows)]
        print(f"## {name}\n")
        print("| learned | predicted | samples | paper | " + " | ".join(methods)
              + " | poe outcome agreement |")
        print("|---" * (5 + len(methods)) + "|")
        for r in rows:
            paper = r.get("paper_cm")
            print(f"| {r['learned']} | {r['predicted']} | {r['n_learning_samples']} | "
                  f"{'-' if paper is None else f'{paper:.2f}'} | "
                  + " | ".join(cell(r["results"], m) for m in methods)
                  + f" | {100 * r['results']['poe']['outcome_agreement']:.0f}% |")
        if any(m in rows[0]["results"] for m, _ in PHYSICS):
            print("\n| learned | predicted | poe | " + " | ".join(lab for _, lab in PHYSICS) + " |")
            print("|---" * (3 + len(PHYSICS)) + "|")
            for r in rows:
                print(f"| {r['learned']} | {r['predicted']} | {cell(r['results'], 'poe')} | "
                      + " | ".join(cell(r["results"], m) for m, _ in PHYSICS) + " |")
        print()
        for r in rows:
            line = (f"- **{r['learned']} → {r['predicted']}** ({r['n_learning_samples']} "
                    f"samples): {verdict(r)}")
            o = old.get(key(r))
            if o:
                po, pn = o["results"]["poe"], r["results"]["poe"]
                line += (f" Before: {po['error_cm']:.2f} ± {po['error_sem_cm']:.2f}, agreement "
                         f"{100 * po['outcome_agreement']:.0f}% → "
                         f"{100 * pn['outcome_agreement']:.0f}%.")
            print(line)
        print()
    print("## per class\n")
    print(class_table(a.folder))


CLASSES = ("none", "slide", "tilt", "topple")
BY_CLASS = ("poe", "follow", "static", "physics-identified")


def class_table(folder: str, names=("table1", "table2", "table3")) -> str:
    """The README's "Where each method fails" table: E per true outcome class of Tables I-III."""
    lines = ["| learned | predicted | samples | test trials n/s/t/T | "
             + " | ".join(f"{m} (none / slide / tilt / topple)" for m in BY_CLASS) + " |",
             "|---" * (4 + len(BY_CLASS)) + "|"]
    for name in names:
        path = os.path.join(folder, f"{name}.json")
        if not os.path.exists(path):
            continue
        with open(path) as fh:
            rows = json.load(fh)["rows"]
        for r in rows:
            counts = "/".join(str(r["true_outcomes"].get(c, 0)) for c in CLASSES)

            def by(m: str, r: dict = r) -> str:
                e = r["results"].get(m, {}).get("error_by_outcome_cm", {})
                return " / ".join("-" if e.get(c) is None else f"{e[c]:.2f}" for c in CLASSES)
            lines.append(f"| {r['learned']} | {r['predicted']} | {r['n_learning_samples']} | "
                         f"{counts} | " + " | ".join(by(m) for m in BY_CLASS) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
