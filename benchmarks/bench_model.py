"""Network speed on this machine: forward latency, training throughput, and the matmul rate they
are compared against, all measured in the same run.

    python -m benchmarks.bench_model [--quick] [--json] [--threads N] [--cpu-time]

On a machine shared with other work, ``--threads 1 --cpu-time`` gives per-core figures that the
other processes do not distort (wall-clock numbers there can be several times too slow).

``run(quick)`` returns one dict per measurement (``kind`` = ``matmul``, ``forward``, ``train``,
``fold`` (the network unfolded and with its batch norms folded, as ``Predictor`` runs it, timed in
turn), ``elementwise``, ``target`` or ``info``). FLOPs count 2 per multiply-accumulate
(:func:`kosnet.model.count_flops`), so the achieved GFLOP/s of a network and of a matmul compare
directly. Targets (issue 12): each config's achieved rate at 400x400 is at least 30% of the fp32
matmul rate, and bf16 is at least 3x faster than fp32 for the network that runs at 400x400, the
``paper`` config (its input size; ``small`` runs at 128x128). The ``small`` config's bf16 speed-up
at 400x400 is reported as an ``info`` row beside the ``elementwise`` rows that explain it: its
16-32-channel full-resolution layers are memory-bound, and an in-place ReLU over such a tensor is
slower in bf16 than in fp32 on these CPUs, so its non-convolution work does not speed up.

On a CPU that only emulates bf16 (no AVX512-BF16 / AMX: ``kosnet.model.precision.native_bf16``),
bf16 trains about 10x and multiplies about 100x slower than fp32, and a paper-config bf16 pass at
400x400 would take minutes: there the bf16 rows are kept to the ``small`` config at 128x128, and an
``info`` row gives the bf16 matmul rate as a fraction of fp32's in place of the 3x target, which holds
only where bf16 is native.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import time
from collections.abc import Callable

import torch

from kosnet.model import build, count_flops, fold_batchnorm
from kosnet.model.precision import native_bf16
from kosnet.train.loss import belief_loss

__all__ = ["run", "matmul_gflops"]


Clock = Callable[[], float]


def _timeit(fn: Callable[[], object], reps: int, clock: Clock, warmup: int = 1) -> float:
    """Median time of ``fn`` in seconds on ``clock``, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(reps):
        t = clock()
        fn()
        times.append(clock() - t)
    return statistics.median(times)


_GFLOPS: dict[tuple[str, str, int], float] = {}


def _gflops(net: torch.nn.Module, config: str, arch: str, size: int) -> float:
    """Forward GFLOPs per image, counted once per (config, arch, size)."""
    key = (config, arch, size)
    if key not in _GFLOPS:
        _GFLOPS[key] = count_flops(net, (size, size)) / 1e9
    return _GFLOPS[key]


def matmul_gflops(
    dtype: torch.dtype, n: int = 2048, reps: int = 5, clock: Clock = time.perf_counter
) -> float:
    """Achieved GFLOP/s of an n x n x n matmul in ``dtype`` (2 n^3 FLOPs), median of ``reps``."""
    a = torch.randn(n, n).to(dtype)
    b = torch.randn(n, n).to(dtype)
    return 2 * n**3 / _timeit(lambda: a @ b, reps, clock) / 1e9


def _elementwise(reps: int, clock: Clock) -> list[dict]:
    """In-place ReLU (what ``nn.ReLU(inplace=True)`` runs) over the small config's first feature map
    at 400x400, (1, 16, 400, 400) channels_last, in fp32 and bf16."""
    rows = []
    for precision, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        x = torch.randn(1, 16, 400, 400).to(dtype).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            seconds = _timeit(lambda x=x: torch.relu_(x), reps, clock, warmup=3)
        rows.append(
            {
                "kind": "elementwise",
                "op": "relu_",
                "precision": precision,
                "shape": "1x16x400x400 NHWC",
                "latency_ms": 1e3 * seconds,
                "gb_per_s": 2 * x.numel() * x.element_size() / seconds / 1e9,
            }
        )
    return rows


def _context(precision: str):
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")


