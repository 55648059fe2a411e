"""Azimuth spread of the mug as it turns through 360 deg: finite differences against spike mode.

A Fig. 6-style experiment (paper IV-D): a red mug in front of a fixed camera turns about its own axis,
so the viewing azimuth sweeps 0 -> 360 deg; its handle is in view, then hidden behind the body (around
270 deg), then in view again. For each frame the script renders the finite-difference information
(``kosnet.uncertainty.pose_information``) and plots the azimuth standard deviation from
``angle_stds`` against the constant 3 deg of spike mode, with thumbnails of a few frames and the
frames where no handle pixel is visible shaded.

    python examples/fd_azimuth_sweep.py --out docs/images/fd_azimuth_sweep.png

With ``--weights A,B`` it also runs each network on every frame and plots the standard deviation of
its azimuth histogram for the mug (the network half of Fig. 6: a network trained on FD labels should
widen its histogram where the handle is hidden, one trained on spike labels should not):

    python examples/fd_azimuth_sweep.py --weights runs/twin_fd.safetensors,runs/twin_spike.safetensors \
        --out docs/images/fd_spike_networks_sweep.png

Runs in well under a minute with the defaults (72 frames at 128 x 128, 12 renders each).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from kosnet.geometry.kos import kos_from_pose
from kosnet.objects import ObjectModel, load_object
from kosnet.render import Renderer, Scene, SceneObject, procedural_background
from kosnet.uncertainty import (
    CIRCULAR_STD_CAP_RAD,
    SPIKE_STD_RAD,
    angle_stds,
    label_stds,
    orbit_pose,
    pose_information,
    reference_camera,
)


def handle_parts(mug: ObjectModel) -> tuple[object, object]:
    """The mug's body and handle as two meshes (the handle's vertices lie beyond the body's 4 cm)."""
    mesh = mug.mesh
    outside = mesh.vertices[:, 1] > 0.041
    handle_faces = outside[mesh.faces].any(axis=1)
    return mesh.submesh([~handle_faces], append=True), mesh.submesh([handle_faces], append=True)


def sweep(
    frames: int, elevation_deg: float, distance_m: float, size: int, background: object
) -> dict[str, np.ndarray]:
    """Per frame: viewpoint azimuth, FD and spike spreads (radians), visible handle pixels, thumbnails."""
    mug = load_object("mug")
    body, handle = handle_parts(mug)
    camera = reference_camera(size)
    renderer = Renderer(camera)
    azimuths = np.linspace(0.0, 2.0 * math.pi, frames, endpoint=False)
    out: dict[str, list] = {
        k: []
        for k in ("azimuth", "kos_azimuth", "fd", "fd_elevation", "fd_inplane_x", "spike", "handle_px", "rgb")
    }
    for az in azimuths:
        pose = orbit_pose(float(az), math.radians(elevation_deg), distance_m)
        scene = Scene([SceneObject(mug, pose)], background=background)
        stds = angle_stds(pose_information(renderer, scene, 0), pose, camera, mug)
        spike = label_stds("spike", pose, camera, mug)
        parts = Scene([SceneObject(body, pose), SceneObject(handle, pose)], background=background)
        res = renderer.render(parts, ssaa=2)
        out["azimuth"].append(az)
        out["kos_azimuth"].append(kos_from_pose(pose, camera, mug).azimuth)
        out["fd"].append(stds["azimuth"])
        out["fd_elevation"].append(stds["elevation"])
        out["fd_inplane_x"].append(stds["inplane_x"])
        out["spike"].append(spike["azimuth"])
        out["handle_px"].append(int(np.count_nonzero(res.instance == 1)))
        out["rgb"].append(renderer.render(scene, ssaa=2).rgb)
    return {k: np.asarray(v) for k, v in out.items()}


def network_spreads(
    data: dict[str, np.ndarray], weights: list[str], size: int
) -> dict[str, dict[str, np.ndarray]]:
    """Run each network on the sweep's frames -> per network: ``std`` (radians) of the mug's azimuth
    histogram and ``error`` (radians) of its mode (highest bin) against the true KOS azimuth, per
    frame (NaN where the network finds no mug; the highest-scoring mug where it finds several)."""
    from kosnet.decode.kos import histogram_mean_std
    from kosnet.decode.predictor import Predictor
    from kosnet.geometry.bins import circular_bins

    camera = reference_camera(size)
    out: dict[str, dict[str, np.ndarray]] = {}
    for name in weights:
        predictor = Predictor(name)
        std, error = [], []
        for rgb, truth in zip(data["rgb"], data["kos_azimuth"], strict=True):
            mugs = [d for d in predictor.predict(rgb, camera).view.detections if d.object == "mug"]
            if not mugs:
                std.append(math.nan)
                error.append(math.nan)
                continue
            best = max(mugs, key=lambda d: d.score)
            hist = np.asarray(best.azimuth_hist)
            grid = circular_bins(hist.size)
            std.append(histogram_mean_std(hist, True, 0.0, 2.0 * math.pi)[1])
            error.append(abs(float(grid.delta(grid.centers[int(np.argmax(hist))], truth))))
        out[name] = {"std": np.asarray(std), "error": np.asarray(error)}
    return out


_NETWORK_COLORS = ("C2", "C4", "C6", "C8", "C9")  # the label curves use C0, C1, C3 and black


def _label(weights: str) -> str:
    return Path(weights).stem if weights.endswith(".safetensors") else weights


