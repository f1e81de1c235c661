"""longcomp_bench.splits."""
