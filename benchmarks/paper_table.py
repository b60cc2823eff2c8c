"""The paper's "analysis at convergence" table (Table II of Tube-NeRF, Sec. VI-A), reproduced by the
pipeline: every imitation method × {noise, noise+wind} × {success rate, expert gap, demonstrations
needed to reach 70 % success}, our numbers printed beside the paper's.

It drives the command line only: one ``tubenerf-flow run evaluate --profile P -s train.method=a,b,…
-s train.seed=0,1,… -s train.rounds=R`` sweep per group of methods, then ``show train`` and
``show evaluate --json`` per variant (so every number is a cached, content-addressed artifact that
``tubenerf-flow view`` can open).

- success rate and expert gap: the evaluate stage (the world's own camera, ``evaluate.episodes``
  episodes per environment), after the last round, averaged over seeds; the paper evaluates the
  baselines after 150 demonstrations and Tube-NeRF after 2;
- demonstrations to 70 %: from train's ``rounds_log``, the quick closed-loop score in the
  NeRF-camera simulator after every round (as the paper's study, which renders with the NeRF):
  the demonstrations of the first round whose success rate, averaged over seeds, reaches 70 %;
- collection violations: rollouts that left X during collection (the paper's "Safe" column);
- wall s: collection + training time in the train stage at the last round (mean over seeds);
- time to full length (the paper's training-time figure): seconds until the first round whose quick
  score, averaged over seeds, flies the whole episode in that environment: the tube-guided data
  generation of round 1 (the render and randomize stages' run times) plus the train stage's
  collection and training up to that round. The NeRF, needed by every method here (the baselines
  collect in the NeRF-camera simulator), is not counted, as in the paper. The last line divides
  each Tube-NeRF time by the best DR time; where DR never got there, its time so far bounds it.

    python benchmarks/paper_table.py --profile tiny [--methods bc,dagger,...] [--seeds 1] [--first-seed 0] [--json]
    python benchmarks/paper_table.py --profile paper --seeds 10      # the paper's protocol (long)

``--profile tiny`` needs about 2-4 min per method on a shared 2-core CPU once the tiny upstream (NeRF) is built
(NeRF renders dominate): K = 1 per round, 15-step collections and score episodes, 3 epochs, N_samples × 1/25.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
from tubenerf_flow.imitation.methods import ENVS, METHODS  # noqa: E402
STAGES = ("render", "randomize", "train", "evaluate")

PAPER = {  # Table "analysis at convergence": success %, expert gap %, demonstrations to 70 % (None: "-")
    "bc": {"success": (95.5, 13.0), "gap": (83.1, 21.3), "demos70": (30, None), "safe": True},
    "dagger": {"success": (60.5, 45.5), "gap": (138.6, 43.0), "demos70": (None, None), "safe": False},
    "dr-bc": {"success": (80.0, 46.5), "gap": (72.5, 59.2), "demos70": (20, 90), "safe": True},
    "dr-dagger": {"success": (67.0, 62.0), "gap": (82.2, 59.6), "demos70": (90, None), "safe": False},
    "tn100-bc": {"success": (100.0, 100.0), "gap": (8.3, 9.1), "demos70": (1, 1), "safe": True},
    "tn100-dagger": {"success": (100.0, 100.0), "gap": (14.4, 9.7), "demos70": (1, 1), "safe": True},
    "tn50-bc": {"success": (100.0, 100.0), "gap": (18.4, 11.8), "demos70": (1, 1), "safe": True},
    "tn50-dagger": {"success": (100.0, 100.0), "gap": (15.4, 11.2), "demos70": (1, 1), "safe": True},
}

ROUNDS = {  # (baselines, Tube-NeRF): the paper evaluates after 150 (15 rounds of K = 10) and 2 demonstrations
    "tiny": (2, 2),
    "quick": (3, 2),
    "paper": (15, 2),
}
TINY_TRAIN = ("train.demos_per_round=1", "train.collect_steps=15", "train.score_steps=15", "train.score_episodes=1",
              "train.max_epochs=3", "train.patience=2")


def cli(args: list[str], store: str | None, timeout_s: float) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    if store:
        env["TUBENERF_STORE"] = store
    return subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", *args], capture_output=True, text=True,
                          cwd=REPO, env=env, timeout=timeout_s)


def groups(methods: list[str], profile: str, seeds: list[int], rounds: tuple[int, int], sample_scale: float) -> list[dict]:
    """Sweeps that share their extra keys: the baselines, then Tube-NeRF (per N_samples when scaled)."""
    base = [m for m in methods if not m.startswith("tn")]
    out = []
    if base:
        out.append({"methods": base, "extra": [f"train.rounds={rounds[0]}"]})
    tn = [m for m in methods if m.startswith("tn")]
    by_n: dict[str, list[str]] = {}
    for m in tn:
        by_n.setdefault(m.split("-")[0], []).append(m)
    tn_extra = [f"train.rounds={rounds[1]}", "train.score_single_round=true"]  # round 1 scored (time to full)
    for prefix, ms in by_n.items():  # the method's name says what is rendered: a scaled N runs as tn<n>-*
        n = max(1, round(int(prefix[2:]) * sample_scale))
        out.append({"methods": ms, "as": {m: f"tn{n}-{m.split('-', 1)[1]}" for m in ms},
                    "extra": tn_extra + [f"render.n_samples={n}", "train.demos_per_round=1"]})
    tiny = list(TINY_TRAIN) if profile == "tiny" else []
    for g in out:
        g["extra"] = g["extra"] + tiny
        g["seeds"] = list(seeds)
    return out


def _sel(profile: str, extra: list[str], **single: object) -> list[str]:
    args = ["--profile", profile]
    for kv in extra + [f"train.{k}={v}" for k, v in single.items()]:
        args += ["-s", kv]
    return args


def run_group(g: dict, profile: str, store: str | None, jobs: int | None, timeout_s: float) -> dict[tuple[str, int], dict]:
    """Build every variant of the group; returns {(method, seed): {"train": manifest, "evaluate": manifest} or {"error"}}.

    Manifests come from ``show --json`` per variant; where the code changed under the sweep (a
    shared working tree), ``show`` names a newer key, so the keys the sweep itself printed are
    read from the store instead (the train manifest's method and seed, and the evaluate manifest
    whose train input is that train's output).
    """
    name = g.get("as", {})
    sweep = _sel(profile, g["extra"] + [f"train.method={','.join(name.get(m, m) for m in g['methods'])}",
                                        f"train.seed={','.join(str(s) for s in g['seeds'])}"])
    r = cli(["run", "evaluate", *sweep, "--json"] + (["-j", str(jobs)] if jobs else []), store, timeout_s)
    built = _built_by(r.stdout, store)
    failure = (r.stderr.strip().splitlines() or [f"run exited {r.returncode}"])[-1] if r.returncode else ""
    out = {}
    for m in g["methods"]:
        for s in g["seeds"]:
            sel = _sel(profile, g["extra"], method=name.get(m, m), seed=s)
            shown = {st: cli(["show", st, "--json", *sel], store, 120) for st in STAGES}
            if not any(shown[st].returncode for st in ("train", "evaluate")):
                out[(m, s)] = {st: json.loads(x.stdout) for st, x in shown.items() if not x.returncode}
            elif (name.get(m, m), s) in built:
                out[(m, s)] = built[(name.get(m, m), s)]
            else:
                out[(m, s)] = {"error": failure or "; ".join(x.stderr.strip() for x in shown.values() if x.returncode)}
    return out


def _built_by(stdout: str, store: str | None) -> dict[tuple[str, int], dict]:
    """{(method, seed): {"train", "evaluate"}} manifests of the keys a ``run --json`` printed."""
    from tubenerf_flow.flow.store import LocalStore

    st = LocalStore(Path(store or os.environ.get("TUBENERF_STORE") or REPO / "artifacts").resolve())
    keys: dict[str, list[str]] = {"train": [], "evaluate": []}
    for line in stdout.splitlines():
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            continue
        if ev.get("stage") in keys and ev.get("status") in ("ran", "cached"):
            keys[ev["stage"]].append(ev["key"])
    trains = [m for m in (st.manifest("train", k) for k in keys["train"]) if m]
    evals = [m for m in (st.manifest("evaluate", k) for k in keys["evaluate"]) if m]
    out = {}
    for t in trains:
        e = next((e for e in evals if e["inputs"].get("train") == t["output_digest"]), None)
        if e is not None:
            out[(t["params"]["method"], int(t["params"]["seed"]))] = {"train": t, "evaluate": e}
    return out


def summarize(method: str, runs: list[dict]) -> dict:
    """Seed-averaged row of the table for one method."""
    ok = [r for r in runs if "error" not in r]
    row = {"method": method, "seeds": len(ok), "errors": [r["error"] for r in runs if "error" in r]}
    if not ok:
        return row
    for env in ENVS:
        res = [next(x for x in r["evaluate"]["metrics"]["results"] if x["env"] == env) for r in ok]
        row[f"success_{env}"] = 100 * float(np.mean([x["success_rate"] for x in res]))
        gaps = [x["expert_gap"] for x in res if np.isfinite(x["expert_gap"])]
        row[f"gap_{env}"] = 100 * float(np.mean(gaps)) if gaps else float("nan")
        row[f"expert_success_{env}"] = 100 * float(np.mean([x["expert_success_rate"] for x in res]))
        logs = [r["train"]["metrics"]["rounds_log"] for r in ok]
        row[f"demos70_{env}"] = _demos_to(logs, env, 0.7)
        row[f"t_full_{env}"] = _time_to_full(ok, env)
    last = [r["train"]["metrics"]["rounds_log"][-1] for r in ok]
    row["demos"] = int(last[0]["demos"])
    row["wall_s"] = float(np.mean([x["wall_s"] for x in last]))
    row["total_s"] = float(np.mean([_data_s(r) + x["wall_s"] for r, x in zip(ok, last)]))
    row["collect_violations"] = int(sum(e.get("collect_violations", 0) for r in ok
                                        for e in r["train"]["metrics"]["rounds_log"]))
    return row


def _demos_to(logs: list[list[dict]], env: str, level: float) -> int | None:
    """Demonstrations of the first round whose seed-averaged score success rate reaches ``level``."""
    for i in range(min(len(log) for log in logs)):
        scores = [log[i].get("score", {}).get(env) for log in logs]
        if all(s is not None for s in scores) and np.mean([s["success_rate"] for s in scores]) >= level - 1e-9:
            return int(logs[0][i]["demos"])
    return None


def _data_s(run: dict) -> float:
    """Run time of the stages that make round 1's training set (render: tube-guided views; randomize)."""
    return float(sum(run[st].get("seconds", 0.0) for st in ("render", "randomize") if st in run))


def _time_to_full(ok: list[dict], env: str) -> dict | None:
    """{"s", "demos"} at the first round whose seed-averaged score episode length is the full
    episode in ``env``: round-1 data generation + the train stage's wall time to that round."""
    logs = [r["train"]["metrics"]["rounds_log"] for r in ok]
    for i in range(min(len(log) for log in logs)):
        scores = [log[i].get("score", {}).get(env) for log in logs]
        if all(s is not None for s in scores) and \
                np.mean([s["episode_length_mean"] for s in scores]) >= scores[0]["steps"] - 1e-6:
            return {"s": float(np.mean([_data_s(r) + log[i]["wall_s"] for r, log in zip(ok, logs)])),
                    "demos": int(logs[0][i]["demos"])}
    return None


def print_time_ratios(rows: list[dict]) -> None:
    """Time to full episode length per method, and Tube-NeRF's over the best DR method's."""
    ok = [r for r in rows if r.get("seeds")]
    print("\ntime to full episode length in the NeRF-camera score (s, demonstrations); '-': not within the rounds run")
    for r in ok:
        cells = [f"{r[f't_full_{e}']['s']:8.0f} s ({r[f't_full_{e}']['demos']:3d})" if r[f"t_full_{e}"] else
                 f"{'-':>8}   (total {r['total_s']:.0f} s, {r['demos']} demos)" for e in ENVS]
        print(f"{r['method']:<13} noise {cells[0]}   noise+wind {cells[1]}")
    dr = [r for r in ok if r["method"].startswith("dr")]
    for t in (r for r in ok if r["method"].startswith("tn")):
        for e in ENVS:
            if not t[f"t_full_{e}"] or not dr:
                continue
            reached = [d[f"t_full_{e}"]["s"] for d in dr if d[f"t_full_{e}"]]
            if reached:
                print(f"ratio {t['method']} / best DR, {e}: {t[f't_full_{e}']['s'] / min(reached):.3f} "
                      f"(target <= 0.5; the paper: < 0.5)")
            else:
                longest = max(d["total_s"] for d in dr)
                print(f"ratio {t['method']} / best DR, {e}: < {t[f't_full_{e}']['s'] / longest:.3f} "
                      f"(no DR method reached full length in {longest:.0f} s; target <= 0.5)")


def _fmt(v, paper, pct: bool = True) -> str:
    def one(x):
        if x is None or (isinstance(x, float) and not np.isfinite(x)):
            return "-"
        return f"{x:.1f}" if pct else f"{x:d}"
    return f"{one(v):>6} | {one(paper):>6}"


def print_table(rows: list[dict]) -> None:
    head = (f"{'method':<13} {'succ noise':>15} {'succ wind':>15} {'gap noise':>15} {'gap wind':>15} "
            f"{'demos70 noise':>15} {'demos70 wind':>15} {'demos':>6} {'wall s':>8} {'viol.':>5}")
    print("ours | paper (success and expert gap in %, demonstrations to 70 % success; '-' never)")
    print(head)
    print("-" * len(head))
    for r in rows:
        p = PAPER[r["method"]]
        if not r.get("seeds"):
            print(f"{r['method']:<13} failed: {'; '.join(r['errors'])[:200]}")
            continue
        cells = [_fmt(r[f"success_{e}"], p["success"][i]) for i, e in enumerate(ENVS)]
        cells += [_fmt(r[f"gap_{e}"], p["gap"][i]) for i, e in enumerate(ENVS)]
        cells += [_fmt(r[f"demos70_{e}"], p["demos70"][i], pct=False) for i, e in enumerate(ENVS)]
        print(f"{r['method']:<13} " + " ".join(f"{c:>15}" for c in cells)
              + f" {r['demos']:>6d} {r['wall_s']:>8.1f} {r['collect_violations']:>5d}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="tiny", choices=sorted(ROUNDS))
    ap.add_argument("--methods", default=",".join(METHODS), help="comma list (default: all eight)")
    ap.add_argument("--seeds", type=int, default=1, help="seeds per method (paper: 10)")
    ap.add_argument("--first-seed", type=int, default=0, help="train.seed = first … first + seeds - 1")
    ap.add_argument("--rounds", default="", help="BASE,TN rounds (default per profile: tiny 2,2; quick 3,2; paper 15,2)")
    ap.add_argument("--sample-scale", type=float, default=None,
                    help="multiply Tube-NeRF's N_samples (default 0.04 on tiny, 1 otherwise)")
    ap.add_argument("--store", default=None, help="store folder (default: TUBENERF_STORE or artifacts/)")
    ap.add_argument("-j", "--jobs", type=int, default=None, help="parallel stages (passed to run)")
    ap.add_argument("--timeout-s", type=float, default=6 * 3600, help="per sweep")
    ap.add_argument("--json", action="store_true", help="end with one JSON line of the rows")
    args = ap.parse_args()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or args.seeds < 1 or args.first_seed < 0:
        ap.error(f"unknown methods {bad} (use {', '.join(METHODS)}), --seeds < 1 or --first-seed < 0")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    rounds = tuple(int(v) for v in args.rounds.split(",")) if args.rounds else ROUNDS[args.profile]
    scale = args.sample_scale if args.sample_scale is not None else (0.04 if args.profile == "tiny" else 1.0)
    t0 = time.perf_counter()
    runs: dict[tuple[str, int], dict] = {}
    for g in groups(methods, args.profile, seeds, rounds, scale):
        print(f"building {', '.join(g['methods'])} × seeds {g['seeds']} ({' '.join(g['extra'])}) …", flush=True)
        runs.update(run_group(g, args.profile, args.store, args.jobs, args.timeout_s))
    rows = [summarize(m, [runs[(m, s)] for s in seeds]) for m in methods]
    print(f"\nprofile {args.profile}, seed(s) {', '.join(map(str, seeds))}, rounds baselines/Tube-NeRF = {rounds[0]}/{rounds[1]}, "
          f"N_samples × {scale:g}, {time.perf_counter() - t0:.0f} s")
    print_table(rows)
    print_time_ratios(rows)
    if args.json:
        print(json.dumps({"profile": args.profile, "seeds": seeds, "rounds": list(rounds), "sample_scale": scale,
                          "rows": rows, "paper": PAPER, "seconds": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    main()
