"""Fault benchmark: kills, corruptions and concurrent runs on the tiny profile, in a fresh store.

    python benchmarks/faults.py [--kills 11] [--corruptions 5] [--concurrent 2] [--max-delay-s S]
                                [--disk-full tube:0,demo,render,train] [--disk-left-kb 256] [--no-bad-inputs]
                                [--target evaluate] [--seed 0] [--from-store DIR] [--keep] [--json]

1. Builds ``--target`` (default ``evaluate``) on the tiny profile in a temp store and takes each
   stage's duration from its manifest (with ``--from-store``, a copy of that tiny store is the
   start: only what it lacks is built).
2. Kills: ``--kills`` runs of ``run TARGET --force STAGE``, the stages taken in turn so that every
   stage is hit; once STAGE's process has started, a delay drawn uniformly from 5-95 % of its measured
   duration, then SIGKILL, alternately to the runner's pid alone and to its whole process group.
   A kill is survived when, 15 s later, no process of the run is left, nothing new is in the temp
   directory, ``verify`` passes, and the next ``run TARGET`` succeeds.
3. Corruptions: ``--corruptions`` faults taken in turn from a flipped byte (mtime changed), a flipped
   byte with the mtime put back (bit rot, ``cp -p``, ``rsync -t``), a truncated render shard, a
   deleted file, and a manifest that is not JSON. Repaired when ``verify`` names it, the next
   ``run TARGET`` succeeds and ``verify`` passes after it.
4. Concurrency: ``--concurrent`` runs of one new variant (``--concurrent-variant``) at once; each must succeed and the
   stage must be built exactly once.
5. A full disk: for each of ``--disk-full``'s stages, a copy of the store on a tmpfs filled but
   ``--disk-left-kb`` (or the stage's own ``:KB``; 0 leaves no room for the runner's own lock), then
   ``run TARGET --force STAGE``. Handled when it exits 2 with one line naming a path there, the free
   space and the fix, leaves no ``.tmp`` and nothing in ``staging/``, and, the filler removed, ``verify``
   passes and the next run succeeds (an output that fitted is reported apart; skipped, saying why, where
   mount is refused).
6. Bad inputs (issue 35's classes: links, empty values, a config with no profiles or that is a folder, a
   flight that is not one, ``verify`` where there is no store): each refused with exit 2 and one line, no
   traceback, the store and the folder of the bad paths unchanged.

Every run gets a private TMPDIR: "leaked" is what is new in it (bytes) after each fault. Whatever
``staging/`` holds at the end (``gc``'s to remove) is reported apart. Prints one table.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
CORRUPTIONS = ("flip", "flip-keep-mtime", "truncate-shard", "delete-file", "invalid-manifest")
WORKER = "tubenerf_flow.flow.worker"


class Store:
    """A temp store and a private temp dir; the CLI run against them."""

    def __init__(self, root: Path, target: str):
        self.root, self.store, self.tmp, self.target = root, root / "store", root / "tmp", target
        self.tmp.mkdir(parents=True)
        self.env = dict(os.environ, PYTHONPATH=str(ROOT), TUBENERF_STORE=str(self.store), TMPDIR=str(self.tmp))

    def cmd(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "tubenerf_flow.cli", *args, "--profile", "tiny"]

    def cli(self, *args: str) -> subprocess.CompletedProcess:
        return subprocess.run(self.cmd(*args), capture_output=True, text=True, cwd=ROOT, env=self.env)

    def popen(self, *args: str) -> subprocess.Popen:
        return subprocess.Popen(self.cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                cwd=ROOT, env=self.env, start_new_session=True)

    def tmp_bytes(self) -> int:
        return _du(self.tmp)

    def events(self, r: subprocess.CompletedProcess | str) -> list[dict]:
        out = r if isinstance(r, str) else r.stdout
        return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def _du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file() and not f.is_symlink())


def _cmdline(proc: psutil.Process) -> str:
    try:
        return " ".join(proc.cmdline())
    except psutil.Error:  # it exited meanwhile
        return ""


def _left(procs: list[psutil.Process], within_s: float) -> list[psutil.Process]:
    _, alive = psutil.wait_procs(procs, timeout=within_s)
    out = []
    for q in alive:
        try:
            if q.status() != psutil.STATUS_ZOMBIE:
                out.append(q)
        except psutil.NoSuchProcess:
            pass
    return out


def build(s: Store) -> dict[str, float]:
    """Build the target; each stage's duration (from its manifest: the seconds it took to build)."""
    r = s.cli("run", s.target, "--json")
    if r.returncode != 0:
        raise SystemExit(f"the tiny build failed:\n{r.stderr[-3000:]}")
    seconds = {}
    for e in s.events(r):
        m = json.loads(s.cli("show", e["stage"], "--json").stdout)
        seconds[e["stage"]] = float(m["seconds"])
    return seconds


