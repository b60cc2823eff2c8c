"""The paper's study (Tube-NeRF Sec. VI-A, "Evaluation details"), run by the pipeline: Table II
("analysis at convergence") with the paper's numbers beside ours, and Fig. 4 (episode length against
demonstrations and against training time, 95 % confidence intervals over seeds).

Every method runs rounds (the train stage): K new demonstrations (K = 1 for Tube-NeRF, 10 otherwise;
round 1 is the one demonstration for every method), the student updated, then evaluated 10 times per
environment in the NeRF-camera simulator (``train.score_episodes``, the paper's evaluation). Per round
the train stage logs the demonstrations so far, success, episode length, expert gap and the time so
far (collection + training). The study is one sweep per method of cached variants
(``tubenerf-flow run evaluate -s train.method=M -s train.seed=0,1,… -s train.rounds=R``): stopping
it and starting it again resumes, and more seeds reuse the seeds already built. Then ``show --json``
gives each variant's manifests, and everything below is read from them:

- success, expert gap: the last round's score in the NeRF camera (as the paper), and beside it the
  evaluate stage (``evaluate.camera``, by default the world's own camera, the "real" one);
- demonstrations to 70 %: the first round whose seed-averaged success reaches 70 %;
- safe: no collected rollout left X (the paper's "Safe" column);
- training time, in wall seconds on this machine: round 1's data (the render and randomize stages'
  run times: the tube-guided views for Tube-NeRF) plus the train stage's collection and training
  up to that round; the NeRF (needed by every method: the rounds fly in the NeRF-camera simulator)
  is left out, as in the paper, and reported apart. The train stage's process CPU seconds are in the
  JSON beside. The ratio: Tube-NeRF's time to a full-length episode over the best DR method's.

    python benchmarks/paper_table.py --profile quick --store /somewhere/outside/the/tree \\
        [--methods bc,dagger,…] [--seeds 1] [--tn-seeds 2] [--rounds 7,2] [--set train.score_episodes=3]
        [--out benchmarks/results] [--ray-address HEAD:6379 --parallel 8]

It writes ``paper_table-<profile>.md``, ``paper_table-<profile>.json`` and ``paper_fig4-<profile>.png``
into ``--out``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "benchmarks")]
import recording  # noqa: E402
from tubenerf_flow.imitation.methods import ENVS, METHODS, ImitationError, parse_method  # noqa: E402

PAPER = {  # Table II: success %, expert gap %, demonstrations to 70 % (None: "-"), safe; (noise, noise + wind)
    "bc": {"success": (95.5, 13.0), "gap": (83.1, 21.3), "demos70": (30, None), "safe": True},
    "dagger": {"success": (60.5, 45.5), "gap": (138.6, 43.0), "demos70": (None, None), "safe": False},
    "dr-bc": {"success": (80.0, 46.5), "gap": (72.5, 59.2), "demos70": (20, 90), "safe": True},
    "dr-dagger": {"success": (67.0, 62.0), "gap": (82.2, 59.6), "demos70": (90, None), "safe": False},
    "tn100-bc": {"success": (100.0, 100.0), "gap": (8.3, 9.1), "demos70": (1, 1), "safe": True},
    "tn100-dagger": {"success": (100.0, 100.0), "gap": (14.4, 9.7), "demos70": (1, 1), "safe": True},
    "tn50-bc": {"success": (100.0, 100.0), "gap": (18.4, 11.8), "demos70": (1, 1), "safe": True},
    "tn50-dagger": {"success": (100.0, 100.0), "gap": (15.4, 11.2), "demos70": (1, 1), "safe": True},
}
PAPER_PROTOCOL = {"seeds": 10, "baseline_demos": 150, "tn_demos": 2, "episodes": 10}

ROUNDS = {  # (baselines, Tube-NeRF): round 1 is 1 demonstration, then K a round (10 for the baselines)
    "tiny": (2, 2),
    "quick": (7, 2),    # 61 demonstrations
    "paper": (16, 2),   # 151: the paper evaluates the baselines after 150
}
SAMPLE_SCALE = {"tiny": 0.32}  # tn100 -> tn32 (the tiny profile's own), tn50 -> tn16; 1 elsewhere
NODES = 8  # the cluster the full protocol's cost is projected on (each node a machine like this one)


# ---------------------------------------------------------------- building (the pipeline's CLI)

def cli(args: list[str], store: str | None, timeout_s: float, stream: bool = False) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    if store:
        env["TUBENERF_STORE"] = store
    return subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", *args], stdout=subprocess.PIPE,
                          stderr=None if stream else subprocess.PIPE, text=True, cwd=REPO, env=env, timeout=timeout_s)


def run_name(method: str, scale: float) -> str:
    """The method as run: a Tube-NeRF method at ``scale`` × its N_samples is ``tn<N'>-*`` (the name says
    what is rendered)."""
    m = parse_method(method)
    return f"tn{max(1, round(m.n_samples * scale))}-{m.imitation}" if m.augments and scale != 1 else method


def selection(profile: str, name: str, seeds: list[int], rounds: int, extra: tuple[str, ...] = ()) -> list[str]:
    keys = [*extra, f"train.method={name}", f"train.seed={','.join(map(str, seeds))}", f"train.rounds={rounds}"]
    if rounds == 1 and parse_method(name).augments:
        keys.append("train.score_single_round=true")  # round 1 scored (its time to full length)
    return ["--profile", profile] + [a for kv in keys for a in ("-s", kv)]


NOT_BUILT = "not built yet"


def build_method(method: str, name: str, profile: str, seeds: list[int], rounds: int, store: str | None,
                 run_args: list[str], timeout_s: float, extra: tuple[str, ...] = (), built_only: bool = False) -> list[dict]:
    """Build (or find built) the method's variants, one per seed; returns one record per seed
    (:func:`record`, or ``{"method", "seed", "error"}``). ``built_only``: build nothing, read the
    variants already built (the others' error is :data:`NOT_BUILT`)."""
    failed = []
    if not built_only:
        r = cli(["run", "evaluate", *selection(profile, name, seeds, rounds, extra), "--json", *run_args], store,
                timeout_s, stream=True)
        events = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
        failed = [e for e in events if e.get("status") == "failed"]
        print(f"paper_table: {method}: built {sum(e.get('status') == 'ran' for e in events)} stages", file=sys.stderr,
              flush=True)
    out = []
    for s in seeds:
        sel = selection(profile, name, [s], rounds, extra)
        shown = {st: cli(["show", st, "--json", *sel], store, 300) for st in _graph()}
        if shown["train"].returncode or shown["evaluate"].returncode:
            why = NOT_BUILT if built_only else "; ".join(f"{f['stage']} failed" for f in failed) or \
                shown["train"].stderr.strip() or shown["evaluate"].stderr.strip() or f"run exited {r.returncode}"
            out.append({"method": method, "as": name, "seed": s, "error": why})
            continue
        ms = {st: json.loads(x.stdout.splitlines()[0]) for st, x in shown.items() if not x.returncode}
        out.append(record(method, name, s, ms))
    return out


@functools.cache
def _graph() -> tuple[str, ...]:
    """The stages a variant is built of: evaluate and its upstream, dependencies first."""
    from tubenerf_flow.flow.graph import discover, topo_order

    return tuple(topo_order(discover(REPO), ["evaluate"]))


def record(method: str, name: str, seed: int, ms: dict[str, dict]) -> dict:
    """What the study reads of one variant's manifests (train, evaluate, and render, randomize, nerf;
    every stage's key, wall and CPU seconds for the cost)."""
    train, ev = ms["train"], ms["evaluate"]
    rounds = [{"round": e["round"], "demos": e["demos"], "wall_s": e["wall_s"], "cpu_s": e.get("cpu_s"),
               "collect_violations": e.get("collect_violations", 0), "score": e.get("score", {})}
              for e in train["metrics"]["rounds_log"]]
    results = {x["env"]: {k: x[k] for k in ("success_rate", "expert_gap", "episode_length_mean", "episodes", "steps")}
               for x in ev["metrics"]["results"] if x["env"] in ENVS}
    tp = train["params"]
    return {"method": method, "as": name, "seed": seed, "rounds": rounds,
            "data_s": sum(ms[st]["seconds"] for st in ("render", "randomize") if st in ms),
            "data_cpu_s": _cpu_sum([ms[st] for st in ("render", "randomize") if st in ms]),
            "nerf_s": ms["nerf"]["seconds"] if "nerf" in ms else None, "evaluate": results,
            "evaluate_camera": next((x.get("camera") for x in ev["metrics"]["results"]), None) or ev["params"].get("camera"), "k": train["metrics"].get("demos_per_round"),
            "score_episodes": tp["score_episodes"], "score_steps": tp["score_steps"],
            "stages": {st: {"key": m["key"], "seconds": m["seconds"], "cpu_seconds": m.get("cpu_seconds")}
                       for st, m in ms.items()}}


def _cpu_sum(manifests: list[dict]) -> float | None:
    """The stages' CPU seconds (their manifests' ``cpu_seconds``), None if one has none (built before
    the runner recorded them)."""
    cpu = [m.get("cpu_seconds") for m in manifests]
    return None if any(c is None for c in cpu) else sum(cpu)


# ---------------------------------------------------------------- the study's figures (pure)

def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % confidence interval (Student's t; 0 for one value)."""
    from scipy import stats

    v = [float(x) for x in values if x is not None and math.isfinite(x)]
    if not v:
        return float("nan"), float("nan")
    m = sum(v) / len(v)
    if len(v) < 2:
        return m, 0.0
    sd = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1))
    return m, float(stats.t.ppf(0.975, len(v) - 1) * sd / math.sqrt(len(v)))


