"""Constants of the evaluation stage (algorithms.md section 8), with their units.

This module imports nothing beyond the standard library, so that writing a submission needs only numpy.
"""

from __future__ import annotations

from typing import Final

NUM_MODES: Final = 6  # K, predicted futures per agent
FUTURE_STEPS: Final = 80  # T_fut, steps 1..80 after the current step (10 Hz, 8 s)
MISS_THRESHOLD_M: Final = 2.0  # miss when minFDE exceeds this, metres
PROBABILITY_TOLERANCE: Final = 1e-3  # |sum of an agent's K probabilities - 1| allowed
SUBMISSION_FORMAT_VERSION: Final = 1
GT_FORMAT_VERSION: Final = 1
RESULT_FORMAT_VERSION: Final = 1

METRIC_NAMES: Final = ("min_ade", "min_fde", "brier_min_fde", "miss_rate")
METRIC_LABELS: Final = {
    "min_ade": "minADE6",
    "min_fde": "minFDE6",
    "brier_min_fde": "Brier-minFDE6",
    "miss_rate": "MR@2m",
}
# The paper's generalization gap averages the relative change over these three (Table I).
GAP_METRICS: Final = ("min_ade", "min_fde", "brier_min_fde")

SPLIT_NAMES: Final = ("train", "val", "test_seen", "test_unseen")
SEEN_SPLIT: Final = "test_seen"
UNSEEN_SPLIT: Final = "test_unseen"
SETTING_NAMES: Final = ("closed_world", "open_world")
COMPOSITION_SEPARATOR: Final = "|"  # group key of a composition: f"{c_e}|{c_s}"
