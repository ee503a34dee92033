"""Fifth pilot: does stronger post-training move transfer's policy with a perfect advantage? (rule: pilots/README.md)

V0 = the design before it (30 rollouts, 30 takeovers, 1,500 updates), V1 = 4,000 updates, V2 = V1 with 100 rollouts
and 100 takeovers; Weight · Oracle under each and SFT-continued at 4,000 updates, 70 paired trials at held-out seed 7.

    python pilots/post_training.py prep       # demonstrations and SFT at seed 7 (shared by every variant)
    python pilots/post_training.py V0         # V0's rollouts, takeovers, IQL and oracle actor (and V1's oracle actor)
    python pilots/post_training.py V2         # V2's, and SFT-continued at 4,000 updates
    python pilots/post_training.py trials     # the paired trials, then the rule's contrasts
"""
import argparse, functools, json, time
import multiprocessing as mp
from dataclasses import asdict, replace
from pathlib import Path
import numpy as np
import pandas as pd
from advguide import rollout, study
from advguide.actor import save_actor, train_actor
from advguide.core import cached, config_key
from advguide.trials import contrast_table, load_trials, paired_test
from oracle_cause import AT_PILOT, iql  # both pilots ran at transfer's settings then

TASK, SEED = "transfer", 7
VARIANTS = {"V0": dict(n_rollout=30, n_takeover=30, post_updates=1500),
            "V1": dict(n_rollout=30, n_takeover=30, post_updates=4000),
            "V2": dict(n_rollout=100, n_takeover=100, post_updates=4000)}
ACTORS = ("oracle-V0", "oracle-V1", "oracle-V2", "sftc-V1")

def cfg_of(v: str) -> study.StudyConfig:
    "The study's transfer settings (at 300 demonstrations and 12,000 SFT updates) with variant `v`'s."
    return replace(study.task_config(replace(study.StudyConfig(), seed=SEED, task_settings=AT_PILOT), TASK), **VARIANTS[v])

def train(v: str, cond: str, cfg, roots, table, outs, sft, samples, work: Path) -> Path:
    "The study's post-training of one condition (Weight · Oracle or SFT-continued) under variant `v` (cached)."
    def make(p):
        data, rows = samples()
        z = study.condition_z(cond, None, table, outs, study.REFERENCE, cfg.n)
        d = study.post_training_samples(data, rows, z, demo_only=cond == "SFT-continued")
        c = "sft" if cond == "SFT-continued" else "weight"
        save_actor(train_actor(d, study.actor_config(cfg, c, cfg.post_updates), init=sft, progress=False)[0], p)
    key = study.stage_path(work / TASK, cfg, "actors", "", roots).name                    # the settings and data it trains on
    return cached(work / "pilots" / f"post_training-{'sftc' if cond == 'SFT-continued' else 'oracle'}-{v}-{key}.pt", make, print)

def actor_path(work: Path, name: str) -> Path:
    "The one post-trained actor `name` (say oracle-V1) in `work`, whichever data and settings keyed it; ValueError otherwise."
    found = sorted((work / "pilots").glob(f"post_training-{name}-actors-*.pt"))
    if len(found) != 1:
        raise ValueError(f"post_training: {len(found)} actors {name} in {work / 'pilots'} ({[p.name for p in found]}): run the "
                         "variants first (prep, V0, V2), and delete the ones other settings made")
    return found[0]

def variant(v: str, work: Path, extra=()) -> dict:
    "Variant `v`'s data stages and IQL critic, its oracle actor, and the actors `extra` = [(variant, condition)] on its data."
    cfg = cfg_of(v)
    roots, sft = study.stage_data(TASK, cfg, work / TASK)
    table = rollout.load_sim(roots)
    outs = iql(TASK, cfg, work / TASK, roots, table)
    samples = functools.cache(lambda: study.actor_samples(cfg, roots, table))
    print(json.dumps({v: dict(chunks=len(table), by_source=table.source.astype(str).value_counts().to_dict())}), flush=True)
    paths = {f"oracle-{v}": train(v, "Weight · Oracle", cfg, roots, table, outs, sft, samples, work)}
    for w, cond in extra:
        name = f"{'sftc' if cond == 'SFT-continued' else 'oracle'}-{w}"
        paths[name] = train(w, cond, cfg_of(w), roots, table, outs, sft, samples, work)
    return paths

def trials(work: Path, out: Path) -> pd.DataFrame:
    "70 paired trials of SFT Init and each actor (two worker processes), then each actor's contrast with SFT Init."
    cfg = cfg_of("V0")
    demo, _ = study.stage_sft(TASK, cfg, work / TASK)
    actors = {"SFT Init": study.stage_path(work / TASK, cfg, "sft", ".pt", [demo])}
    actors |= {k: actor_path(work, k) for k in ACTORS}
    blocks = np.array_split(study.seeds(cfg, "trial", cfg.n_trials), 2)
    runs = []
    with mp.get_context("spawn").Pool(2) as pool:
        for name, path in actors.items():
            def make(p, name=name, path=path):
                cond = {"SFT Init": "SFT Init", "sftc-V1": "SFT-continued"}.get(name, "Weight · Oracle")
                jobs = [(TASK, cond, str(path), pd.DataFrame({"init_id": b}), asdict(cfg)) for b in blocks]
                df = pd.concat(pool.map(study.trial_block, jobs), ignore_index=True)
                df.assign(trial=np.arange(1, len(df) + 1)).to_csv(p, index=False)
            key = f"{Path(path).name} trials={config_key({f: getattr(cfg, f) for f in study.STAGES['trials'][0]})}"  # by name
            runs.append(pd.read_csv(cached(out / f"trials-{name}.csv", make, print, key=key)).assign(actor=name))
    tr = pd.concat(runs, ignore_index=True)
    init, rows = tr[tr.actor == "SFT Init"], []
    for name in ACTORS:
        mine = tr[tr.actor == name]
        cond = mine.condition.iloc[0]
        d = load_trials(pd.concat([init, mine], ignore_index=True).drop(columns="actor"), conditions=study.STUDY_CONDITIONS)
        for metric in ("progress", "success"):
            c = contrast_table(d, metric, pairs=[(cond, "SFT Init")], paired=True, n_boot=10_000, seed=0)
            c = c[c.task == TASK].iloc[0]
            t = paired_test(d, cond, "SFT Init", metric, TASK)
            rows.append(dict(actor=name, metric=metric, mean=mine[metric].mean(), diff=c["diff"], low=c.low, high=c.high,
                             p=t["p"], n_pairs=c.n_pairs))
    return pd.DataFrame(rows)

if __name__ == "__main__":
    import torch
    torch.set_num_threads(1)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["prep", "V0", "V2", "trials"])
    ap.add_argument("--out", type=Path, default=Path("data/sim/pilots/post_training"))
    ap.add_argument("--work", type=Path, default=Path("data/sim/_work"))
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    if a.what == "prep": study.stage_sft(TASK, cfg_of("V0"), a.work / TASK)
    elif a.what == "V0": print(variant("V0", a.work, extra=[("V1", "Weight · Oracle")]))
    elif a.what == "V2": print(variant("V2", a.work, extra=[("V1", "SFT-continued")]))
    else:
        res = trials(a.work, a.out)
        print(res.round(3).to_string())
        res.to_csv(a.out / "contrasts.csv", index=False)
    print(f"{a.what} done in {time.time() - t0:.0f} s", flush=True)