def plot(
    data: dict[str, np.ndarray],
    out: Path,
    title: str,
    networks: dict[str, dict[str, np.ndarray]] | None = None,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    az = np.degrees(data["azimuth"])
    n_thumbs = 8
    fig = plt.figure(figsize=(11, 5.6))
    grid = fig.add_gridspec(2, n_thumbs, height_ratios=[1, 3.2], hspace=0.25, wspace=0.05)
    picks = np.linspace(0, len(az), n_thumbs, endpoint=False).astype(int)
    for i, k in enumerate(picks):
        ax = fig.add_subplot(grid[0, i])
        rgb = data["rgb"][k]
        h, w = rgb.shape[:2]
        ax.imshow(rgb[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4])
        ax.set_title(f"{az[k]:.0f} deg", fontsize=8)
        ax.axis("off")
    ax = fig.add_subplot(grid[1, :])
    hidden = data["handle_px"] == 0
    if hidden.any():
        step = az[1] - az[0]
        for k in np.flatnonzero(hidden):
            ax.axvspan(az[k] - step / 2, az[k] + step / 2, color="0.88", lw=0)
        ax.plot([], [], color="0.88", lw=8, label="handle not visible")
    ax.semilogy(az, np.degrees(data["fd"]), "o-", ms=3, color="C3", label="FD azimuth std")
    ax.semilogy(
        az, np.degrees(data["fd_inplane_x"]), "-", lw=1, color="C1", alpha=0.7, label="FD inplane_x std"
    )
    ax.semilogy(
        az, np.degrees(data["fd_elevation"]), "-", lw=1, color="C0", alpha=0.7, label="FD elevation std"
    )
    ax.semilogy(
        az,
        np.degrees(data["spike"]),
        "--",
        color="k",
        label=f"spike mode ({math.degrees(SPIKE_STD_RAD):.0f} deg)",
    )
    for i, (name, net) in enumerate((networks or {}).items()):
        ax.semilogy(
            az,
            np.degrees(net["std"]),
            "s-",
            ms=3,
            lw=1.5,
            color=_NETWORK_COLORS[i % len(_NETWORK_COLORS)],
            label=f"network: {_label(name)}",
        )
    ax.axhline(math.degrees(CIRCULAR_STD_CAP_RAD), color="0.5", ls=":", lw=1, label="uniform cap (103.9 deg)")
    ax.set_xlim(0, 360)
    ax.set_xticks(range(0, 361, 45))
    ax.set_xlabel("viewing azimuth (deg); the handle points along +y, at 90 deg")
    ax.set_ylabel("standard deviation (deg)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper left", ncol=2)
    ax.grid(True, which="both", alpha=0.3)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--frames", type=int, default=72, help="frames over 360 deg (default 72, every 5 deg)"
    )
    parser.add_argument("--elevation-deg", type=float, default=20.0, help="camera elevation above the mug")
    parser.add_argument("--distance", type=float, default=0.5, help="camera distance, metres")
    parser.add_argument("--size", type=int, default=128, help="image size in pixels (square)")
    parser.add_argument(
        "--background",
        choices=("grey", "procedural"),
        default="grey",
        help="flat grey, or a procedural image drawn with --seed",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the procedural background")
    parser.add_argument("--out", type=Path, default=Path("fd_azimuth_sweep.png"), help="output PNG")
    parser.add_argument(
        "--weights",
        default=None,
        help="comma-separated KOSNet weights (shipped names or .safetensors) to plot their azimuth spread",
    )
    args = parser.parse_args(argv)
    from kosnet.errors import KosnetError

    try:
        return _run(args, parser)
    except KosnetError as err:
        print(f"fd_azimuth_sweep: error: {err}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    if args.frames < 2:
        parser.error("--frames must be at least 2")
    if args.background == "procedural":
        background: object = procedural_background(np.random.default_rng(args.seed), args.size, args.size)
    else:
        background = (0.45, 0.5, 0.55)
    data = sweep(args.frames, args.elevation_deg, args.distance, args.size, background)
    title = (
        f"built-in mug, {args.size}x{args.size} px, f = 1.2 w, {args.distance:g} m, "
        f"elevation {args.elevation_deg:g} deg, default FD settings"
    )
    weights = [w for w in (args.weights or "").split(",") if w]
    networks = network_spreads(data, weights, args.size) if weights else None
    plot(data, args.out, title, networks)
    visible = ~(data["handle_px"] == 0)
    fd_deg = np.degrees(data["fd"])
    print(
        f"wrote {args.out}: azimuth std median {np.median(fd_deg[visible]):.1f} deg with the handle in view, "
        f"{np.median(fd_deg[~visible]) if (~visible).any() else float('nan'):.1f} deg with it hidden "
        f"({int((~visible).sum())} of {len(fd_deg)} frames)"
    )
    for name, net in (networks or {}).items():
        found = np.isfinite(net["std"])
        std_deg, err_deg = np.degrees(net["std"]), np.degrees(net["error"])
        print(
            f"{_label(name)}: mug found in {int(found.sum())} of {len(found)} frames; "
            f"azimuth std median {_median(std_deg[found & visible])} deg handle in view, "
            f"{_median(std_deg[found & ~visible])} deg hidden; error median "
            f"{_median(err_deg[found & visible])} / {_median(err_deg[found & ~visible])} deg"
        )
    return 0


def _median(values: np.ndarray) -> str:
    return f"{np.median(values):.1f}" if values.size else "n/a"


if __name__ == "__main__":
    raise SystemExit(main())
