"""The facts every stage shares, named once: time base, horizons, modes, settings, splits, classes.

Standard library only, so that any module (and a user writing a submission with numpy alone) can
import it. Stages re-export the names they have always offered (``io.scenario.WOMD_FUTURE_STEPS``,
``evaluation.constants.NUM_MODES``, ``splits.config.SETTINGS``, ...); the values live here.
"""

from __future__ import annotations

from typing import Final

# Time base: WOMD's 9.1 s scenarios at 10 Hz (docs/submission_format.md, docs/womd_conversion.md).
SAMPLING_RATE_HZ: Final = 10  # steps per second
STEP_SECONDS: Final = 0.1  # s between two steps, 1 / SAMPLING_RATE_HZ
NUM_STEPS: Final = 91  # steps of a full scenario
HISTORY_STEPS: Final = 11  # T_hist: current-10 .. current (1.1 s, the last one is "now")
FUTURE_STEPS: Final = 80  # T_fut: current+1 .. current+80 (8 s)
CURRENT_INDEX: Final = HISTORY_STEPS - 1  # index of the current step in a 91-step scenario

NUM_MODES: Final = 6  # K, predicted futures per agent in every submission

# The two compositional settings (docs/splits.md).
CLOSED_WORLD: Final = "closed_world"
OPEN_WORLD: Final = "open_world"
SETTING_NAMES: Final = (CLOSED_WORLD, OPEN_WORLD)

# The four splits of a setting, in manifest order.
TRAIN: Final = "train"
VAL: Final = "val"
TEST_SEEN: Final = "test_seen"
TEST_UNSEEN: Final = "test_unseen"
SPLIT_NAMES: Final = (TRAIN, VAL, TEST_SEEN, TEST_UNSEEN)
SEEN_SPLITS: Final = (TRAIN, VAL, TEST_SEEN)  # every composition of these is seen in training
TEST_SPLITS: Final = (TEST_SEEN, TEST_UNSEEN)

# UniTraj difficulty classes by the 6 s Kalman value: easy [0, 30), medium [30, 60), hard [60, inf)
# metres (docs/features.md). DIFFICULTY_CLASSES are the classes metrics are stratified by;
# NO_DIFFICULTY_CLASS labels agents without a 6 s value; DIFFICULTY_LABELS lists every label an
# agent can carry, in the order of the features stage's class codes 0..3.
DIFFICULTY_CLASSES: Final = ("easy", "medium", "hard")
NO_DIFFICULTY_CLASS: Final = "none"
DIFFICULTY_LABELS: Final = (*DIFFICULTY_CLASSES, NO_DIFFICULTY_CLASS)

DEFAULT_DATASET: Final = "longcomp-synth"  # the built-in synthetic dataset's name
