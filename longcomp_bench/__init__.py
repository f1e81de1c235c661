"""longcomp_bench: long-tail, compositional zero-shot evaluation of trajectory prediction.

The public face of the package. Stages live in subpackages that follow the pipeline:
``io`` -> ``features`` -> ``contexts`` -> ``splits`` -> ``evaluation`` -> ``baselines``.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
