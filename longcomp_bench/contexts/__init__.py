"""longcomp_bench.contexts."""