def kill_once(s: Store, stage: str, fraction: float, seconds: float, group: bool) -> dict:
    tmp0 = s.tmp_bytes()
    p = s.popen("run", s.target, "--force", stage)
    deadline, tree = time.monotonic() + 600, []
    while time.monotonic() < deadline and p.poll() is None:
        tree = psutil.Process(p.pid).children(recursive=True)
        if any(WORKER in _cmdline(c) for c in tree):
            break
        time.sleep(0.02)
    time.sleep(fraction * seconds)
    missed = p.poll() is not None
    if not missed:
        tree = psutil.Process(p.pid).children(recursive=True)
        (os.killpg(p.pid, signal.SIGKILL) if group else p.kill())
    p.wait()
    left = _left(tree, within_s=15.0)
    for q in left:  # leave the machine as it was for the next fault
        q.kill()
    verify = s.cli("verify")
    rerun = s.cli("run", s.target, "--json")
    leaked = s.tmp_bytes() - tmp0
    ok = not left and leaked <= 0 and verify.returncode == 0 and rerun.returncode == 0
    return {"stage": stage, "delay_s": round(fraction * seconds, 2), "to": "group" if group else "runner",
            "missed": missed, "left_processes": len(left), "leaked_bytes": max(0, leaked),
            "verify_rc": verify.returncode, "rerun_rc": rerun.returncode, "survived": ok}


def _objects(s: Store) -> list[tuple[dict, Path]]:
    out = []
    for mf in sorted((s.store / "manifests").glob("*/*.json")):
        m = json.loads(mf.read_text())
        obj = s.store / "objects" / m["output_digest"]
        out += [(m, f) for f in sorted(obj.rglob("*")) if f.is_file()]
    return out


def _writable(path: Path):
    mode = path.stat().st_mode
    path.chmod(mode | stat.S_IWUSR)
    return mode


def corrupt_once(s: Store, kind: str, rng: random.Random) -> dict:
    files = _objects(s)
    if kind == "invalid-manifest":
        mf = rng.choice(sorted((s.store / "manifests").glob("*/*.json")))
        target, what = mf, f"manifest {mf.parent.name}"
        mf.write_bytes(b"{\x00not json")
    else:
        pool = [(m, f) for m, f in files if kind != "truncate-shard" or (m["stage"] == "render" and f.suffix == ".npz")]
        m, target = rng.choice(pool or files)
        what = f"{m['stage']}/{target.name}"
        st = target.stat()
        mode = _writable(target)
        if kind == "delete-file":
            target.unlink()
        else:
            data = bytearray(target.read_bytes())
            if kind == "truncate-shard":
                data = data[: len(data) // 2]
            else:
                i = rng.randrange(len(data))
                data[i] ^= 0xFF
            target.write_bytes(bytes(data))
            target.chmod(mode)
            if kind == "flip-keep-mtime":
                os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns))
    found = s.cli("verify")
    rerun = s.cli("run", s.target, "--json")
    after = s.cli("verify")
    repaired = found.returncode != 0 and rerun.returncode == 0 and after.returncode == 0
    return {"kind": kind, "target": what, "named_by_verify": found.returncode != 0, "rerun_rc": rerun.returncode,
            "rebuilt": [e["stage"] for e in s.events(rerun) if e["status"] == "ran"],
            "verify_after_rc": after.returncode, "repaired": repaired}


def concurrent(s: Store, n: int, variant: str) -> dict:
    """``n`` runs of the same new variant (``stage.key=value``) at once: one builds, the others wait."""
    stage = variant.split(".")[0]
    procs = [s.popen("run", stage, "-s", variant, "--json") for _ in range(n)]
    outs = [p.communicate()[0] for p in procs]
    ran = sum(1 for out in outs for e in s.events(out) if e["stage"] == stage and e["status"] == "ran")
    rcs = [p.returncode for p in procs]
    return {"runs": n, "rcs": rcs, "built": ran, "ok": all(rc == 0 for rc in rcs) and ran == 1}


