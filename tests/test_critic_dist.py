"""Critic training under torch.distributed (2 CPU processes, gloo): synchronized networks, per-rank batches, checkpoints."""
import socket
import pytest
torch = pytest.importorskip("torch")
import torch.distributed as dist
import torch.multiprocessing as mp
from advguide.critic import CriticConfig, train_critic, chain_dataset

CFG = dict(method="iql", arch="mlp", action_group=1, updates=6, batch_size=32, checkpoint_every=3)

def worker(rank, world, port, ckpt, out, style="torchrun"):
    import os                                                   # the environment a launcher (torchrun, accelerate, mpirun) sets up;
    if style == "torchrun":
        os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    else:                                                       # Open MPI's variables (accelerate launch --cpu --mpirun_hostfile)
        for k in ("RANK", "LOCAL_RANK", "WORLD_SIZE"): os.environ.pop(k, None)
        os.environ.update(OMPI_COMM_WORLD_RANK=str(rank), OMPI_COMM_WORLD_LOCAL_RANK=str(rank), OMPI_COMM_WORLD_SIZE=str(world),
                          MASTER_PORT=str(port), ACCELERATE_USE_CPU="True")
    tab, feats = chain_dataset(30, seed=0)                      # train_critic joins the process group itself
    critic, hist = train_critic(tab, feats, CriticConfig(**CFG), ckpt_dir=ckpt, device="cpu", progress=False)
    flat = torch.cat([p.detach().flatten() for p in critic.q.parameters()] + [p.detach().flatten() for p in critic.v.parameters()])
    gathered = [torch.zeros_like(flat) for _ in range(world)]
    dist.all_gather(gathered, flat)
    losses = [None] * world
    dist.all_gather_object(losses, hist[0])
    if rank == 0: torch.save({"params": gathered, "losses": losses}, out)
    dist.barrier()
    dist.destroy_process_group()                # tear down together (a peer leaving early can abort gloo)
    os._exit(0)                                 # skip finalization: gloo's threads can abort an exiting process (~1 run in 16)

def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]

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

def test_an_mpi_launch_joins_the_same_way(tmp_path):
    out = tmp_path / "res.pt"
    mp.spawn(worker, args=(2, free_port(), str(tmp_path / "ckpt"), str(out), "mpi"), nprocs=2, join=True)
    res = torch.load(out)
    torch.testing.assert_close(res["params"][0], res["params"][1])
    assert res["losses"][0] != res["losses"][1]
    assert len(torch.load(tmp_path / "ckpt" / "critic.pt", weights_only=False)["gens"]) == 2

SCRIPT = '''
import sys, torch, torch.distributed as dist
from advguide.critic import CriticConfig, train_critic, chain_dataset
tab, feats = chain_dataset(30, seed=0)
cfg = CriticConfig(method="iql", arch="mlp", action_group=1, updates=4, batch_size=32)
critic, hist = train_critic(tab, feats, cfg, device="cpu", progress=False)
flat = torch.cat([p.detach().flatten() for p in critic.q.parameters()])
got = [torch.zeros_like(flat) for _ in range(dist.get_world_size())]; dist.all_gather(got, flat)
if dist.get_rank() == 0: torch.save({"world": dist.get_world_size(), "params": got}, sys.argv[1])
dist.barrier()
dist.destroy_process_group()
import os
os._exit(0)  # skip finalization: gloo's threads can abort an exiting process
'''

def test_accelerate_launch_runs_the_unchanged_script(tmp_path):
    import subprocess, sys
    from pathlib import Path
    exe = Path(sys.executable).parent / "accelerate"
    if not exe.exists(): pytest.skip("accelerate is not installed")
    (tmp_path / "train.py").write_text(SCRIPT)
    r = subprocess.run([str(exe), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1", "--mixed_precision", "no",
                        "--dynamo_backend", "no", "--main_process_port", str(free_port()), str(tmp_path / "train.py"), str(tmp_path / "res.pt")],
                       capture_output=True, text=True, timeout=300, env={**__import__("os").environ, "CUDA_VISIBLE_DEVICES": ""})
    assert r.returncode == 0, r.stderr[-2000:]
    res = torch.load(tmp_path / "res.pt")
    assert res["world"] == 2
    torch.testing.assert_close(res["params"][0], res["params"][1])