def curve(recs: list[dict], env: str) -> list[dict]:
    """Per round (those every seed ran, with a score): demonstrations, episode length, success and
    expert gap (mean and 95 % CI over seeds), and the training time so far (mean over seeds)."""
    out = []
    for i in range(min(len(r["rounds"]) for r in recs)):
        scores = [r["rounds"][i]["score"].get(env) for r in recs]
        if any(s is None for s in scores):
            continue
        length, length_ci = mean_ci([s["episode_length_mean"] for s in scores])
        time_s, time_ci_s = mean_ci([r["data_s"] + r["rounds"][i]["wall_s"] for r in recs])
        cpu = [r["data_cpu_s"] + r["rounds"][i]["cpu_s"] for r in recs
               if r.get("data_cpu_s") is not None and r["rounds"][i].get("cpu_s") is not None]
        out.append({"round": i + 1, "demos": recs[0]["rounds"][i]["demos"], "length": length, "length_ci": length_ci,
                    "success": mean_ci([s["success_rate"] for s in scores])[0],
                    "gap": mean_ci([s.get("expert_gap", float("nan")) for s in scores])[0],
                    "steps": scores[0]["steps"],
                    "time_s": time_s, "time_ci_s": time_ci_s,
                    "cpu_time_s": mean_ci(cpu)[0] if len(cpu) == len(recs) else None,
                    "train_cpu_s": mean_ci([r["rounds"][i]["cpu_s"] for r in recs])[0]})
    return out