def _listing(path: Path) -> list:
    """Every entry under ``path`` with its size and mtime: the same before and after = untouched."""
    if not (path.exists() or path.is_symlink()):
        return []
    return sorted((str(p.relative_to(path)), p.lstat().st_size, p.lstat().st_mtime_ns) for p in path.rglob("*"))


def _bad_input_cases(s: Store, base: Path) -> list[tuple[str, list[str], dict]]:
    """(name, argv, extra environment) of each class of issue 35, on the built store."""
    (base / "loop").symlink_to("loop")
    (base / "nowhere").symlink_to(base / "gone" / "deep")
    (base / "empty.toml").write_text("")
    (base / "config-folder").mkdir()
    (base / "climbs.toml").write_text('[profiles."../../x".tube]\n[profiles.tiny.tube]\n')
    (base / "empty.mcap").write_bytes(b"")
    (base / "stray").mkdir()
    (base / "stray" / "loop").symlink_to("loop")
    t = s.target
    return [
        ("--store: a link loop", ["status", "--store", str(base / "loop")], {}),
        ("--store: below a link loop", ["run", t, "--store", str(base / "loop" / "store")], {}),
        ("--store: a link to nothing", ["run", t, "--store", str(base / "nowhere")], {}),
        ("--project: a link loop", ["status", "--project", str(base / "loop")], {}),
        ("--config: a folder", ["status", "--config", str(base / "config-folder")], {}),
        ("--config: no profiles, --profile tiny", ["run", t, "--config", str(base / "empty.toml")], {}),
        ("--config: a profile named ../../x", ["run", t, "--config", str(base / "climbs.toml")], {}),
        ("--profile ''", ["run", t, "--profile", ""], {}),
        ("--store ''", ["status", "--store", ""], {}),
        ("TUBENERF_STORE of blanks", ["status"], {"TUBENERF_STORE": "   "}),
        ("TUBENERF_STORE with a newline", ["status"], {"TUBENERF_STORE": f"{s.store}\n"}),
        ("-s of one key twice", ["run", t, "-s", "demo.seed=1", "-s", "demo.seed=2"], {}),
        ("demo.source: a README", ["run", t, "-s", f"demo.source={ROOT / 'README.md'}"], {}),
        ("demo.source: an empty file", ["run", t, "-s", f"demo.source={base / 'empty.mcap'}"], {}),
        ("demo.source: a folder", ["run", t, "-s", f"demo.source={base}"], {}),
        ("verify: no store there", ["verify", "--store", str(base / "no-store")], {}),
    ]


def bad_inputs(s: Store) -> list[dict]:
    """Each bad input of issue 35 against the built store: refused when it exits 2 with one line on
    stderr, no traceback, and neither the store nor the folder of the bad paths changed."""
    base = s.root / "bad"
    base.mkdir()
    out = []
    for name, args, env in _bad_input_cases(s, base):
        argv = [*args, *([] if "--profile" in args else ["--profile", "tiny"])]
        before = (_listing(s.store), _listing(base))
        r = subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", *argv], capture_output=True, text=True,
                           cwd=ROOT, env={**s.env, **env}, timeout=300)
        lines = [line for line in r.stderr.splitlines() if line.strip()]
        refused = (r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr
                   and (_listing(s.store), _listing(base)) == before)
        out.append({"input": name, "rc": r.returncode, "lines": len(lines), "message": lines[-1] if lines else "",
                    "refused": refused})
    return out


