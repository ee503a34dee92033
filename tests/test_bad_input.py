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


# ---- end data ------------------------------------------------------------------------------------------------------


# ---- video and features (advguide.video, advguide.embed) -----------------------------------------------------------


# ---- end video and features ----------------------------------------------------------------------------------------


# ---- training: critics, actors, the loop, weights (advguide.critic, actor, loop, weights) --------------------------


# ---- end training --------------------------------------------------------------------------------------------------


# ---- analysis: segments, diagnostics, calibration, trials, VLM client, study ---------------------------------------
import json as _json
import numpy as _np
import pandas as _pd


def _tab(**kw):
    "A chunk table with one takeover after two policy chunks."
    return _pd.DataFrame({"episode": [0] * 6, "t": range(6), "source": "takeover", "human": [0, 0, 1, 1, 0, 0]}).astype(
        {"human": bool}).assign(**kw)


def _segs(**kw):
    "Two segments (stalled, advancing) of two episodes over 10 rows."
    return _pd.DataFrame({"episode": [0, 1], "subtask": [0, 0], "status": ["stalled", "advancing"], "row_start": [0, 5],
                          "row_end": [4, 9]}).assign(**kw)


def _r_prog(**kw):
    from advguide.diagnostics import r_prog
    boot = {k: kw.pop(k) for k in ("n_boot",) if k in kw}
    return r_prog(_np.zeros(10), _segs(**kw), _np.zeros((2, 2)), **boot)


def _cal_file(ctx, **edit):
    "A saved calibrator (2 sources x 2 bins) with fields replaced."
    from advguide.calibrate import Calibrator
    def make():
        p = ctx.tmp("cal") / "cal.json"
        Calibrator("value", bins=2, min_count=1).fit(_np.arange(12.), _np.array(["a", "b"] * 6), _np.linspace(0, 1, 12)).save(p)
        return p
    saved = ctx.memo("calibrator", make)
    q = ctx.tmp("edited") / "edited.json"
    q.write_text(_json.dumps({**_json.loads(saved.read_text()), **edit}))
    return q


def _trials_csv(ctx, cut: int | None = None, text: str | None = None):
    "A trial-record CSV, cut `cut` characters short, or with `text` as its whole content."
    q = ctx.tmp("trials") / "trials.csv"
    df = _pd.DataFrame({"task": "T", "condition": "Weight", "trial": [1, 2], "completed": [1, 2], "n_subtasks": 2,
                        "success": [False, True], "termination": ["timeout", "success"]})
    q.write_text(text if text is not None else df.to_csv(index=False)[:-cut] if cut else df.to_csv(index=False))
    return q


def _vlm(**cfg):
    from advguide.segment import VLMSegmenter, VLMConfig
    return VLMSegmenter("pack", ["grasp"], VLMConfig(model="m", max_attempts=1, backoff=0, **cfg))


def _episode():
    from advguide.segment import EpisodeInput
    return EpisodeInput(0, 4, True, {"base": [(0, _np.zeros((4, 4, 3), _np.uint8))]}, "")


def _refused_key(status):
    import os
    from conftest import ChatEndpoint
    os.environ["ADVGUIDE_BAD_INPUT_KEY"] = "sk-bad-input-SECRET-42"
    srv = ChatEndpoint(lambda body: (status, "key sk-bad-input-SECRET-42 is not valid"))
    try: return _vlm(base_url=srv.url, api_key_env="ADVGUIDE_BAD_INPUT_KEY").segment([_episode()] * 2)
    finally: srv.close()


def _stage_key(stage):
    from advguide.study import stage_key, tiny_study
    return stage_key(tiny_study(), stage)


case("r_prog-row-end-before-start", lambda ctx: _r_prog(row_start=[4, 9], row_end=[0, 5]), ValueError, "segment 0 ends before it starts")
case("r_prog-negative-row-start", lambda ctx: _r_prog(row_start=[-3, 5]), ValueError, "row_start -3 of segment 0 is negative")
case("r_prog-status-wrong-case", lambda ctx: _r_prog(status=["Stalled", "advancing"]), ValueError, "unknown status 'Stalled'")
case("r_prog-fractional-row", lambda ctx: _r_prog(row_end=[4.5, 9]), ValueError, "row_end 4.5 of segment 0 is not a whole row number")
case("r_prog-row-past-adv", lambda ctx: _r_prog(row_end=[4, 12]), ValueError, "adv has 10 rows but segments reach row 12")
case("r_prog-n-boot-zero", lambda ctx: _r_prog(n_boot=0), ValueError, "n_boot must be a whole number >= 1")
case("r_int-reverse-time-order", lambda ctx: __import__("advguide.diagnostics").diagnostics.r_int(
    _np.arange(6.), _tab(t=range(6)[::-1])), ValueError, "rows are not in time order within episode 0")
