"""Under DDP (2 CPU processes, gloo), `dist_weighted_loss` gives the gradient of Eq. 5 over the *global* batch."""
import socket
import pytest

torch = pytest.importorskip("torch")
import torch.distributed as dist
import torch.multiprocessing as mp
from advguide.weights import dist_weighted_loss, weighted_loss

X = torch.linspace(-1, 1, 16).reshape(8, 2)
Y = torch.tensor([0.3, -1.0, 2.0, 0.5, 1.5, -0.2, 0.0, 1.0])
W = torch.tensor([1.0, 0.0, 3.0, 0.5, 2.0, 0.0, 0.0, 0.0])      # local sums 4.5 and 2: a local mean would be wrong

def model():
    torch.manual_seed(0)
    return torch.nn.Linear(2, 1)

def per_sample(m, x, y): return ((m(x).squeeze(-1) - y) ** 2)

def worker(rank, world, port, out):
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    m = torch.nn.parallel.DistributedDataParallel(model())
    sl = slice(rank * 4, rank * 4 + 4)
    loss = dist_weighted_loss(per_sample(m, X[sl], Y[sl]), W[sl])
    loss.backward()
    if rank == 0: torch.save([p.grad for p in m.module.parameters()], out)
    dist.barrier()
    dist.destroy_process_group()
    import os
    os._exit(0)                                 # skip finalization: gloo's threads can abort an exiting process (~1 run in 16)

def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]

def test_two_process_gradient_equals_single_process(tmp_path):
    m = model()
    ref = weighted_loss(per_sample(m, X, Y), W)
    ref.backward()
    out = tmp_path / "grads.pt"
    mp.spawn(worker, args=(2, free_port(), str(out)), nprocs=2, join=True)
    got = torch.load(out)
    for g, p in zip(got, m.parameters()): torch.testing.assert_close(g, p.grad)

def test_without_distributed_it_is_weighted_loss():
    l = torch.tensor([1.0, 2.0, 4.0])
    assert dist_weighted_loss(l, torch.tensor([1.0, 1.0, 0.0])).item() == pytest.approx(1.5)
