"""longcomp_bench.features."""