def summarize(method: str, recs: list[dict]) -> dict:
    """One row of Table II for ``method`` from its seeds' records."""
    ok = [r for r in recs if "error" not in r]
    row = {"method": method, "as": recs[0]["as"] if recs else method, "seeds": [r["seed"] for r in ok],
           "errors": [f"seed {r['seed']}: {r['error']}" for r in recs if "error" in r]}
    if not ok:
        return row
    row["demos"] = ok[0]["rounds"][-1]["demos"]
    row["collected"] = sum(len(r["rounds"]) - 1 for r in ok) > 0
    row["safe"] = all(e["collect_violations"] == 0 for r in ok for e in r["rounds"]) if row["collected"] else None
    row["nerf_s"] = mean_ci([r["nerf_s"] for r in ok])[0]
    row["time_s"] = mean_ci([r["data_s"] + r["rounds"][-1]["wall_s"] for r in ok])[0]
    row["curves"] = {}
    for env in ENVS:
        c = row["curves"][env] = curve(ok, env)
        last = c[-1] if c and c[-1]["round"] == len(ok[0]["rounds"]) else None
        row[f"success_nerf_{env}"] = 100 * last["success"] if last else None
        row[f"gap_nerf_{env}"] = 100 * last["gap"] if last else None
        ev = [r["evaluate"][env] for r in ok if env in r["evaluate"]]
        row[f"success_eval_{env}"] = 100 * mean_ci([e["success_rate"] for e in ev])[0] if ev else None
        row[f"gap_eval_{env}"] = 100 * mean_ci([e["expert_gap"] for e in ev])[0] if ev else None
        row[f"demos70_{env}"] = next((p["demos"] for p in c if p["success"] >= 0.7 - 1e-9), None)
        full = next((p for p in c if p["length"] >= p["steps"] - 1e-6), None)
        row[f"full_{env}"] = {"time_s": full["time_s"], "cpu_time_s": full["cpu_time_s"], "demos": full["demos"]} \
            if full else None
    first = row["curves"][ENVS[0]]
    row["cpu_time_s"] = first[-1]["cpu_time_s"] if first else None
    return row


def time_ratios(rows: list[dict], basis: str = "time_s") -> list[dict]:
    """Per Tube-NeRF method and environment: its time to a full-length episode over the best DR
    method's. ``basis``: ``time_s``, wall seconds (the paper's), or ``cpu_time_s``, the stages' CPU
    seconds (what a shared or paused machine leaves unchanged); a method without that figure gives no
    ratio. A DR method that has not flown full length would take longer than its whole time so far,
    so ``bound`` says what the ratio is: None, exact; ``"<"``, an upper bound (no DR method got there:
    the best DR time is above the shortest whole time); ``">"``, a lower bound (one got there, but
    another whose whole time is shorter still might, sooner)."""
    ok = [r for r in rows if r.get("seeds")]
    dr = [r for r in ok if parse_method(r["method"]).wind and r.get(basis) is not None]
    out = []
    for t in (r for r in ok if parse_method(r["method"]).augments):
        for env in ENVS:
            if not dr:
                continue
            if not t[f"full_{env}"] or t[f"full_{env}"].get(basis) is None:
                out.append({"method": t["method"], "env": env, "ratio": None, "vs": None, "bound": None})
                continue
            mine = t[f"full_{env}"][basis]
            reached = [(d[f"full_{env}"][basis], d["method"]) for d in dr
                       if d[f"full_{env}"] and d[f"full_{env}"].get(basis) is not None]
            short = [(d[basis], d["method"]) for d in dr if not (d[f"full_{env}"] and d[f"full_{env}"].get(basis) is not None)]
            if reached:
                best, who = min(reached)
                bound = ">" if any(total < best for total, _ in short) else None
            else:
                (best, who), bound = min(short), "<"
            out.append({"method": t["method"], "env": env, "ratio": mine / best, "vs": who, "bound": bound})
    return out


