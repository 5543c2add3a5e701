"""What every benchmark script shares: one median timer and one results writer.

``median_time(fn, repeats, warmup)`` calls ``fn`` ``warmup`` times untimed, then
``repeats`` times, and returns the median wall-clock seconds (``time.perf_counter``) and
the median process CPU seconds (``time.process_time``: all threads of this process, the
steadier figure on a loaded machine; above the wall time for threaded code) with the
last result.

:class:`Results` collects the figures of one run and writes them, atomically, to
``benchmarks/results/<name>.json``::

    {
      "benchmark": "bench_table",
      "date": "2025-01-01T12:00:00+00:00",          # UTC, when the run started
      "command": "python benchmarks/bench_table.py --quick",
      "machine": {"cpu_count": 2, "affinity": 2, "cpu_model": ..., "platform": ...,
                  "python": "3.11.9", "numpy": "2.4.6", "numba": "0.68.1",
                  "load_average": 3.1, ...},
      "params": {"quick": true, ...},               # sizes and repeats of this run
      "ratio": "baseline_value / value",
      "figures": [
        {"name": "label_ids uint32", "value": 0.0012, "unit": "s", "cpu": 0.0012,
         "repeats": 5, "baseline": "np.unique", "baseline_value": 0.0051,
         "ratio": 4.25, "note": "..."},
        ...
      ]
    }

Times are medians of ``repeats`` calls; ``ratio`` is always ``baseline_value / value``
(for times: how many times faster than the baseline, measured in the same run). A figure
without a baseline has ``baseline``, ``baseline_value`` and ``ratio`` set to ``null``.
Every script takes ``--json PATH`` (default ``benchmarks/results/<name>.json``) and
``--no-json`` (print only). ``benchmarks/report.py`` turns the files into markdown tables.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

__all__ = ["RESULTS", "Results", "Timing", "add_json_arguments", "gl_info", "machine", "median_time"]


@dataclass(frozen=True)
class Timing:
    """Median of repeated calls.

    Attributes
    ----------
    wall : float
        Median wall-clock seconds.
    cpu : float
        Median process CPU seconds (all threads).
    walls, cpus : tuple of float
        Every timed call, in call order (seconds).
    result : object
        What the last call returned.
    """

    wall: float
    cpu: float
    walls: tuple[float, ...]
    cpus: tuple[float, ...]
    result: Any = field(repr=False, compare=False)

    @property
    def repeats(self) -> int:
        return len(self.walls)


def median_time(fn: Callable[[], Any], repeats: int = 3, warmup: int = 0) -> Timing:
    """Call ``fn()`` ``warmup`` times untimed, then ``repeats`` times; medians of the timed calls.

    Parameters
    ----------
    fn : callable
        No arguments; its return value of the last call is kept in ``Timing.result``.
    repeats : int
        Timed calls (>= 1).
    warmup : int
        Untimed calls before them (numba compilation, caches, first GL upload).

    Returns
    -------
    Timing
        Median wall and process CPU seconds, every call's figures, the last result.
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    result = None
    for _ in range(warmup):
        result = fn()
    walls, cpus = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        result = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return Timing(statistics.median(walls), statistics.median(cpus), tuple(walls), tuple(cpus), result)


