"""Progress bars that cost nothing when they are off.

The light paths (writing and validating a submission, loading a split) run where only numpy and
pyarrow are installed, so tqdm is imported only when a bar is actually shown.
"""

from __future__ import annotations

from typing import Any


class _NoBar:
    """Stands in for a disabled ``tqdm`` bar: every call is a no-op."""

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, text: str = "", refresh: bool = True) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: Any) -> None:
        pass


def progress_bar(*, enabled: bool, **options: Any) -> Any:
    """A ``tqdm.auto.tqdm(**options)`` bar on stderr when ``enabled`` (and tqdm is installed), else a no-op stand-in."""
    if not enabled:
        return _NoBar()
    try:
        from tqdm.auto import tqdm
    except ImportError:  # an environment with only numpy and pyarrow: no bar rather than no result
        return _NoBar()
    return tqdm(**options)
