"""Atomic file writes (temporary file, then rename); they live in ``longcomp_bench.core.atomic``."""

from longcomp_bench.core.atomic import atomic_path, atomic_write_bytes, atomic_write_text, fsync_files

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "fsync_files"]
