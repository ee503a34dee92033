"""Bad inputs and faults, one row each: a public function called on one bad input, the named error it must raise and a
phrase of the message (which names the argument, column, row or file, and the fix).

Each area of the package has its own section of `CASES` below; a row is `case(id, fn, error, phrase)` where `fn(ctx)`
makes the bad call. `ctx` gives every row a fresh folder (`ctx.tmp()`), the bundled example dataset (`ctx.example`) and
a per-module memo (`ctx.memo(key, make)`) for inputs several rows share. Faults that need more than one call (a kill,
then a resume) are tests of their own below the table."""
import re
from pathlib import Path

import pytest

from advguide.data import DatasetError, example_root

CASES = []


def case(id: str, fn, err: type, phrase: str):
    "Add a row: `fn(ctx)` must raise `err` whose message contains `phrase` (a literal string, not a pattern)."
    CASES.append(pytest.param(fn, err, phrase, id=id))


class Ctx:
    "Shared inputs of the table's rows."
    def __init__(self, factory):
        self.factory, self.example, self._memo = factory, example_root(), {}

    def tmp(self, name: str = "case") -> Path:
        "A fresh empty folder."
        return self.factory.mktemp(name)

    def memo(self, key: str, make):
        "`make()` once per test module under `key`."
        if key not in self._memo: self._memo[key] = make()
        return self._memo[key]


# ---- data: datasets, labels, keys, frame rates (advguide.data) -----------------------------------------------------
from advguide.data import frame_vectors, load_chunks  # the data section's functions


def _data_ds(ctx, key="ds", fps=30, state_dim=3, cols=("intervention",), human=True):
    "A small frames-only dataset (written once per key): a demo, a rollout and a takeover of 20 frames each."
    def make():
        import numpy as np
        import pandas as pd
        from advguide.synth import write_frames
        n = 20
        fr = {"episode_index": np.repeat([0, 1, 2], n), "frame_index": np.tile(np.arange(n), 3),
              "source": np.repeat([0, 1, 2], n), "success": np.repeat([True, False, True], n)}
        flag = np.r_[np.zeros(2 * n + 5), np.ones(10 if human else 0), np.zeros(5 if human else 15)]
        for c in cols: fr[c] = flag.astype(bool if c == "intervention" else np.float32)
        return write_frames(ctx.tmp(key), pd.DataFrame(fr), fps=fps, state_dim=state_dim)
    return ctx.memo(f"data:{key}", make)


def _data_edited(ctx, edit, key):
    "A fresh copy of the small dataset with `edit(root)` applied."
    import shutil
    root = ctx.tmp(key) / "ds"
    shutil.copytree(_data_ds(ctx), root)
    edit(root)
    return root


