"""Student inference and training speed on 2 CPU threads, beside the expert's MPC step.

Inference at batch 1 (mean / sd / min / max ms over --calls calls after --warmup calls) for:
PyTorch eager (SqueezeNet-BN at the paper's 128x96, and the small 5-layer CNN at 64x48), the
same models through ONNX Runtime (intra_op_num_threads=2, uint8 image in; ``onnxruntime`` is the
folded deployment graph that ``train`` writes, ``onnx_unfolded`` the module exported as written,
the baseline; ``onnx_sq11_ref`` is SqueezeNet 1.1 as torchvision builds it, 1000-class head
included, at 128x96, float input, timed before and after the student and averaged: the issue
measured it at 0.5 ms, which gives this machine's speed against that one), and the expert's
step (``control.Expert.act``: RTMPC solve, OSQP warm-started, ancillary law, observer) over a
300-step closed loop on T1 with the linear model and sensing noise. Training throughput
(images/s) is forward + backward + Adam at batch 32. Target: ONNX <= 0.75 ms for the paper-size student. The last line is JSON with --json.

    python benchmarks/policy.py [--calls 300] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tubenerf_flow.policy.export import OnnxPolicy, cpu_session, export_onnx, random_inputs  # noqa: E402
from tubenerf_flow.policy.net import Student, StudentConfig  # noqa: E402

TARGET_ONNX_PAPER_MS = 0.75
NETS = {"squeezenet_128x96": StudentConfig(arch="squeezenet", image_hw=(96, 128)),
        "small_64x48": StudentConfig(arch="small", image_hw=(48, 64))}


def timed_ms(fn: Callable[[], object], calls: int, warmup: int) -> dict:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        ts.append(1e3 * (time.perf_counter() - t0))
    return summary(ts)


def summary(ts_ms: list[float]) -> dict:
    return {"mean_ms": round(statistics.fmean(ts_ms), 4), "sd_ms": round(statistics.stdev(ts_ms), 4),
            "median_ms": round(statistics.median(ts_ms), 4),
            "min_ms": round(min(ts_ms), 4), "max_ms": round(max(ts_ms), 4), "n": len(ts_ms)}


class _Fire(torch.nn.Module):
    def __init__(self, c_in: int, squeeze: int, e1: int, e3: int):
        super().__init__()
        self.s = torch.nn.Conv2d(c_in, squeeze, 1)
        self.e1, self.e3 = torch.nn.Conv2d(squeeze, e1, 1), torch.nn.Conv2d(squeeze, e3, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.relu(self.s(x))
        return torch.cat([torch.relu(self.e1(x)), torch.relu(self.e3(x))], 1)


def squeezenet11_reference() -> torch.nn.Module:
    """torchvision's squeezenet1_1 (no BatchNorm, 1000-class conv head, average pool), written out."""
    pool = lambda: torch.nn.MaxPool2d(3, 2, ceil_mode=True)  # noqa: E731
    return torch.nn.Sequential(
        torch.nn.Conv2d(3, 64, 3, 2), torch.nn.ReLU(), pool(), _Fire(64, 16, 64, 64), _Fire(128, 16, 64, 64), pool(),
        _Fire(128, 32, 128, 128), _Fire(256, 32, 128, 128), pool(), _Fire(256, 48, 192, 192),
        _Fire(384, 48, 192, 192), _Fire(384, 64, 256, 256), _Fire(512, 64, 256, 256),
        torch.nn.Conv2d(512, 1000, 1), torch.nn.ReLU(), torch.nn.AdaptiveAvgPool2d(1), torch.nn.Flatten()).eval()


def reference_session(cfg: StudentConfig, tmp: Path) -> Callable[[], object]:
    x = torch.rand(1, 3, *cfg.image_hw)
    path = tmp / "squeezenet11_reference.onnx"
    torch.onnx.export(squeezenet11_reference(), (x,), str(path), opset_version=17, dynamo=False)
    sess = cpu_session(path, threads=2)  # the student's session options
    feed = {sess.get_inputs()[0].name: x.numpy()}
    return lambda: sess.run(None, feed)