BASES = {"wall_s": ("seconds", "wall_s"), "cpu_s": ("cpu_seconds", "cpu_s")}  # manifest field, rounds_log field


def cost(recs: dict[str, list[dict]], seeds: int = PAPER_PROTOCOL["seeds"], rounds: int = ROUNDS["paper"][0],
         nodes: int = NODES) -> dict:
    """What the study's stages cost, each (stage, key) once (variants share what they have in common),
    and the cost projected for the paper's protocol: ``seeds`` seeds a method, the baselines to
    ``rounds`` rounds. The model: the stages every variant shares (the flight, COLMAP, the NeRF; none
    when there is one variant) once;
    each method's own stages (a stage two methods share counted for the first) the mean of its seeds,
    times ``seeds``; a train stage run for fewer rounds grows by its per-round increments of collection
    and training, a + b × demonstrations (least squares over rounds 2…R: training on the aggregate grows
    with it), plus its per-round rest (the score, the start) as measured. On ``nodes`` machines like
    this one the variants are spread longest first after the shared stages. Both in wall seconds (the
    manifests', stages one after another) and in CPU seconds (the stages' processes)."""
    ok = [r for rs in recs.values() for r in rs if "error" not in r and r.get("stages")]
    if not ok:
        return {}
    seen: dict[tuple[str, str], dict] = {}
    owner: dict[tuple[str, str], tuple[str, int]] = {}
    for r in ok:
        for st, m in r["stages"].items():
            seen.setdefault((st, m["key"]), m)
            owner.setdefault((st, m["key"]), (r["method"], r["seed"]))
    shared = {k for k in seen if all(r["stages"].get(k[0], {}).get("key") == k[1] for r in ok)} if len(ok) > 1 else set()
    out = {"stages": {}, "builds": len(seen), "measured": {}, "projected": {}, "rounds": rounds, "seeds": seeds,
           "nodes": nodes, "shared": sorted({st for st, _ in shared})}
    for (st, _), m in seen.items():
        row = out["stages"].setdefault(st, {"builds": 0, "wall_s": 0.0, "cpu_s": 0.0})
        row["builds"] += 1
        for basis, (field, _) in BASES.items():
            row[basis] += m.get(field) or 0.0
    for basis, (field, log_field) in BASES.items():
        if any(m.get(field) is None for m in seen.values()):
            continue  # built before the runner recorded CPU seconds: no figure on this basis
        out["measured"][basis] = sum(m[field] for m in seen.values())
        head = sum(seen[k][field] for k in shared)
        per_method: dict[str, list[float]] = {}
        for r in ok:
            own = [(st, m) for st, m in r["stages"].items() if owner[st, m["key"]] == (r["method"], r["seed"])
                   and (st, m["key"]) not in shared]
            total = sum(_projected_train(m[field], r["rounds"], log_field, rounds) if st == "train"
                        and not parse_method(r["method"]).augments else m[field] for st, m in own)
            per_method.setdefault(r["method"], []).append(total)
        variants = sorted((sum(v) / len(v) for v in per_method.values() for _ in range(seeds)), reverse=True)
        loads = [0.0] * nodes
        for v in variants:  # longest first, each onto the least loaded node
            loads[loads.index(min(loads))] += v
        out["projected"][basis] = {"one_machine": head + sum(variants), "nodes": head + max(loads),
                                   "shared": head, "per_method": {m: sum(v) / len(v) for m, v in per_method.items()}}
    return out


def _projected_train(manifest_s: float, log: list[dict], field: str, rounds: int) -> float:
    """A baseline's train stage run for ``len(log)`` rounds, grown to ``rounds`` (see :func:`cost`)."""
    done = len(log)
    if done >= rounds or log[-1].get(field) is None:
        return manifest_s
    import numpy as np

    cum = [e[field] for e in log]
    demos, inc = [e["demos"] for e in log[1:]], [cum[i] - cum[i - 1] for i in range(1, done)]
    if len(inc) >= 2:
        b, a = np.polyfit(demos, inc, 1)
    else:
        a, b = (inc[0] if inc else cum[0]), 0.0
    k = (log[-1]["demos"] - log[0]["demos"]) / (done - 1) if done > 1 else 10
    more = sum(max(0.0, a + b * (log[-1]["demos"] + k * j)) for j in range(1, rounds - done + 1))
    rest = (manifest_s - cum[-1]) / done  # the score and the stage's start, per round
    return manifest_s + more + (rounds - done) * max(0.0, rest)


