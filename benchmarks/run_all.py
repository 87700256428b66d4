"""Run every benchmark in turn: ``python benchmarks/run_all.py`` (a few minutes on 2 cores).

Each benchmark measures its own reference in the same run and prints ratios
against it; none of them is part of the test suite.  Pass names to run only
some: ``python benchmarks/run_all.py loop planning``.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ORDER = ("loop", "physics", "trajectory", "planning", "accuracy", "fuzz", "sweep")


def main() -> int:
    wanted = sys.argv[1:] or list(ORDER)
    unknown = [w for w in wanted if w not in ORDER]
    if unknown:
        print(f"unknown benchmark(s) {', '.join(unknown)}; choose from {', '.join(ORDER)}", file=sys.stderr)
        return 2
    status = 0
    for name in wanted:
        script = HERE / f"bench_{name}.py"
        print(f"==== {script.name} ====", flush=True)
        start = time.perf_counter()
        code = subprocess.call([sys.executable, str(script)])
        print(f"==== {script.name}: {'ok' if code == 0 else f'exit {code}'} in {time.perf_counter() - start:.0f} s ====\n", flush=True)
        status = status or code
    return status


if __name__ == "__main__":
    sys.exit(main())
