"""Constants of the evaluation stage (``docs/evaluation.md``), with their units.

This module imports nothing beyond the standard library and ``longcomp_bench.core.constants``, so
that writing a submission needs only numpy.
"""

from __future__ import annotations

from typing import Final

# The shared facts, re-exported under the evaluation stage's names (longcomp_bench.core.constants).
from longcomp_bench.core.constants import FUTURE_STEPS as FUTURE_STEPS  # T_fut, steps 1..80 after "now"
from longcomp_bench.core.constants import NUM_MODES as NUM_MODES  # K, predicted futures per agent
from longcomp_bench.core.constants import SETTING_NAMES as SETTING_NAMES
from longcomp_bench.core.constants import SPLIT_NAMES as SPLIT_NAMES
from longcomp_bench.core.constants import TEST_SEEN, TEST_UNSEEN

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

SEEN_SPLIT: Final = TEST_SEEN
UNSEEN_SPLIT: Final = TEST_UNSEEN
COMPOSITION_SEPARATOR: Final = "|"  # group key of a composition: f"{c_e}|{c_s}"
