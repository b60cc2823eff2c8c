"""Each benchmark writes what it printed to ``benchmarks/results/<name>.md``, with the machine and the commit.

The README links to these files instead of copying their figures, so a figure is always next to the code
and the machine that produced it; ``benchmarks/NOTES.md`` keeps the history. A file is rewritten by the
next run of the same command line (other arguments: another file), and only when the benchmark ends
normally (an interrupted or failed run leaves the last good one).

    sys.exit(recording.record("pipeline", main))      # at the end of a benchmark
"""

from __future__ import annotations

import io
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DIR = Path(os.environ.get("TUBENERF_BENCH_RESULTS", REPO / "benchmarks" / "results"))


class _Tee(io.TextIOBase):
    def __init__(self, out):
        self.out, self.buf = out, io.StringIO()

    def write(self, s: str) -> int:
        self.buf.write(s)
        return self.out.write(s)

    def flush(self) -> None:
        self.out.flush()


def public(args: list[str]) -> list[str]:
    """The command line as the results file shows it: a path of this machine (``--store /tmp/x``) is ``DIR``."""
    return ["DIR" if a.startswith(("/", "~")) else a for a in args]


def path_for(name: str, args: list[str]) -> Path:
    """``<name>.md``, or ``<name>--<the arguments>.md`` when the command line has any (paths left out)."""
    args = [a for a in public(args) if a != "DIR"]
    slug = re.sub(r"[^A-Za-z0-9.=,-]+", "_", "_".join(a.lstrip("-") for a in args)).strip("_")[:80]
    return DIR / (f"{name}--{slug}.md" if slug else f"{name}.md")


def _git(*args: str) -> str:
    r = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True)
    return r.stdout.rstrip() if r.returncode == 0 else ""


def machine() -> str:
    cpu = ""
    try:
        cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "")
        mem_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (OSError, ValueError):
        mem_gib = float("nan")
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs ({cpu or 'unknown model'}), {mem_gib:.0f} GiB"


def header(name: str, args: list[str], started: float, load0: tuple[float, ...]) -> str:
    commit = _git("rev-parse", "--short=12", "HEAD") or "unknown"
    dirty = [ln[3:] for ln in _git("status", "--porcelain", "--untracked-files=no").splitlines()]
    load1 = os.getloadavg()
    return "\n".join([
        f"# `python benchmarks/{name}.py{''.join(' ' + a for a in public(args))}`", "",
        f"- commit: `{commit}`" + (f" with {len(dirty)} files changed since ({', '.join(dirty[:5])}"
                                   f"{', …' if len(dirty) > 5 else ''})" if dirty else ""),
        f"- date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime(started))}, {time.time() - started:.0f} s",
        f"- machine: {machine()}; load average (1 min) {load0[0]:.2f} at the start, {load1[0]:.2f} at the end",
        f"- Python {platform.python_version()}",
        "", "What it printed:", "", "```", ""])


def record(name: str, main, args: list[str] | None = None):
    """Run ``main()`` with stdout teed; on a normal return write the results file and return main's value."""
    args = sys.argv[1:] if args is None else args
    started, load0 = time.time(), os.getloadavg()
    tee = _Tee(sys.stdout)
    sys.stdout = tee
    try:
        rc = main()
    finally:
        sys.stdout = tee.out
    if rc in (None, 0) or isinstance(rc, dict):
        path = path_for(name, args)
        path.parent.mkdir(parents=True, exist_ok=True)
        text = header(name, args, started, load0).replace("\n```\n\n", "\n```\n") + tee.buf.getvalue().rstrip() + "\n```\n"
        path.write_text(text)
        print(f"results: {path.relative_to(REPO) if path.is_relative_to(REPO) else path}", file=sys.stderr)
    return rc
