"""The pressure solvers, by scene name: each overrides ``Solver.solve_pressure``."""

from .base import Diverged, Health, Solver, StepStats
from .pcisph import PCISPH
from .wcsph import WCSPH

SOLVERS = {"wcsph": WCSPH, "pcisph": PCISPH}

__all__ = ["PCISPH", "SOLVERS", "WCSPH", "Diverged", "Health", "Solver", "StepStats"]
