"""``train(config, dataset, out_dir)``: the training loop behind ``kosnet train``.

Writes ``OUT/checkpoint.pt`` (resumable state), ``OUT/log.jsonl`` (one line per step),
``OUT/model.safetensors`` and ``OUT/model.json``. Running it again with the same ``OUT``
continues from the checkpoint; a run resumed at step k ends with the same weights (to float
rounding, 1e-5 in tests) as one that never stopped, because the data order is a function of
(seed, epoch), each sample's augmentation a function of (seed, epoch, index), and every other
piece of state (weights, BN statistics, Adam, schedule, RNGs) is in the checkpoint.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import random
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from kosnet.errors import DataError, KosnetError, field_error
from kosnet.model.factory import build
from kosnet.model.precision import resolve_precision
from kosnet.model.weights import atomic_write, load_weights, save_weights
from kosnet.train.checkpoint import get_rng_state, load_checkpoint, save_checkpoint, set_rng_state
from kosnet.train.config import TrainConfig, TrainConfigError, positive_int
from kosnet.train.data import ResumableSampler, SeededSamples
from kosnet.train.distributed import DistInfo, all_reduce_mean, init_distributed
from kosnet.train.loss import belief_loss, check_batch

__all__ = ["train", "TrainResult", "TrainingError", "RESUME_FIELDS"]

log = logging.getLogger(__name__)

CHECKPOINT = "checkpoint.pt"
WEIGHTS = "model.safetensors"
SNAPSHOT = "model_step{step:06d}.safetensors"
LOG = "log.jsonl"

RESUME_FIELDS = (
    "arch",
    "model_config",
    "objects",
    "batch_size",
    "seed",
    "lr",
    "lr_decay",
    "lr_decay_every_epochs",
    "lr_decay_every_steps",
    "weight_decay",
    "loss_weights",
    "angle_ce",
    "precision",
)
"""Settings a resumed run must share with its checkpoint (the others, e.g. steps, may change)."""

_WINDOW = 50  # steps averaged for the final metrics


class TrainingError(KosnetError):
    """Training cannot go on (a non-finite loss, a dataset too small for the batch)."""


@dataclass
class TrainResult:
    """What a call to :func:`train` did.

    Attributes:
        out_dir: the run folder.
        step: the step reached (the total).
        start_step: where this call began (0, or the checkpoint's step when resumed).
        metrics: the figures written to ``model.json``.
        model: the trained network (unwrapped from DDP), in train mode.
        rank: this process's DDP rank (0 in a single process; only rank 0 writes files).
        precision: the precision it ran in, ``"bf16"`` or ``"fp32"`` (``auto`` resolved).
    """

    out_dir: Path
    step: int
    start_step: int
    metrics: dict[str, Any]
    model: nn.Module = field(repr=False)
    rank: int = 0
    precision: str = "fp32"


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def _build_model(config: TrainConfig) -> nn.Module:
    model = build(config.arch, config.model_config, config.objects, backbone_weights=config.backbone_weights)
    if config.init is not None:
        init_model, meta = load_weights(config.init)
        for key, ours in (
            ("arch", config.arch),
            ("config", config.model_config),
            ("objects", list(config.objects)),
        ):
            if meta[key] != ours and not (key == "arch" and _warm_start_arch(meta[key], ours)):
                raise field_error(
                    TrainConfigError, f"init.{key}", f"{ours!r} (this run's setting)", meta[key]
                )
        if meta["arch"] == config.arch:
            model.load_state_dict(init_model.state_dict())
        else:
            copied, fresh = warm_start(model, init_model.state_dict())
            log.info(
                "init: %s weights into %s: %d tensors copied, %d new (%s)",
                meta["arch"],
                config.arch,
                len(copied),
                len(fresh),
                ", ".join(sorted({k.rsplit(".", 2)[0] for k in fresh})),
            )
    return model


def _warm_start_arch(theirs: str, ours: str) -> bool:
    """KOSNet KP2 and KP7 share the backbone and branches: either can start the other."""
    return theirs.startswith("kosnet-") and ours.startswith("kosnet-")


def warm_start(model: nn.Module, state: dict[str, torch.Tensor]) -> tuple[list[str], list[str]]:
    """Copy every tensor of ``state`` whose name and shape ``model`` shares; returns (copied, kept).

    KP2 into KP7 copies the backbone and the four branches; the keypoint stream, whose channel counts
    differ, keeps its fresh initialisation.
    """
    own = model.state_dict()
    copied = [k for k, v in state.items() if k in own and own[k].shape == v.shape]
    own.update({k: state[k] for k in copied})
    model.load_state_dict(own)
    done = set(copied)
    return copied, [k for k in own if k not in done]


def _check_resume(config: TrainConfig, saved: dict[str, Any]) -> None:
    ours = config.to_json()
    for key in RESUME_FIELDS:
        if saved.get(key) != ours[key]:
            raise TrainConfigError(
                f"{key}: the checkpoint was trained with {saved.get(key)!r}, "
                f"this run asks for {ours[key]!r}; "
                "use the same settings to resume, or a new --out to start a new run",
                field=key,
            )


def _check_resume_data(identity: dict[str, Any] | None, saved: dict[str, Any] | None) -> None:
    """The samples a resumed run draws must be those of its checkpoint: the same data, input size,
    labels and augmentation (a checkpoint written before this was recorded is not checked)."""
    if identity is None or saved is None:
        return
    key, was, now = "data", saved, identity
    while isinstance(was, dict) and isinstance(now, dict):  # down to the first setting that differs
        diff = [k for k in sorted(set(was) | set(now)) if was.get(k) != now.get(k)]
        if not diff:
            return
        key, was, now = f"{key}.{diff[0]}", was.get(diff[0]), now.get(diff[0])
    raise TrainConfigError(
        f"{key}: the checkpoint was trained with {was!r}, this run asks for {now!r}; "
        "use the same data and settings to resume, or a new --out to start a new run",
        field=key,
    )


def _truncate_log(path: Path, step: int) -> None:
    """Drop log lines past ``step`` (written after the last checkpoint of an interrupted run)."""
    if not path.is_file():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= step:
                kept.append(line)
        except (json.JSONDecodeError, KeyError, TypeError):
            break  # a torn last line
    text = "".join(line + "\n" for line in kept)
    atomic_write(path, lambda f: f.write(text.encode()))


def _remove_leftovers(out: Path) -> list[Path]:
    """Delete the temporary files of writes that a killed run left (``.checkpoint.pt.*.tmp``, ...).

    Only rank 0 writes into ``out``, and one run owns its ``out``, so any such file is a leftover.
    """
    removed = []
    if not out.is_dir():
        return removed
    for name in (CHECKPOINT, WEIGHTS, LOG, "model.json"):
        for tmp in out.glob(f".{name}.*.tmp"):
            try:
                tmp.unlink()
            except OSError:
                continue
            removed.append(tmp)
    if removed:
        log.info("removed %d temporary file(s) of an interrupted run in %s", len(removed), out)
    return removed


def _steps_per_epoch(n: int, info: DistInfo, per_rank: int) -> int:
    per_rank_samples = math.ceil(n / info.world_size)
    steps = per_rank_samples // per_rank
    if steps < 1:
        raise field_error(
            DataError, "dataset", f"at least {per_rank * info.world_size} samples (one batch per process)", n
        )
    return steps


def train(
    config: TrainConfig,
    dataset: Dataset,
    out_dir: str | Path,
    *,
    train_command: str | list[str] | None = None,
    data_seeds: Any = None,
    progress: bool = True,
    rerun: str | Path | None = None,
    rerun_every: int = 50,
    snapshot_every: int | None = None,
) -> TrainResult:
    """Train (or resume training) a network on ``dataset``.

    Args:
        config: the settings.
        dataset: a map-style dataset of team-contracts samples (``image`` (3, H, W) RGB in [0, 1],
            targets at stride 8). For exact resumes its augmentation must be a function of
            (epoch, index): either it has ``set_epoch(epoch)`` and seeds itself from (seed, epoch,
            index), like ``BopKosDataset``, or it draws from the python / numpy / torch global
            RNGs, which are seeded per sample here (:mod:`kosnet.train.data`).
        out_dir: the run folder; a ``checkpoint.pt`` there is resumed.
        train_command: recorded in ``model.json``.
        data_seeds: recorded in ``model.json`` (default: ``dataset.data_seeds`` if it has one).
        progress: show a tqdm bar (rank 0, when stderr is a terminal) with images/s.
        rerun: a ``.rrd`` file to record losses and samples to (rank 0;
            :class:`~kosnet.train.recorder.TrainingRecorder`), or None.
        rerun_every: steps between recorded samples.
        snapshot_every: every this many steps (before the last), also write the weights as they are
            then to ``model_step{STEP:06d}.safetensors`` with a sidecar (rank 0), the checkpoints of a
            learning curve; None for none. A resumed run keeps the snapshots already written.

    Returns:
        A :class:`TrainResult`.

    Raises:
        TrainConfigError: settings that contradict the checkpoint or the ``init`` weights.
        WeightsError: an unreadable checkpoint or init file.
        DataError: batches that do not fit the network's heads, or too few samples.
        TrainingError: a non-finite loss.
    """
    out = Path(out_dir)
    if snapshot_every is not None:
        positive_int("snapshot_every", snapshot_every)
    info = init_distributed(config.device)
    try:
        return _train(
            config, dataset, out, info, train_command, data_seeds, progress, rerun, rerun_every,
            snapshot_every,
        )
    finally:
        if info.owns_group:
            torch.distributed.destroy_process_group()


def _train(  # noqa: PLR0913 (the public train()'s arguments, passed through)
    config, dataset, out, info, train_command, data_seeds, progress, rerun, rerun_every, snapshot_every
) -> TrainResult:
    from tqdm import tqdm

    if config.batch_size % info.world_size:
        raise field_error(
            TrainConfigError,
            "batch_size",
            f"a multiple of the {info.world_size} processes",
            config.batch_size,
        )
    per_rank = config.batch_size // info.world_size
    steps_per_epoch = _steps_per_epoch(len(dataset), info, per_rank)
    total = config.steps if config.steps is not None else max(1, round(config.epochs * steps_per_epoch))
    decay_every = config.lr_decay_every_steps or max(1, round(config.lr_decay_every_epochs * steps_per_epoch))

    # Initial weights: the same on every rank (DDP also broadcasts them from rank 0).
    random.seed(config.seed)
    np.random.seed(config.seed)
    torch.manual_seed(config.seed)
    ckpt_path = out / CHECKPOINT
    if info.is_main:
        _remove_leftovers(out)
    ckpt = load_checkpoint(ckpt_path) if ckpt_path.is_file() else None
    identify = getattr(dataset, "identity", None)
    data_identity = identify() if callable(identify) else None
    saved_precision = ckpt["config"].get("precision") if ckpt is not None else None
    precision = resolve_precision(config.precision, info.device, checkpoint=saved_precision)
    config = replace(config, precision=precision)
    if ckpt is not None:
        _check_resume(config, ckpt["config"])
        _check_resume_data(data_identity, ckpt.get("data"))
        model = build(config.arch, config.model_config, config.objects)
        model.load_state_dict(ckpt["model"])
    else:
        model = _build_model(config)
    model.to(info.device)
    if config.channels_last:
        model.to(memory_format=torch.channels_last)
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=decay_every, gamma=config.lr_decay)
    step = 0
    window: collections.deque = collections.deque(maxlen=_WINDOW)
    loss_names: list[str] = []  # per-head entries of the log, fixed by the first step
    if ckpt is not None:
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        set_rng_state(ckpt["rng"])
        step = int(ckpt["step"])
        window.extend(ckpt.get("metrics", {}).get("window", []))
        loss_names = list(ckpt.get("metrics", {}).get("loss_names", []))
        if ckpt.get("world_size", 1) != info.world_size:
            log.warning(
                "resuming a %s-process run on %s processes: the data order changes",
                ckpt.get("world_size", 1),
                info.world_size,
            )
        log.info("resuming %s at step %d", ckpt_path, step)
    start_step = step
    ddp_model: nn.Module = model
    if info.distributed:
        ddp_model = nn.parallel.DistributedDataParallel(
            model, device_ids=[info.device.index] if info.device.type == "cuda" else None
        )

    sampler = ResumableSampler(dataset, info.world_size, info.rank, config.seed)
    loader = DataLoader(
        SeededSamples(dataset),
        batch_size=per_rank,
        sampler=sampler,
        drop_last=True,
        num_workers=config.num_workers,
        persistent_workers=config.num_workers > 0,
        pin_memory=info.device.type == "cuda",
        generator=torch.Generator().manual_seed(config.seed),  # keeps the global RNG untouched
    )
    heads = model.heads
    bf16 = config.precision == "bf16"
    input_size: list[int] | None = None
    log_file = None
    recorder = None
    if info.is_main:
        if rerun is not None:
            from kosnet.train.recorder import TrainingRecorder

            recorder = TrainingRecorder(rerun, config.objects, rerun_every)
        out.mkdir(parents=True, exist_ok=True)
        _truncate_log(out / LOG, step)
        log_file = open(out / LOG, "a")  # noqa: SIM115 (closed in finally)
    bar = tqdm(
        total=total * config.batch_size,
        initial=step * config.batch_size,
        unit="img",
        unit_scale=False,
        disable=None if (progress and info.is_main) else True,  # None: only on a terminal
        dynamic_ncols=True,
        desc="train",
    )

    def checkpoint() -> None:
        if not info.is_main:
            return
        epoch, position = divmod(step, steps_per_epoch)
        save_checkpoint(
            ckpt_path,
            {
                "step": step,
                "epoch": epoch,
                "position": position,
                "config": config.to_json(),
                "data": data_identity,
                "world_size": info.world_size,
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "rng": get_rng_state(),
                "metrics": {"window": list(window), "loss_names": loss_names},
            },
        )

    seeds = data_seeds if data_seeds is not None else getattr(dataset, "data_seeds", None)

    def publish(name: str, metrics: dict[str, Any], **extra: Any) -> None:
        """The weights as they are now, with their sidecar (rank 0 calls this)."""
        save_weights(
            model,
            out / name,
            input_size=input_size,
            train_command=train_command,
            data_seeds=seeds,
            metrics=metrics,
            extra={"train_config": config.to_json(), "stride": model.stride, **extra},
        )

    last_saved = step
    consistent = True
    throughput: list[float] = []
    try:
        tick = time.perf_counter()
        while step < total:
            epoch, position = divmod(step, steps_per_epoch)
            sampler.set_epoch(epoch)
            sampler.start = position * per_rank
            for batch in loader:
                batch = {
                    k: v.to(info.device, non_blocking=True) for k, v in batch.items() if torch.is_tensor(v)
                }
                image = batch["image"]
                if input_size is None:
                    input_size = [int(image.shape[-1]), int(image.shape[-2])]
                if config.channels_last:
                    image = image.contiguous(memory_format=torch.channels_last)
                with torch.autocast(info.device.type, dtype=torch.bfloat16, enabled=bf16):
                    outputs = ddp_model(image)
                if step == start_step:
                    check_batch(batch, outputs, heads)
                loss, per_head = belief_loss(outputs, batch, config.loss_weights, config.angle_ce)
                if not torch.isfinite(loss):
                    raise TrainingError(
                        f"loss: expected a finite value, found {loss.item()} at step {step} "
                        "(lower --lr, or check the targets)",
                        field="loss",
                    )
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                lr = optimizer.param_groups[0]["lr"]
                consistent = False  # weights updated but `step` not yet: no checkpoint in between
                optimizer.step()
                scheduler.step()
                step += 1
                consistent = True
                values = all_reduce_mean(
                    torch.stack([loss.detach(), *per_head.values()]).float(), info
                ).tolist()
                now = time.perf_counter()
                images_per_s = config.batch_size / max(now - tick, 1e-9)
                tick = now
                throughput.append(images_per_s)
                window.append(values)
                loss_names = list(per_head)
                losses = dict(zip(per_head, values[1:], strict=True))
                if log_file is not None:
                    record = {
                        "step": step,
                        "epoch": step / steps_per_epoch,
                        "loss": values[0],
                        "losses": losses,
                        "lr": lr,
                        "images_per_s": images_per_s,
                    }
                    log_file.write(json.dumps(record) + "\n")
                    log_file.flush()
                if recorder is not None:
                    recorder.step(step, {"loss": values[0], **losses}, lr, images_per_s, batch, outputs)
                bar.update(config.batch_size)
                bar.set_postfix(loss=f"{values[0]:.4g}", refresh=False)
                if step % config.log_every == 0 or step == total:
                    log.info(
                        "step %d/%d loss %.5g lr %.3g %.1f img/s", step, total, values[0], lr, images_per_s
                    )
                if info.is_main and snapshot_every and step % snapshot_every == 0 and step < total:
                    so_far = {"steps": step, "epochs": step / steps_per_epoch}
                    so_far["images"] = step * config.batch_size
                    publish(SNAPSHOT.format(step=step), so_far, snapshot_of_steps=total)
                if step % config.checkpoint_every == 0 or step == total:
                    checkpoint()
                    last_saved = step
                if step >= total:
                    break
    except KeyboardInterrupt:
        if consistent and step != last_saved:
            checkpoint()
        log.warning("interrupted at step %d; run the same command again to resume", step)
        raise
    finally:
        bar.close()
        if log_file is not None:
            log_file.close()
        if recorder is not None:
            recorder.close()

    metrics = _metrics(window, loss_names, step, steps_per_epoch, config.batch_size, throughput)
    if info.is_main:
        if input_size is None:  # resumed at or past the end: read the size from one sample
            sample = dataset[0]["image"]
            input_size = [int(sample.shape[-1]), int(sample.shape[-2])]
        publish(WEIGHTS, metrics)
    if info.distributed:
        torch.distributed.barrier()
    return TrainResult(
        out_dir=out,
        step=step,
        start_step=start_step,
        metrics=metrics,
        model=model,
        rank=info.rank,
        precision=config.precision,
    )


def _metrics(window, loss_names, step, steps_per_epoch, batch_size, throughput) -> dict[str, Any]:
    metrics: dict[str, Any] = {"steps": step, "epochs": step / steps_per_epoch, "images": step * batch_size}
    if window:
        rows = list(window)
        mean = [sum(col) / len(rows) for col in zip(*rows, strict=True)]
        metrics["final_loss"] = mean[0]
        if len(mean) == len(loss_names) + 1:
            metrics["final_losses"] = dict(zip(loss_names, mean[1:], strict=True))
    if len(throughput) > 1:
        tail = throughput[1:]  # the first step includes warm-up
        metrics["images_per_s"] = sum(tail) / len(tail)
    return metrics
