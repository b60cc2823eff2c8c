r"""Does a code change leave every artifact the same? Two revisions, one selection, compared
stage by stage: the check that a refactor is a pure move.

Each revision is exported with ``git archive`` into a folder of its own and runs the real graph
there (``python -m tubenerf_flow.cli run``, this interpreter's environment, a store of its own).
Each revision's own ``show --json`` then gives every stage's output digest and metrics, and the
two are set side by side. Where the digests differ, the outputs are compared file by file (a JSON
file, an npz array or a JSON MCAP message value by value) and the difference is named by kind,
least to most: ``timing`` (only fields that time something differ: ``solve_ms``, ``timings_s``,
seconds, images per second; metrics like them too), ``plot`` (and the pixels of PNG plots),
``field`` (and arrays or keys present on one side only), ``value``. Exit 1 if any stage differs
in a value, else 0. The two runs' wall times and their ratio are printed last.

COLMAP's matching is multi-threaded and not bit-deterministic: compare with
``-s colmap.threads=1``, or every stage from align down differs in the last digits.

    python benchmarks/same_outputs.py BASE HEAD [--profile tiny] [--target evaluate]
        [-s stage.key=value]... [--keep DIR [--reuse]]

A ``-s`` value with commas is a sweep: every variant is compared. ``--reuse`` compares what an
earlier ``--keep DIR`` built, without building.

``--bench "SCRIPT ARGS"`` runs a benchmark of each revision instead of the graph and compares the
figures of its JSON output, leaving out the timings and what ``--ignore REGEX`` names:

    python benchmarks/same_outputs.py BASE HEAD --bench "benchmarks/expert.py --json" \
        --ignore "\.ms\.|load_avg|ratio_|passes|design_s|solve_ms"
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# The fields, by name, that time something (a key's every part is matched, so timings_s.mapping is one).
# Named one by one: a pattern like "_s" would also take the tube's s.hi and the Sim(3)'s sim3.s.
TIMED = re.compile(r"^(seconds|cpu_seconds|cpu_s|train_cpu_s|solve_ms|mpc_ms_mean|render_fps(_\d+x\d+)?|images_per_s"
                   r"|(timings|extraction|matching|mapping|level|render_cache|render|train|collect|fit|wall|score)_s)$")


def export(rev: str, dest: Path) -> str:
    """The tracked files of ``rev`` in ``dest``; returns the short commit id."""
    sha = subprocess.run(["git", "rev-parse", "--short", rev], cwd=REPO, check=True, capture_output=True,
                         text=True).stdout.strip()
    dest.mkdir(parents=True)
    archive = subprocess.run(["git", "archive", sha], cwd=REPO, check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return sha


def cli(src: Path, args: list[str], **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(src))
    return subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", *args, "--project", str(src)],
                          cwd=src, env=env, text=True, **kw)


def selection(store: Path, opts: argparse.Namespace) -> list[str]:
    return ["--store", str(store), "--profile", opts.profile, *(a for kv in opts.set for a in ("-s", kv))]


def build(src: Path, store: Path, opts: argparse.Namespace, log: Path) -> float:
    sel = selection(store, opts)
    t0 = time.perf_counter()
    with open(log, "w") as f:
        r = cli(src, ["run", opts.target, *sel], stdout=f, stderr=subprocess.STDOUT)
    if r.returncode != 0:
        sys.exit(f"{src.name}: run {opts.target} exited {r.returncode}; its output is in {log}")
    return time.perf_counter() - t0


def manifests(src: Path, store: Path, opts: argparse.Namespace) -> dict[str, list[dict]]:
    """Every stage's manifests for the selection (one per variant), from the revision's own CLI."""
    dag = cli(src, ["dag"], capture_output=True, check=True).stdout
    stages = [line.split()[0] for line in dag.splitlines() if line.strip()]
    sel = selection(store, opts)
    out = {}
    for stage in stages:
        r = cli(src, ["show", stage, "--json", *sel], capture_output=True)
        if r.returncode == 0:
            out[stage] = [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]
    return out


def flatten(d, prefix="") -> dict[str, object]:
    if isinstance(d, dict):
        return {k: v for key, val in d.items() for k, v in flatten(val, f"{prefix}{key}.").items()}
    if isinstance(d, list) and any(isinstance(x, (dict, list)) for x in d):
        return {k: v for i, val in enumerate(d) for k, v in flatten(val, f"{prefix}{i}.").items()}
    return {prefix.rstrip("."): d}


def timed(key: str) -> bool:
    return any(TIMED.match(part) for part in key.split("."))


def mcap_messages(path: Path) -> dict[str, list[tuple[int, object]]]:
    from mcap.reader import make_reader

    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages():
            data = json.loads(msg.data) if channel.message_encoding == "json" else msg.data
            out.setdefault(channel.topic, []).append((msg.log_time, data))
    return out


KINDS = ("timing", "plot", "field", "value")
"""What can differ, least to most: a field that times something, the pixels of a PNG plot, an
array or key present on one side only (every common value the same), a value."""


def _values(x: Path, y: Path, name: str) -> dict[str, list[str]]:
    """What differs inside one file present on both sides, by kind."""
    out: dict[str, list[str]] = {k: [] for k in KINDS}
    if name.endswith(".png"):
        out["plot"].append(name)
    elif name.endswith(".json"):
        a, b = flatten(json.loads(x.read_text())), flatten(json.loads(y.read_text()))
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                out["timing" if timed(k) else "field" if (k in a) != (k in b) else "value"].append(f"{name} {k}")
    elif name.endswith(".npz"):
        import numpy as np

        with np.load(x) as a, np.load(y) as b:
            for k in sorted(set(a.files) | set(b.files)):
                if (k in a.files) != (k in b.files):
                    out["field"].append(f"{name} {k}")
                elif not (a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and (a[k] == b[k]).all()):
                    out["timing" if timed(k) else "value"].append(f"{name} {k}")
    elif name.endswith(".mcap"):
        mx, my = mcap_messages(x), mcap_messages(y)
        for topic in sorted(mx.keys() | my.keys()):
            px, py = mx.get(topic, []), my.get(topic, [])
            if len(px) != len(py) or any(p[0] != q[0] for p, q in zip(px, py)):
                out["value"].append(f"{name} {topic} (messages or their times)")
                continue
            keys: set[tuple[str, str]] = set()
            for (_, p), (_, q) in zip(px, py):
                if isinstance(p, dict) and isinstance(q, dict):
                    fp, fq = flatten(p), flatten(q)
                    keys |= {("timing" if timed(k) else "value", k) for k in set(fp) | set(fq) if fp.get(k) != fq.get(k)}
                elif p != q:
                    keys.add(("value", "bytes"))
            for kind, k in sorted(keys):
                out[kind].append(f"{name} {topic}:{k}")
    else:
        out["value"].append(f"{name} (bytes)")
    return out


def file_differences(a: Path, b: Path) -> dict[str, list[str]]:
    """What differs between two output folders, file by file, by kind (``KINDS``). A JSON file, an
    npz array or a JSON-encoded MCAP message is compared value by value, so a field that times
    something (``solve_ms``, ``timings_s``) is told apart from a real difference; a PNG is a plot
    of the data beside it, and a change of drawing code moves its pixels."""
    fa = {p.relative_to(a).as_posix() for p in a.rglob("*") if p.is_file()}
    fb = {p.relative_to(b).as_posix() for p in b.rglob("*") if p.is_file()}
    out: dict[str, list[str]] = {k: [] for k in KINDS}
    out["field"] += [f"{f} (one side only)" for f in sorted(fa ^ fb)]
    for f in sorted(fa & fb):
        if (a / f).read_bytes() != (b / f).read_bytes():
            for kind, items in _values(a / f, b / f, f).items():
                out[kind] += items
    return out


def compare(base: dict, head: dict) -> tuple[str, list[str]]:
    """(verdict, notes): "same" (the same output digest), else the most serious kind of
    difference (``KINDS``); a metric is a timing, a field (on one side only) or a value."""
    found: dict[str, list[str]] = {k: [] for k in KINDS}
    if base["output_digest"] != head["output_digest"]:
        found = file_differences(Path(base["output_path"]), Path(head["output_path"]))
    a, b = flatten(base.get("metrics", {})), flatten(head.get("metrics", {}))
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            kind = "timing" if timed(k) else "field" if (k in a) != (k in b) else "value"
            found[kind].append(f"metric {k} {a.get(k, '-')} / {b.get(k, '-')}")
    kinds = [k for k in KINDS if found[k]]
    verdict = kinds[-1] if kinds else "same"
    if verdict == "timing" and base["output_digest"] == head["output_digest"]:
        verdict = "same"
    notes = [f"{kind}: " + "; ".join(found[kind][:4]) + (f" (+{len(found[kind]) - 4})" if len(found[kind]) > 4 else "")
             for kind in reversed(kinds)]
    return verdict, notes


def last_json(stdout: str, what: str) -> dict:
    """The last line of a benchmark's output that is a JSON object (its table comes before it)."""
    for line in reversed(stdout.splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
    sys.exit(f"{what}: no JSON object on a line of its output (does it take --json?)")


def bench(root: Path, opts: argparse.Namespace) -> int:
    """``--bench "SCRIPT ARGS"``: the benchmark's JSON at both revisions, compared figure by figure."""
    ignore = re.compile(opts.ignore) if opts.ignore else None
    figures, seconds = {}, {}
    for name, rev in (("base", opts.base), ("head", opts.head)):
        src = root / name / "src"
        out = root / name / "bench.out"
        if not opts.reuse:
            sha = export(rev, src)
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, *shlex.split(opts.bench)], cwd=src, env=dict(os.environ, PYTHONPATH=str(src)),
                               capture_output=True, text=True)
            if r.returncode != 0:
                sys.exit(f"{name} {rev}: {opts.bench} exited {r.returncode}:\n{r.stderr[-2000:]}")
            seconds[name] = time.perf_counter() - t0
            out.write_text(r.stdout)
            print(f"{name} {rev} ({sha}): {opts.bench} in {seconds[name]:.1f} s", flush=True)
        figures[name] = flatten(last_json(out.read_text(), f"{name} {rev}: {opts.bench}"))
    a, b = figures["base"], figures["head"]
    skipped = [k for k in sorted(set(a) | set(b)) if timed(k) or (ignore and ignore.search(k))]
    keys = [k for k in sorted(set(a) | set(b)) if k not in skipped]
    diff = [k for k in keys if a.get(k) != b.get(k)]
    print(f"\n{opts.bench}: {len(keys) - len(diff)} of {len(keys)} figures the same; {len(skipped)} timings "
          f"not compared{f' (and what --ignore {opts.ignore!r} names)' if ignore else ''}")
    for k in diff:
        print(f"  {k}: {a.get(k, '-')} / {b.get(k, '-')}")
    if seconds:
        print(f"wall: base {seconds['base']:.1f} s, head {seconds['head']:.1f} s, ratio {seconds['head'] / seconds['base']:.2f}")
    return 1 if diff else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("base")
    ap.add_argument("head")
    ap.add_argument("--profile", default="tiny")
    ap.add_argument("--target", default="evaluate")
    ap.add_argument("-s", "--set", action="append", default=[], metavar="STAGE.KEY=VALUE")
    ap.add_argument("--keep", type=Path, help="export and build in DIR and keep it (default: a temporary folder)")
    ap.add_argument("--reuse", action="store_true", help="with --keep: compare what DIR holds, build nothing")
    ap.add_argument("--bench", metavar="'SCRIPT ARGS'",
                    help="instead of the graph: run this benchmark (its --json output) at both revisions")
    ap.add_argument("--ignore", metavar="REGEX", help="with --bench: figures whose key matches are timings too")
    opts = ap.parse_args()
    if opts.reuse and not opts.keep:
        ap.error("--reuse needs --keep DIR")

    with tempfile.TemporaryDirectory() as tmp:
        root = opts.keep or Path(tmp)
        if opts.bench:
            return bench(root, opts)
        runs = {}
        for name, rev in (("base", opts.base), ("head", opts.head)):
            src, store = root / name / "src", root / name / "store"
            if opts.reuse:
                sha, seconds = rev, float("nan")
            else:
                sha = export(rev, src)
                seconds = build(src, store, opts, root / name / "run.log")
            runs[name] = (sha, seconds, manifests(src, store, opts))
            print(f"{name} {rev}: " + (f"the store in {store}" if opts.reuse else
                                        f"({sha}) run {opts.target} in {seconds:.1f} s"), flush=True)

        (bsha, bsec, bm), (hsha, hsec, hm) = runs["base"], runs["head"]
        print(f"\nprofile {opts.profile}, target {opts.target}, selection: {' '.join(opts.set) or '(defaults)'}")
        print(f"{'stage':<10} {'variant':>7}  {'base output':<16} {'head output':<16} {'same':<7}  what differs")
        ok = True
        for stage in [*bm, *(s for s in hm if s not in bm)]:
            b, h = bm.get(stage, []), hm.get(stage, [])
            if len(b) != len(h):
                ok = False
                print(f"{stage:<10} {'':>7}  {len(b)} artifact(s) against {len(h)}")
                continue
            for i, (x, y) in enumerate(zip(b, h)):
                verdict, notes = compare(x, y)
                ok &= verdict != "value"
                print(f"{stage:<10} {i:>7}  {x['output_digest'][:16]} {y['output_digest'][:16]} "
                      f"{verdict:<7}  {'; '.join(notes) or '-'}")
        if not opts.reuse:
            print(f"\nrun {opts.target}: base {bsec:.1f} s, head {hsec:.1f} s, ratio head/base {hsec / bsec:.2f}")
        print("no value differs (same: the same bytes; timing: only what times something; plot: and the pixels "
              "of PNG plots; field: and arrays or keys on one side only)" if ok else "DIFFERENT: see the rows marked value")
        return 0 if ok else 1


if __name__ == "__main__":
    import recording
    sys.exit(recording.record("same_outputs", main))
