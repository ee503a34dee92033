"""Bring your own LeRobot dataset: datasets written with lerobot's own writer (HIL-style and dagger columns, 12 and 30 fps,
community key names, a shifted `index`, a v2.1-looking info.json, corrupt files) are read right, or refused with a
named error."""
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from advguide.core import data_fingerprint
from advguide.data import (DatasetError, HUMAN_COLS, chunk_summary, frame_vectors, index_rows, load_chunks, read_frames,
                           read_info)

LeRobotDataset = pytest.importorskip("lerobot.datasets.lerobot_dataset").LeRobotDataset


def write(root, episodes, fps=30, state_key="observation.state", action_key="action", d=3, cols=("intervention",),
          image=True):
    """A dataset written with lerobot's writer. `episodes`: (frames, human frames, success) per episode; `cols`: the
    label columns to write, from intervention (bool[1], dagger), complementary_info.is_intervention (float[1], HIL),
    next.reward, next.done, next.success."""
    vec = {"dtype": "float32", "shape": (d,), "names": None}
    one = lambda dt: {"dtype": dt, "shape": (1,), "names": None}
    kinds = {"intervention": "bool", "complementary_info.is_intervention": "float32", "next.reward": "float32",
             "next.done": "bool", "next.success": "bool"}
    feats = {state_key: vec, action_key: vec, **{c: one(kinds[c]) for c in cols}}
    if image: feats["observation.images.front"] = {"dtype": "image", "shape": (4, 4, 3), "names": ["height", "width", "channels"]}
    ds = LeRobotDataset.create("local/byo", fps=fps, features=feats, root=root, use_videos=False)
    for n, human, ok in episodes:
        for i in range(n):
            last = i == n - 1
            val = {"intervention": np.array([i in human]), "complementary_info.is_intervention": np.array([float(i in human)], np.float32),
                   "next.reward": np.array([float(ok and last)], np.float32), "next.done": np.array([last]),
                   "next.success": np.array([bool(ok and last)])}
            fr = {state_key: np.full(d, i, np.float32), action_key: np.full(d, -i, np.float32), "task": "pick",
                  **{c: val[c] for c in cols}}
            if image: fr["observation.images.front"] = np.full((4, 4, 3), i % 255, np.uint8)
            ds.add_frame(fr)
        ds.save_episode()
    ds.finalize()
    return Path(root)


def data_file(root):
    return next((Path(root) / "data").glob("**/*.parquet"))


def edit_data(src, dst, fn):
    "A copy of dataset `src` at `dst` whose data parquet is replaced by `fn(table)`."
    shutil.copytree(src, dst)
    f = data_file(dst)
    pq.write_table(fn(pq.read_table(f)), f)
    return Path(dst)


EPS = [(30, range(12, 24), True), (26, range(0, 6), False), (20, (), True)]   # two takeovers and an unassisted run


@pytest.fixture(scope="module")
def dsets(tmp_path_factory):
    d = tmp_path_factory.mktemp("byo")
    hil = write(d / "hil12", EPS, fps=12, state_key="state", action_key="actions",
                cols=("complementary_info.is_intervention", "next.reward", "next.done"))
    dagger = write(d / "dagger30", EPS, cols=("intervention",))
    both = write(d / "both", EPS[:1], cols=HUMAN_COLS, image=False)
    evals = write(d / "eval30", [(31, (), True), (31, (), False)], cols=("next.success", "next.reward", "next.done"), image=False)
    done_only = write(d / "done30", [(10, (), True)], cols=("next.done",), image=False)
    wide = write(d / "wide30", [(30, (), True)], d=26, cols=(), image=False)
    labels = d / "labels.csv"
    pd.DataFrame({"episode_index": [0, 1, 2], "source": ["takeover", "takeover", "rollout"]}).to_csv(labels, index=False)
    return dict(dir=d, hil=hil, dagger=dagger, both=both, evals=evals, done_only=done_only, wide=wide, labels=labels)


# ---- labels -------------------------------------------------------------------------------------------------------

