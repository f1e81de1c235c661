"""What built an artifact: library versions and the CPU, recorded in split cards and context models.

Frozen artifacts that go through floating-point kernels (the context autoencoders) are
reproducible only up to the libraries and the CPU's vector unit that computed them. Recording
both lets a difference be traced to a version drift or to the hardware; see
``docs/regenerating_splits.md``. Standard library only, so it is cheap to call anywhere.
"""

from __future__ import annotations

import importlib
import platform
import sys
from importlib import metadata
from typing import Final

# Distributions whose versions can change a frozen artifact's bytes or labels.
RECORDED_DISTRIBUTIONS: Final = ("numpy", "torch", "scikit-learn", "scipy", "pyarrow")
# numpy dispatch targets whose presence changes float64 transcendental results.
NUMPY_SIMD_REPORTED: Final = ("AVX2", "FMA3", "AVX512F", "AVX512_SKX")


def _distribution_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, ``platform.processor()`` elsewhere)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as handle:
            for line in handle:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def software_versions() -> dict[str, str | None]:
    """``{"python": "3.11.7", "longcomp_bench": ..., "numpy": ..., ...}``; None for a missing library."""
    from longcomp_bench import __version__

    versions: dict[str, str | None] = {"python": platform.python_version(), "longcomp_bench": __version__}
    versions.update({name: _distribution_version(name) for name in RECORDED_DISTRIBUTIONS})
    return versions


def build_environment() -> dict[str, object]:
    """Software versions, machine architecture and CPU model of this process.

    For numpy and torch, when already imported, also the vector instruction sets their kernels dispatch to
    (e.g. ``AVX2``, ``AVX512``).
    """
    environment: dict[str, object] = {
        "software": software_versions(),
        "machine": platform.machine(),
        "cpu": cpu_model(),
    }
    numpy = sys.modules.get("numpy")
    if numpy is not None:
        # numpy's float64 sin/cos/exp/log take other kernels on AVX-512 than on AVX2, so a synthetic
        # database's bytes depend on it (docs/regenerating_splits.md).
        try:
            # A private module (numpy >= 2), looked up by name: it has no type information.
            __cpu_features__ = importlib.import_module("numpy._core._multiarray_umath").__cpu_features__
            environment["numpy_simd"] = [name for name in NUMPY_SIMD_REPORTED if __cpu_features__.get(name)]
        except ImportError:
            environment["numpy_simd"] = None
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            environment["torch_cpu_capability"] = str(torch.backends.cpu.get_cpu_capability())
        except (AttributeError, RuntimeError):
            environment["torch_cpu_capability"] = None
    return environment