_BOUND_NOTE = {"<": " (no DR method reached full length: the shortest whole time of theirs bounds it)",
               ">": " (a DR method short of full length, its whole time shorter still, might yet get there first)"}


def _f(x, fmt: str = "{:.1f}") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def _yes(x) -> str:
    return "-" if x is None else ("yes" if x else "no")


def protocol_lines(protocol: dict) -> list[str]:
    """Where ours differs from the paper's protocol, one line each."""
    p, lines = protocol, []
    for group, seeds in p["seeds"].items():
        if len(seeds) != PAPER_PROTOCOL["seeds"]:
            lines.append(f"seeds ({group}): {len(seeds)} ({', '.join(map(str, seeds))}); the paper: {PAPER_PROTOCOL['seeds']}")
    after = [f"{g} after {p['demos'][g]} demonstrations (the paper: {paper})" for g, paper in
             (("the baselines", 150), ("Tube-NeRF", 2)) if p["demos"].get(g) is not None]
    lines.append(f"evaluated {' and '.join(after)}; round 1 is the one demonstration for every method, then K a "
                 f"round ({p['k']})")
    if p["score_episodes"] != PAPER_PROTOCOL["episodes"]:
        lines.append(f"evaluation episodes per environment and round: {p['score_episodes']} (the paper: 10)")
    lines.append(f"'NeRF cam': the per-round evaluation in the NeRF-camera simulator, as the paper's; 'eval cam': the "
                 f"evaluate stage beside it, camera {p['evaluate_camera']} ({p['evaluate_episodes']} episodes per "
                 "environment; the paper has no such column)")
    if p.get("set"):
        lines.append(f"settings of every variant: {', '.join(p['set'])}")
    if p.get("not_built"):
        lines.append(f"**a partial table** (`--built-only`, the study not finished): not built yet: {', '.join(p['not_built'])}")
    if p["sample_scale"] != 1 and p["run_as"]:
        lines.append(f"Tube-NeRF's N_samples × {p['sample_scale']:g} (run as {', '.join(p['run_as'])})")
    steps = f"episodes of {p['score_steps']} steps (the paper: 300), " if p["score_steps"] != 300 else ""
    lines.append(f"profile {p['profile']}: {steps}the profile's student and training settings (the paper's: "
                 "SqueezeNet 1.1 at 128×96, batch 32, lr 1e-3, <= 50 epochs: the paper profile)")
    load = f", load average (1 min) {p['load'][0]} at the start and {p['load'][1]} at the end" if p.get("load") else ""
    lines.append(f"times: wall seconds on {p['machine']}{load} (the paper: an RTX 3090); the NeRF, "
                 f"{_f(p['nerf_s'], '{:.0f}')} s, is left out as in the paper; the ratios also in CPU seconds "
                 "(the stages' processes: what other work beside the study, or a pause of it, leaves unchanged), "
                 "where the manifests have them")
    return lines


