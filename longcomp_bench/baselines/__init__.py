"""longcomp_bench.baselines: reference forecasters scored by the same ``evaluate()`` as any submission.

* ``ConstantVelocity`` and ``KalmanBaseline`` (six kinematic modes): no training, history only.
* ``MTR`` (about 2.5M parameters) and its variants ``mtr_tmn``, ``mtr_aux``, ``mtr_both`` with the
  TMN-inspired refinement (``TMNRefiner``) and the auxiliary difficulty head (``AuxDifficultyHead``),
  trained on agent-centric caches (``build_cache``, ``AgentCentricDataset``) by ``train_model``.
* ``run_baseline`` / ``predict_run``: what ``longcomp train`` and ``longcomp predict`` call.

Names are imported on first use, so listing the methods does not load torch.
"""

from __future__ import annotations

import importlib
from typing import Any, Final

from longcomp_bench.baselines.names import METHODS, PRESETS, SIMPLE_METHODS, VARIANTS

_EXPORTS: Final = {
    "Predictions": "common",
    "FocalAgents": "common",
    "InMemoryScenarios": "common",
    "extract_focal": "common",
    "predict_split": "common",
    "ConstantVelocity": "cv",
    "constant_velocity": "cv",
    "KalmanBaseline": "kalman",
    "KalmanConfig": "kalman",
    "kalman_forecast": "kalman",
    "TMNConfig": "tmn",
    "TMNRefiner": "tmn",
    "AuxConfig": "aux_head",
    "AuxDifficultyHead": "aux_head",
    "AgentCentricConfig": "mtr.data",
    "AgentCentricDataset": "mtr.data",
    "build_cache": "mtr.data",
    "MTR": "mtr.model",
    "MTRConfig": "mtr.model",
    "fit_intention_points": "mtr.model",
    "TrainConfig": "mtr.train",
    "train_model": "mtr.train",
    "predict_cache": "mtr.train",
    "load_model": "mtr.train",
    "RunConfig": "runner",
    "preset": "runner",
    "run_baseline": "runner",
    "predict_run": "runner",
}

__all__ = [*sorted(_EXPORTS), "METHODS", "PRESETS", "SIMPLE_METHODS", "VARIANTS"]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
