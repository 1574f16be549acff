"""DistributedDataParallel: two CPU processes (gloo) train on a few scenes and end identical."""
from __future__ import annotations

import hashlib
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from helpers import synth_root


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, data: str, out: str, hashes: str) -> None:
    import os

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    import torch.distributed as dist

    from sneroadseg.workflows.train import TrainConfig, train

    torch.set_num_threads(1)
    r = train(TrainConfig(data=data, val_fraction=0.25, size=(64, 32), levels=2, epochs=2, batch_size=2,
                          lr=0.02, patience=None, out=out, device="cpu", num_threads=1, progress=False,
                          in_memory=True))
    h = hashlib.sha256()
    for k, v in sorted(r.model.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    Path(hashes, f"rank{rank}.txt").write_text(h.hexdigest())
    # Both ranks tear gloo down together: a rank whose peer had already closed its
    # connections aborted once at exit ("terminate called without an active exception").
    dist.barrier()
    dist.destroy_process_group()


@pytest.mark.slow
def test_two_gloo_ranks_end_with_identical_weights(tmp_path: Path) -> None:
    synth_root(tmp_path / "data", 8, 3, (64, 32))
    mp.spawn(_worker, args=(2, _free_port(), str(tmp_path / "data"), str(tmp_path / "run"), str(tmp_path)),
             nprocs=2, join=True)
    h0, h1 = (tmp_path / "rank0.txt").read_text(), (tmp_path / "rank1.txt").read_text()
    assert h0 == h1
    # only rank 0 wrote the run files, and it logged both epochs
    assert (tmp_path / "run/last.pt").is_file() and (tmp_path / "run/log.csv").read_text().count("\n") == 3
    from sneroadseg.model.checkpoint import load_checkpoint

    ck = load_checkpoint(tmp_path / "run/last.pt")
    h = hashlib.sha256()
    for k, v in sorted(ck["state_dict"].items()):
        h.update(k.encode())
        h.update(v.contiguous().numpy().tobytes())
    assert h.hexdigest() == h0
