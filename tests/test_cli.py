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
    for cmd, flag in (("construct", "--critic.updates"), ("train", "--sample_weighting")):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), pytest.raises(SystemExit) as e: main([cmd, "--help"])
        assert e.value.code == 0 and flag in buf.getvalue()
        if cmd == "construct":                                            # --seed says what it seeds, and what it does not
            assert "seed of the bootstrap CIs" in buf.getvalue() and "--aloe_policy" in buf.getvalue()

def test_features_key_follows_the_encoder_checkpoint_content(tmp_path):
    "The features cache is keyed by the encoder checkpoint's files, not its path: new weights at the same path, new features."
    from advguide.cli import ConstructConfig, DatasetSpec, features_key
    ck = tmp_path / "smolvlm"
    ck.mkdir()
    (ck / "config.json").write_text("{}")
    (ck / "model.safetensors").write_bytes(b"a" * 1000)
    cfg = ConstructConfig(datasets=[DatasetSpec(str(tmp_path))], encoder="smolvlm", encoder_path=str(ck))
    key = features_key(cfg, "table")
    assert features_key(cfg, "table") == key and features_key(cfg, "other table") != key
    (ck / "model.safetensors").write_bytes(b"b" * 1000)                  # the same path, another checkpoint
    assert features_key(cfg, "table") != key
    with pytest.raises(ValueError, match="--encoder_path=.*nowhere.*no such checkpoint"):
        features_key(ConstructConfig(encoder="smolvlm", encoder_path=str(tmp_path / "nowhere")), "table")

def test_aloe_with_a_tiny_smolvla_as_its_sampler(tmp_path):
    "`--aloe_policy`: a LeRobot checkpoint folder samples ALOE's chunks; the weights file records that sampler."
    pytest.importorskip("lerobot.policies.smolvla.modeling_smolvla")
    from unittest import mock
    import advguide.actor
    from advguide.tiny import tiny_smolvla, tiny_tokenizer
    pol = tiny_smolvla(seed=0, path=tmp_path / "vlm", chunk=32)                        # chunk_size >= C = 30
    pol.save_pretrained(tmp_path / "policy")
    stock, tok = advguide.actor.policy_processors, tiny_tokenizer()
    offline = lambda *a, **k: stock(*a, **{**k, "tokenizer": tok})                      # SmolVLA's names a Hub tokenizer
    args = [f"--datasets=[{{root: {example_root()}}}]", f"--output_dir={tmp_path / 'out'}", "--critic.method=aloe",
            f"--aloe_policy={tmp_path / 'policy'}", "--aloe_samples=2", "--critic.policy_samples=2", "--n_boot=20"]
    with mock.patch.object(advguide.actor, "policy_processors", offline):
        stages = construct(*args)
    assert stages["critic aloe"] == "made"
    frames, meta = read_weights(tmp_path / "out" / "weights.parquet", example_root())
    assert meta["construction"]["critic"] == "ALOE" and meta["critic"]["sampler"].startswith("vla:smolvla-")
    assert len(list((tmp_path / "out" / "cache").glob("vla-smolvla-*.npy"))) == 1           # sampled once, cached
    with pytest.raises(ValueError, match="--aloe_samples=1: .*--critic.policy_samples=2"):
        construct(*args, "--aloe_samples=1")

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
