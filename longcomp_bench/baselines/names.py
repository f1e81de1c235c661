"""Names of the reference baselines (no heavy imports, so the CLI can list them cheaply)."""

from __future__ import annotations

from typing import Final

SIMPLE_METHODS: Final = ("constant_velocity", "kalman")
VARIANTS: Final = ("mtr", "mtr_tmn", "mtr_aux", "mtr_both")  # MTR and its generalization variants
METHODS: Final = SIMPLE_METHODS + VARIANTS
PRESETS: Final = ("paper", "cpu")  # run budgets, see ``longcomp_bench.baselines.runner.preset``
