"""`advguide construct` end to end: the bundled example and a merge of three generated datasets give a weights file that
`read_weights` accepts and a report; stages are reused when nothing changed and recomputed when a setting or the data did."""
import contextlib, io, json, os, re, shutil, subprocess, sys
from pathlib import Path
import pandas as pd
import pytest
from advguide.cli import main
from advguide.data import DatasetError, example_root, read_info
from advguide.lerobot import read_weights
from advguide.synth import SynthConfig, make_synth

TINY = ["--critic.arch=mlp", "--critic.hidden=32", "--critic.updates=20", "--critic.batch_size=64", "--critic.checkpoint_every=20",
        "--n=3", "--n_boot=100", "--device=cpu", "--report_episodes=2",
        "--figure_formats=[png]"]

def construct(*args) -> dict:
    "Run `advguide construct` in-process; the stage log it wrote."
    with contextlib.redirect_stdout(io.StringIO()) as out: assert main(["construct", *TINY, *args]) == 0
    folder = Path(re.search(r"weights: (.*)", out.getvalue()).group(1)).parent
    return {r["stage"]: r["status"] for r in json.loads((folder / "stages.json").read_text())}

def synth(root, seed, **n):
    cfg = SynthConfig(seed=seed, fps=10, n_subtasks=2, timeout=6, image_size=8, speed=0.6,
                      **{"n_demo": 0, "n_rollout": 0, "n_takeover": 0, **n})
    return make_synth(root, cfg)

@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    "Three small datasets, one per source (the takeovers' labels come from their own source column)."
    from datasets.utils.logging import disable_progress_bar
    disable_progress_bar()
    d = tmp_path_factory.mktemp("inputs")
    return [synth(d / "demos", 0, n_demo=2), synth(d / "rollouts", 1, n_rollout=2), synth(d / "takeovers", 2, n_takeover=2, stall_prob=1.0)]

def spec(roots, sources=("demo", "rollout", None)) -> str:
    return "--datasets=[" + ", ".join(f"{{root: {r}" + (f", source: {s}}}" if s else "}") for r, s in zip(roots, sources)) + "]"

def check_outputs(out: Path, root: Path):
    "The weights file covers every frame of `root` once and the report shows its figures and the diagnostics."
    frames, meta = read_weights(out / "weights.parquet", root)
    assert frames["index"].tolist() == list(range(int(read_info(root)["total_frames"])))
    assert meta["dataset_fingerprint"] and meta["construction"]["critic"] == "IQL" and meta["calibration"]["key"] == "v_target"
    page = (out / "report.html").read_text()
    imgs = re.findall(r'src="(report/[^"]+\.png)"', page)
    assert {"report/advantages.png", "report/weights.png", "report/episodes.png"} <= set(imgs)
    assert all((out / i).is_file() for i in imgs) and not list((out / "cache").glob("*.ckpt"))  # no checkpoint left
    assert 'class="dataframe diagnostics"' in page and "R_int" in page and "95% CI" in page
    return frames, meta

def test_merged_cached_and_recomputed(tmp_path, inputs):
    out = tmp_path / "out"
    args = [spec(inputs), f"--output_dir={out}"]
    first = construct(*args)
    assert set(first.values()) == {"made", "written"} and first["merge datasets"] == "made"
    root = next(p for p in out.glob("dataset-*") if p.is_dir())
    frames, _ = check_outputs(out, root)
    eps = json.loads(next(out.glob("dataset-*.episodes.json")).read_text())
    assert [e["source"] for e in eps] == ["demo"] * 2 + ["rollout"] * 2 + ["takeover"] * 2
    assert [(e["dataset"], e["src_episode"]) for e in eps] == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]
    assert frames.groupby("episode_index").source.first().tolist() == [e["source"] for e in eps]
    lens = pd.Series({e["episode_index"]: e["length"] for e in eps})
    assert frames.groupby("episode_index").size().sort_index().tolist() == lens.sort_index().tolist()

    import torch
    from advguide.lerobot import AdvantageWeighter                                    # what advguide train reads
    w = AdvantageWeighter.from_file(out / "weights.parquet", root, chunk_size=10).compute_batch_weights(
        {"index": torch.tensor([0, len(frames) - 1])})
    w = w[0]                                                                          # (weights, stats)
    assert torch.isfinite(w).all() and (w > 0).all()

    again = construct(*args)                                                          # nothing changed: every stage reused
    assert {k: v for k, v in again.items() if v != "written"} == {k: "cached" for k in first if first[k] != "written"}
    changed = construct(*args, "--critic.updates=25")                                 # a critic setting: critics onward
    assert changed["merge datasets"] == changed["features"] == "cached"
    assert changed["critic iql"] == changed["calibration"] == changed["diagnostics"] == "made"
    synth(inputs[1], 3, n_rollout=2)                                                  # changed data: everything anew
    new = construct(*args)
    assert new["merge datasets"] == new["features"] == new["critic iql"] == "made"
    with pytest.raises(DatasetError, match="another version of the data"): read_weights(out / "weights.parquet", root)

def test_help_for_both_commands():
    import advguide.lerobot
    if not hasattr(advguide.lerobot, "main"): pytest.skip("advguide.lerobot.main (the advguide-train launcher) is not there yet")
    for cmd, flag in (("construct", "--critic.updates"), ("train", "--sample_weighting")):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), pytest.raises(SystemExit) as e: main([cmd, "--help"])
        assert e.value.code == 0 and flag in buf.getvalue()

def test_example_with_the_installed_command(tmp_path):
    "The console script on the bundled example: the weights file and report; a bad dataset is one error line, exit status 2."
    exe = shutil.which("advguide", path=os.path.dirname(sys.executable)) or shutil.which("advguide")
    assert exe, "the advguide console script is not installed"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    ok = subprocess.run([exe, "construct", f"--datasets=[{{root: {example_root()}}}]", f"--output_dir={tmp_path}", *TINY],
                        capture_output=True, text=True, env=env, timeout=300)
    assert ok.returncode == 0, ok.stderr[-2000:]
    assert ok.stdout.strip().splitlines()[-1] == f"weights: {tmp_path / 'weights.parquet'}" and "[1/6] features" in ok.stderr
    stages = {r["stage"]: r["status"] for r in json.loads((tmp_path / "stages.json").read_text())}
    assert "merge datasets" not in stages and stages["features"] == "made"              # one dataset: trained as it is
    frames, meta = check_outputs(tmp_path, example_root())
    assert set(frames.source) == {"demo", "rollout", "takeover"} and meta["dataset_root"] == str(example_root())
    assert frames.human[frames.source == "takeover"].any() and not frames.human[frames.source == "rollout"].any()
    assert 0 < json.loads((tmp_path / "weights.exposure.json").read_text())["conditions"]["weight"]["ess_frac"] <= 1
    bad = subprocess.run([exe, "construct", "--datasets=[{root: /nowhere/ds}]"], capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 2 and bad.stderr.startswith("advguide construct: error: ") and "/nowhere/ds" in bad.stderr
