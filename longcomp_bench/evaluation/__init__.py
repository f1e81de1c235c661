"""longcomp_bench.evaluation."""
