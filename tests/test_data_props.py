"""`load_chunks` against a plain per-episode loop, on random datasets (hypothesis), and more bad inputs."""
import shutil
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings, strategies as st, HealthCheck
from advguide.data import load_chunks, DatasetError, SOURCES
from advguide.synth import write_frames

def reference(lengths, src, ok, human, C, partial, rule):
    "The chunk table built the obvious way: a loop over episodes and chunks."
    rows, pos = [], 0
    for e, L in enumerate(lengths):
        h = human[pos:pos + L]
        n_full = L // C
        n = n_full + (L % C > 0) if partial == "keep" else n_full
        for t in range(n):
            seg = h[t * C:(t + 1) * C]
            frac = seg.mean()
            hum = {"majority": frac >= 0.5, "any": seg.any(), "all": seg.all(), "first": seg[0]}[rule]
            rows.append(dict(episode=e, t=t, frame=t * C, index=pos + t * C, n_frames=len(seg), source=SOURCES[src[e]],
                             human=bool(hum) or src[e] == 0, reward=float(t == n - 1 and ok[e]), done=int(t == n - 1),
                             rel_time=t / (n - 1) if n > 1 else 0.0))
        pos += L
    return pd.DataFrame(rows)

@st.composite
def datasets(draw):
    n_ep = draw(st.integers(1, 6))
    lengths = draw(st.lists(st.integers(1, 40), min_size=n_ep, max_size=n_ep))
    src = draw(st.lists(st.integers(0, 2), min_size=n_ep, max_size=n_ep))
    ok = draw(st.lists(st.booleans(), min_size=n_ep, max_size=n_ep))
    human = np.array(draw(st.lists(st.booleans(), min_size=sum(lengths), max_size=sum(lengths))), bool)
    C = draw(st.integers(1, 12))
    return lengths, src, ok, human, C, draw(st.sampled_from(["keep", "drop"])), draw(st.sampled_from(["majority", "any", "all", "first"]))

@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(datasets())
def test_matches_reference_loop(tmp_path, d):
    lengths, src, ok, human, C, partial, rule = d
    ep = np.repeat(np.arange(len(lengths)), lengths)
    fr = pd.DataFrame({"episode_index": ep, "frame_index": np.concatenate([np.arange(L) for L in lengths]),
                       "source": np.repeat(src, lengths), "success": np.repeat(ok, lengths), "intervention": human})
    root = tmp_path / "ds"
    shutil.rmtree(root, ignore_errors=True)
    write_frames(root, fr)
    ref = reference(lengths, src, ok, human, C, partial, rule)
    pos = np.r_[0, np.cumsum(lengths)]
    empty = [s == 2 and not human[pos[e]:pos[e + 1]].any() for e, s in enumerate(src)]   # takeovers without a human frame
    if any(empty):
        with pytest.raises(DatasetError, match="have no human-executed frame in 'intervention'"):
            load_chunks(root, chunk_len=C, partial=partial, human_rule=rule, empty_takeover="refuse")
    if any(empty) and sum(empty) == src.count(2):
        with pytest.raises(DatasetError, match="none of its .* has a human-executed frame in 'intervention'"):
            load_chunks(root, chunk_len=C, partial=partial, human_rule=rule)
    if partial == "drop" and min(lengths) < C:
        with pytest.raises(DatasetError, match="shorter than chunk_len"):
            load_chunks(root, chunk_len=C, partial=partial, human_rule=rule, empty_takeover="keep")
        return
    got = load_chunks(root, chunk_len=C, partial=partial, human_rule=rule, empty_takeover="keep")
    assert got.attrs["datasets"][0]["empty_takeovers"] == sum(empty)
    for c in ref.columns:
        a, b = got[c].astype(str if c == "source" else ref[c].dtype).to_numpy(), ref[c].to_numpy()
        assert (np.allclose(a, b) if c == "rel_time" else (a == b).all()), c

