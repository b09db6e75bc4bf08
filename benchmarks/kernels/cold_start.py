"""A machine's first solve: on an empty numba cache with the numpy twin, on an empty cache
compiling in the run, and warm; wall and CPU seconds of the whole process, in the same run.

    python benchmarks/kernels/cold_start.py [--model models/paper_5_1.toml] [--repeats 3]
        [--out benchmarks/kernels/cold_start.md]

Each cold run gets a fresh ``NUMBA_CACHE_DIR``; the background compile a twin run starts when
it ends is stopped before the next run, so every run has the machine to itself. The warm runs
use a cache that background compile filled. The JSON of every run must be the same but for
its timings (the twin's results are the compiled kernels'); the script stops if not.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _fills_for(cache: str) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
            environ = Path(f"/proc/{entry}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"missionopt.geometry.kernel_cache" in cmdline and \
                f"NUMBA_CACHE_DIR={cache}".encode() in environ:
            found.append(int(entry))
    return found


def run(model: str, cache: str, mode: str, out: Path) -> tuple[float, float]:
    """Wall and CPU seconds of one ``missionopt solve`` (the background compile stopped)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "MISSIONOPT_COLD_START": mode}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "missionopt", "solve", model, "--json", str(out)],
                   env=env, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    for pid in _fills_for(cache):
        os.killpg(pid, signal.SIGKILL)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="models/paper_5_1.toml")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="benchmarks/kernels/cold_start.md")
    args = parser.parse_args()
    times: dict[str, list[tuple[float, float]]] = {"cold, twin": [], "cold, compile": [],
                                                    "warm": []}
    results = []
    with tempfile.TemporaryDirectory() as scratch:
        warm_cache = ""
        for k in range(args.repeats):
            for case, mode in (("cold, twin", "twin"), ("cold, compile", "compile")):
                cache = tempfile.mkdtemp(dir=scratch)
                out = Path(scratch) / f"{mode}-{k}.json"
                times[case].append(run(args.model, cache, mode, out))
                results.append(out)
                warm_cache = cache
        # The background compile a twin run would start, run to its end: every kernel cached.
        subprocess.run([sys.executable, "-m", "missionopt.geometry.kernel_cache"], check=True,
                       env={**os.environ, "NUMBA_CACHE_DIR": warm_cache}, cwd=ROOT)
        for k in range(args.repeats):
            out = Path(scratch) / f"warm-{k}.json"
            times["warm"].append(run(args.model, warm_cache, "twin", out))
            results.append(out)
        answers = set()
        for path in results:
            answer = json.loads(path.read_text())
            answer.pop("timings")
            answers.add(json.dumps(answer, sort_keys=True))
        if len(answers) != 1:
            sys.exit("the runs' results differ: the twin is not the compiled kernels here")
    warm = statistics.median(w for w, _ in times["warm"])
    lines = [f"`missionopt solve {args.model}`, {args.repeats} runs each, medians "
             f"(min-max); {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at the end",
             "", "| run | wall s | CPU s | wall / warm |", "|---|---|---|---|"]
    for case, values in times.items():
        walls, cpus = [w for w, _ in values], [c for _, c in values]
        lines.append(f"| {case} | {statistics.median(walls):.2f} ({min(walls):.2f}-"
                     f"{max(walls):.2f}) | {statistics.median(cpus):.2f} | "
                     f"{statistics.median(walls) / warm:.2f} |")
    lines.append("")
    lines.append("Every run's JSON is the same but for its timings.")
    text = "\n".join(lines) + "\n"
    print(text, end="")
    Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