case("r_int-episodes-interleaved", lambda ctx: __import__("advguide.diagnostics").diagnostics.r_int(
    _np.arange(6.), _tab(episode=[0, 0, 1, 1, 0, 0], t=[0, 1, 0, 1, 2, 3])), ValueError, "rows of episode 0 are not contiguous")
case("r_int-n-boot-string", lambda ctx: __import__("advguide.diagnostics").diagnostics.r_int(
    _np.arange(6.), _tab(), n_boot="1000"), ValueError, "n_boot must be a whole number >= 1 (bootstrap resamples), got '1000'")
case("r_int-adv-strings", lambda ctx: __import__("advguide.diagnostics").diagnostics.r_int(
    ["a"] * 6, _tab()), ValueError, "adv must be numeric")
case("eta-squared-empty", lambda ctx: __import__("advguide.diagnostics").diagnostics.eta_squared([], []), ValueError,
     "eta_squared: z is empty")
case("check-boot-level-out-of-range", lambda ctx: __import__("advguide.diagnostics").diagnostics.check_boot(100, level=95),
     ValueError, "level must be in (0, 1), got 95")
case("calibrator-scale-zero", lambda ctx: __import__("advguide.calibrate").calibrate.Calibrator.load(
    _cal_file(ctx, scale=[0, 1, 1, 1])), ValueError, "edited.json: field 'scale' must hold 4 finite numbers > 0")
case("calibrator-scale-negative", lambda ctx: __import__("advguide.calibrate").calibrate.Calibrator.load(
    _cal_file(ctx, scale=[-1, -1, -1, -1])), ValueError, "field 'scale' must hold 4 finite numbers > 0")
case("calibrator-scale-short", lambda ctx: __import__("advguide.calibrate").calibrate.Calibrator.load(
    _cal_file(ctx, scale=[1.0])), ValueError, "field 'scale' must hold 4 finite numbers > 0 (one per source and bin), got [1.0]")
case("calibrator-loc-null", lambda ctx: __import__("advguide.calibrate").calibrate.Calibrator.load(
    _cal_file(ctx, loc=None)), ValueError, "field 'loc' must hold 4 finite numbers (one per source and bin), got None")
case("calibrator-file-truncated", lambda ctx: __import__("advguide.calibrate").calibrate.Calibrator.load(
    (lambda q: (q.write_text(q.read_text()[:50]), q)[1])(_cal_file(ctx))), ValueError, "not a readable calibrator JSON file")
case("calibrator-missing-field", lambda ctx: __import__("advguide.calibrate").calibrate.from_dict(
    {"format": "advguide.Calibrator/1", "rule": "value"}), ValueError, "missing field(s) ['bins'")
case("trials-csv-cut-mid-row", lambda ctx: __import__("advguide.trials").trials.load_trials(_trials_csv(ctx, cut=12)),
     ValueError, "trials.csv: the file is cut mid-row")
case("trials-csv-empty", lambda ctx: __import__("advguide.trials").trials.load_trials(_trials_csv(ctx, text="")),
     ValueError, "trials.csv: the file is empty (no header, no rows)")
case("trials-csv-header-only", lambda ctx: __import__("advguide.trials").trials.load_trials(_trials_csv(ctx, text="task,trial\n")),
     ValueError, "trials.csv: the file has a header but no records")
case("trials-csv-bad-value-names-file", lambda ctx: __import__("advguide.trials").trials.load_trials(
    _trials_csv(ctx, text="task,condition,trial,success\nT,Nope,1,True\n"), success_only=True), ValueError,
     "trials.csv: condition: unknown value 'Nope'")
case("trial-table-n-boot-zero", lambda ctx: __import__("advguide.trials").trials.trial_table(
    __import__("advguide.trials").trials.load_trials(_trials_csv(ctx)), n_boot=0), ValueError, "n_boot must be a whole number >= 1")
case("vlm-base-url-without-scheme", lambda ctx: _vlm(base_url="127.0.0.1:8000/v1").segment_episode(_episode()), ValueError,
     "VLMConfig.base_url '127.0.0.1:8000/v1' is not an http(s) URL: give it with its scheme")
case("vlm-http-401-stops-the-run", lambda ctx: _refused_key(401), ValueError, "refused the request with HTTP 401")
case("vlm-http-403-stops-the-run", lambda ctx: _refused_key(403), ValueError, "check the key in $ADVGUIDE_BAD_INPUT_KEY")
case("study-stage-key-without-data", lambda ctx: _stage_key("critics"), ValueError, "'critics' reads the datasets")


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
