"""Run every benchmark (bench/bench_*.py) and write bench/results/README.md, the table the README quotes.

Usage: ``python bench/run_all.py [NAME ...]`` (names without the ``bench_`` prefix; all when none).
Benchmarks measure; they never fail the build on a missed target (the table shows it).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent
RESULTS = HERE / "results"


def fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def table() -> str:
    lines = ["| benchmark | metric | value | unit | target | baseline | ratio | note |",
             "|---|---|---|---|---|---|---|---|"]
    machines = set()
    for path in sorted(RESULTS.glob("*.json")):
        data = json.loads(path.read_text())
        machines.add(data.get("machine", ""))
        for r in data["rows"]:
            lines.append("| " + " | ".join([data["benchmark"], r["metric"], fmt(r["value"]), r.get("unit", ""),
                                            fmt(r.get("target")), fmt(r.get("baseline")), fmt(r.get("ratio")),
                                            r.get("note", "")]) + " |")
    return "\n".join(lines) + "\n\nMachine: " + "; ".join(sorted(m for m in machines if m)) + "\n"


def main(names: list[str]) -> int:
    scripts = sorted(HERE.glob("bench_*.py"))
    if names:
        scripts = [s for s in scripts if s.stem.removeprefix("bench_") in names]
    failed = []
    for script in scripts:
        print(f"== {script.name}", flush=True)
        if subprocess.run([sys.executable, str(script)], cwd=HERE.parent).returncode != 0:
            failed.append(script.name)
    (RESULTS / "README.md").write_text("# Benchmark results (`make bench`)\n\n" + table())
    print(table())
    if failed:
        print(f"benchmarks that crashed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