def markdown(rows: list[dict], ratios: list[dict], protocol: dict, fig_name: str, ratios_cpu: list[dict] = ()) -> str:
    env_names = {"noise": "noise", "noise+wind": "noise + wind"}
    out = [f"# Table II (Tube-NeRF, Sec. VI-A): analysis at convergence, ours beside the paper's",
           "", f"Commit {protocol['commit']}, {protocol['date']}, {protocol['machine']}; "
           f"`{protocol['command']}`.", "", "Where our protocol differs from the paper's:", ""]
    out += [f"- {line}" for line in protocol_lines(protocol)]
    head = ["method", "safe (paper)"]
    for what in ("success %", "expert gap %"):
        for env in ENVS:
            head.append(f"{what} {env_names[env]}: paper / NeRF cam / eval cam")
    head += [f"demos to 70 % {env_names[e]}: paper / ours" for e in ENVS] + ["demos", "time s"]
    out += ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        p = PAPER.get(r["method"])
        name = r["method"] + (f" (as {r['as']})" if r["as"] != r["method"] else "")
        if not r.get("seeds"):
            why = NOT_BUILT if all(e.endswith(NOT_BUILT) for e in r["errors"]) else f"failed: {'; '.join(r['errors'])[:300]}"
            out.append(f"| {name} | {why} |" + " |" * (len(head) - 2))
            continue
        cells = [name, f"{_yes(r['safe'])} ({_yes(p['safe']) if p else '-'})"]
        for what, key in (("success", "success"), ("gap", "gap")):
            for i, env in enumerate(ENVS):
                cells.append(f"{_f(p[what][i]) if p else '-'} / {_f(r[f'{key}_nerf_{env}'])} / {_f(r[f'{key}_eval_{env}'])}")
        for i, env in enumerate(ENVS):
            cells.append(f"{_f(p['demos70'][i], '{:d}') if p else '-'} / {_f(r[f'demos70_{env}'], '{:d}')}")
        cells += [str(r["demos"]), _f(r["time_s"], "{:.0f}")]
        out.append("| " + " | ".join(cells) + " |")
    out += ["", "Time to a full-length episode (seed-averaged episode length = the episode's steps), s "
            "(demonstrations); '-': not within the rounds run:", "",
            "| method | " + " | ".join(env_names[e] for e in ENVS) + " |", "|---|" + "---|" * len(ENVS)]
    for r in (r for r in rows if r.get("seeds")):
        out.append(f"| {r['method']} | " + " | ".join(
            f"{r[f'full_{e}']['time_s']:.0f} ({r[f'full_{e}']['demos']})" if r[f"full_{e}"] else "-" for e in ENVS) + " |")
    out += [""] + [f"- {x['method']} / best DR ({x['vs']}), {env_names[x['env']]}: {x['bound'] + ' ' if x['bound'] else ''}"
                   f"{x['ratio']:.3f}{_BOUND_NOTE.get(x['bound'], '')}"
                   + " (the paper: < 0.5)" if x["ratio"] is not None else
                   f"- {x['method']}, {env_names[x['env']]}: no full-length episode within the rounds run, so no ratio"
                   for x in ratios]
    out += [f"- {x['method']} / best DR ({x['vs']}), {env_names[x['env']]}, in CPU seconds (the stages' processes, "
            f"which a shared or paused machine does not inflate): {x['bound'] + ' ' if x['bound'] else ''}{x['ratio']:.3f}"
            for x in ratios_cpu if x["ratio"] is not None]
    out += ["", f"Fig. 4: [{fig_name}]({fig_name}) (episode length against demonstrations and against training time, "
            "95 % confidence intervals over seeds)."]
    out += cost_lines(protocol.get("cost") or {})
    return "\n".join(out) + "\n"


