"""longcomp_bench.io."""
