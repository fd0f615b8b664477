"""What both benchmark scripts share: whole-process measurement, statistics, result files."""

from __future__ import annotations

import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
DEFAULT_MODELS = (REPO / ".." / "shared" / "models").resolve()
DEFAULT_PEERS_DIR = (REPO / ".." / "shared" / "bench" / "peers").resolve()
PENTASLICE = REPO / ".venv" / "bin" / "pentaslice"
VENV_PYTHON = REPO / ".venv" / "bin" / "python"


@dataclass(frozen=True)
class Measured:
    """One finished child process: its exit code and what it cost."""

    rc: int
    wall_s: float
    cpu_s: float
    """user + system seconds of the child and the children it waited for."""
    peak_rss_mb: float
    """the largest resident set of the child (or any child it waited for), in MB."""
    stdout: str
    stderr_tail: str


def run_measured(
    cmd: Sequence[str | os.PathLike[str]], env: dict[str, str] | None = None, timeout_s: float = 900.0
) -> Measured:
    """Run ``cmd`` to completion and measure it alone.

    The child's rusage is read by /usr/bin/time, not by waiting on it here: a child forked from
    this (large) Python process inherits its memory high-water mark through exec, so
    os.wait4's ru_maxrss would report this process's size instead of the child's.
    """
    timer = shutil.which("time", path="/usr/bin")
    if timer is None:
        raise SystemExit("the benchmarks need /usr/bin/time (Debian package 'time')")
    with tempfile.TemporaryDirectory(prefix="pentaslice-measure-") as tmp:
        figures = Path(tmp) / "time.txt"
        wrapped = [timer, "-f", "%M %U %S", "-o", str(figures)]
        out_path, err_path = Path(tmp) / "stdout", Path(tmp) / "stderr"
        with out_path.open("wb") as out, err_path.open("wb") as err:
            start = time.perf_counter()
            proc = subprocess.Popen([*wrapped, *(os.fspath(c) for c in cmd)], stdout=out, stderr=err, env=env,
                                    stdin=subprocess.DEVNULL)
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            wall = time.perf_counter() - start
        stdout = out_path.read_text(errors="replace")
        stderr = err_path.read_text(errors="replace")
        rss_kb, cpu = _time_figures(figures)
    lines = [line.strip() for line in stderr.strip().splitlines() if line.strip()]
    return Measured(proc.returncode, wall, cpu, rss_kb / 1024.0, stdout, " / ".join(lines[-3:]))


def _time_figures(path: Path) -> tuple[float, float]:
    """(peak RSS kB, user+sys s) from /usr/bin/time's -o file; its last line holds the figures
    (a line 'Command exited with non-zero status N' may come first)."""
    try:
        rss, user, system = path.read_text().strip().splitlines()[-1].split()
        return float(rss), float(user) + float(system)
    except (OSError, ValueError, IndexError):
        return float("nan"), float("nan")


def spread(values: Sequence[float]) -> dict[str, float] | None:
    """median, min and max, or None when there is nothing to summarize."""
    if not values:
        return None
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "n": len(values)}


def machine_info() -> dict[str, Any]:
    return {
        "cpus": os.cpu_count(),
        "load_average": os.getloadavg(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "pentaslice_commit": _git_commit(),
    }


def _git_commit() -> str | None:
    git = shutil.which("git")
    if git is None:
        return None
    try:
        rev = subprocess.run([git, "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
        dirty = subprocess.run([git, "-C", str(REPO), "status", "--porcelain"], capture_output=True, text=True)
    except OSError:
        return None
    if rev.returncode != 0:
        return None
    return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def write_results(prefix: str, payload: dict[str, Any]) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{prefix}_{time.strftime('%Y%m%d-%H%M%S')}.json"
    path.write_text(json.dumps(payload, indent=1, default=_jsonable))
    return path


def _jsonable(value: object) -> object:
    if isinstance(value, Measured):
        return asdict(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot write {type(value).__name__} as JSON")


def hms(seconds: float | None) -> str:
    if seconds is None:
        return "—"
    whole = round(seconds)
    return f"{whole // 3600}:{whole % 3600 // 60:02d}:{whole % 60:02d}"


def number(value: float | None, digits: int = 2) -> str:
    return "—" if value is None else f"{value:.{digits}f}"
