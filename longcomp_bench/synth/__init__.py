"""longcomp_bench.synth."""
