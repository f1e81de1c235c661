"""Names and the configuration of the compositional settings (``docs/splits.md``)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

# The setting and split names and the default dataset, re-exported (longcomp_bench.core.constants).
from longcomp_bench.core.config import ConfigBase
from longcomp_bench.core.constants import CLOSED_WORLD as CLOSED_WORLD
from longcomp_bench.core.constants import DEFAULT_DATASET as DEFAULT_DATASET
from longcomp_bench.core.constants import OPEN_WORLD as OPEN_WORLD
from longcomp_bench.core.constants import SEEN_SPLITS as SEEN_SPLITS
from longcomp_bench.core.constants import SETTING_NAMES as SETTING_NAMES
from longcomp_bench.core.constants import SPLIT_NAMES as SPLIT_NAMES
from longcomp_bench.core.constants import TEST_SEEN as TEST_SEEN
from longcomp_bench.core.constants import TEST_UNSEEN as TEST_UNSEEN
from longcomp_bench.core.constants import TRAIN as TRAIN
from longcomp_bench.core.constants import VAL as VAL
from longcomp_bench.errors import ConfigError

SETTINGS: Final = SETTING_NAMES
SPLITS: Final = SPLIT_NAMES

EGO: Final = "ego"
SOCIAL: Final = "social"
AXES: Final = (EGO, SOCIAL)


# Closed world: which half of a held-out context's partner contexts is put back (docs/splits.md).
HARDER_HALF: Final = "harder_half"  # put back the easier half, hold out the harder half
ALTERNATE: Final = "alternate"  # put back every second partner, easiest first (longcomp-synth v1)
CLOSED_WORLD_RULES: Final = (HARDER_HALF, ALTERNATE)

# The greedy holdout's last step (docs/splits.md).
CLOSEST: Final = "closest"  # the candidate step landing closest to the target
FIRST_REACHING: Final = "first_reaching"  # the first step reaching the target (longcomp-synth v1)
FINAL_STEP_RULES: Final = (CLOSEST, FIRST_REACHING)


@dataclass(frozen=True)
class SplitConfig(ConfigBase):
    """How a setting is cut. Fractions are of all agents of the input table.

    Attributes:
        test_unseen_fraction: the greedy holdout stops as soon as the held-out agents reach this
            share (sheet: about 15%). Whole contexts are held out, so the result overshoots a little.
        val_fraction: share of all agents drawn uniformly from the seen agents into ``val``
            (checkpoint selection; sheet: about 10%).
        test_seen_fraction: share of all agents drawn uniformly from the seen agents into
            ``test_seen``, the in-distribution test set (sheet: about 10%).
        seed: seeds the uniform split of the seen agents.
        first_axis: the axis the alternating greedy holdout starts with; the sheet holds out an
            ego context first, then a social one.
        closed_world_rule: which half of a held-out context's partners the closed world puts
            back: ``harder_half`` (default) or ``alternate`` (every second one, as longcomp-synth
            v1 was built). ``docs/splits.md`` measures why the default is the stable one.
        final_step: how the greedy holdout's last step is chosen: ``closest`` (default; among
            the remaining steps, the one landing closest to ``test_unseen_fraction``, so both
            settings reach about the same size) or ``first_reaching`` (v1).
    """

    test_unseen_fraction: float = 0.15
    val_fraction: float = 0.10
    test_seen_fraction: float = 0.10
    seed: int = 0
    first_axis: str = "ego"
    closed_world_rule: str = HARDER_HALF
    final_step: str = CLOSEST

    def __post_init__(self) -> None:
        for name in ("test_unseen_fraction", "val_fraction", "test_seen_fraction"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or not 0.0 < value < 1.0:
                raise ConfigError(f"SplitConfig.{name} must lie in (0, 1), got {value!r}")
        total = self.test_unseen_fraction + self.val_fraction + self.test_seen_fraction
        if total >= 1.0:
            raise ConfigError(
                f"SplitConfig fractions sum to {total:.3f}; test_unseen + val + test_seen must leave "
                "agents for train (sum < 1)"
            )
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or not 0 <= self.seed < 2**63:
            raise ConfigError(f"SplitConfig.seed must be an int in [0, 2**63), got {self.seed!r}")
        if self.first_axis not in AXES:
            raise ConfigError(f"SplitConfig.first_axis must be one of {AXES}, got {self.first_axis!r}")
        if self.final_step not in FINAL_STEP_RULES:
            raise ConfigError(
                f"SplitConfig.final_step must be one of {FINAL_STEP_RULES}, got {self.final_step!r}"
            )
        if self.closed_world_rule not in CLOSED_WORLD_RULES:
            raise ConfigError(
                f"SplitConfig.closed_world_rule must be one of {CLOSED_WORLD_RULES}, "
                f"got {self.closed_world_rule!r}"
            )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str | None = None) -> SplitConfig:
        """The config stored in a card; unknown keys are a ``ConfigError`` so a card cannot be misread.

        Cards written before ``closed_world_rule`` and ``final_step`` existed (longcomp-synth v1)
        were built with the ``alternate`` and ``first_reaching`` rules, so a card without a key
        reads as that rule (not as today's defaults).
        """
        legacy = {"closed_world_rule": ALTERNATE, "final_step": FIRST_REACHING}
        return super().from_dict({**legacy, **data}, where=where)


def check_setting(setting: str) -> str:
    """``setting`` if it names a setting, else a ``ConfigError`` listing the valid ones."""
    if setting not in SETTINGS:
        raise ConfigError(f"unknown setting {setting!r}; expected one of {', '.join(SETTINGS)}")
    return setting


def check_split(split: str) -> str:
    """``split`` if it names a split, else a ``ConfigError`` listing the valid ones."""
    if split not in SPLITS:
        raise ConfigError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    return split