def _forward(
    config: str,
    arch: str,
    size: int,
    precision: str,
    channels_last: bool,
    reps: int,
    clock: Clock,
) -> dict:
    torch.manual_seed(0)
    net = build(arch, config).eval()
    gflops = _gflops(net, config, arch, size)
    if channels_last:
        net = net.to(memory_format=torch.channels_last)
    image = torch.rand(1, 3, size, size)

    def step():
        with torch.inference_mode(), _context(precision):
            net(image)

    seconds = _timeit(step, reps, clock)
    return {
        "kind": "forward",
        "config": config,
        "arch": arch,
        "size": size,
        "precision": precision,
        "channels_last": channels_last,
        "batch": 1,
        "latency_ms": 1e3 * seconds,
        "gflops": gflops,
        "achieved_gflops_per_s": gflops / seconds,
    }


def _fold_ab(config: str, arch: str, size: int, precision: str, reps: int, clock: Clock) -> dict:
    """Batch-1 forward (channels_last) of one network unfolded and with its batch norms folded
    (:func:`kosnet.model.fold_batchnorm`, what ``Predictor`` runs), timed call by call in turn."""
    torch.manual_seed(0)
    net = build(arch, config).eval().to(memory_format=torch.channels_last)
    folded = fold_batchnorm(copy.deepcopy(net)).to(memory_format=torch.channels_last)
    image = torch.rand(1, 3, size, size)
    times: dict[str, list[float]] = {"unfolded": [], "folded": []}
    with torch.inference_mode(), _context(precision):
        for _ in range(2):
            net(image)
            folded(image)
        for _ in range(reps):
            for name, model in (("unfolded", net), ("folded", folded)):
                t = clock()
                model(image)
                times[name].append(clock() - t)
    unfolded_ms, folded_ms = (1e3 * statistics.median(times[k]) for k in ("unfolded", "folded"))
    return {
        "kind": "fold",
        "config": config,
        "arch": arch,
        "size": size,
        "precision": precision,
        "unfolded_ms": unfolded_ms,
        "folded_ms": folded_ms,
        "speedup": unfolded_ms / folded_ms,
    }


def _train(
    config: str,
    arch: str,
    size: int,
    precision: str,
    channels_last: bool,
    batch: int,
    reps: int,
    clock: Clock,
) -> dict:
    torch.manual_seed(0)
    net = build(arch, config)
    gflops = _gflops(net, config, arch, size)
    if channels_last:
        net = net.to(memory_format=torch.channels_last)
    net.train()
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-4)
    image = torch.rand(batch, 3, size, size)
    h = size // 8
    targets = {head: torch.rand(batch, c, h, h) for head, c in net.channels.items()}

    def step():
        with _context(precision):
            out = net(image)
        loss, _ = belief_loss(out, targets)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    seconds = _timeit(step, reps, clock)
    # A training step costs about 3 forward passes (forward, input and weight gradients).
    return {
        "kind": "train",
        "config": config,
        "arch": arch,
        "size": size,
        "precision": precision,
        "channels_last": channels_last,
        "batch": batch,
        "step_ms": 1e3 * seconds,
        "images_per_s": batch / seconds,
        "gflops": gflops,
        "achieved_gflops_per_s": 3 * gflops * batch / seconds,
    }


