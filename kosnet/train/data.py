"""Deterministic, resumable data order for training (single process or DDP).

The order of epoch e is a permutation drawn from (seed, e), sharded over ranks exactly like
:class:`torch.utils.data.DistributedSampler`. The sampler yields ``(index, epoch, sample_seed)``
keys; :class:`SeededSamples` then calls ``dataset.set_epoch(epoch)`` when the dataset has it (as
:class:`kosnet.data.dataset.BopKosDataset` does: it seeds its own generator from (seed, epoch,
index)) and produces the sample with the python, numpy and torch global RNGs seeded from
``sample_seed``, for datasets that draw from those. Either way a sample's augmentation does not
depend on worker count, persistent workers, prefetching or where a run was resumed. A resumed run
skips the batches already seen in its epoch without loading them.
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch
from torch.utils.data import Dataset, DistributedSampler

__all__ = ["ResumableSampler", "SeededSamples", "sample_seed", "seeded_rngs"]


def sample_seed(seed: int, epoch: int, index: int) -> int:
    """A 32-bit seed that is a pure function of (seed, epoch, index)."""
    return int(np.random.SeedSequence([seed, epoch, index]).generate_state(1)[0])


@contextmanager
def seeded_rngs(seed: int) -> Iterator[None]:
    """Seed python, numpy and torch (CPU) global RNGs with ``seed``; restore them on exit."""
    py_state, np_state, torch_state = random.getstate(), np.random.get_state(), torch.get_rng_state()
    random.seed(seed)
    np.random.seed(seed)
    torch.default_generator.manual_seed(seed)  # CPU only: CUDA generators stay untouched
    try:
        yield
    finally:
        random.setstate(py_state)
        np.random.set_state(np_state)
        torch.set_rng_state(torch_state)


class ResumableSampler(DistributedSampler):
    """A :class:`DistributedSampler` (shuffled, padded) that can start mid-epoch and yields
    ``(index, epoch, sample_seed)`` keys for :class:`SeededSamples`.

    Args:
        dataset: the map-style dataset (only its length is used).
        num_replicas, rank: the DDP world (1, 0 for a single process).
        seed: the training seed.

    Set ``set_epoch(e)`` and ``start`` (samples of this rank's epoch to skip) before iterating.
    """

    def __init__(self, dataset: Dataset, num_replicas: int, rank: int, seed: int) -> None:
        super().__init__(
            dataset, num_replicas=num_replicas, rank=rank, shuffle=True, seed=seed, drop_last=False
        )
        self.start = 0

    def __iter__(self) -> Iterator[tuple[int, int, int]]:
        indices = list(super().__iter__())
        for index in indices[self.start :]:
            yield index, self.epoch, sample_seed(self.seed, self.epoch, index)


class SeededSamples(Dataset):
    """Wraps a dataset so that ``self[(index, epoch, seed)]`` is ``dataset[index]`` of that epoch
    (``dataset.set_epoch(epoch)`` when it exists; this runs in whichever worker loads the sample)
    under :func:`seeded_rngs`."""

    def __init__(self, dataset: Dataset) -> None:
        self.dataset = dataset
        self._set_epoch = getattr(dataset, "set_epoch", None)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int, int]):
        index, epoch, seed = key
        if self._set_epoch is not None:
            self._set_epoch(epoch)
        with seeded_rngs(seed):
            return self.dataset[index]