def test_hil_flags_and_reward_found_without_naming(dsets):
    t = load_chunks(dsets["hil"], episodes=dsets["labels"])
    assert t.attrs["chunk_len"] == 12 and t.attrs["fps"] == 12 and t.attrs["chunk_s"] == 1.0
    assert t.n_frames.tolist() == [12, 12, 6, 12, 12, 2, 12, 8]
    assert np.allclose(t.human_frac.to_numpy(), [0, 1, 0, .5, 0, 0, 0, 0])
    assert t.success.groupby(t.episode).first().tolist() == [True, False, True]
    assert t.reward.tolist() == [0, 0, 1, 0, 0, 0, 0, 1]
    ds = t.attrs["datasets"][0]
    assert (ds["human_col"], ds["state_key"], ds["action_key"]) == ("complementary_info.is_intervention", "state", "actions")
    assert t.attrs["success_rule"] == ["'next.reward' > 0 (last frame)"] == [ds["success_rule"]]
    assert chunk_summary(t).success_rule.tolist() == ["'next.reward' > 0 (last frame)"] * 2


def test_stage_three_frame_labels_read_the_hil_flags(dsets):
    "actor.frame_labels takes each frame's flag from the column load_chunks used (HIL-SERL's), not a fixed name."
    from advguide.actor import frame_labels
    t = load_chunks(dsets["hil"], episodes=dsets["labels"])
    lab = frame_labels(t, root=dsets["hil"])
    per_chunk = lab.groupby("row").human.mean().to_numpy()
    assert np.allclose(per_chunk, t.human_frac.to_numpy())              # the frames' own flags, chunk by chunk


def test_dagger_bool_flags(dsets):
    t = load_chunks(dsets["dagger"], source="takeover", success=True)
    assert t.attrs["chunk_len"] == 30 and t.attrs["datasets"][0]["human_col"] == "intervention"
    assert np.allclose(t.human_frac.to_numpy(), [12 / 30, 6 / 26, 0])
    assert t.attrs["success_rule"] == ["success= argument"]


def test_list_valued_flag_columns(dsets):
    "Hub datasets store shape-(1,) features as list<float>[1] or fixed-size bool[1] lists: read as scalars."
    def as_lists(tab):
        c = tab.column("complementary_info.is_intervention").combine_chunks()
        tab = tab.set_column(tab.schema.get_field_index(c_name := "complementary_info.is_intervention"), c_name,
                             pa.ListArray.from_arrays(pa.array(np.arange(len(c) + 1, dtype=np.int32)), c))
        d = tab.column("next.done").combine_chunks()
        return tab.set_column(tab.schema.get_field_index("next.done"), "next.done", pa.FixedSizeListArray.from_arrays(d, 1))
    lists = edit_data(dsets["hil"], dsets["dir"] / "lists", as_lists)
    assert pa.types.is_list(pq.read_schema(data_file(lists)).field("complementary_info.is_intervention").type)
    a = load_chunks(lists, episodes=dsets["labels"], extra={"next.done": "max"})
    b = load_chunks(dsets["hil"], episodes=dsets["labels"], extra={"next.done": "max"})
    assert a.equals(b) and a["next.done"].sum() == 3


def test_both_flag_columns_need_a_name(dsets):
    with pytest.raises(DatasetError, match="both 'intervention' and 'complementary_info.is_intervention' are present"):
        load_chunks(dsets["both"], source="takeover", success=True)
    t = load_chunks(dsets["both"], source="takeover", success=True, human_col="complementary_info.is_intervention")
    assert t.attrs["datasets"][0]["human_col"] == "complementary_info.is_intervention"
    assert np.allclose(t.human_frac.to_numpy(), [12 / 30])


def test_misspelled_column_names_list_the_close_ones(dsets):
    with pytest.raises(DatasetError, match=r"missing column 'complementary_info.is_interventions' \(human_col\) "
                                           r"\(close: complementary_info.is_intervention\)"):
        load_chunks(dsets["hil"], episodes=dsets["labels"], human_col="complementary_info.is_interventions")
    with pytest.raises(DatasetError, match=r"missing column 'next.sucess' \(success_col\) \(close: next.success"):
        load_chunks(dsets["evals"], source="rollout", success_col="next.sucess")
    with pytest.raises(DatasetError, match=r"missing column 'next.rewards' \(asked for in extra=\) \(close: next.reward"):
        load_chunks(dsets["hil"], episodes=dsets["labels"], extra={"next.rewards": "sum"})
    with pytest.raises(DatasetError, match=r"missing column 'sorce' \(source_col\)"):
        load_chunks(dsets["hil"], source_col="sorce", success=True)


