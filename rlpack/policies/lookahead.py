"""The lookahead helpers under their first import path; they live in :mod:`rlpack.heuristics.lookahead`."""

from rlpack.heuristics.lookahead import capacity, lowest_stable_rest, rule_table

__all__ = ["capacity", "lowest_stable_rest", "rule_table"]
