"""Markdown tables from the benchmark results in ``benchmarks/results/*.json``.

Usage::

    python benchmarks/report.py                    # every results file, to stdout
    python benchmarks/report.py bench_umap         # one (or several) by name
    python benchmarks/report.py --docs             # refresh the tables in docs/*.md

``--docs`` rewrites every block of a ``docs/*.md`` file that sits between the markers::

    <!-- results: bench_render [SUBSTRING] -->
    ...
    <!-- /results -->

with the table of that results file (only the figures whose name contains ``SUBSTRING``
when one is given), so the figures quoted in the docs are the ones in the JSON.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from _bench import RESULTS, ROOT

BLOCK = re.compile(r"(<!-- results: *(\S+)(?: +([^>]*?))? *-->\n)(.*?)(<!-- /results -->)", re.S)


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None:
        return ""
    if float(x).is_integer() and abs(x) < 1e15:
        return f"{int(x)}"
    if 10**digits <= abs(x) < 1e15:
        return f"{x:.0f}"
    return f"{x:.{digits}g}"


def _ratio(r: float | None) -> str:
    if r is None:
        return ""
    return f"{r:.4f}" if abs(r - 1) < 0.05 else f"{r:.3g}"


def _time_unit(seconds: float | None) -> tuple[str, float]:
    """Display unit for a time: ms below one second, else s."""
    if seconds is not None and abs(seconds) < 1:
        return "ms", 1e3
    return "s", 1.0


def _row(f: dict) -> str:
    unit = f.get("unit") or ""
    scale = 1.0
    if unit == "s":
        unit, scale = _time_unit(f.get("value"))

    def show(v: float | None, cpu: float | None) -> str:
        if v is None:
            return ""
        digits = 3 if f.get("unit") == "s" else 4
        text = _fmt(v * scale, digits)
        if cpu is not None and f.get("unit") == "s":
            text += f" [{_fmt(cpu * scale, digits)}]"
        return text

    value = show(f.get("value"), f.get("cpu"))
    base = show(f.get("baseline_value"), f.get("baseline_cpu"))
    ratio = _ratio(f.get("ratio"))
    return f"| {f['name']} | {unit} | {value} | {f.get('baseline') or ''} | {base} | {ratio} |"


def load(name: str) -> dict:
    path = RESULTS / f"{name}.json"
    with open(path) as fh:
        doc = json.load(fh)
    doc["file"] = name  # a run kept under another name (one part of a benchmark) says so
    return doc


def table(doc: dict, contains: str | None = None) -> str:
    """One markdown table (with a line naming the file, command, date and machine)."""
    m = doc["machine"]
    gl = f", GL {m['gl_renderer']}" if m.get("gl_renderer") else ""
    head = (
        f"From `benchmarks/results/{doc.get('file', doc['benchmark'])}.json`: `{doc['command']}`, {doc['date'][:10]}, "
        f"{m.get('cpu_count')} CPUs ({m.get('cpu_model')}), load {m.get('load_average')}{gl}; "
        f"python {m.get('python')}, numpy {m.get('numpy')}, numba {m.get('numba')}. "
        "Times are medians (wall clock; CPU in brackets); ratio = baseline / value."
    )
    lines = [head, "", "| figure | unit | value | baseline | baseline value | ratio |", "|---|---|---|---|---|---|"]
    lines += [_row(f) for f in doc["figures"] if not contains or contains in f["name"]]
    return "\n".join(lines) + "\n"


def update_docs(docs: Path) -> list[Path]:
    """Refresh every marked block in ``docs/*.md``; returns the files changed."""
    changed = []
    for md in sorted(docs.glob("*.md")):
        text = md.read_text()

        def repl(mo: re.Match) -> str:
            return mo.group(1) + table(load(mo.group(2)), mo.group(3) or None) + mo.group(5)

        new = BLOCK.sub(repl, text)
        if new != text:
            md.write_text(new)
            changed.append(md)
    return changed


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="results names (default: all)")
    ap.add_argument("--docs", action="store_true", help="rewrite the marked tables in docs/*.md")
    args = ap.parse_args(argv)
    if args.docs:
        for md in update_docs(ROOT / "docs"):
            print(f"updated {md.relative_to(ROOT)}", file=sys.stderr)
        return
    names = args.names or sorted(p.stem for p in RESULTS.glob("*.json"))
    for name in names:
        print(f"### {name}\n")
        print(table(load(name)))


if __name__ == "__main__":
    main()
