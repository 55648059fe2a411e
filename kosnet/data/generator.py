"""The synthetic dataset generator behind ``kosnet render``: shards, resume, workers (DESIGN section 7).

Output (``OUT``)::

    OUT/models/                    obj_XXXXXX.ply (mm), models_info.json, objects.json
    OUT/camera.json                BOP's nominal camera (width, height, the centre of the focal range)
    OUT/<split>/kosnet_render.json the arguments that define the data (objects, resolution, seed, ...)
    OUT/<split>/NNNNNN/            one BOP scene per shard (see kosnet.data.bop)

Shards and resume. One scene is one shard. It is rendered into ``OUT/<split>/.NNNNNN.tmp-<host>-<pid>/``
and renamed to ``NNNNNN/`` when every file in it is written and fsynced, so a scene folder exists only
when complete. A run skips the scenes that exist and first deletes the temporary folders of the scenes
it owns (left by a killed run). Everything random in scene s is drawn from ``SeedSequence([seed, s])``,
the encoders are deterministic, and the per-scene JSON files are written whole by the shard that owns
them (nothing is merged across shards), so an interrupted and resumed run gives the same bytes as an
uninterrupted one. Scenes are split across machines by ``scene_id % num_shards == shard_index``.

Workers. ``workers > 1`` renders scenes in a ``spawn`` process pool; each worker has its own GL context
and runs llvmpipe single-threaded (``LP_NUM_THREADS=1``, and one BLAS thread), set in the workers'
environment before moderngl loads. A worker that dies fails the render with a ``RenderError``
(``concurrent.futures`` notices; ``multiprocessing.Pool`` would replace it and wait for ever).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kosnet import __version__
from kosnet.data._io import (
    TMP_MARK,
    dumps_json,
    fsync_dir,
    read_json,
    sync_filesystem,
    tmp_name,
    write_bytes_atomic,
)
from kosnet.data.bop import DEPTH_SCALE_MM, write_scene
from kosnet.data.bop_models import write_models
from kosnet.data.randomize import RandomizationRanges
from kosnet.data.synth import SceneSettings, nominal_camera, render_scene_images
from kosnet.errors import DataError, KosnetError, RenderError, check_seed, field_error
from kosnet.uncertainty import DEFAULT_SSAA

__all__ = [
    "RenderConfig",
    "RenderSummary",
    "render_dataset",
    "render_scratch_dataset",
    "render_scene",
    "scene_ids_for_shard",
    "RENDER_FORMAT",
]

_log = logging.getLogger(__name__)

RENDER_FORMAT = "kosnet-render/2"
"""What the generator writes, as part of the dataset identity: a dataset of another format is not resumed.
2: ``px_count_all`` and ``visib_fract`` count the silhouette outside the image (BOP's padded canvas),
``bbox_obj`` follows the pixel-centre convention, distractor cones and cylinders reach their drawn size,
and in the FD labels the elevation spread within 30 degrees of a pole is taken through the exact map
(it was first-order, 0 at the pole), the information is scaled to a grid of exactly ``grid_px`` cells
(a change only where ``fd_long_side`` gives a grid of other size) and ``fd_camera`` resizes by whole
pixels (a change only where the long side does not scale to a whole number)."""
STALE_TMP_S = 600.0
"""Temporary files of dataset-level writes (``models/``, ``camera.json``, ``kosnet_render.json``) older than
this (seconds) are leftovers of a killed run and removed; younger ones may belong to a concurrent shard."""
WORKER_ENV = {
    "LP_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}
"""The environment of render workers: single-threaded llvmpipe and BLAS, so workers don't share cores."""


@dataclass(frozen=True)
class RenderConfig:
    """A synthetic dataset to render.

    Attributes:
        out: the dataset folder.
        objects: foreground objects: built-in names or mesh files (metres, KOS frame).
        scenes: number of scenes (scene ids 0 .. scenes - 1); may grow between runs.
        images_per_scene: cameras per scene.
        resolution: (W, H).
        split: the split folder name.
        seed: the dataset seed.
        uncertainty: ``"fd"`` (finite-difference labels) or ``"spike"``.
        backgrounds: a folder of background images, or None for procedural ones.
        ranges: the randomisation ranges.
        rgb_ssaa, fd_ssaa, fd_long_side: see :class:`~kosnet.data.synth.SceneSettings`.
    """

    out: Path
    objects: tuple[str, ...]
    scenes: int
    images_per_scene: int
    resolution: tuple[int, int] = (128, 128)
    split: str = "train"
    seed: int = 0
    uncertainty: str = "fd"
    backgrounds: Path | None = None
    ranges: RandomizationRanges = field(default_factory=RandomizationRanges)
    rgb_ssaa: int = 2
    fd_ssaa: int = DEFAULT_SSAA
    fd_long_side: int = 128

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out))
        if self.backgrounds is not None:
            object.__setattr__(self, "backgrounds", Path(self.backgrounds).expanduser().resolve())
        objs = tuple(str(o).strip() for o in self.objects)
        if not objs or any(not o for o in objs) or len(set(objs)) != len(objs):
            raise field_error(KosnetError, "objects", "a list of distinct object names", list(self.objects))
        object.__setattr__(self, "objects", objs)
        for name, lo in (
            ("scenes", 0),
            ("images_per_scene", 1),
            ("rgb_ssaa", 1),
            ("fd_ssaa", 1),
            ("fd_long_side", 8),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise field_error(KosnetError, name, f"an integer >= {lo}", v)
        W, H = self.resolution
        if not all(isinstance(v, int) and 8 <= v <= 8192 for v in (W, H)):
            raise field_error(KosnetError, "resolution", "W x H, each in [8, 8192]", self.resolution)
        check_seed(KosnetError, "seed", self.seed)
        if self.uncertainty not in ("fd", "spike"):
            raise field_error(KosnetError, "uncertainty", "'fd' or 'spike'", self.uncertainty)
        if not self.split or "/" in self.split or self.split.startswith(".") or self.split == "models":
            raise field_error(KosnetError, "split", "a folder name", self.split)

    @property
    def split_dir(self) -> Path:
        return self.out / self.split

    def settings(self) -> SceneSettings:
        return SceneSettings(
            tuple(self.resolution),
            self.images_per_scene,
            self.uncertainty,
            self.rgb_ssaa,
            self.fd_ssaa,
            self.fd_long_side,
            self.ranges,
        )


@dataclass(frozen=True)
class RenderSummary:
    """What a run did (the ``--json`` output of ``kosnet render``)."""

    out: str
    split: str
    shard_index: int
    num_shards: int
    scenes_assigned: int
    scenes_skipped: int
    scenes_rendered: int
    images_rendered: int
    seconds: float
    workers: int
    render_seconds: float = 0.0

    @property
    def images_per_s(self) -> float:
        """Images per second of wall-clock time (worker start-up included)."""
        return self.images_rendered / self.seconds if self.seconds > 0 else 0.0

    @property
    def images_per_s_per_worker(self) -> float:
        """Images per second of one worker while it renders (``render_seconds`` summed over workers)."""
        return self.images_rendered / self.render_seconds if self.render_seconds > 0 else 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            **self.__dict__,
            "images_per_s": self.images_per_s,
            "images_per_s_per_worker": self.images_per_s_per_worker,
        }


