"""`make outputs` / `outputs.py --check`: notebooks are committed with outputs made from their current code cells."""
import importlib.util
import json
import pytest
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("outputs_tool", ROOT / ".ci" / "outputs.py")
outputs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(outputs)


def _nb(code: str, md: str = "x") -> dict:
    return {"cells": [{"cell_type": "markdown", "source": md}, {"cell_type": "code", "source": code, "outputs": []}]}


def test_source_hash_follows_code_not_prose():
    h = outputs.source_hash(_nb("x = 1"))
    assert outputs.source_hash(_nb("x = 1", md="other prose")) == h
    assert outputs.source_hash(_nb("x = 2")) != h


def test_check_names_a_notebook_changed_after_its_outputs(tmp_path, monkeypatch):
    nb = tmp_path / "nbs" / "a.ipynb"
    nb.parent.mkdir()
    nb.write_text(json.dumps(_nb("x = 1")))
    monkeypatch.setattr(outputs, "ROOT", tmp_path)
    monkeypatch.setattr(outputs, "RECORD", tmp_path / "nbs" / "outputs.json")
    assert outputs.check([nb]) == ["nbs/a.ipynb: no outputs on record"]
    outputs.RECORD.write_text(json.dumps({"nbs/a.ipynb": outputs.source_hash(_nb("x = 1"))}))
    assert outputs.check([nb]) == []
    nb.write_text(json.dumps(_nb("x = 2")))
    assert outputs.check([nb]) == ["nbs/a.ipynb: outputs not made from its current code cells"]


def test_outputs_carry_no_progress_bars_machine_paths_or_time_stamps():
    assert outputs.drop_bars("start\n 50.00% [5/10 00:01<00:01]\r|████| 100%\ndone\n") == "start\ndone\n"
    tmp = "/tmp/" + "tmpab12"                                       # built, so that this file holds no such path
    assert outputs.scrub(f"{ROOT}/x and {tmp}/y at cache.bad-20261217T091500") == "./x and /tmp/…/y at cache.bad-<time>"


def test_every_notebook_skips_what_nbdev_test_skips():
    assert outputs.skipped("#| slow\nrun_study()") and outputs.skipped("#| eval: false\nx")
    assert not outputs.skipped("#| export\ndef f(): pass")


def test_refuses_a_notebook_outside_the_record_without_running_it():
    study = ROOT / "nbs" / "study" / "sim_study.ipynb"                  # executing it would run the whole default study
    with pytest.raises(SystemExit, match="not a notebook committed with outputs: .*sim_study.ipynb.*make study"):
        outputs.main([str(study)])
    with pytest.raises(SystemExit, match="not a notebook committed with outputs"):
        outputs.main([str(study), "--check"])
