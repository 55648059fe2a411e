"""One command for every benchmark: ``python -m benchmarks [--quick] [--only NAME,...] [--json OUT]``.

Each suite (``benchmarks/bench_<name>.py``) exposes ``run(quick) -> list[dict]`` and measures its
subject beside a baseline or a limit in the same run (the renderer beside a bare moderngl loop, the
network beside the machine's matmul rate, fusion beside native ``PriorFactorPose3`` factors, ...).
The runner prints the rows, and writes ``docs/performance.md`` (``--write-docs``) with the machine's
description, so that every figure there names the command that produced it.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path

SUITES = ("render", "uncertainty", "data", "model", "decode", "fusion", "viz")


def machine() -> dict[str, object]:
    """CPU, cores, memory and library versions of this machine."""
    info: dict[str, object] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cores": os.cpu_count(),
    }
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                info["memory_gib"] = round(int(line.split()[1]) / 2**20, 1)
                break
    except OSError:
        pass
    from importlib import metadata

    for mod, dist in (
        ("numpy", "numpy"),
        ("torch", "torch"),
        ("gtsam", "gtsam"),
        ("moderngl", "moderngl"),
        ("rerun", "rerun-sdk"),
    ):
        try:
            info[mod] = metadata.version(dist)  # gtsam has no __version__
        except metadata.PackageNotFoundError:
            info[mod] = "missing"
    return info


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _table(rows: list[dict]) -> str:
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys and not isinstance(r[k], dict):
                keys.append(k)
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(k, "")) for k in keys) + " |")
    return "\n".join(lines)


def targets(results: dict[str, list[dict]]) -> list[dict]:
    """The performance targets (issue 12) checked against this run's rows: one row per target.

    Each row: ``what``, ``measured`` (a number), ``target`` (text) and ``met`` (bool). Suites that
    were not run give no rows.
    """
    out: list[dict] = []

    def add(what: str, value: float, target: str, met: bool) -> None:
        out.append({"what": what, "measured": float(value), "target": target, "met": bool(met)})

    for r in results.get("render", []):
        if r.get("name") == "render":
            size = f"{r['width']}x{r['height']}"
            add(f"renderer / bare loop, {size}", r["ratio"], ">= 0.6", r["ratio"] >= 0.6)
            if (r["width"], r["height"]) == (128, 128):
                add("renderer images/s, 128x128", r["images_per_s"], ">= 300", r["images_per_s"] >= 300)
    for r in results.get("uncertainty", [])[:1]:
        add("renders per FD sample", r["renders_per_sample"], "<= 15", r["renders_per_sample"] <= 15)
    for r in results.get("data", []):
        if r.get("name") == "render_dataset":
            v = r["images_per_s_per_worker"]
            add(
                f"data generation img/s per worker ({r['mode']}, {r['workers']} worker(s))", v, ">= 5", v >= 5
            )
    for r in results.get("model", []):
        if r.get("kind") == "target":
            text = ">= 30% of fp32 matmul" if "flop_rate" in r["name"] else ">= 3x"
            add(r["name"], r["value"], text, r["met"])
    for r in results.get("fusion", []):
        if r.get("name") == "fuse_4_views":
            add("fusion, 4 views, median ms", r["histogram_ms"], "<= 20 ms", r["histogram_ms"] <= 20)
        if r.get("name", "").startswith("track_") and "growth" in r:
            motion = r["name"][len("track_") :]
            add(
                f"tracker update ({motion}), median ms",
                r["median_update_ms"],
                "<= 5 ms",
                r["median_update_ms"] <= 5,
            )
            over = f", {r['frames']} frames" if r.get("frames") else ""  # 300 with --quick, else 1000
            add(f"tracker growth ({motion}){over}", r["growth"], "<= 1.5x", r["growth"] <= 1.5)
    return out


def write_docs(
    path: Path, results: dict[str, list[dict]], info: dict[str, object], argv: list[str], seconds: float
) -> None:
    """docs/performance.md: the machine, then one table per suite."""
    intro = (
        (Path(__file__).parent / "performance_intro.md").read_text()
        if (Path(__file__).parent / "performance_intro.md").exists()
        else ""
    )
    parts = [
        "# Performance",
        "",
        "Generated by `python -m benchmarks "
        + " ".join(argv)
        + f"` in {seconds:.0f} s. Rerun it to refresh every",
        "table below; the machine is shared and noisy, so compare ratios within one run, not across runs.",
        "",
        "## Machine",
        "",
        "\n".join(f"- {k}: {v}" for k, v in info.items()),
        "",
        intro,
        "## Targets",
        "",
        _table([{**t, "met": "met" if t["met"] else "**not met**"} for t in targets(results)]),
        "",
    ]
    notes = [r for rows in results.values() for r in rows if r.get("kind") == "info"]
    if notes:
        parts += ["Reported beside the targets, not targets themselves:", ""]
        parts += [f"- {r['name']}: {_fmt(r['value'])} ({r['note']})" for r in notes]
        parts += [""]
    for name, rows in results.items():
        parts += [f"## {name}", "", _table(rows) if rows else "(no rows)", ""]
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text("\n".join(parts))
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="shorter timings")
    p.add_argument("--only", default=None, help=f"comma-separated suites of {','.join(SUITES)}")
    p.add_argument("--json", metavar="OUT", help="write every row as JSON")
    p.add_argument("--write-docs", action="store_true", help="rewrite docs/performance.md")
    args = p.parse_args(args_list)
    names = SUITES if args.only is None else tuple(s.strip() for s in args.only.split(","))
    unknown = [n for n in names if n not in SUITES]
    if unknown:
        print(
            f"benchmarks: error: unknown suite {unknown[0]!r}; expected one of {', '.join(SUITES)}",
            file=sys.stderr,
        )
        return 2
    start = time.perf_counter()
    info = machine()
    results: dict[str, list[dict]] = {}
    for name in names:
        t0 = time.perf_counter()
        mod = importlib.import_module(f"benchmarks.bench_{name}")
        rows = mod.run(args.quick)
        results[name] = rows
        print(f"\n== {name} ({time.perf_counter() - t0:.0f} s)")
        for r in rows:
            print("  " + ", ".join(f"{k}={_fmt(v)}" for k, v in r.items() if not isinstance(v, dict)))
    seconds = time.perf_counter() - start
    print("\n== targets")
    for t in targets(results):
        print(
            f"  {t['what']}: {_fmt(t['measured'])} (target {t['target']}): {'met' if t['met'] else 'NOT MET'}"
        )
    if args.json:
        Path(args.json).write_text(
            json.dumps({"machine": info, "results": results, "seconds": seconds}, indent=2, default=str)
        )
    if args.write_docs:
        write_docs(
            Path(__file__).resolve().parents[1] / "docs" / "performance.md", results, info, args_list, seconds
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