def _cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _version(module: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(module)
    except Exception:
        return None


def machine(extra_packages: tuple[str, ...] = ()) -> dict[str, Any]:
    """CPU count, CPU model, platform, load and the versions of python, numpy, numba (+ extras)."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    try:
        load = round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        load = None
    info: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "affinity": affinity,
        "cpu_model": _cpu_model(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "numba": _version("numba"),
        "load_average": load,
    }
    try:
        import numba

        info["numba_threads"] = numba.get_num_threads()
    except Exception:
        pass
    for pkg in extra_packages:
        info[pkg] = _version(pkg)
    return info


def gl_info() -> dict[str, str]:
    """GL renderer and version of the current context (call right after a frame); {} if none."""
    try:
        from vispy.gloo import gl

        return {
            "gl_renderer": str(gl.glGetParameter(gl.GL_RENDERER)),
            "gl_version": str(gl.glGetParameter(gl.GL_VERSION)),
        }
    except Exception:
        return {}


def _command(argv: list[str]) -> str:
    """The command line, with the script path relative to the repository (no machine paths)."""
    script = Path(argv[0]) if argv else Path("?")
    try:
        script_s = str(script.resolve().relative_to(ROOT))
    except ValueError:
        script_s = script.name
    return " ".join(["python", script_s, *argv[1:]])


def _plain(value: Any) -> Any:
    """numpy scalars and tuples as JSON values; floats to 6 significant digits, non-finite as null."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and callable(value.item) and getattr(value, "ndim", 1) == 0:
        value = value.item()
    if isinstance(value, float):
        return float(f"{value:.6g}") if math.isfinite(value) else None
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def add_json_arguments(parser: argparse.ArgumentParser) -> None:
    """``--json PATH`` (default ``benchmarks/results/<name>.json``) and ``--no-json``."""
    parser.add_argument(
        "--json", metavar="PATH", default=None, help="results file (default benchmarks/results/<name>.json)"
    )
    parser.add_argument("--no-json", action="store_true", help="print only, write no results file")


class Results:
    """The figures of one benchmark run, written as JSON by :meth:`write`.

    Parameters
    ----------
    name : str
        Benchmark name, e.g. ``"bench_table"``; the default file is ``results/<name>.json``.
    params : mapping, optional
        Sizes, repeats and switches of this run (JSON values).
    extra_packages : tuple of str
        Distributions whose versions go into the machine description besides numpy / numba.
    argv : list of str, optional
        The command line (default ``sys.argv``).
    """

    def __init__(
        self,
        name: str,
        params: Mapping[str, Any] | None = None,
        extra_packages: tuple[str, ...] = (),
        argv: list[str] | None = None,
    ) -> None:
        self.name = name
        self.date = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()
        self.command = _command(list(sys.argv if argv is None else argv))
        self.machine = machine(extra_packages)
        self.params = dict(params or {})
        self.figures: list[dict[str, Any]] = []

    def add(
        self,
        name: str,
        value: float | Timing,
        unit: str = "s",
        *,
        baseline: str | None = None,
        baseline_value: float | Timing | None = None,
        note: str | None = None,
        **extra: Any,
    ) -> float | None:
        """Record one figure; returns its ratio ``baseline_value / value`` (None without a baseline).

        ``value`` and ``baseline_value`` may be :class:`Timing` objects: their median wall
        seconds are the figure, their median CPU seconds and repeat count are kept too
        (``cpu``, ``repeats``; ``baseline_cpu``, ``baseline_repeats``).
        """
        entry: dict[str, Any] = {"name": name}
        if isinstance(value, Timing):
            entry.update(value=value.wall, unit=unit, cpu=value.cpu, repeats=value.repeats)
            v = value.wall
        else:
            v = None if value is None else float(value)
            entry.update(value=v, unit=unit)
        b = None
        if isinstance(baseline_value, Timing):
            b = baseline_value.wall
            entry.update(baseline=baseline, baseline_value=b)
            entry.update(baseline_cpu=baseline_value.cpu, baseline_repeats=baseline_value.repeats)
        else:
            b = None if baseline_value is None else float(baseline_value)
            entry.update(baseline=baseline, baseline_value=b)
        ratio = b / v if (b is not None and v not in (None, 0.0)) else None
        entry["ratio"] = ratio
        if note:
            entry["note"] = note
        entry.update(extra)
        self.figures.append(_plain(entry))
        return ratio

    def document(self) -> dict[str, Any]:
        return _plain(
            {
                "benchmark": self.name,
                "date": self.date,
                "command": self.command,
                "machine": self.machine,
                "params": self.params,
                "ratio": "baseline_value / value",
                "figures": self.figures,
            }
        )

    def write(self, args: argparse.Namespace | None = None, path: str | os.PathLike[str] | None = None) -> Path | None:
        """Write the JSON file atomically (a temporary file in the same folder, then ``os.replace``).

        ``args`` from a parser with :func:`add_json_arguments`: ``--no-json`` skips the write,
        ``--json PATH`` overrides the default ``benchmarks/results/<name>.json``.
        Returns the path written, or None.
        """
        if args is not None and getattr(args, "no_json", False):
            return None
        if path is None and args is not None and getattr(args, "json", None):
            path = args.json
        target = Path(path) if path is not None else RESULTS / f"{self.name}.json"
        target.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(self.document(), indent=1, allow_nan=False) + "\n"
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        try:
            os.chmod(tmp, 0o644)
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, target)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        print(f"results: {_display(target)}")
        return target


def _display(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)
