"""Two gloo processes average the same gradients as one process computing both batches."""

import os
import socket
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from test_trainer import SMALL_TEACHER, small

from panohair.teachers.synthetic.teacher import SyntheticTeacher
from panohair.train.trainer import Trainer, leave_process_group


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_main(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update({"WORLD_SIZE": str(world), "RANK": str(rank), "MASTER_ADDR": "127.0.0.1",
                       "MASTER_PORT": str(port)})
    torch.set_num_threads(1)
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        trainer = Trainer(small(Path(out) / "run"), teacher=SyntheticTeacher(SMALL_TEACHER))
        trainer.backward()
        torch.save({n: p.grad for n, p in trainer.model.named_parameters()}, Path(out) / f"grad{rank}.pt")
        leave_process_group()
    finally:
        if dist.is_initialized():  # a failure above: leave without waiting for the other rank
            dist.destroy_process_group()


def test_two_gloo_processes_average_the_single_process_gradients(tmp_path, monkeypatch):
    mp.spawn(_rank_main, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    reduced = [torch.load(tmp_path / f"grad{r}.pt") for r in range(2)]
    for name in reduced[0]:
        assert torch.equal(reduced[0][name], reduced[1][name]), name  # every rank holds the mean

    monkeypatch.delenv("WORLD_SIZE", raising=False)
    single = Trainer(small(tmp_path / "single"), teacher=SyntheticTeacher(SMALL_TEACHER))
    per_rank = []
    for rank in range(2):  # the batch each rank drew: the generator is a function of the rank
        single.rank = rank
        single.backward()
        per_rank.append({n: p.grad.clone() for n, p in single.model.named_parameters()})
    for name in reduced[0]:
        expect = (per_rank[0][name] + per_rank[1][name]) / 2
        torch.testing.assert_close(reduced[0][name], expect, rtol=1e-5, atol=1e-7)
    assert any(per_rank[0][n].abs().sum() > 0 for n in per_rank[0])
    assert not all(torch.equal(per_rank[0][n], per_rank[1][n]) for n in per_rank[0])  # distinct batches