def eager_and_onnx(name: str, cfg: StudentConfig, tmp: Path, calls: int, warmup: int) -> dict:
    torch.manual_seed(0)
    model = Student(cfg).eval()
    inp = random_inputs(cfg, 1, seed=0)
    img = torch.from_numpy(inp["image"]).permute(0, 3, 1, 2).float() / 255
    xd, oo = torch.from_numpy(inp["x_des"]), torch.from_numpy(inp["o_other"])

    def eager() -> None:
        with torch.inference_mode():
            model(img, xd, oo)

    path, plain = tmp / f"{name}.onnx", tmp / f"{name}_unfolded.onnx"
    diff = export_onnx(model, path)
    export_onnx(model, plain, fold=False)
    policy, unfolded = OnnxPolicy(path, threads=2), OnnxPolicy(plain, threads=2)
    out = {"torch_eager": timed_ms(eager, calls, warmup)}
    ref = reference_session(cfg, tmp) if cfg.arch == "squeezenet" else None
    before = timed_ms(ref, calls, warmup) if ref else None
    out["onnx_unfolded"] = timed_ms(lambda: unfolded.run_batch(**inp), calls, warmup)
    out["onnxruntime"] = timed_ms(lambda: policy.run_batch(**inp), calls, warmup)
    if ref:  # timed before and after the student, so that a drift of the machine's speed cancels
        after = timed_ms(ref, calls, warmup)
        out["onnx_sq11_ref"] = {k: round((before[k] + after[k]) / 2, 4) for k in before}
    return {**out, "onnx_max_abs_diff": diff, "params": sum(p.numel() for p in model.parameters())}