def _data_cut(path):
    "Truncate a file to half its bytes."
    b = path.read_bytes()
    path.write_bytes(b[:len(b) // 2])


def _data_info(root, **changes):
    import json
    f = root / "meta" / "info.json"
    f.write_text(json.dumps({**json.loads(f.read_text()), **changes}))


def _data_parquet(root, sub):
    return next((root / sub).glob("**/*.parquet"))


def _data_load(**kw):
    return lambda ctx: load_chunks(_data_ds(ctx), **kw)


case("data-info-truncated", lambda ctx: load_chunks(
    _data_edited(ctx, lambda r: _data_cut(r / "meta" / "info.json"), "info_cut")), DatasetError, "info.json: not valid JSON")
case("data-info-v21", lambda ctx: load_chunks(
    _data_edited(ctx, lambda r: _data_info(r, codebase_version="v2.1"), "v21")), DatasetError,
    "python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id local/ds --root")
case("data-info-no-fps", lambda ctx: load_chunks(
    _data_edited(ctx, lambda r: _data_info(r, fps="thirty"), "nofps")), DatasetError, "no valid 'fps' entry ('thirty')")
case("data-parquet-truncated", lambda ctx: load_chunks(
    _data_edited(ctx, lambda r: _data_cut(_data_parquet(r, "data")), "data_cut")), DatasetError, "cannot be read as parquet")
case("data-episodes-parquet-truncated", lambda ctx: load_chunks(
    _data_edited(ctx, lambda r: _data_cut(_data_parquet(r, "meta/episodes")), "eps_cut")), DatasetError, "cannot be read as parquet")
case("data-human-col-misspelled", _data_load(human_col="intervnetion"), DatasetError,
     "missing column 'intervnetion' (human_col) (close: intervention)")
case("data-both-human-cols", lambda ctx: load_chunks(
    _data_ds(ctx, "both", cols=("intervention", "complementary_info.is_intervention"))), DatasetError,
    "name the one that marks human-executed frames with human_col=...")
case("data-takeover-without-human", lambda ctx: load_chunks(_data_ds(ctx, "nohuman", human=False)),
     DatasetError, "none of its 1 takeover episode(s) ([2]) has a human-executed frame in 'intervention'")
case("data-takeover-strict", _data_load(empty_takeover="refuse", episodes=__import__("pandas").DataFrame(
    {"episode_index": [0, 1, 2], "source": ["demo", "takeover", "takeover"]})), DatasetError,
    "1 takeover episode(s) ([1]) have no human-executed frame in 'intervention'")
case("data-empty-takeover-unknown", _data_load(empty_takeover="ignore"), ValueError, "empty_takeover must be one of")
case("data-success-col-next-done", _data_load(success_col="next.done"), DatasetError, "next.done marks where an episode ends")
case("data-success-col-missing", _data_load(success_col="sucess"), DatasetError, "missing column 'sucess' (success_col) (close: success")
case("data-source-col-missing", _data_load(source_col="src"), DatasetError, "missing column 'src' (source_col)")
case("data-subtask-col-missing", _data_load(subtask_col="stage"), DatasetError, "missing column 'stage' (subtask_col)")
case("data-extra-col-missing", _data_load(extra={"stalled": "mean"}), DatasetError, "missing column 'stalled' (asked for in extra=)")
case("data-fps-mismatch", lambda ctx: load_chunks([_data_ds(ctx), _data_ds(ctx, "fps12", fps=12)]),
     DatasetError, "(30 fps) and")
case("data-state-shape-mismatch", lambda ctx: load_chunks(
    [_data_ds(ctx), _data_ds(ctx, "d26", state_dim=26)]), DatasetError, "different state shapes")
case("data-chunk-s-not-whole", lambda ctx: load_chunks(_data_ds(ctx, "fps12", fps=12), chunk_s=0.3),
     DatasetError, "is 3.6 frames, not a whole number")
case("data-chunk-len-and-chunk-s", _data_load(chunk_len=30, chunk_s=1.0), ValueError, "not both")
case("data-chunk-s-zero", _data_load(chunk_s=0), ValueError, "chunk_s must be a number of seconds > 0")
case("data-chunk-s-string", _data_load(chunk_s="1s"), ValueError, "chunk_s must be a number of seconds > 0, got '1s'")
case("data-chunk-len-string", _data_load(chunk_len="30"), ValueError, "chunk_len must be an integer >= 1 (frames), got '30'")
case("data-partial-unknown", _data_load(partial="trim"), ValueError, "partial must be 'keep' or 'drop', got 'trim'")
case("data-human-rule-unknown", _data_load(human_rule="most"), ValueError, "human_rule must be one of")
case("data-success-string", _data_load(success="yes"), ValueError, "success must be True or False")
case("data-source-list-length", _data_load(source=["demo", "rollout"]), ValueError, "source: 2 values for 1 datasets")
case("data-extra-aggregation", _data_load(extra={"intervention": "median"}), ValueError, "extra['intervention']: unknown aggregation")
case("data-state-key-missing", _data_load(state_key="obs.state"), DatasetError, "no feature 'obs.state' (state_key)")
case("data-index-not-in-dataset", lambda ctx: frame_vectors(_data_ds(ctx), ["action"], index=[10_000]),
     DatasetError, "no frame with index 10000 (its index runs 0..59)")
case("data-episode-csv-ragged", lambda ctx: load_chunks(_data_ds(ctx), episodes=(
    lambda p: (p.write_text("episode_index,source\n0,demo\n1,demo,x,y\n"), p)[1])(ctx.tmp("csv") / "labels.csv")),
    DatasetError, "cannot be read as CSV")

# ---- end data ------------------------------------------------------------------------------------------------------


# ---- video and features (advguide.video, advguide.embed) -----------------------------------------------------------


# ---- end video and features ----------------------------------------------------------------------------------------


# ---- training: critics, actors, the loop, weights (advguide.critic, actor, loop, weights) --------------------------


# ---- end training --------------------------------------------------------------------------------------------------


# ---- analysis: segments, diagnostics, calibration, trials, VLM client, study ---------------------------------------


# ---- end analysis --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ctx(tmp_path_factory):
    return Ctx(tmp_path_factory)


def test_table_is_large_enough():
    assert len(CASES) >= 60, f"the issue asks for at least 60 distinct bad inputs, the table has {len(CASES)}"


@pytest.mark.parametrize("fn,err,phrase", CASES)
def test_bad_input(fn, err, phrase, ctx):
    with pytest.raises(err, match=re.escape(phrase)):
        fn(ctx)


def test_dataset_error_is_a_value_error():
    assert issubclass(DatasetError, ValueError)