def _h(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h"


def cost_lines(c: dict) -> list[str]:
    """The cost section of the Markdown: measured per stage, then projected (:func:`cost`)."""
    if not c:
        return []
    out = ["", "## What it cost", "", f"{c['builds']} stage builds, each once (the variants share the rest); "
           f"shared by every variant: {', '.join(c['shared']) or 'none'}. Wall seconds are the manifests' (the stages "
           "one after another; work beside the study inflates them), CPU seconds the stages' processes.", "",
           "| stage | builds | wall s | CPU s |", "|---|---|---|---|"]
    out += [f"| {st} | {x['builds']} | {x['wall_s']:.0f} | {x['cpu_s']:.0f} |" for st, x in c["stages"].items()]
    m = c["measured"]
    out.append(f"| all | {c['builds']} | {m.get('wall_s', 0):.0f} ({_h(m.get('wall_s', 0))}) | "
               + (f"{m['cpu_s']:.0f} ({_h(m['cpu_s'])}) |" if "cpu_s" in m else "- |"))
    p = c["projected"]
    if not p:
        return out
    out += ["", f"Projected for the paper's protocol ({c['seeds']} seeds a method, the baselines to {c['rounds']} "
            f"rounds, {1 + 10 * (c['rounds'] - 1)} demonstrations, Tube-NeRF as run): the shared stages once; each "
            "method's own stages the mean of its seeds, times the seeds; a baseline's train stage grown by its "
            "per-round collection and training, fitted as a + b × demonstrations over the rounds run, plus its "
            f"per-round score; on {c['nodes']} nodes like this machine the variants spread longest first after "
            "the shared stages (the cluster sweep of README \"At scale\"). Methods not run are not in it.", "",
            "| basis | shared stages | one machine | " + f"{c['nodes']} nodes |", "|---|---|---|---|"]
    for basis, name in (("wall_s", "wall"), ("cpu_s", "CPU")):
        if basis in p:
            x = p[basis]
            out.append(f"| {name} | {_h(x['shared'])} | {_h(x['one_machine'])} | {_h(x['nodes'])} |")
    per = p.get("cpu_s") or p.get("wall_s")
    out += ["", "Per variant (one seed, the paper's rounds), " + ("CPU" if "cpu_s" in p else "wall") + ": "
            + ", ".join(f"{meth} {_h(v)}" for meth, v in per["per_method"].items()) + "."]
    return out


def figure(rows: list[dict], path: Path) -> None:
    """Fig. 4: per environment, episode length against demonstrations and against training time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(ENVS), 2, figsize=(11, 4 * len(ENVS)), squeeze=False)
    for r in (r for r in rows if r.get("seeds")):
        for i, env in enumerate(ENVS):
            c = r["curves"][env]
            if not c:
                continue
            y = [p["length"] for p in c]  # the band clipped to what an episode can be: 0 … its steps
            lo = [max(0.0, p["length"] - p["length_ci"]) for p in c]
            hi = [min(p["steps"], p["length"] + p["length_ci"]) for p in c]
            for ax, x in ((axes[i][0], [p["demos"] for p in c]), (axes[i][1], [p["time_s"] for p in c])):
                (line,) = ax.plot(x, y, marker="o", label=r["method"])
                ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2)
    for i, env in enumerate(ENVS):
        for j, xlabel in enumerate(("demonstrations", "training time (s, wall; NeRF excluded)")):
            ax = axes[i][j]
            ax.set_xlabel(xlabel)
            ax.set_ylabel(f"episode length ({env})")
            ax.set_ylim(bottom=0)
            ax.grid(alpha=0.3)
        axes[i][1].set_xscale("log")
    axes[0][0].legend(fontsize=8)
    fig.suptitle("Episode length (mean, 95 % CI over seeds) vs demonstrations and vs training time")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_results(recs: dict[str, list[dict]], protocol: dict, out: Path) -> dict:
    """Table II (Markdown and JSON) and Fig. 4 (PNG) of the records, into ``out``; returns the JSON."""
    rows = [summarize(m, rs) for m, rs in recs.items()]
    ratios, ratios_cpu = time_ratios(rows), time_ratios(rows, "cpu_time_s")
    nerf = [r["nerf_s"] for r in rows if r.get("seeds") and r["nerf_s"] is not None and math.isfinite(r["nerf_s"])]
    protocol = dict(protocol, nerf_s=max(nerf) if nerf else None, cost=cost(recs))
    out.mkdir(parents=True, exist_ok=True)
    fig_name = f"paper_fig4-{protocol['profile']}.png"
    figure(rows, out / fig_name)
    (out / f"paper_table-{protocol['profile']}.md").write_text(markdown(rows, ratios, protocol, fig_name, ratios_cpu))
    doc = {"protocol": protocol, "paper": PAPER, "paper_protocol": PAPER_PROTOCOL, "rows": rows, "ratios": ratios,
           "ratios_cpu": ratios_cpu, "records": recs}
    (out / f"paper_table-{protocol['profile']}.json").write_text(json.dumps(_clean(doc), indent=1, allow_nan=False))
    return doc


def _clean(x):
    """NaN as null (JSON has no NaN)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clean(v) for v in x]
    return x


# ---------------------------------------------------------------- the command

def _commit() -> str:
    def git(*a):
        return subprocess.run(["git", *a], capture_output=True, text=True, cwd=REPO).stdout.strip()

    head = git("rev-parse", "--short", "HEAD") or "unknown"
    return head + (" with local changes" if git("status", "--porcelain", "--untracked-files=no") else "")