def test_takeover_without_a_human_frame(dsets):
    t = load_chunks(dsets["hil"], source="takeover")                    # episode 2 unassisted among assisted ones: kept
    assert (t.source == "takeover").all() and t.human_frac[t.episode == 2].eq(0).all()
    assert t.attrs["datasets"][0]["empty_takeovers"] == 1
    with pytest.raises(DatasetError, match=r"1 takeover episode\(s\) \(\[2\]\) have no human-executed frame in "
                                           r"'complementary_info.is_intervention'.*empty_takeover='keep'"):
        load_chunks(dsets["hil"], source="takeover", empty_takeover="refuse")
    with pytest.raises(DatasetError, match=r"none of its 1 takeover episode\(s\) \(\[0\]\) has a human-executed frame "
                                           r"\(the dataset has no human-flag column"):
        load_chunks(dsets["wide"], source="takeover", success=True)
    assert load_chunks(dsets["wide"], source="takeover", success=True, empty_takeover="keep").human.sum() == 0


def test_success_sources_in_order(dsets):
    ev, lab = dsets["evals"], dsets["dir"] / "ev_labels.csv"
    pd.DataFrame({"episode_index": [0, 1], "success": [0, 1]}).to_csv(lab, index=False)
    rule = lambda t: t.attrs["success_rule"][0]
    outcome = lambda t: t.success.groupby(t.episode).first().tolist()
    t = load_chunks(ev, source="rollout")                                          # next.success before next.reward
    assert outcome(t) == [True, False] and rule(t) == "'next.success' column (last frame)"
    t = load_chunks(ev, source="rollout", success_col="next.reward")
    assert outcome(t) == [True, False] and rule(t) == "'next.reward' > 0 (last frame)"
    t = load_chunks(ev, source="rollout", episodes=lab)                            # the table beats the columns
    assert outcome(t) == [False, True] and rule(t) == "episodes table"
    t = load_chunks(ev, source="rollout", episodes=lab, success=True)              # the argument beats the table
    assert outcome(t) == [True, True] and rule(t) == "success= argument"
    assert t.reward.sum() == 2 and t.reward[t.done == 1].tolist() == [1, 1]
    assert chunk_summary(t).loc["rollout", "success_rule"] == "success= argument"


def test_a_success_column_comes_first(tmp_path, dsets):
    "A dataset with a per-frame `success` column and `next.success`: `success` is used."
    def add(tab):
        return tab.append_column("success", pa.array(np.zeros(tab.num_rows, bool)))
    s = edit_data(dsets["evals"], tmp_path / "s", add)
    t = load_chunks(s, source="rollout")
    assert t.attrs["success_rule"] == ["'success' column (last frame)"] and not t.success.any()


def test_next_done_is_not_an_outcome(dsets):
    with pytest.raises(DatasetError, match="success_col='next.done' refused: next.done marks where an episode ends"):
        load_chunks(dsets["done_only"], source="rollout", success_col="next.done")
    with pytest.raises(DatasetError, match=r"success label missing.*'next.done' is not an outcome"):
        load_chunks(dsets["done_only"], source="rollout")


def test_lerobot_reward_and_done_carried_as_extra(dsets):
    t = load_chunks(dsets["hil"], episodes=dsets["labels"], extra={"next.reward": "sum", "next.done": "max"})
    assert t["next.reward"].tolist() == t.reward.tolist()                 # sparse success reward: the same here
    assert t["next.done"].astype(int).tolist() == t.done.tolist()


# ---- chunks in seconds --------------------------------------------------------------------------------------------

