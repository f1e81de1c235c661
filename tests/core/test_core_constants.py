"""One source of truth: every stage's name for a shared fact is the kernel's value."""

from __future__ import annotations

import numpy as np

from longcomp_bench.core import constants as C


def test_time_base_is_consistent():
    assert C.HISTORY_STEPS + C.FUTURE_STEPS == C.NUM_STEPS
    assert C.CURRENT_INDEX == C.HISTORY_STEPS - 1
    assert abs(C.STEP_SECONDS * C.SAMPLING_RATE_HZ - 1.0) < 1e-12


def test_stages_reexport_the_kernels_values():
    from longcomp_bench.baselines import common
    from longcomp_bench.evaluation import constants as ev
    from longcomp_bench.evaluation import stratify
    from longcomp_bench.features import difficulty
    from longcomp_bench.io import scenario
    from longcomp_bench.splits import config as sc
    from longcomp_bench.synth.config import SYNTH_DATASET

    assert (ev.NUM_MODES, common.NUM_MODES) == (C.NUM_MODES, C.NUM_MODES) == (6, 6)
    assert ev.FUTURE_STEPS == common.T_FUT == scenario.WOMD_FUTURE_STEPS == C.FUTURE_STEPS == 80
    assert common.T_HIST == scenario.WOMD_HISTORY_STEPS == C.HISTORY_STEPS
    assert ev.SPLIT_NAMES == sc.SPLITS == C.SPLIT_NAMES
    assert ev.SETTING_NAMES == sc.SETTINGS == C.SETTING_NAMES
    assert sc.DEFAULT_DATASET == SYNTH_DATASET == C.DEFAULT_DATASET == "longcomp-synth"
    # One list of difficulty classes: the stratified classes, and every label an agent can carry.
    assert stratify.DIFFICULTY_CLASSES == difficulty.DIFFICULTY_CLASSES == ("easy", "medium", "hard")
    assert difficulty.DIFFICULTY_LABELS == (*C.DIFFICULTY_CLASSES, stratify.NO_CLASS)


def test_difficulty_class_labels_are_the_kernels():
    from longcomp_bench.features.difficulty import difficulty_class

    kalman_6s = np.array([0.0, 29.9, 30.0, 59.9, 60.0, 500.0, -1.0])[:, None] * np.ones(3)
    assert difficulty_class(kalman_6s).tolist() == [
        "easy",
        "easy",
        "medium",
        "medium",
        "hard",
        "hard",
        "none",
    ]
