"""Sixth pilot: why does the oracle advantage not move transfer's policy? (rule: pilots/README.md)

Weight with the oracle's z on the demonstrations only (O-demo: the data), Filter with it on all samples (F-mix: the
weight mapping), beside Weight · Oracle as the study trains it (O-mix), SFT-continued and SFT Init; 100 paired trials
per actor at held-out pipeline seeds 8 and 9.

    python pilots/oracle_cause.py seed 8      # a seed's data (the study's stages), IQL, four actors, their trials
    python pilots/oracle_cause.py seed 9
    python pilots/oracle_cause.py report      # the rule's contrasts
"""
import argparse, json, time
from dataclasses import asdict, replace
from pathlib import Path
import pandas as pd
from advguide import rollout, study
from advguide.actor import save_actor, train_actor
from advguide.bootstrap import bootstrap_mean
from advguide.core import cached
from advguide.critic import critic_outputs, train_critic
from advguide.embed import BlobEncoder, chunk_obs

TASK, SEEDS, N_TRIALS = "transfer", (8, 9), 100
ACTORS = {  # name -> (ActorConfig condition, trial label, demonstrations only, oracle z)
    "O-mix": ("weight", "Weight · Oracle", False, True), "O-demo": ("weight", "Weight · Oracle", True, True),
    "F-mix": ("filter", "Weight · Oracle", False, True), "SFT-continued": ("sft", "SFT-continued", True, False)}
PAIRS = [("O-demo", "O-mix"), ("F-mix", "O-mix"), ("O-demo", "SFT-continued"),              # the rule's (a), (b), (c)
         ("O-mix", "SFT Init"), ("SFT-continued", "SFT Init"), ("O-mix", "SFT-continued"), ("F-mix", "SFT Init"),
         ("O-demo", "SFT Init")]

def iql(task: str, cfg: study.StudyConfig, work: Path, roots: list, table: pd.DataFrame, log=print) -> dict:
    "The study's IQL critic outputs of `task` (cached under the study's key): the oracle's Value calibration keys on its V⁻."
    feats = chunk_obs(roots, table, BlobEncoder(cfg.pixels))
    def make(p):
        critic, _ = train_critic(table, feats, study.critic_config(cfg, "iql"), device="cpu", progress=False)
        critic_outputs(critic).to_parquet(p)
    return {"IQL": pd.read_parquet(cached(study.stage_path(work, cfg, "critics", "", roots) / "iql.parquet", make, log))}

AT_PILOT = (("transfer", {"n_demo": 300, "sft_updates": 12000}),)  # transfer's own settings when pilots 5 and 6 ran

def run_seed(seed: int, out: Path, work: Path = Path("data/sim/_work"), base: study.StudyConfig | None = None,
             n_trials: int = N_TRIALS, log=print) -> dict:
    "Seed `seed`'s actors (in `work`) and paired trial files (in `out`), cached; returns {actor name: trial csv}."
    cfg = study.task_config(replace(base or study.StudyConfig(task_settings=AT_PILOT), seed=seed), TASK)
    roots, sft = study.stage_data(TASK, cfg, work / TASK, log)
    table = rollout.load_sim(roots)
    outs = iql(TASK, cfg, work / TASK, roots, table, log)
    src_chunks = table.source.astype(str)
    log(json.dumps(dict(seed=seed, chunks=len(table), by_source=src_chunks.value_counts().to_dict(),
                        rollout_success=int(table[src_chunks == "rollout"].groupby("episode").success.first().sum()))))
    data, rows = study.actor_samples(cfg, roots, table)                                  # what the SFT actor saw
    z = study.condition_z("Weight · Oracle", None, table, outs, study.REFERENCE, cfg.n)
    paths = {"SFT Init": study.stage_path(work / TASK, cfg, "sft", ".pt", roots)}
    key = study.stage_path(work / TASK, cfg, "actors", "", roots).name                    # the settings and data they train on
    for name, (cond, _, demo_only, oracle) in ACTORS.items():
        def make(p, cond=cond, demo_only=demo_only, oracle=oracle):
            d = study.post_training_samples(data, rows, z if oracle else None, demo_only)
            save_actor(train_actor(d, study.actor_config(cfg, cond, cfg.post_updates), init=sft, progress=False)[0], p)
        paths[name] = cached(work / "pilots" / f"oracle_cause-s{seed}-{name}-{key}.pt", make, log)  # not committed
    ids, files = study.seeds(cfg, "trial", n_trials), {}
    trials_key = study.stage_path(work / TASK, cfg, "trials", "", roots).name
    for name, path in paths.items():
        label = "SFT Init" if name == "SFT Init" else ACTORS[name][1]
        def make(p, label=label, path=path):
            study.trial_block((TASK, label, str(path), pd.DataFrame({"init_id": ids}), asdict(cfg))).to_csv(p, index=False)
        files[name] = cached(out / f"s{seed}-trials-{name}.csv", make, log,                 # committed: read by name
                             key=f"{Path(path).name} {trials_key} n_trials={n_trials}")
    return files

def report(out: Path, seeds=SEEDS, n_boot: int = 10_000) -> pd.DataFrame:
    "Paired differences of the rule's pairs: each seed's mean and the pooled one with a CI over pairs within seeds."
    tr = pd.concat([pd.read_csv(out / f"s{s}-trials-{n}.csv").assign(seed=s, actor=n)
                    for s in seeds for n in ["SFT Init", *ACTORS]], ignore_index=True)
    rows = []
    for (a, b), metric in ((p, m) for p in PAIRS for m in ("progress", "success")):
        w = tr.pivot_table(index=["seed", "init_id"], columns="actor", values=metric)
        d = (w[a] - w[b]).dropna()
        s = d.index.get_level_values("seed").to_numpy()
        ci = bootstrap_mean(d.to_numpy(), n_boot=n_boot, method="percentile", strata=s, seed=0)   # seeds as strata
        per = {f"seed {k}": float(d[s == k].mean()) for k in seeds}
        rows.append(dict(contrast=f"{a} - {b}", metric=metric, **per, pooled=ci.stat, low=ci.low, high=ci.high,
                         n_pairs=len(d)))
    return pd.DataFrame(rows)

if __name__ == "__main__":
    import torch
    torch.set_num_threads(1)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["seed", "report"])
    ap.add_argument("seed", type=int, nargs="?")
    ap.add_argument("--out", type=Path, default=Path("data/sim/pilots/oracle_cause"))
    ap.add_argument("--work", type=Path, default=Path("data/sim/_work"))
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    if a.what == "seed": run_seed(a.seed, a.out, a.work)
    else:
        res = report(a.out)
        print(res.round(3).to_string())
        res.to_csv(a.out / "contrasts.csv", index=False)
    print(f"{a.what} done in {time.time() - t0:.0f} s", flush=True)
