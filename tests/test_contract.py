"""The public contract of `advguide.data` as other projects use it: fresh-interpreter imports, columns, README."""
import subprocess, sys
from pathlib import Path
import numpy as np
from advguide.data import TABLE_COLUMNS, SOURCES, load_chunks, example_root, tour

ROOT = Path(__file__).resolve().parents[1]

def run_py(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.returncode == 0, out.stderr
    return out.stdout

def test_load_chunks_does_not_import_torch_or_lerobot():
    out = run_py("import sys; from advguide.data import load_chunks, example_root\n"
                 "t = load_chunks(example_root()); print(len(t), 'torch' in sys.modules, 'lerobot' in sys.modules, 'transformers' in sys.modules)")
    n, *imported = out.split()
    assert int(n) > 0 and imported == ["False", "False", "False"]

def test_synth_module_imports_without_torch():
    out = run_py("import sys, advguide.synth; print('torch' in sys.modules)")
    assert out.strip() == "False"

def test_example_table_contract():
    t = load_chunks(example_root())
    assert list(t.columns) == list(TABLE_COLUMNS)
    assert t.equals(t.sort_values(["episode", "t"]))
    assert t.episode.dtype.kind == "i" and t.t.dtype.kind == "i" and t.subtask.dtype.kind == "i"
    assert set(t.source.astype(str)) == set(SOURCES)
    last = t.groupby("episode").tail(1)
    assert (last.done == 1).all() and t.done.sum() == t.episode.nunique()
    assert (t.reward == ((t.done == 1) & t.success)).all()
    assert t.rel_time.between(0, 1).all() and (last.rel_time == 1).all()
    assert (t.t == t.groupby("episode").cumcount()).all()
    nxt = t.next_row.to_numpy()
    ok = nxt >= 0
    assert (t.episode.to_numpy()[nxt[ok]] == t.episode.to_numpy()[ok]).all() and (t.t.to_numpy()[nxt[ok]] == t.t.to_numpy()[ok] + 1).all()
    assert (t.loc[t.source == "demo", "human"]).all() and not t.loc[t.source == "rollout", "human"].any()

def test_tour_prints_summary(capsys):
    t = tour()
    out = capsys.readouterr().out
    assert "chunks of 30 frames at 30 Hz" in out and "takeover" in out and len(t) > 0

def test_readme_in_step_with_index_notebook():
    out = subprocess.run([sys.executable, str(ROOT / ".ci" / "readme.py"), "--check"], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout

def test_numeric_core_imports_without_torch_lerobot_transformers():
    out = run_py("import sys\nfrom advguide.calibrate import value_bins, temporal_bins, Calibrator\n"
                 "from advguide.advantage import q_minus_v, nstep_td, mc_returns\n"
                 "from advguide.weights import dagger_weights, advantage_weights, filter_weights, weighted_loss\n"
                 "from advguide.diagnostics import eta_squared\nimport advguide.data\n"
                 "print(*[m in sys.modules for m in ('torch', 'lerobot', 'transformers')])")
    assert out.split() == ["False", "False", "False"]

def test_public_numeric_contract():
    from advguide.calibrate import value_bins, Calibrator
    from advguide.advantage import nstep_td
    from advguide.weights import advantage_weights, filter_weights, weighted_loss
    assert value_bins(np.array([0.0, 1.0]), bins=8).tolist() == [0, 7]
    c = Calibrator("value", bins=8, min_count=32, floor=0.1)
    assert (c.rule, c.bins, c.min_count, c.floor) == ("value", 8, 32, 0.1)
    assert nstep_td(np.array([0., 1]), np.array([0, 1]), np.zeros(2), np.zeros(2), np.zeros(2, int), n=10, gamma=0.96).tolist() == [0.96, 1.0]
    assert advantage_weights(np.array([5.0]), beta=1.0, clip=2.0)[0] == np.exp(2)
    assert filter_weights(np.array([0., 1, 2, 3]), q=0.5).tolist() == [0, 0, 1, 1]
    assert weighted_loss(np.array([1., 3]), np.array([1., 1])) == 2.0