def scene_ids_for_shard(scenes: int, shard_index: int = 0, num_shards: int = 1) -> list[int]:
    """The scene ids shard ``shard_index`` of ``num_shards`` owns: ``s % num_shards == shard_index``."""
    if isinstance(num_shards, bool) or not isinstance(num_shards, int) or num_shards < 1:
        raise field_error(KosnetError, "num_shards", "an integer >= 1", num_shards)
    if isinstance(shard_index, bool) or not isinstance(shard_index, int) or not 0 <= shard_index < num_shards:
        raise field_error(KosnetError, "shard_index", f"an integer in [0, {num_shards})", shard_index)
    return [s for s in range(scenes) if s % num_shards == shard_index]


# ----------------------------------------------------------------------------------- process state
_WORKER: dict[str, Any] = {}


def _load(config: RenderConfig) -> tuple[list[Any], Any]:
    """The config's objects and background folder (cached per process)."""
    key = (config.objects, str(config.backgrounds))
    if _WORKER.get("key") != key:
        from kosnet.objects import load_object

        objects = [load_object(o) for o in config.objects]
        backgrounds = None
        if config.backgrounds is not None:
            from kosnet.render import ImageFolderBackgrounds

            backgrounds = ImageFolderBackgrounds(config.backgrounds)
        _WORKER.update(key=key, objects=objects, backgrounds=backgrounds)
    return _WORKER["objects"], _WORKER["backgrounds"]