def test_chunks_in_seconds(dsets):
    lab = dsets["labels"]
    assert load_chunks(dsets["hil"], episodes=lab, chunk_s=0.5).attrs["chunk_len"] == 6
    assert load_chunks(dsets["hil"], episodes=lab, chunk_len=30).attrs["chunk_len"] == 30     # frames, as before
    assert load_chunks(dsets["dagger"], source="rollout", success=True).attrs["chunk_len"] == 30
    with pytest.raises(DatasetError, match=r"chunk_s=0.3 at 12 fps is 3.6 frames, not a whole number"):
        load_chunks(dsets["hil"], episodes=lab, chunk_s=0.3)
    for kw, msg in ((dict(chunk_s=1.0, chunk_len=12), "not both"), (dict(chunk_s=0), "chunk_s must be a number of seconds > 0"),
                    (dict(chunk_s=-1.0), "chunk_s must be"), (dict(chunk_s="1"), "chunk_s must be"),
                    (dict(chunk_s=float("nan")), "chunk_s must be"), (dict(chunk_len=12.0), "chunk_len must be an integer")):
        with pytest.raises(ValueError, match=msg) as e: load_chunks(dsets["hil"], episodes=lab, **kw)
        assert type(e.value) is ValueError, kw


# ---- combining datasets -------------------------------------------------------------------------------------------

def test_combining_records_every_dataset(dsets):
    roots = [dsets["dagger"], dsets["evals"]]
    t = load_chunks(roots, source=["takeover", "rollout"], success=[True, None])
    assert t.attrs["roots"] == [str(r) for r in roots] and t.attrs["fps"] == 30 and t.attrs["chunk_len"] == 30
    ds = t.attrs["datasets"]
    assert [d["root"] for d in ds] == [str(r) for r in roots] and [d["fps"] for d in ds] == [30, 30]
    assert [d["fingerprint"] for d in ds] == [data_fingerprint(r) for r in roots]
    assert [d["state_key"] for d in ds] == ["observation.state"] * 2 and [d["action_key"] for d in ds] == ["action"] * 2
    assert t.attrs["success_rule"] == ["success= argument", "'next.success' column (last frame)"]
    assert set(chunk_summary(t).success_rule) == {"success= argument", "'next.success' column (last frame)"}


def test_community_keys_combine_with_default_keys(dsets):
    demos12 = write(dsets["dir"] / "demos12", [(24, (), True)], fps=12, cols=(), image=False)
    t = load_chunks([dsets["hil"], demos12], episodes=[dsets["labels"], None], source=[None, "demo"], success=[None, True])
    assert [d["state_key"] for d in t.attrs["datasets"]] == ["state", "observation.state"]
    assert t.dataset.tolist().count(1) == 2 and t.attrs["chunk_len"] == 12


def test_different_frame_rates_are_refused(dsets):
    with pytest.raises(DatasetError, match=r"dagger30 \(30 fps\) and .*hil12 \(12 fps\): one chunk table cannot combine"):
        load_chunks([dsets["dagger"], dsets["hil"]], source="takeover", success=True)


def test_different_shapes_are_refused(dsets):
    with pytest.raises(DatasetError, match=r"dagger30 \(state 'observation.state' \[3\]\) and .*wide30 \(state "
                                           r"'observation.state' \[26\]\): different state shapes"):
        load_chunks([dsets["dagger"], dsets["wide"]], source="rollout", success=True)


def test_unresolvable_keys_must_be_named_when_combining(tmp_path, dsets):
    two = write(tmp_path / "two", [(12, (), True)], fps=30, state_key="left.state", action_key="action", cols=(), image=False)
    info = json.loads((two / "meta" / "info.json").read_text())
    info["features"]["right.state"] = info["features"]["left.state"]
    (two / "meta" / "info.json").write_text(json.dumps(info))
    assert load_chunks(two, source="demo", success=True).attrs["datasets"][0]["state_key"] is None          # one dataset: not needed
    with pytest.raises(DatasetError, match=r"several float vectors could be the state.*state_key=..."):
        load_chunks([dsets["dagger"], two], source="demo", success=True)
    t = load_chunks([dsets["dagger"], two], source="demo", success=True, state_key=[None, "left.state"])
    assert [d["state_key"] for d in t.attrs["datasets"]] == ["observation.state", "left.state"]


# ---- rows by value ------------------------------------------------------------------------------------------------