def run(quick: bool = False, *, cpu_time: bool = False) -> list[dict]:
    """Measure and return the rows (see the module docstring).

    Args:
        quick: a subset that takes about a minute on an idle machine (small config at 128x128 and
            400x400, paper at 400x400, forward in fp32 and bf16; small training at 128x128).
        cpu_time: time on this process's CPU clock instead of the wall clock. With one thread
            (``torch.set_num_threads(1)``) this measures per-core speed that other work on a shared
            machine does not disturb; with more threads it counts OpenMP spin-waiting.
    """
    clock: Clock = time.process_time if cpu_time else time.perf_counter
    rows: list[dict] = []
    # The matmul rates are measured before and after the networks; ratios use the higher of the
    # two, so that a machine busy with other work at one moment does not flatter the networks.
    native = native_bf16("cpu")
    sizes = {"fp32": 2048, "bf16": 2048 if native else 512}  # an emulated 2048 matmul takes ~20 s
    rates = {
        "fp32": [matmul_gflops(torch.float32, sizes["fp32"], clock=clock)],
        "bf16": [matmul_gflops(torch.bfloat16, sizes["bf16"], clock=clock)],
    }
    variants = [(p, cl) for p in ("fp32", "bf16") for cl in (False, True)]
    arch = "kosnet-kp2"
    if quick:
        plan_fwd = [("small", 128, p, cl, 5) for p, cl in variants]
        plan_fwd += [("paper", 400, "fp32", cl, 1) for cl in (False, True)]
        plan_fwd += [("paper", 400, "bf16", True, 2)]
        plan_fwd += [("small", 400, "fp32", False, 2), ("small", 400, "bf16", True, 3)]
        plan_train = [("small", 128, "bf16", True, 32, 3), ("small", 128, "fp32", True, 32, 2)]
    else:
        plan_fwd = [("small", s, p, cl, 10 if s == 128 else 5) for s in (128, 400) for p, cl in variants]
        plan_fwd += [("paper", 128, p, cl, 5) for p, cl in variants]
        plan_fwd += [("paper", 400, p, cl, 2 if p == "fp32" else 3) for p, cl in variants]
        plan_train = [("small", 128, p, cl, 32, 4) for p, cl in variants]
        plan_train += [("small", 400, p, True, 8, 3) for p in ("fp32", "bf16")]
        plan_train += [("paper", 128, p, True, 8, 2) for p in ("fp32", "bf16")]
        plan_train += [("paper", 400, "bf16", True, 2, 2)]
    def timed(config: str, size: int, precision: str) -> bool:
        """Emulated bf16 is timed only where it takes seconds (the small config at 128x128)."""
        return native or precision == "fp32" or (config == "small" and size == 128)

    for config, size, precision, cl, reps in plan_fwd:
        if timed(config, size, precision):
            rows.append(_forward(config, arch, size, precision, cl, reps, clock))
    # The Predictor's network (batch norms folded) against the same network unfolded, in turn.
    plan_fold = [(128, "fp32")] if quick else [(s, p) for s in (128, 400) for p in ("fp32", "bf16")]
    for size, precision in plan_fold:
        if timed("small", size, precision):
            rows.append(_fold_ab("small", arch, size, precision, 30 if size == 128 else 8, clock))
    for config, size, precision, cl, batch, reps in plan_train:
        if timed(config, size, precision):
            rows.append(_train(config, arch, size, precision, cl, batch, reps, clock))
    if not quick:
        for precision, cl in (("fp32", False), ("bf16", True)):
            if timed("paper", 400, precision):
                rows.append(_forward("paper", "dope", 400, precision, cl, 2, clock))
    rows += _elementwise(20 if quick else 50, clock)
    rates["fp32"].append(matmul_gflops(torch.float32, sizes["fp32"], clock=clock))
    rates["bf16"].append(matmul_gflops(torch.bfloat16, sizes["bf16"], clock=clock))
    fp32_rate, bf16_rate = max(rates["fp32"]), max(rates["bf16"])
    for precision in ("fp32", "bf16"):
        rows.insert(
            0 if precision == "fp32" else 1,
            {
                "kind": "matmul",
                "precision": precision,
                "n": sizes[precision],
                "gflops_per_s": max(rates[precision]),
                "before_after": rates[precision],
            },
        )
    for row in rows:
        if "achieved_gflops_per_s" in row:
            row["ratio_to_fp32_matmul"] = row["achieved_gflops_per_s"] / fp32_rate
            same = bf16_rate if row["precision"] == "bf16" else fp32_rate
            row["ratio_to_same_precision_matmul"] = row["achieved_gflops_per_s"] / same
    rows += _targets(rows, native=native, bf16_matmul_ratio=bf16_rate / fp32_rate)
    for row in rows:
        row["native_bf16"] = native
        row["threads"] = torch.get_num_threads()
        row["clock"] = "cpu" if cpu_time else "wall"
    return rows


