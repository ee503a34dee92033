"""Critic training under torch.distributed (2 CPU processes, gloo): synchronized networks, per-rank batches, checkpoints."""
import socket
import pytest
torch = pytest.importorskip("torch")
import torch.distributed as dist
import torch.multiprocessing as mp
from advguide.critic import CriticConfig, train_critic, chain_dataset

CFG = dict(method="iql", arch="mlp", action_group=1, updates=6, batch_size=32, checkpoint_every=3)

def worker(rank, world, port, ckpt, out):
    import os                                                   # the environment a launcher (torchrun, accelerate) sets up;
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    tab, feats = chain_dataset(30, seed=0)                      # train_critic joins the process group itself
    critic, hist = train_critic(tab, feats, CriticConfig(**CFG), ckpt_dir=ckpt, device="cpu", progress=False)
    flat = torch.cat([p.detach().flatten() for p in critic.q.parameters()] + [p.detach().flatten() for p in critic.v.parameters()])
    gathered = [torch.zeros_like(flat) for _ in range(world)]; dist.all_gather(gathered, flat)
    losses = [None] * world; dist.all_gather_object(losses, hist[0])
    if rank == 0: torch.save({"params": gathered, "losses": losses}, out)
    dist.destroy_process_group()

def free_port():
    with socket.socket() as s: s.bind(("127.0.0.1", 0)); return s.getsockname()[1]

def test_two_processes_stay_in_sync_and_checkpoint(tmp_path):
    out, ckpt = tmp_path / "res.pt", tmp_path / "ckpt"
    mp.spawn(worker, args=(2, free_port(), str(ckpt), str(out)), nprocs=2, join=True)
    res = torch.load(out)
    torch.testing.assert_close(res["params"][0], res["params"][1])          # DDP kept the ranks identical
    assert res["losses"][0] != res["losses"][1]                             # ...while each rank drew its own batch
    state = torch.load(ckpt / "critic.pt", weights_only=False)
    assert state["step"] == 6 and len(state["gens"]) == 2
    tab, feats = chain_dataset(30, seed=0)
    with pytest.raises(ValueError, match="written by 2 processes, this run has 1"):
        train_critic(tab, feats, CriticConfig(**{**CFG, "updates": 9}), ckpt_dir=ckpt, device="cpu", progress=False)
