"""Every performance figure the project claims, each as a ratio against a baseline measured in the same run.

    python -m tools.bench [--quick] [--only NAME ...]

| name        | figure                                                     | baseline (same run)          |
| ----------- | ---------------------------------------------------------- | ---------------------------- |
| perception  | decode + detect + track frames/s, 640x480 and 1280x720     | bare decode of the same file |
| online      | features + CRF decoder step, µs per observation            | see tools/bench_online.py    |
| replay      | `replay --from detections` wall time                       | `process` of the same video  |
| crf         | CRF training time (and accuracy)                           | python-crfsuite, same data   |
| render      | synthetic rendering frames/s                               | render + encode              |
| memory      | peak RSS and throughput of `process` at 3, 10, 30 minutes  | the shortest video           |

Each part runs in its own interpreter (`python -m tools.bench_<name>`), one after the other,
so one part's memory or threads do not leak into the next. `--quick` shortens the memory
part to 1, 3 and 10 minutes.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time

PARTS: dict[str, list[str]] = {
    "perception": ["tools.bench_perception"],
    "online": ["tools.bench_online"],
    "replay": ["tools.bench_replay"],
    "crf": ["tools.bench_crf"],
    "render": ["tools.bench_render"],
    "memory": ["tools.bench_memory"],
}


def machine() -> str:
    try:
        model = next(
            (line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")), ""
        )
    except OSError:
        model = platform.processor()
    cores = os.cpu_count()
    return f"{platform.system()} {platform.machine()}, {cores} cores, {model}, Python {platform.python_version()}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter memory benchmark (1, 3, 10 minutes)")
    ap.add_argument("--only", nargs="+", choices=sorted(PARTS), default=None)
    ap.add_argument("--cache", default=None, help="folder keeping the memory part's rendered videos between runs")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}")
    failed = []
    for name in args.only or list(PARTS):
        cmd = [sys.executable, "-m", *PARTS[name]]
        if name == "memory" and args.quick:
            cmd += ["--minutes", "1", "3", "10"]
        if name == "memory" and args.cache:
            cmd += ["--cache", args.cache]
        print(f"\n## {name}: {' '.join(cmd[2:])}", flush=True)
        t0 = time.perf_counter()
        result = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        print(result.stdout.rstrip())
        print(f"({time.perf_counter() - t0:.0f} s)", flush=True)
        if result.returncode != 0:
            failed.append(name)
    if failed:
        print(f"\nfailed parts: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