def frames(**cols):
    "One 10-frame rollout episode, with `cols` replacing or adding label columns."
    n = 10
    base = {"episode_index": np.zeros(n, np.int64), "frame_index": np.arange(n), "source": np.ones(n, np.int64), "success": np.ones(n, bool)}
    base.update(cols)
    return pd.DataFrame(base)

def test_nan_success_is_rejected(tmp_path):
    root = write_frames(tmp_path / "d", frames(success=np.r_[np.ones(9), np.nan]))
    with pytest.raises(ValueError, match="'success' must be boolean"): load_chunks(root, chunk_len=5)

def test_human_flag_must_be_boolean(tmp_path):
    root = write_frames(tmp_path / "d", frames(intervention=np.r_[np.zeros(9), 2.0]))
    with pytest.raises(ValueError, match="'human flag' must be boolean"): load_chunks(root, chunk_len=5)

def test_hil_float_intervention_flag(tmp_path):
    root = write_frames(tmp_path / "d", frames(**{"complementary_info.is_intervention": np.r_[np.zeros(5), np.ones(5)].astype(np.float32)}))
    t = load_chunks(root, chunk_len=5, human_col="complementary_info.is_intervention")
    assert t.human.tolist() == [False, True]

def test_source_names_as_strings(tmp_path):
    root = write_frames(tmp_path / "d", frames(source=np.array(["takeover"] * 10)))
    assert load_chunks(root, chunk_len=5, empty_takeover="keep").source.tolist() == ["takeover"] * 2
    root2 = write_frames(tmp_path / "e", frames(source=np.array(["policy"] * 10)))
    with pytest.raises(ValueError, match="unknown source label 'policy'"): load_chunks(root2, chunk_len=5)

def test_meta_length_mismatch(tmp_path):
    root = write_frames(tmp_path / "d", frames())
    f = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    pq.write_table(pq.read_table(f).set_column(2, "length", pa.array([11])), f)
    with pytest.raises(ValueError, match="episode 0 has 10 frames but meta/episodes says 11"): load_chunks(root, chunk_len=5)

def test_several_data_files_read_as_one(tmp_path):
    fr = pd.DataFrame({"episode_index": np.repeat([0, 1], 20), "frame_index": np.tile(np.arange(20), 2),
                       "source": np.repeat([1, 2], 20), "success": np.repeat([False, True], 20),
                       "intervention": np.r_[np.zeros(25, bool), np.ones(5, bool), np.zeros(10, bool)]})
    root = write_frames(tmp_path / "d", fr)
    whole = load_chunks(root, chunk_len=6)
    f = root / "data" / "chunk-000" / "file-000.parquet"
    tab = pq.read_table(f)
    f.unlink()
    pq.write_table(tab.slice(0, 20), root / "data" / "chunk-000" / "file-000.parquet")
    pq.write_table(tab.slice(20), root / "data" / "chunk-000" / "file-001.parquet")
    assert load_chunks(root, chunk_len=6).equals(whole)

def test_empty_dataset(tmp_path):
    root = write_frames(tmp_path / "d", frames())
    f = root / "data" / "chunk-000" / "file-000.parquet"
    pq.write_table(pq.read_table(f).slice(0, 0), f)
    with pytest.raises(ValueError, match="has no frames"): load_chunks(root, chunk_len=5)

def test_vector_label_column_rejected(tmp_path):
    root = write_frames(tmp_path / "d", frames())
    with pytest.raises(ValueError, match="holds vectors"): load_chunks(root, chunk_len=5, subtask_col="observation.state")

def test_episode_table_from_csv(tmp_path):
    root = write_frames(tmp_path / "d", frames())
    csv = tmp_path / "labels.csv"
    pd.DataFrame({"episode_index": [0], "source": ["demo"], "success": [0]}).to_csv(csv, index=False)
    t = load_chunks(root, chunk_len=5, episodes=csv)
    assert t.source.tolist() == ["demo", "demo"] and t.human.all() and t.reward.sum() == 0
    with pytest.raises(ValueError, match="does not exist"): load_chunks(root, episodes=tmp_path / "none.csv")
