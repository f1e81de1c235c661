"""longcomp_bench.synth: the built-in generator of WOMD-like scenarios (dataset ``longcomp-synth``)."""

from longcomp_bench.synth.config import SYNTH_DATASET, SYNTH_VERSION, SynthConfig
from longcomp_bench.synth.generator import generate

__all__ = ["SYNTH_DATASET", "SYNTH_VERSION", "SynthConfig", "generate"]