def _targets(rows: list[dict], *, native: bool = True, bf16_matmul_ratio: float | None = None) -> list[dict]:
    """The target rows; where bf16 is emulated (``native`` False) the 3x bf16 target is replaced by
    an ``info`` row with the bf16 matmul rate as a fraction of fp32's."""
    out = []
    if not native:
        note = (
            "bf16 is emulated on this CPU (no AVX512-BF16/AMX): bf16 matmul rate / fp32's; the 3x bf16 "
            "target and the paper/400 bf16 rows are skipped, and --precision auto trains in fp32 here"
        )
        name = "bf16_emulated_matmul_vs_fp32"
        out.append({"kind": "info", "name": name, "value": bf16_matmul_ratio, "note": note})
    fwd = [r for r in rows if r["kind"] == "forward" and r["arch"] == "kosnet-kp2"]
    for config in ("paper", "small"):
        at400 = [r for r in fwd if r["config"] == config and r["size"] == 400]
        fp32 = [r for r in at400 if r["precision"] == "fp32"]
        bf16 = [r for r in at400 if r["precision"] == "bf16"]
        if fp32:
            best = max(fp32, key=lambda r: r["achieved_gflops_per_s"])
            out.append(
                {
                    "kind": "target",
                    "name": f"{config}_400_fp32_flop_rate_vs_fp32_matmul",
                    "value": best["ratio_to_fp32_matmul"],
                    "target": 0.3,
                    "met": best["ratio_to_fp32_matmul"] >= 0.3,
                }
            )
        if fp32 and bf16:
            speedup = min(r["latency_ms"] for r in fp32) / min(r["latency_ms"] for r in bf16)
            name = f"{config}_400_bf16_speedup_over_fp32"
            if config == "paper":
                out.append(
                    {"kind": "target", "name": name, "value": speedup, "target": 3.0, "met": speedup >= 3.0}
                )
            else:
                note = "small runs at 128x128; see the elementwise rows"
                out.append({"kind": "info", "name": name, "value": speedup, "note": note})
    return out


def _format(rows: list[dict]) -> str:
    lines = []
    for r in rows:
        if r["kind"] == "matmul":
            before, after = r["before_after"]
            lines.append(
                f"matmul   {r['precision']:4s} n={r['n']}: {r['gflops_per_s']:8.1f} GFLOP/s "
                f"(before {before:.0f}, after {after:.0f})"
            )
        elif r["kind"] == "target":
            lines.append(
                f"target   {r['name']}: {r['value']:.2f} (>= {r['target']}) "
                f"{'met' if r['met'] else 'NOT met'}"
            )
        elif r["kind"] == "info":
            lines.append(f"info     {r['name']}: {r['value']:.3g} ({r['note']})")
        elif r["kind"] == "fold":
            lines.append(
                f"fold     {r['config']} {r['size']}px {r['precision']}: {r['unfolded_ms']:.2f} ms unfolded, "
                f"{r['folded_ms']:.2f} ms folded ({r['speedup']:.2f}x)"
            )
        elif r["kind"] == "elementwise":
            lines.append(
                f"eltwise  {r['op']} {r['precision']} {r['shape']}: {r['latency_ms']:.3f} ms "
                f"({r['gb_per_s']:.1f} GB/s read + write)"
            )
        else:
            layout = "NHWC" if r["channels_last"] else "NCHW"
            head = (
                f"{r['kind']:8s} {r['arch']:10s} {r['config']:5s} {r['size']:3d}px "
                f"{r['precision']:4s} {layout} "
                f"B={r['batch']:<2d} {r['gflops']:7.2f} GFLOP/img"
            )
            speed = (
                f"{r['latency_ms']:9.1f} ms"
                if r["kind"] == "forward"
                else f"{r['step_ms']:9.1f} ms/step {r['images_per_s']:7.1f} img/s"
            )
            lines.append(
                f"{head} {speed} {r['achieved_gflops_per_s']:7.1f} GFLOP/s "
                f"({100 * r['ratio_to_fp32_matmul']:.0f}% of fp32 matmul, "
                f"{100 * r['ratio_to_same_precision_matmul']:.0f}% of {r['precision']} matmul)"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a subset that runs in well under a minute")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument(
        "--cpu-time", action="store_true", help="time on the process CPU clock (use with --threads 1)"
    )
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = run(quick=args.quick, cpu_time=args.cpu_time)
    print(json.dumps(rows, indent=2) if args.json else _format(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
