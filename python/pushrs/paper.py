"""Figures printed in the paper (Kopicki et al.) that this package compares against.

They belong to neither the experiments that reproduce them nor the plots that draw them, so both
import them from here (and neither imports the other for them).
"""

from __future__ import annotations

__all__ = ["PAPER_FIG6_NOTE", "PAPER_POLYFLAP_CM", "PAPER_TABLES"]

PAPER_POLYFLAP_CM = 0.76
"""The paper's E for the learned polyflap (Table I), the reference line of the Fig. 6 plot."""

PAPER_TABLES: dict[str, list[tuple[str, str, float]]] = {
    "table1": [
        ("polyflap", "polyflap", 0.76),
        ("polyflap", "polyflap-narrowed-50", 0.72),
        ("polyflap", "polyflap-widened-40", 1.3),
        ("polyflap", "polyflap-skewed-15", 1.16),
        ("polyflap", "polyflap-skewed-30", 1.26),
        ("polyflap", "polyflap-skewed-40", 1.35),
    ],
    "table2": [
        ("box", "box", 1.68),
        ("box", "box-narrowed-40", 1.72),
        ("box", "box-widened-30", 2.15),
        ("box", "box-enlarged-30", 2.75),
    ],
    "table3": [
        ("box", "polyflap", 2.38),
        ("polyflap", "box", 3.13),
    ],
}
"""(learned shape, predicted shape, the paper's E in cm) for each row of Tables I-III."""

PAPER_FIG6_NOTE = (
    "The paper's Fig. 6 gives no numbers in its text; the one figure it prints for the learned "
    "polyflap is Table I's 0.76 cm, drawn as a reference line."
)
