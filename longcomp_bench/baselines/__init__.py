"""longcomp_bench.baselines."""
