"""Rerun recording of a training run (``kosnet train --rerun OUT.rrd``).

Every step logs the total and per-head losses, the learning rate and the throughput on the ``step``
timeline; every ``every`` steps it also logs the batch's first image with its target and predicted
belief maps, and, for KOSNet, the target and predicted azimuth histograms at the target's centre peak.
Entities (per object ``<obj>``):

- ``train/loss``, ``train/loss/<head>``, ``train/lr``, ``train/images_per_s``: scalars;
- ``sample/image``: the network input (uint8 RGB);
- ``sample/<obj>/target/<map>``, ``sample/<obj>/pred/<map>``: RGBA overlays of ``center``,
  ``north`` and ``circle`` (KOSNet) or ``centroid`` and ``corners`` (the max over the 8 corner maps, DOPE),
  at the input size;
- ``charts/<obj>/azimuth_target``, ``charts/<obj>/azimuth_pred``: bar charts (KOSNet).

The ``.rrd`` is written under a temporary name and published when training ends or is interrupted
(:meth:`fusion.rerun_viz.RerunLogger.close`). A resumed run records from the step it resumes at.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

__all__ = ["TrainingRecorder"]

_COLOURS = {
    "center": (255, 40, 40),
    "north": (40, 255, 40),
    "circle": (255, 220, 0),
    "centroid": (255, 40, 40),
    "corners": (40, 160, 255),
}


class TrainingRecorder:
    """Log training losses and samples to a Rerun recording.

    Args:
        path: the ``.rrd`` file to write.
        objects: object names, in the network's channel-block order.
        every: steps between logged samples (>= 1).
    """

    def __init__(self, path: str | Path, objects: Sequence[str], every: int = 50) -> None:
        from fusion.rerun_viz import RerunLogger, open_recording

        if not isinstance(every, int) or every < 1:
            from kosnet.errors import KosnetError, field_error

            raise field_error(KosnetError, "rerun_every", "an integer >= 1", every)
        self.objects = tuple(objects)
        self.every = every
        self._log = RerunLogger(open_recording("kosnet-train", save=path, option="rerun"), save=path)

    def step(
        self,
        step: int,
        values: Mapping[str, float],
        lr: float,
        images_per_s: float,
        batch: Mapping[str, torch.Tensor] | None = None,
        outputs: Mapping | None = None,
    ) -> None:
        """Log step ``step``: scalars always, the sample when ``step`` is a multiple of ``every``.

        Args:
            values: ``loss`` and the per-head losses.
            batch, outputs: the step's batch and network outputs (final maps are read).
        """
        lg = self._log
        lg.set_step(step)
        for name, value in values.items():
            lg.scalar("train/loss" if name == "loss" else f"train/loss/{name}", float(value))
        lg.scalar("train/lr", float(lr))
        lg.scalar("train/images_per_s", float(images_per_s))
        if batch is None or outputs is None or step % self.every:
            return
        with torch.no_grad():
            self._sample(batch, outputs)

    def _sample(self, batch: Mapping[str, torch.Tensor], outputs: Mapping) -> None:
        from fusion.rerun_viz import heatmap_rgba

        lg = self._log
        image = batch["image"][0].detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy()
        H, W = image.shape[:2]
        lg.image("sample/image", (image * 255.0 + 0.5).astype(np.uint8))
        n = len(self.objects)
        for source, maps in (("target", batch), ("pred", outputs)):
            for j, name in enumerate(self.objects):
                for key, belief in _belief_maps(maps, j, n).items():
                    rgba = heatmap_rgba(belief, _COLOURS[key], (W, H))
                    lg.image(f"sample/{name}/{source}/{key}", rgba)
        if "azimuth" not in batch or "azimuth" not in outputs:
            return
        for j, name in enumerate(self.objects):
            target = _block(batch["azimuth"], j, n)
            centre = target.amax(dim=0)
            if float(centre.max()) <= 0.0:
                continue  # no instance of this object in the sample
            y, x = np.unravel_index(int(torch.argmax(centre)), tuple(centre.shape))
            lg.histogram(f"{name}/azimuth_target", target[:, y, x].cpu().numpy())
            pred = _block(outputs["azimuth"], j, n)[:, y, x].clamp_min(0.0)
            lg.histogram(f"{name}/azimuth_pred", pred.cpu().numpy())

    def close(self) -> Path | None:
        """Publish the recording; returns its path."""
        return self._log.close()


def _block(maps: torch.Tensor, j: int, n: int) -> torch.Tensor:
    """Object ``j``'s channels of sample 0 of a (B, n C, h, w) tensor, as float (C, h, w)."""
    t = maps[0].detach().float()
    per = t.shape[0] // n
    return t[j * per : (j + 1) * per]


def _belief_maps(maps: Mapping, j: int, n: int) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    if "keypoints" in maps:
        kp = _block(maps["keypoints"], j, n)
        out["center"], out["north"] = kp[0].cpu().numpy(), kp[1].cpu().numpy()
        if "circle" in maps:
            out["circle"] = _block(maps["circle"], j, n)[0].cpu().numpy()
    elif "beliefs" in maps:
        bel = _block(maps["beliefs"], j, n)
        out["corners"] = bel[:8].amax(dim=0).cpu().numpy()
        out["centroid"] = bel[8].cpu().numpy()
    return out
