"""Rerun logging for every stage: the only module in the project that imports rerun.

Entity paths read like the scene (Rerun's examples): ``world/<camera>`` carries ``Transform3D`` of
``world_from_cam`` and a ``Pinhole``; ``world/<camera>/image`` the colour image and under it the
overlays (belief heatmaps, bounding circles, keypoints); ``world/<object>/estimate`` and
``world/<object>/truth`` the meshes; ``world/<object>/position_cov`` and ``rotation_cov`` the
covariance ellipsoids; ``charts/...`` the angle histograms and the yaw posterior; ``errors/...`` the
error time series.

Recordings are written with ``--save FILE.rrd`` (``add_rerun_args``); nothing opens a viewer unless
``--spawn`` is given. Rerun is imported lazily, when a recording is opened.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "add_rerun_args",
    "check_recording_path",
    "open_recording",
    "RerunLogger",
    "covariance_ellipsoid",
    "heatmap_rgba",
    "default_blueprint",
]


def add_rerun_args(parser: argparse.ArgumentParser, *, default_save: str | None = None) -> None:
    """``--save FILE.rrd`` and ``--spawn``. With neither, nothing is recorded or shown (headless)."""
    group = parser.add_argument_group("rerun")
    group.add_argument("--save", metavar="FILE.rrd", default=default_save, help="write a Rerun recording")
    group.add_argument("--spawn", action="store_true", help="open a Rerun viewer (where one is installed)")


def check_recording_path(save: str | Path, *, option: str = "save") -> Path:
    """Refuse, before any work starts, a ``.rrd`` path that the recording could not be published to.

    The recording is written to ``<save>.partial`` and renamed onto ``save`` at :meth:`RerunLogger.close`:
    a directory at ``save``, a parent that is a file, or a folder that refuses new files would otherwise
    fail only at the end of a long run (or at its start, as an internal error of Rerun).

    Args:
        save: the ``.rrd`` path; its missing parent folders are created when the recording opens.
        option: the option or field the error names (``--rerun``, ``demo.rrd``).

    Returns:
        ``save`` as a ``Path``.

    Raises:
        KosnetError: ``--rerun: expected a .rrd file, found a directory: runs/a``, and the like.
    """
    from kosnet.errors import KosnetError
    from kosnet.schema.jsonio import check_output_path

    path = check_output_path(save, option, what="a .rrd file")
    partial = Path(str(path) + ".partial")
    if partial.is_dir():
        field = option.lstrip("-").replace("-", "_")
        raise KosnetError(f"{option}: expected a .rrd file, found a directory: {partial}", field=field)
    return path


def open_recording(
    app_id: str,
    *,
    save: str | Path | None = None,
    spawn: bool = False,
    blueprint: Any = None,
    option: str = "save",
):
    """A ``rr.RecordingStream`` writing to ``save`` and/or a spawned viewer; ``None`` when neither.

    The ``.rrd`` file is written under a temporary name and moved into place by
    :meth:`RerunLogger.close`, so an interrupted run never leaves a truncated recording behind;
    :meth:`RerunLogger.discard` removes it instead. ``save`` is checked first
    (:func:`check_recording_path`, naming ``option``).
    """
    if save is None and not spawn:
        return None
    import rerun as rr

    rec = rr.RecordingStream(app_id)
    if save is not None:
        path = check_recording_path(save, option=option)
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = Path(str(path) + ".partial")
        # A leftover of a killed run: never published, and never appended to.
        partial.unlink(missing_ok=True)
        try:
            rec.save(str(partial), default_blueprint=blueprint)
        except RuntimeError as err:  # Rerun's sink could not create the file
            from kosnet.errors import KosnetError

            partial.unlink(missing_ok=True)
            field = option.lstrip("-").replace("-", "_")
            raise KosnetError(f"{option}: cannot write {path}: {err}", field=field) from None
    if spawn:
        rec.spawn(default_blueprint=blueprint)
    return rec


def heatmap_rgba(belief: np.ndarray, color: Sequence[int], size: tuple[int, int] | None = None) -> np.ndarray:
    """A belief map (h, w), values ~[0, 1], as an RGBA overlay whose alpha is the belief.

    Args:
        belief: (h, w) float map.
        color: RGB 0..255.
        size: (W, H) to resize to (nearest-neighbour free: bilinear via numpy), or None.
    """
    b = np.clip(np.nan_to_num(np.asarray(belief, dtype=np.float32)), 0.0, 1.0)
    if size is not None and (b.shape[1], b.shape[0]) != tuple(size):
        import cv2

        b = cv2.resize(b, tuple(int(s) for s in size), interpolation=cv2.INTER_LINEAR)
    out = np.zeros(b.shape + (4,), dtype=np.uint8)
    out[..., :3] = np.asarray(color, dtype=np.uint8)
    out[..., 3] = (b * 200).astype(np.uint8)
    return out


def covariance_ellipsoid(cov3: np.ndarray, n_sigma: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """(half_sizes (3,), quat_xyzw (4,)) of the n-sigma ellipsoid of a 3x3 covariance."""
    from scipy.spatial.transform import Rotation

    C = 0.5 * (np.asarray(cov3, dtype=np.float64) + np.asarray(cov3, dtype=np.float64).T)
    w, V = np.linalg.eigh(C)
    w = np.clip(w, 0.0, None)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    return n_sigma * np.sqrt(w), Rotation.from_matrix(V).as_quat()


@dataclass
class RerunLogger:
    """Thin helpers over a recording stream; every method is a no-op when ``rec`` is None.

    Args:
        rec: from :func:`open_recording` (or None to log nothing).
        save: the path given to :func:`open_recording`, so that :meth:`close` can publish it.
    """

    rec: Any
    save: str | Path | None = None

    @property
    def enabled(self) -> bool:
        """Whether anything is recorded."""
        return self.rec is not None

    def set_frame(self, frame: int, t: float | None = None) -> None:
        """Set the ``frame`` timeline (and ``time`` in seconds when given)."""
        if self.rec is None:
            return
        self.rec.set_time("frame", sequence=int(frame))
        if t is not None:
            self.rec.set_time("time", duration=float(t))

    def set_step(self, step: int) -> None:
        """Set the ``step`` timeline (training steps)."""
        if self.rec is None:
            return
        self.rec.set_time("step", sequence=int(step))

    def image(self, path: str, image: np.ndarray) -> None:
        """An image (H, W, 3 or 4 uint8) at ``path``."""
        if self.rec is None:
            return
        import rerun as rr

        self.rec.log(path, rr.Image(np.ascontiguousarray(image)))

    def world_axes(self) -> None:
        """Declare the world frame (right-handed, z up is not assumed: OpenCV-style RDF cameras)."""
        if self.rec is None:
            return
        import rerun as rr

        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def camera(
        self, name: str, camera: Any, world_from_cam: np.ndarray, image: np.ndarray | None = None
    ) -> None:
        """``world/<name>``: Transform3D(world_from_cam) + Pinhole(K), and the image under it."""
        if self.rec is None:
            return
        import rerun as rr

        T = np.asarray(world_from_cam, dtype=np.float64)
        self.rec.log(f"world/{name}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        self.rec.log(
            f"world/{name}",
            rr.Pinhole(
                image_from_camera=camera.K, resolution=[camera.width, camera.height], image_plane_distance=0.1
            ),
        )
        if image is not None:
            self.rec.log(f"world/{name}/image", rr.Image(np.ascontiguousarray(image)))

    def beliefs(
        self,
        name: str,
        maps: dict[str, np.ndarray],
        image_size: tuple[int, int],
    ) -> None:
        """Belief heatmaps over the image of camera ``name``.

        Keys: ``center`` (red), ``north`` (green), ``circle`` (yellow)."""
        if self.rec is None:
            return
        import rerun as rr

        colours = {"center": (255, 40, 40), "north": (40, 255, 40), "circle": (255, 220, 0)}
        for key, belief in maps.items():
            rgba = heatmap_rgba(belief, colours.get(key, (255, 255, 255)), image_size)
            self.rec.log(f"world/{name}/image/belief_{key}", rr.Image(rgba))

    def detection_overlay(
        self,
        name: str,
        label: str,
        center_px: np.ndarray,
        radius_px: float,
        north_px: np.ndarray | None = None,
        color: Sequence[int] = (255, 220, 0),
        tag: str = "detection",
    ) -> None:
        """The bounding circle, centre and north point of one detection (or of the truth, ``tag="truth"``)."""
        if self.rec is None:
            return
        import rerun as rr

        c = np.asarray(center_px, dtype=np.float64)
        th = np.linspace(0.0, 2.0 * math.pi, 65)
        circle = c + float(radius_px) * np.stack([np.cos(th), np.sin(th)], axis=1)
        base = f"world/{name}/image/{tag}/{label}"
        self.rec.log(f"{base}/circle", rr.LineStrips2D([circle], colors=[color]))
        pts = [c] + ([np.asarray(north_px)] if north_px is not None else [])
        cols = [(255, 40, 40)] + ([(40, 255, 40)] if north_px is not None else [])
        self.rec.log(f"{base}/keypoints", rr.Points2D(pts, colors=cols, radii=3.0))

    def object_mesh(
        self, path: str, obj: Any, world_from_obj: np.ndarray, color: Sequence[int] = (200, 60, 50)
    ) -> None:
        """The object's mesh at ``world_from_obj`` under ``world/<path>``."""
        if self.rec is None:
            return
        import rerun as rr

        T = np.asarray(world_from_obj, dtype=np.float64)
        self.rec.log(f"world/{path}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        mesh = obj.mesh
        self.rec.log(
            f"world/{path}/mesh",
            rr.Mesh3D(
                vertex_positions=np.asarray(mesh.vertices, dtype=np.float32),
                triangle_indices=np.asarray(mesh.faces, dtype=np.uint32),
                vertex_normals=np.asarray(mesh.vertex_normals, dtype=np.float32),
                albedo_factor=list(color) + [255],
            ),
        )

    def object_pose(self, path: str, world_from_obj: np.ndarray) -> None:
        """Move ``world/<path>`` (a mesh logged once with :meth:`object_mesh`) to ``world_from_obj``.

        Over a sequence, log the mesh on the first frame and only the pose afterwards: the viewer
        draws the same mesh at each frame's transform, and the recording stays small.
        """
        if self.rec is None:
            return
        import rerun as rr

        T = np.asarray(world_from_obj, dtype=np.float64)
        self.rec.log(f"world/{path}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))

    def clear(self, path: str) -> None:
        """Hide ``path`` and everything under it from the current time on (an estimate that is gone).

        ``path`` is a full entity path (``world/mug/per_frame``, ``charts/cam0/azimuth``).
        """
        if self.rec is None:
            return
        import rerun as rr

        self.rec.log(path, rr.Clear(recursive=True))

    def covariance(
        self,
        path: str,
        world_from_obj: np.ndarray,
        covariance: np.ndarray,
        *,
        radius_m: float = 0.05,
        n_sigma: float = 2.0,
    ) -> None:
        """Position and rotation covariance ellipsoids of a pose (DESIGN section 3 tangent).

        ``world/<path>/position_cov``: the n-sigma ellipsoid of the position, metres, in the world frame
        (the translation block, rotated by R). ``world/<path>/rotation_cov``: the n-sigma ellipsoid of the
        rotation vector (an object-frame tangent, turned into the world frame by R like the position's,
        R C_rot R^T), centred on the object and scaled by ``radius_m`` so that its size is the arc
        length the uncertainty moves a point on the object's bounding sphere.
        """
        if self.rec is None:
            return
        import rerun as rr

        T = np.asarray(world_from_obj, dtype=np.float64)
        C = np.asarray(covariance, dtype=np.float64)
        R = T[:3, :3]
        half, quat = covariance_ellipsoid(R @ C[3:, 3:] @ R.T, n_sigma)
        self.rec.log(
            f"world/{path}/position_cov",
            rr.Ellipsoids3D(
                half_sizes=[half], centers=[T[:3, 3]], quaternions=[quat], colors=[(80, 160, 255)]
            ),
        )
        half_r, quat_r = covariance_ellipsoid(R @ C[:3, :3] @ R.T, n_sigma)
        self.rec.log(
            f"world/{path}/rotation_cov",
            rr.Ellipsoids3D(
                half_sizes=[np.minimum(half_r, math.pi) * radius_m],
                centers=[T[:3, 3]],
                quaternions=[quat_r],
                colors=[(255, 150, 60)],
                fill_mode="MajorWireframe",
            ),
        )

    def histogram(self, path: str, values: np.ndarray) -> None:
        """A BarChart under ``charts/<path>`` (angle histograms, the yaw posterior)."""
        if self.rec is None:
            return
        import rerun as rr

        self.rec.log(f"charts/{path}", rr.BarChart(np.asarray(values, dtype=np.float64)))

    def scalar(self, path: str, value: float) -> None:
        """A time-series point under ``errors/<path>`` (or any path starting with a slash-free name)."""
        if self.rec is None or not math.isfinite(float(value)):
            return
        import rerun as rr

        self.rec.log(path if "/" in path else f"errors/{path}", rr.Scalars(float(value)))

    def text(self, path: str, text: str) -> None:
        """A markdown text document (summaries)."""
        if self.rec is None:
            return
        import rerun as rr

        self.rec.log(path, rr.TextDocument(text, media_type="text/markdown"))

    def close(self) -> Path | None:
        """Flush and publish the ``.rrd`` (atomic rename of the partial file). Returns its path.

        When publishing fails (or is interrupted) the partial file is removed and the error, naming
        ``save`` rather than the partial file, propagates.
        """
        if self.rec is None:
            return None
        rec, self.rec = self.rec, None
        final = Path(self.save) if self.save is not None else None
        partial = Path(str(final) + ".partial") if final is not None else None
        try:
            rec.flush()
            rec.disconnect()
            if final is None or partial is None:
                return None
            if partial.exists():
                _fsync_file(partial)  # durable before it is published under the final name
                partial.replace(final)
        except BaseException as err:
            if partial is not None:
                partial.unlink(missing_ok=True)
            if isinstance(err, OSError) and final is not None:
                raise OSError(err.errno, err.strerror, str(final)) from err
            raise
        _fsync_dir(final.parent)
        return final

    def discard(self) -> None:
        """Stop recording and remove the unpublished partial file (after an error or an interrupt).

        A no-op when nothing is recorded or the recording was already published by :meth:`close`.
        """
        if self.rec is None:
            return
        rec, self.rec = self.rec, None
        try:
            rec.disconnect()
        finally:
            if self.save is not None:
                Path(str(self.save) + ".partial").unlink(missing_ok=True)


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # not every file system lets a directory be fsynced; the rename has happened
    finally:
        os.close(fd)


def default_blueprint(camera_names: Sequence[str], chart_paths: Sequence[str] = ()):  # noqa: ANN201
    """A 3D view of the world, the camera images with overlays, and the charts."""
    import rerun.blueprint as rrb

    images = [rrb.Spatial2DView(origin=f"world/{c}/image", name=c) for c in camera_names]
    charts = [rrb.BarChartView(origin=f"charts/{p}", name=p) for p in chart_paths]
    right: list[Any] = [rrb.Grid(*images)] if images else []
    bottom: list[Any] = charts + [rrb.TimeSeriesView(origin="errors", name="errors")]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(rrb.Spatial3DView(origin="world", name="3D"), *right),
            rrb.Horizontal(*bottom),
            row_shares=[3, 1],
        ),
        collapse_panels=True,
    )
