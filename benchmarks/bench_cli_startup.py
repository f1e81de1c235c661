"""Start-up time of ``longcomp --help`` and of each verb's ``--help``, against the interpreter's floor.

    python benchmarks/bench_cli_startup.py [--repeat 5] [--verbs validate evaluate ...]

Each command runs in a fresh interpreter (``python -c "from longcomp_bench.cli.main import main;
main()" VERB --help``, what the ``longcomp`` script does), ``--repeat`` times; the best wall time
and the best child CPU time are printed, with the floors ``python -c pass`` and ``python -c
"import numpy"`` measured in the same run and the heavy modules each verb's start-up imported.
On a shared machine the CPU time is the steadier number.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

LIGHT_VERBS = (
    "validate",
    "evaluate",
    "split-stats",
    "verify-splits",
    "export",
    "import-predictions",
    "materialize",
)
HEAVY_MODULES = ("torch", "sklearn", "scipy", "matplotlib", "pandas", "datasets", "tqdm")
_CLI = (
    "import sys, json; from longcomp_bench.cli.main import main\n"
    "try:\n    main()\nexcept SystemExit:\n    pass\n"
    f"print(json.dumps([m for m in {HEAVY_MODULES!r} if m in sys.modules]), file=sys.stderr)"
)


def _run(code: str, args: list[str]) -> tuple[float, float, str]:
    """(wall seconds, child CPU seconds, last stderr line) of one fresh interpreter."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    lines = done.stderr.strip().splitlines()
    return wall, cpu, lines[-1] if lines else ""


def _best(code: str, args: list[str], repeat: int) -> tuple[float, float, str]:
    runs = [_run(code, args) for _ in range(repeat)]
    return min(r[0] for r in runs), min(r[1] for r in runs), runs[-1][2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs per command (best kept)")
    parser.add_argument(
        "--verbs",
        nargs="*",
        default=None,
        help="verbs to time (default: the light ones and, for contrast, characterize and train)",
    )
    args = parser.parse_args()
    verbs = args.verbs if args.verbs is not None else [*LIGHT_VERBS, "characterize", "train"]
    print(
        f"load average {os.getloadavg()[0]:.2f}; best of {args.repeat} runs; python {sys.version.split()[0]}"
    )
    print(f"{'command':32s} {'wall s':>8s} {'CPU s':>8s}  heavy modules imported")
    for label, code in (("python -c pass", "pass"), ("python -c 'import numpy'", "import numpy")):
        wall, cpu, _ = _best(code, [], args.repeat)
        print(f"{label:32s} {wall:8.3f} {cpu:8.3f}")
    for verb_args in ([], *([v] for v in verbs)):
        wall, cpu, modules = _best(_CLI, [*verb_args, "--help"], args.repeat)
        label = " ".join(["longcomp", *verb_args, "--help"])
        try:
            heavy = ", ".join(json.loads(modules)) or "none"
        except ValueError:
            heavy = f"? ({modules})"
        print(f"{label:32s} {wall:8.3f} {cpu:8.3f}  {heavy}")


if __name__ == "__main__":
    main()
