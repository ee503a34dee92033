"""The public contract of `advguide.data` as other projects use it: fresh-interpreter imports, columns, README."""
import subprocess, sys
from pathlib import Path
import numpy as np
import pandas as pd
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
