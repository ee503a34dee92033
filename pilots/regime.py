"""Regime pilots (the first four): the study's demonstration, SFT and rollout stages of one task and seed under a
task's own settings, then how the SFT actor's autonomous rollouts ended. Stages are cached in the study's work folder
(the same keys as `make study`), so an adopted variant's stages are reused by the study.

    python pilots/regime.py TASK SEED '{"n_demo": 300, "sft_updates": 12000}'   # e.g. the third pilot's D300/S12
"""
import argparse, json, time
from dataclasses import replace
from pathlib import Path
import pandas as pd
from advguide import study

def rollouts_of(task: str,  # simulated task
                seed: int,  # pipeline seed
                own: dict,  # the task's own settings (`StudyConfig.task_settings`) under trial
                work: Path = Path("data/sim/_work"),  # the study's work folder
                base: study.StudyConfig | None = None,  # the study settings the variant departs from (default: the study's)
                log=print) -> dict:
    "Successes and the sub-tasks completed by each autonomous SFT rollout of `task` at `seed` under settings `own`."
    own = {k: tuple(v) if isinstance(v, list) else v for k, v in own.items()}         # JSON lists: the settings' tuples
    cfg = study.task_config(replace(base or study.StudyConfig(), seed=seed, task_settings=((task, own),)), task)
    demo, actor = study.stage_sft(task, cfg, work / task, log)
    roll = study.stage_rollouts(task, cfg, work / task, demo, actor, "rollout", log)       # stage_data's, without takeovers
    meta = json.loads((Path(roll) / "meta" / "advguide_sim.json").read_text())
    done = pd.concat([pd.read_parquet(f, columns=["episode_index", "completed"]) for f in Path(roll).glob("data/*/*.parquet")])
    last = done.groupby("episode_index").completed.max().value_counts().sort_index()
    return dict(task=task, seed=seed, own=own, success=sum(bool(e["success"]) for e in meta), n=len(meta),
                max_completed={int(k): int(v) for k, v in last.items()})

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task")
    ap.add_argument("seed", type=int)
    ap.add_argument("own", type=json.loads, help="the task's own settings, a JSON object")
    ap.add_argument("--work", type=Path, default=Path("data/sim/_work"))
    a = ap.parse_args()
    t0 = time.time()
    print(json.dumps(rollouts_of(a.task, a.seed, a.own, a.work) | dict(seconds=round(time.time() - t0))), flush=True)
