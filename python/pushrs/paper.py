"""Figures printed in the paper (Kopicki et al.) that this package compares against.

They belong to neither the experiments that reproduce them nor the plots that draw them, so both
import them from here (and neither imports the other for them).
"""

from __future__ import annotations

__all__ = ["PAPER_POLYFLAP_CM"]

PAPER_POLYFLAP_CM = 0.76
"""The paper's E for the learned polyflap (Table I), the reference line of the Fig. 6 plot."""
