"""Run by ``torchrun`` in test_ddp.py: trains on the synthetic dataset, then writes this rank's
parameter digest (a test artefact, beside the run folder) so the test can compare ranks."""

from __future__ import annotations

import argparse
import hashlib
import os
from pathlib import Path

import torch
from synthetic import SyntheticKosDataset  # this script's folder is on sys.path when run as a script

from kosnet.train import TrainConfig, train


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", required=True)
    parser.add_argument("--steps", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = SyntheticKosDataset(8, (32, 32), "kosnet-kp2", augment=True)
    config = TrainConfig(steps=args.steps, batch_size=4, precision="fp32", device="cpu", checkpoint_every=2)
    result = train(config, data, args.out, progress=False)
    h = hashlib.sha256()
    # Parameters only: BN running statistics are per rank until DDP's next forward broadcasts rank 0's.
    for _, p in sorted(result.model.named_parameters()):
        h.update(p.detach().float().contiguous().numpy().tobytes())
    rank = int(os.environ["RANK"])
    Path(args.out).parent.joinpath(f"digest.{rank}").write_text(
        f"{result.rank} {result.step} {h.hexdigest()}"
    )


if __name__ == "__main__":
    main()