def test_shifted_index(dsets):
    def shift(tab):
        return tab.set_column(tab.schema.get_field_index("index"), "index", pa.compute.add(tab.column("index"), 1000))
    sh = edit_data(dsets["hil"], dsets["dir"] / "shifted", shift)
    a = load_chunks(sh, episodes=dsets["labels"])
    b = load_chunks(dsets["hil"], episodes=dsets["labels"])
    assert (a["index"] - 1000).tolist() == b["index"].tolist()
    assert a.drop(columns="index").equals(b.drop(columns="index"))
    v = frame_vectors(sh, ["state", "actions"], index=a["index"])
    assert v["state"][:, 0].tolist() == a.frame.tolist() and v["actions"][:, 0].tolist() == (-a.frame).tolist()
    rows = index_rows(read_frames(sh, ["index"])["index"], a["index"], sh)
    assert rows.tolist() == b["index"].tolist()
    with pytest.raises(DatasetError, match=r"no frame with index 0 \(its index runs 1000\.\.1075\)"):
        frame_vectors(sh, ["state"], index=b["index"])


def test_duplicated_index_is_refused(tmp_path, dsets):
    def dup(tab):
        idx = tab.column("index").to_numpy().copy()
        idx[5] = idx[4]
        return tab.set_column(tab.schema.get_field_index("index"), "index", pa.array(idx))
    d = edit_data(dsets["hil"], tmp_path / "dup", dup)
    with pytest.raises(DatasetError, match="the 'index' column repeats value 4"):
        load_chunks(d, episodes=dsets["labels"])


# ---- old versions and corrupt files -------------------------------------------------------------------------------

def test_v21_names_the_converter(tmp_path, dsets):
    old = tmp_path / "my_robot"
    shutil.copytree(dsets["dagger"], old)
    info = json.loads((old / "meta" / "info.json").read_text())
    (old / "meta" / "info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    cmd = f"python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id local/my_robot --root {old} --push-to-hub false"
    with pytest.raises(DatasetError) as e: load_chunks(old, source="demo")
    assert cmd in str(e.value) and "needs every video file" in str(e.value) and "my_robot_old" in str(e.value)
    (old / "meta" / "info.json").write_text(json.dumps({**info, "codebase_version": "v2.0"}))
    with pytest.raises(DatasetError, match="convert older versions to v2.1 with an older lerobot first"): read_info(old)


def test_corrupt_files_are_named(tmp_path, dsets):
    def cut(path, keep=0.5):
        b = path.read_bytes()
        path.write_bytes(b[:int(len(b) * keep)])
    for sub, what in (("meta/info.json", "not valid JSON"), ("data", "cannot be read as parquet"),
                      ("meta/episodes", "cannot be read as parquet")):
        root = tmp_path / sub.replace("/", "_")
        shutil.copytree(dsets["dagger"], root)
        f = root / sub if sub.endswith(".json") else next((root / sub).glob("**/*.parquet"))
        cut(f)
        with pytest.raises(DatasetError, match=what) as e: load_chunks(root, source="demo")
        assert str(f) in str(e.value) and ("copy it again" in str(e.value)), str(e.value)
    bad = tmp_path / "labels.csv"
    bad.write_text("episode_index,source\n0,demo\n1,demo,x,y\n")
    with pytest.raises(DatasetError, match="cannot be read as CSV"): load_chunks(dsets["dagger"], episodes=bad, success=True)


def test_bad_argument_values_are_value_errors(dsets):
    hil, lab = dsets["hil"], dsets["labels"]
    for kw, msg in ((dict(partial="trim"), "partial must be 'keep' or 'drop'"), (dict(human_rule="most"), "human_rule must be one of"),
                    (dict(human_rule=1), "human_rule must be one of"), (dict(success="yes"), "success must be True or False"),
                    (dict(source="expert"), "unknown source label 'expert'"), (dict(extra={"next.reward": "median"}), "unknown aggregation"),
                    (dict(extra=["next.reward"]), "extra must be a dict"), (dict(human_col=3), "human_col must be a column name"),
                    (dict(empty_takeover=False), "empty_takeover must be one of"),
                    (dict(source=["demo", "demo"]), "source: 2 values for 1 datasets")):
        with pytest.raises(ValueError, match=msg) as e: load_chunks(hil, episodes=lab, **kw)
        assert type(e.value) is ValueError, kw
