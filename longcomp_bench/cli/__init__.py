"""longcomp_bench.cli."""