def disk_full_once(s: Store, stage: str, leave_kb: int) -> dict:
    """A copy of the store on a tmpfs filled but ``leave_kb`` kB, then ``run TARGET --force STAGE``: it
    must exit 2 with one line naming a path there, the free space and the fix, and leave nothing but what
    gc removes (no .tmp, no staging); once the filler is gone, verify passes and the next run succeeds."""
    mnt = s.root / f"disk-{stage}"
    mnt.mkdir()
    size_kb = _du(s.store) // 1024 + 8192
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if p.returncode != 0:
        return {"stage": stage, "skipped": f"cannot mount a tmpfs ({(p.stderr or p.stdout).strip()})"}
    try:
        small = Store.__new__(Store)
        small.root, small.store, small.tmp, small.target = s.root, mnt / "store", s.tmp, s.target
        small.env = dict(s.env, TUBENERF_STORE=str(small.store))
        shutil.copytree(s.store, small.store, symlinks=True)
        filler = mnt / "filler"
        subprocess.run(["dd", "if=/dev/zero", f"of={filler}", "bs=64k"], capture_output=True)
        os.truncate(filler, max(0, filler.stat().st_size - leave_kb * 1024))
        tmp0 = s.tmp_bytes()
        r = small.cli("run", s.target, "--force", stage)
        errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
        line = errors[-1] if errors else ""
        left = [str(q.relative_to(small.store)) for q in small.store.rglob("*") if q.name.endswith(".tmp")]
        staging = list((small.store / "staging").glob("*")) if (small.store / "staging").is_dir() else []
        filler.unlink()
        verify, rerun = small.cli("verify"), small.cli("run", s.target)
        named = r.returncode == 2 and len(errors) == 1 and "Traceback" not in r.stderr and "no space left" in line \
            and str(small.store) in line and " free there" in line
        return {"stage": stage, "leave_kb": leave_kb, "rc": r.returncode, "message": line, "tmp_left": left,
                "fit": r.returncode == 0,  # the stage's output fitted in what was left: the fault did not land
                "staging_left": len(staging), "leaked_bytes": max(0, s.tmp_bytes() - tmp0), "verify_rc": verify.returncode,
                "rerun_rc": rerun.returncode, "ok": (named or r.returncode == 0) and not left and not staging
                and verify.returncode == 0 and rerun.returncode == 0}
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def table(res: dict) -> str:
    kills, corr, conc = res["kills"], res["corruptions"], res["concurrent"]
    hit = [k for k in kills if not k["missed"]]
    lines = ["| fault | tried | survived / repaired | notes |", "|---|---|---|---|"]
    for stage in dict.fromkeys(k["stage"] for k in kills):
        ks = [k for k in hit if k["stage"] == stage]
        missed = sum(1 for k in kills if k["stage"] == stage and k["missed"])
        lines.append(f"| SIGKILL during {stage} | {len(ks)} | {sum(k['survived'] for k in ks)} | "
                     f"left processes {sum(k['left_processes'] for k in ks)}, leaked "
                     f"{sum(k['leaked_bytes'] for k in ks)} B" + (f", {missed} landed after the stage" if missed else "")
                     + " |")
    for kind in dict.fromkeys(c["kind"] for c in corr):
        cs = [c for c in corr if c["kind"] == kind]
        lines.append(f"| {kind} | {len(cs)} | {sum(c['repaired'] for c in cs)} | "
                     f"named by verify {sum(c['named_by_verify'] for c in cs)}, verify after "
                     f"{[c['verify_after_rc'] for c in cs]} |")
    if conc:
        lines.append(f"| {conc['runs']} concurrent runs | 1 | {int(conc['ok'])} | built {conc['built']}x, exit codes {conc['rcs']} |")
    for d in res.get("disk_full", []):
        if "skipped" in d:
            lines.append(f"| full disk during {d['stage']} | 0 | 0 | skipped: {d['skipped']} |")
            continue
        if d["fit"]:
            lines.append(f"| full disk during {d['stage']} ({d['leave_kb']} kB left) | 0 | 0 | its output fitted: exit 0 |")
            continue
        lines.append(f"| full disk during {d['stage']} ({d['leave_kb']} kB left) | 1 | {int(d['ok'])} | exit {d['rc']}, "
                     f"{len(d['tmp_left'])} .tmp and {d['staging_left']} staging left, verify {d['verify_rc']}, rerun "
                     f"{d['rerun_rc']}: {d['message'][:90]}… |")
    for b in res.get("bad_inputs", []):
        lines.append(f"| bad input: {b['input']} | 1 | {int(b['refused'])} | exit {b['rc']}, {b['lines']} line: "
                     f"{b['message'][:100]}{'…' if len(b['message']) > 100 else ''} |")
    lines.append(f"| bytes leaked outside the store | | | {res['leaked_bytes']} B; staging left for gc: "
                 f"{res['staging_bytes']} B in {res['staging_entries']} entries |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=11, help="SIGKILLs, spread over every stage in turn")
    ap.add_argument("--corruptions", type=int, default=len(CORRUPTIONS), help="corruptions, the kinds in turn")
    ap.add_argument("--concurrent", type=int, default=2, help="runs started at once (0: skip)")
    ap.add_argument("--disk-full", default="tube:0,demo,render,train", metavar="STAGE[:KB],...",
                    help="stages forced on a copy of the store on a tmpfs filled but KB (default --disk-left-kb; "
                         "0: not even the runner's lock fits) ('' to skip; needs mount)")
    ap.add_argument("--disk-left-kb", type=int, default=256, help="room left on the full tmpfs")
    ap.add_argument("--no-bad-inputs", action="store_true", help="skip the bad-input rows (issue 35's classes)")
    ap.add_argument("--max-delay-s", type=float, default=0.0,
                    help="cap on a kill's delay (0: none), for a loaded machine whose stages take far longer")
    ap.add_argument("--target", default="evaluate", help="the stage whose graph is built and faulted")
    ap.add_argument("--concurrent-variant", default="randomize.seed=1000",
                    help="the new variant the concurrent runs build (stage.key=value)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the delays and the corrupted files")
    ap.add_argument("--from-store", default="", help="start from a copy of this tiny store (it is not changed)")
    ap.add_argument("--keep", action="store_true", help="keep the temp store (its path is printed)")
    ap.add_argument("--json", action="store_true", help="print the results as one JSON line last")
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    root = Path(tempfile.mkdtemp(prefix="tnf-faults-"))
    s = Store(root, args.target)
    if args.from_store:
        shutil.copytree(args.from_store, s.store, symlinks=True, ignore=shutil.ignore_patterns("staging", "locks"))
    try:
        t0 = time.perf_counter()
        seconds = build(s)
        res: dict = {"build_s": round(time.perf_counter() - t0, 1), "stage_s": seconds}
        stages = list(seconds)
        res["kills"] = []
        for k in range(args.kills):
            stage = stages[k % len(stages)]
            span = min(seconds[stage], args.max_delay_s) if args.max_delay_s else seconds[stage]
            res["kills"].append(kill_once(s, stage, rng.uniform(0.05, 0.95), span, group=bool(k % 2)))
            print(json.dumps(res["kills"][-1]), file=sys.stderr)
        res["corruptions"] = []
        for k in range(args.corruptions):
            res["corruptions"].append(corrupt_once(s, CORRUPTIONS[k % len(CORRUPTIONS)], rng))
            print(json.dumps(res["corruptions"][-1]), file=sys.stderr)
        res["concurrent"] = concurrent(s, args.concurrent, args.concurrent_variant) if args.concurrent > 1 else None
        res["disk_full"] = []
        for item in filter(None, args.disk_full.split(",")):
            stage, _, kb = item.partition(":")
            res["disk_full"].append(disk_full_once(s, stage, int(kb) if kb else args.disk_left_kb))
            print(json.dumps(res["disk_full"][-1]), file=sys.stderr)
        res["bad_inputs"] = [] if args.no_bad_inputs else bad_inputs(s)
        res["leaked_bytes"] = s.tmp_bytes()
        staging = s.store / "staging"
        res["staging_entries"] = len(list(staging.iterdir())) if staging.is_dir() else 0
        res["staging_bytes"] = _du(staging) if staging.is_dir() else 0
        print(table(res))
        if args.json:
            print(json.dumps(res))
    finally:
        if args.keep:
            print(f"store kept: {s.store}", file=sys.stderr)
        else:
            for d, _, _ in os.walk(root):
                os.chmod(d, 0o755)
            shutil.rmtree(root, ignore_errors=True)
    ok = (all(k["survived"] for k in res["kills"] if not k["missed"]) and all(c["repaired"] for c in res["corruptions"])
          and all(d.get("ok", True) for d in res["disk_full"]) and all(b["refused"] for b in res["bad_inputs"]))
    return 0 if ok and res["leaked_bytes"] == 0 else 1


if __name__ == "__main__":
    import recording
    sys.exit(recording.record("faults", main))
