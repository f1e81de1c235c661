"""longcomp_bench.viz."""
