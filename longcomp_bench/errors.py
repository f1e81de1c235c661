"""The project's exception types. Messages name the file, scenario or agent at fault."""

from __future__ import annotations


class LongCompError(Exception):
    """Base class of every error raised on purpose by longcomp_bench."""


class ScenarioFormatError(LongCompError, ValueError):
    """A scenario file or dict is unreadable or malformed."""


class TFRecordError(LongCompError, ValueError):
    """A TFRecord file is corrupt or truncated."""


class SubmissionError(LongCompError, ValueError):
    """A prediction submission does not follow the documented format."""


class ManifestError(LongCompError, ValueError):
    """A split manifest is missing, tampered with or inconsistent."""


class SplitInvariantError(LongCompError, AssertionError):
    """A compositional split violates one of its invariants."""


class ConfigError(LongCompError, ValueError):
    """A configuration value is out of range or inconsistent."""


class FeatureStoreError(LongCompError, ValueError):
    """A feature folder or part file is missing, incomplete or inconsistent with its schema."""


class AgentKeyError(LongCompError, ValueError):
    """An agent table (manifest, ground truth, features, submission) repeats a (scenario, track) key."""


class MissingDependencyError(LongCompError, ImportError):
    """An optional dependency (an extra) is needed but not installed."""

    def __init__(self, package: str, extra: str, purpose: str) -> None:
        super().__init__(
            f"{purpose} needs the optional package '{package}', which is not installed. "
            f"Install it with: pip install 'longcomp-bench[{extra}]'"
        )
        self.package = package
        self.extra = extra


class ShadowedSplitWarning(UserWarning):
    """A split is used under the name of a shipped frozen benchmark but holds another manifest."""


class HeadlineClassWarning(UserWarning):
    """A difficulty class is left out of a balanced headline, or no class qualifies for it.

    The classes and their counts are in the message and in the result's ``class_balance``.
    """