def _scene_name(scene_id: int) -> str:
    return f"{scene_id:06d}"


def render_scene(config: RenderConfig, scene_id: int) -> int:
    """Render scene ``scene_id`` into ``split/NNNNNN`` atomically (a temporary folder, then a rename).

    Returns:
        the number of images written (0 when the scene already existed).
    """
    final = config.split_dir / _scene_name(scene_id)
    if final.is_dir():
        return 0
    objects, backgrounds = _load(config)
    tmp = tmp_name(final)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        images = render_scene_images(objects, config.settings(), config.seed, scene_id, backgrounds)
        write_scene(tmp, images, depth_scale=DEPTH_SCALE_MM, atomic=False, fsync=False)
        sync_filesystem(tmp)  # one syncfs makes every file and folder of the scene durable before the rename
        try:
            os.rename(tmp, final)
        except OSError:
            if not final.is_dir():
                raise
            shutil.rmtree(tmp)  # another process finished the same scene first: its copy is identical
            return 0
        fsync_dir(config.split_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return len(images)


def _worker_init(parent_pid: int | None = None) -> None:
    if "moderngl" in sys.modules:  # pragma: no cover - spawn workers start clean
        _log.warning("render worker: moderngl was loaded before LP_NUM_THREADS could be set")
    os.environ.update(WORKER_ENV)
    if parent_pid is not None:
        _die_with_parent(parent_pid)


def _die_with_parent(parent_pid: int) -> None:
    """On Linux, have the kernel end this worker when the process that started it dies, even by
    SIGKILL: an orphaned worker would otherwise wait on its queue for ever, holding its memory (its
    scene, cut short, is a temporary folder that the next run removes)."""
    if not sys.platform.startswith("linux"):  # pragma: no cover - other systems keep their orphans
        return
    import ctypes
    import signal

    with contextlib.suppress(OSError, AttributeError):
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() != parent_pid:  # the parent died before the call: it would never fire
            os._exit(1)


def _timed(config: RenderConfig, scene_id: int) -> tuple[int, float]:
    t0 = time.perf_counter()
    n = render_scene(config, scene_id)
    return n, time.perf_counter() - t0


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the workers now (Ctrl-C, an error): each scene is written
    to a temporary folder and renamed into place, so a scene cut short leaves nothing behind."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # shutdown forgets them
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()


@contextlib.contextmanager
def _worker_environment() -> Iterator[None]:
    """Spawned children copy the parent's environment at start: set WORKER_ENV for the pool's start only."""
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# ---------------------------------------------------------------------------------- dataset level
def _backgrounds_fingerprint(folder: Path | None) -> dict[str, Any] | None:
    if folder is None:
        return None
    from kosnet.render import ImageFolderBackgrounds

    bg = ImageFolderBackgrounds(folder)
    h = hashlib.sha256()
    for p in bg.paths:
        h.update(f"{p.relative_to(bg.root).as_posix()}\0{p.stat().st_size}\n".encode())
    return {"images": len(bg.paths), "sha256": h.hexdigest()}


def _identity(config: RenderConfig, names: list[str], model_bytes: dict[int, str]) -> dict[str, Any]:
    """Everything that determines the bytes of a scene (not the scene count, shards or workers).

    Objects are named by their model name and the hash of their PLY, not by the path they were loaded
    from, so shards on machines that mount the meshes elsewhere agree.
    """
    return {
        "format": RENDER_FORMAT,
        "kosnet_version": __version__,
        "split": config.split,
        "objects": [
            {"obj_id": i + 1, "name": name, "ply_sha256": model_bytes[i + 1]} for i, name in enumerate(names)
        ],
        "resolution": list(config.resolution),
        "images_per_scene": config.images_per_scene,
        "seed": config.seed,
        "uncertainty": config.uncertainty,
        "backgrounds": _backgrounds_fingerprint(config.backgrounds),
        "render": {
            "rgb_ssaa": config.rgb_ssaa,
            "fd_ssaa": config.fd_ssaa,
            "fd_long_side": config.fd_long_side,
            "depth_scale": DEPTH_SCALE_MM,
        },
        "ranges": config.ranges.to_json(),
    }


def _remove_stale(folder: Path, now: float) -> None:
    for p in folder.glob(".*.tmp"):
        with contextlib.suppress(OSError):
            if now - p.stat().st_mtime > STALE_TMP_S:
                p.unlink()


def prepare_dataset(config: RenderConfig) -> None:
    """Write (or check) the dataset-level files: ``models/``, ``camera.json``, ``<split>/kosnet_render.json``.

    Raises:
        DataError: the folder holds a dataset rendered with other arguments or other objects.
    """
    from kosnet.data.bop_models import _ply_bytes

    objects, _ = _load(config)
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    models = out / "models"
    now = time.time()
    # Dataset-level files are shared by every shard: only temporary files old enough to be leftovers go.
    for folder in (out, models, config.split_dir):
        if folder.is_dir():
            _remove_stale(folder, now)
        if (models / "objects.json").is_file():
            names = read_json(models / "objects.json")
            wanted = {str(i + 1): o.name for i, o in enumerate(objects)}
            if names != wanted:
                raise DataError(
                    f"{models / 'objects.json'}: expected the objects {wanted}, found {names}; render other "
                    "objects into another --out folder",
                    field="objects",
                )
    digests = {i + 1: hashlib.sha256(_ply_bytes(o)).hexdigest() for i, o in enumerate(objects)}
    identity = _identity(config, [o.name for o in objects], digests)
    config.split_dir.mkdir(parents=True, exist_ok=True)
    doc_path = config.split_dir / "kosnet_render.json"
    if doc_path.is_file():
        found = read_json(doc_path)
        if found != identity:
            keys = (
                sorted(k for k in identity if found.get(k) != identity[k])
                if isinstance(found, dict)
                else ["*"]
            )
            raise DataError(
                f"{doc_path}: expected the same rendering arguments to resume, found different "
                f"{', '.join(keys)}; use another --out or --split (or the original arguments)",
                field=keys[0] if keys else "arguments",
            )
    write_models(out, objects)
    cam = nominal_camera(config.settings())
    camera_doc = {
        "cx": cam.cx,
        "cy": cam.cy,
        "depth_scale": DEPTH_SCALE_MM,
        "fx": cam.fx,
        "fy": cam.fy,
        "height": cam.height,
        "width": cam.width,
    }
    cam_path = out / "camera.json"
    if cam_path.is_file():
        found = read_json(cam_path)
        if not isinstance(found, dict) or (found.get("width"), found.get("height")) != (
            cam.width,
            cam.height,
        ):
            raise DataError(
                f"{cam_path}: expected images of {cam.width}x{cam.height}, found a dataset of "
                f"{found.get('width') if isinstance(found, dict) else '?'}x"
                f"{found.get('height') if isinstance(found, dict) else '?'}; render other resolutions into "
                "another --out",
                field="resolution",
            )
    for path, doc in ((cam_path, camera_doc), (doc_path, identity)):
        data = dumps_json(doc).encode("ascii")
        if not path.is_file() or path.read_bytes() != data:
            write_bytes_atomic(path, data)


def _clean_leftovers(split_dir: Path, owned: Callable[[int], bool]) -> int:
    removed = 0
    for p in split_dir.glob(f".*{TMP_MARK}*"):
        name = p.name[1:].split(TMP_MARK, 1)[0]
        if name.isdigit() and owned(int(name)):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
            removed += 1
    return removed


def render_dataset(
    config: RenderConfig,
    *,
    workers: int = 1,
    shard_index: int = 0,
    num_shards: int = 1,
    progress: bool = True,
    in_process: bool | None = None,
) -> RenderSummary:
    """Render (or resume) a synthetic BOP dataset with KOS labels.

    Args:
        config: what to render.
        workers: render processes (1: this process, unless ``in_process=False``).
        shard_index, num_shards: render only the scenes with ``scene_id % num_shards == shard_index``.
        progress: show a tqdm progress bar (stderr, when it is a terminal), in images.
        in_process: render in this process (default: when ``workers == 1``).

    Returns:
        A :class:`RenderSummary`.

    Raises:
        DataError: the output folder holds a dataset made with other arguments.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise field_error(KosnetError, "workers", "an integer >= 1", workers)
    start = time.perf_counter()
    owned = scene_ids_for_shard(config.scenes, shard_index, num_shards)
    prepare_dataset(config)
    removed = _clean_leftovers(config.split_dir, lambda s: s % num_shards == shard_index)
    if removed:
        _log.info("removed %d unfinished scene folder(s) of an interrupted run", removed)
    todo = [s for s in owned if not (config.split_dir / _scene_name(s)).is_dir()]
    from tqdm import tqdm

    bar = tqdm(
        total=len(todo) * config.images_per_scene,
        unit="img",
        desc=f"render {config.split}",
        disable=None if progress else True,  # None: a bar on a terminal, nothing in a log file
        file=sys.stderr,
        dynamic_ncols=True,
    )
    rendered = images = 0
    busy = 0.0
    in_process = workers == 1 if in_process is None else in_process
    try:
        if in_process or not todo:
            for s in todo:
                n, dt = _timed(config, s)
                rendered, images, busy = rendered + (n > 0), images + n, busy + dt
                bar.update(config.images_per_scene)
        else:
            # A process pool that notices a dead worker (killed, out of memory, a crash in the GL
            # driver, or a script without a __main__ guard) and fails, where multiprocessing.Pool
            # would start a new worker and wait for ever.
            pool = ProcessPoolExecutor(
                min(workers, len(todo)),
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_worker_init,
                initargs=(os.getpid(),),
            )
            try:
                with _worker_environment():  # the workers start at the first submissions
                    futures = [pool.submit(_timed, config, s) for s in todo]
                for future in as_completed(futures):
                    n, dt = future.result()
                    rendered, images, busy = rendered + (n > 0), images + n, busy + dt
                    bar.update(config.images_per_scene)
            except BrokenProcessPool:
                raise RenderError(
                    "render workers: a worker process died (killed, out of memory, or a crash in the "
                    "GL driver; a script that calls render_dataset with workers > 1 must do so under "
                    "`if __name__ == \"__main__\":`). The scenes finished are kept: run again to resume"
                ) from None
            except BaseException:
                _stop(pool)
                raise
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
    finally:
        bar.close()
    return RenderSummary(
        str(config.out),
        config.split,
        shard_index,
        num_shards,
        len(owned),
        len(owned) - len(todo),
        rendered,
        images,
        time.perf_counter() - start,
        workers,
        busy,
    )


def render_scratch_dataset(
    objects: Sequence[str],
    *,
    scenes: int = 1,
    images_per_scene: int = 2,
    split: str = "test",
    seed: int = 0,
    prefix: str = "kosnet_",
) -> Path:
    """A tiny dataset (128x128) rendered in this process into a new temporary folder, so that a script
    given no data still runs end to end. Returns the folder."""
    out = Path(tempfile.mkdtemp(prefix=prefix))
    render_dataset(
        RenderConfig(out=out, objects=tuple(objects), scenes=scenes, images_per_scene=images_per_scene,
                     split=split, seed=seed),
        in_process=True,
    )
    return out


def parse_objects(text: str | Sequence[str]) -> tuple[str, ...]:
    """``"mug,plate"`` -> ("mug", "plate")."""
    items = text.split(",") if isinstance(text, str) else list(text)
    return tuple(i.strip() for i in items if i.strip())