def _by_k(recs: list[dict]) -> dict[int, list[str]]:
    """{K: methods} of the records that collected rounds."""
    out: dict[int, list[str]] = {}
    for x in recs:
        if len(x["rounds"]) > 1 and x["method"] not in out.setdefault(x["k"], []):
            out[x["k"]].append(x["method"])
    return {k: ms for k, ms in out.items() if ms}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    ap.add_argument("--profile", default="quick", choices=sorted(ROUNDS))
    ap.add_argument("--methods", default=",".join(METHODS), help="comma list (default: the eight of Table II)")
    ap.add_argument("--seeds", type=int, default=1, help="seeds per baseline (the paper: 10)")
    ap.add_argument("--tn-seeds", type=int, default=None, help="seeds per Tube-NeRF method (default: --seeds)")
    ap.add_argument("--first-seed", type=int, default=0, help="train.seed = first, first + 1, …")
    ap.add_argument("--rounds", default="", help="BASE,TN rounds (default per profile: tiny 2,2; quick 7,2; paper 16,2)")
    ap.add_argument("--sample-scale", type=float, default=None, help="× Tube-NeRF's N_samples (default 0.32 on tiny, else 1)")
    ap.add_argument("--store", default=None, help="the store (default: TUBENERF_STORE or artifacts/); keep a long study's "
                                                  "outside the work tree, so that a later run resumes it")
    ap.add_argument("--out", default=str(recording.DIR), help="results folder (default: benchmarks/results/)")
    ap.add_argument("-j", "--jobs", type=int, default=None, help="parallel stages (passed to run)")
    ap.add_argument("--ray-address", default=None, metavar="ADDR", help="build on the Ray cluster at ADDR (passed to run)")
    ap.add_argument("--set", action="append", default=[], metavar="STAGE.KEY=VALUE",
                    help="another setting of every variant (passed as -s; e.g. train.score_episodes=3), stated in the header")
    ap.add_argument("--parallel", type=int, default=1, help="methods built at once (their sweeps share the store's "
                                                             "locks; more than 1 pays on a cluster)")
    ap.add_argument("--timeout-s", type=float, default=24 * 3600, help="per method")
    ap.add_argument("--built-only", action="store_true", help="build nothing: the table of the variants already built "
                                                               "(a study that is still running, or was stopped)")
    args = ap.parse_args(argv)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    try:
        [parse_method(m) for m in methods]
        rounds = tuple(int(v) for v in args.rounds.split(",")) if args.rounds else ROUNDS[args.profile]
        if len(rounds) != 2 or min(rounds) < 1 or args.seeds < 1 or (args.tn_seeds or 1) < 1 or args.first_seed < 0:
            raise ValueError("--rounds BASE,TN >= 1, --seeds and --tn-seeds >= 1, --first-seed >= 0")
        bad = [kv for kv in args.set if "=" not in kv or kv.split("=")[0] in ("train.method", "train.seed", "train.rounds")
               or "," in kv]
        if bad:
            raise ValueError(f"--set {bad[0]}: give STAGE.KEY=VALUE, one value, not train.method, seed or rounds "
                             "(the study sets those)")
    except (ImitationError, ValueError) as e:
        print(f"paper_table: {e}", file=sys.stderr)
        return 2
    scale = args.sample_scale if args.sample_scale is not None else SAMPLE_SCALE.get(args.profile, 1.0)
    seeds = {"baselines": list(range(args.first_seed, args.first_seed + args.seeds)),
             "tube-nerf": list(range(args.first_seed, args.first_seed + (args.tn_seeds or args.seeds)))}
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    run_args = (["-j", str(args.jobs)] if args.jobs else []) + (["--ray-address", args.ray_address] if args.ray_address else [])

    def build(m: str) -> list[dict]:
        tn = parse_method(m).augments
        name, r = run_name(m, scale), rounds[1] if tn else rounds[0]
        group = seeds["tube-nerf" if tn else "baselines"]
        print(f"paper_table: {m}{f' (as {name})' if name != m else ''}, seeds {group}, {r} rounds …", file=sys.stderr, flush=True)
        return build_method(m, name, args.profile, group, r, args.store, run_args, args.timeout_s, tuple(args.set),
                            args.built_only)

    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max(1, args.parallel)) as pool:
        recs = dict(zip(methods, pool.map(build, methods)))
    ok = [x for rs in recs.values() for x in rs if "error" not in x]
    used = {g: s for g, s in seeds.items() if any(parse_method(m).augments == (g == "tube-nerf") for m in methods)}
    demos = {g: next((x["rounds"][-1]["demos"] for x in ok if parse_method(x["method"]).augments == (g == "Tube-NeRF")), None)
             for g in ("the baselines", "Tube-NeRF")}
    protocol = {"profile": args.profile, "seeds": used, "rounds": list(rounds), "demos": demos,
                "k": "; ".join(f"K = {k} for {', '.join(ms)}" for k, ms in _by_k(ok).items()) or "none collected",
                "score_episodes": ok[0]["score_episodes"] if ok else None,
                "score_steps": next((x["rounds"][0]["score"][e]["steps"] for x in ok for e in ENVS
                                     if e in x["rounds"][0]["score"]), None),
                "evaluate_camera": ok[0]["evaluate_camera"] if ok else None,
                "evaluate_episodes": ok[0]["evaluate"][ENVS[0]]["episodes"] if ok and ENVS[0] in ok[0]["evaluate"] else None,
                "not_built": [f"{x['method']} seed {x['seed']}" for rs in recs.values() for x in rs
                              if x.get("error") == NOT_BUILT],
                "sample_scale": scale, "set": list(args.set), "run_as": sorted({x["as"] for x in ok if x["as"] != x["method"]}),
                "commit": _commit(), "machine": recording.machine(),
                "load": [round(load0, 2), round(os.getloadavg()[0], 2)], "date": time.strftime("%Y-%m-%d", time.gmtime()),
                "command": "python benchmarks/paper_table.py " + " ".join("DIR" if os.path.isabs(a) else a for a in
                                                                         (argv if argv is not None else sys.argv[1:])),
                "seconds": round(time.perf_counter() - t0, 1)}
    doc = write_results(recs, protocol, Path(args.out))
    print(Path(args.out, f"paper_table-{args.profile}.md").read_text())
    failed = [e for r in doc["rows"] for e in r.get("errors", []) if not e.endswith(NOT_BUILT)]
    return 0 if not failed and (args.built_only or all(r.get("seeds") for r in doc["rows"])) else 1


if __name__ == "__main__":
    sys.exit(main())