def train_throughput(cfg: StudentConfig, steps: int, batch: int = 32) -> float:
    torch.manual_seed(0)
    model = Student(cfg).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    inp = random_inputs(cfg, batch, seed=0)
    img_u8 = torch.from_numpy(inp["image"])
    xd, oo = torch.from_numpy(inp["x_des"]), torch.from_numpy(inp["o_other"])
    u_t, x_t = torch.randn(batch, 3), torch.randn(batch, 8)

    def step() -> None:
        img = img_u8.permute(0, 3, 1, 2).float() / 255
        u, x = model.forward_normalized(img, xd, oo)
        loss = torch.nn.functional.mse_loss(u, u_t) + torch.nn.functional.mse_loss(x, x_t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(3):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return round(steps * batch / (time.perf_counter() - t0), 1)


def mpc_loop(steps: int = 300, seed: int = 0) -> dict | str:
    """The expert's step (``Expert.act``: RTMPC solve, ancillary law, observer update) over a
    closed loop on T1 with the linear model and the paper's Gaussian sensing noise (3 sigma = V)."""
    try:
        from tubenerf_flow.control.expert import Expert
        from tubenerf_flow.control.rtmpc import MPCConfig
        from tubenerf_flow.control.trajectories import extend_reference, reference
        from tubenerf_flow.control.tube import TubeConfig, design_tube
    except ImportError as e:
        return f"skipped: tubenerf_flow.control has no Expert yet ({e})"
    tube_cfg = TubeConfig()
    design = design_tube(tube_cfg)
    ref = reference("T1", x_bar=design.x_bar)
    expert = Expert(design, extend_reference(ref, MPCConfig().horizon))
    rng = np.random.default_rng(seed)
    sigma = np.asarray(tube_cfg.v_3sigma) / 3.0
    x = ref[0].copy()
    expert.reset(x + rng.normal(0.0, sigma))
    ts = []
    for t in range(min(steps, expert.n_steps + 1)):
        o_bar = x + rng.normal(0.0, sigma)
        t0 = time.perf_counter()
        step = expert.act(t, o_bar)
        ts.append(1e3 * (time.perf_counter() - t0))
        x = design.a @ x + design.b @ step.u
    return summary(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=30)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.calls < 200:
        ap.error("--calls must be >= 200")
    torch.set_num_threads(2)
    result: dict = {"threads": 2, "batch": 1, "loadavg_1min_before": round(os.getloadavg()[0], 2)}
    with tempfile.TemporaryDirectory() as tmp:
        for name, cfg in NETS.items():
            result[name] = eager_and_onnx(name, cfg, Path(tmp), args.calls, args.warmup)
    result["mpc_step"] = mpc_loop()
    result["train_images_per_s"] = {"squeezenet_128x96": train_throughput(NETS["squeezenet_128x96"], 15),
                                    "small_64x48": train_throughput(NETS["small_64x48"], 60)}
    print(f"{'model':<20} {'runtime':<12} {'mean ms':>8} {'sd':>7} {'median':>7} {'min':>7} {'max':>7}")
    for name in NETS:
        for rt in ("torch_eager", "onnx_unfolded", "onnxruntime", "onnx_sq11_ref"):
            if rt not in result[name]:
                continue
            s = result[name][rt]
            print(f"{name:<20} {rt:<12} {s['mean_ms']:8.3f} {s['sd_ms']:7.3f} {s['median_ms']:7.3f} "
                  f"{s['min_ms']:7.3f} {s['max_ms']:7.3f}")
    mpc = result["mpc_step"]
    if isinstance(mpc, dict):
        print(f"{'expert step':<20} {'osqp':<12} {mpc['mean_ms']:8.3f} {mpc['sd_ms']:7.3f} "
              f"{mpc['median_ms']:7.3f} {mpc['min_ms']:7.3f} {mpc['max_ms']:7.3f}  ({mpc['n']} steps)")
    else:
        print(f"expert step: {mpc}")
    paper = result["squeezenet_128x96"]["onnxruntime"]["mean_ms"]
    ratios = {f"{n}_eager_over_onnx": round(result[n]["torch_eager"]["mean_ms"] / result[n]["onnxruntime"]["mean_ms"], 2)
              for n in NETS}
    ratios.update({f"{n}_unfolded_over_folded": round(result[n]["onnx_unfolded"]["mean_ms"]
                                                      / result[n]["onnxruntime"]["mean_ms"], 2) for n in NETS})
    ref = result["squeezenet_128x96"]["onnx_sq11_ref"]["mean_ms"]
    ratios["squeezenet_over_sq11_reference"] = round(paper / ref, 2)
    ratios["squeezenet_over_small_onnx"] = round(paper / result["small_64x48"]["onnxruntime"]["mean_ms"], 2)
    if isinstance(mpc, dict):
        ratios["mpc_over_squeezenet_onnx"] = round(mpc["mean_ms"] / paper, 2)
        ratios["mpc_over_small_onnx"] = round(mpc["mean_ms"] / result["small_64x48"]["onnxruntime"]["mean_ms"], 2)
    result["ratios"] = ratios
    for k, v in ratios.items():
        print(f"ratio {k:<32} {v:8.2f}x")
    tr = result["train_images_per_s"]
    print(f"training, batch 32: squeezenet_128x96 {tr['squeezenet_128x96']:.0f} images/s, "
          f"small_64x48 {tr['small_64x48']:.0f} images/s")
    result["loadavg_1min_after"] = round(os.getloadavg()[0], 2)
    print(f"load average (1 min) before {result['loadavg_1min_before']}, after {result['loadavg_1min_after']} "
          f"on {os.cpu_count()} cores: other processes share these CPUs")
    ok = paper <= TARGET_ONNX_PAPER_MS
    result["target_onnx_paper_ms"] = TARGET_ONNX_PAPER_MS
    result["target_met"] = ok
    print(f"target: paper-size student ONNX {paper:.3f} ms <= {TARGET_ONNX_PAPER_MS} ms: {'ok' if ok else 'MISSED'}")
    print(f"scale: the reference SqueezeNet 1.1 takes {ref:.3f} ms here (the issue measured 0.5 ms); at the issue's "
          f"speed the student would take {0.5 * paper / ref:.3f} ms")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    import recording
    sys.exit(recording.record("policy", main))
