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
