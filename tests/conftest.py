"""Keep torch's thread pool within this worker's share of the cores under pytest-xdist: OpenMP
threads that oversubscribe the CPU spin against each other and slow a test many times over.
It applies to every test that imports torch."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(autouse=True, scope="session")
def _torch_threads_per_worker():
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1:
        import torch  # only torch's thread pool; importing it here costs ~1 s once per worker

        torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))
    yield
