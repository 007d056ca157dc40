"""Merge the rows of plan-suite runs made in separate folders (one process per group of models)
into results/plan/<suite>-rows.json, and write <suite>.csv, .json and .png as plan-suite does.

    python results/plan/merge_rows.py OUT_DIR [OUT_DIR ...]

Each OUT_DIR holds <suite>-rows.json files written by `pushrs plan-suite --out OUT_DIR`. Prints
the Markdown table of every suite found, per suite the task indices each model ran, and, where
the models ran different numbers of tasks, the table of the tasks every model ran.
"""
import json
import os
import sys

from pushrs._io import atomic_write_text
from pushrs.plan.cli import _csv, bar_plot, markdown
from pushrs.plan.suites import MODELS, summarise

HERE = os.path.dirname(os.path.abspath(__file__))

by_suite: dict[str, list] = {}
for folder in sys.argv[1:]:
    for name in sorted(os.listdir(folder)):
        if name.endswith("-rows.json"):
            with open(os.path.join(folder, name), encoding="utf-8") as f:
                by_suite.setdefault(name[: -len("-rows.json")], []).extend(json.load(f)["rows"])
for suite, rows in by_suite.items():
    seen, unique = set(), []
    for r in rows:
        key = (r["suite"], r["model"], r["seed"], r["index"])
        if key not in seen:
            seen.add(key)
            unique.append(r)
    unique.sort(key=lambda r: (MODELS.index(r["model"]), r["index"]))
    atomic_write_text(os.path.join(HERE, f"{suite}-rows.json"), json.dumps({"rows": unique},
                                                                           indent=1))
    summary = summarise(unique)
    base = os.path.join(HERE, suite)
    atomic_write_text(base + ".csv", _csv(summary))
    tasks = {s["model"]: s["tasks"] for s in summary}
    atomic_write_text(base + ".json", json.dumps({"suite": suite, "seed": unique[0]["seed"],
                                                  "tasks": tasks, "summary": summary}, indent=1))
    bar_plot(summary, base + ".png")
    print(markdown(summary))
    for m in tasks:
        idx = sorted(r["index"] for r in unique if r["model"] == m)
        print(f"  {suite} {m}: tasks {idx[0]}-{idx[-1]} ({len(idx)})")
    # The models on the tasks every one of them ran (the first k: the runs go in task order).
    k = min(tasks.values())
    if len(set(tasks.values())) > 1:
        print(f"\n{suite}, the first {k} tasks (those every model ran):\n")
        print(markdown(summarise([r for r in unique if r["index"] < k])))
