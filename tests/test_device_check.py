"""The prepared GPU check script runs end to end: here as its CPU dry run, where every comparison must be exact."""
import importlib.util, json
from pathlib import Path
import pytest
pytest.importorskip("torch")
_spec = importlib.util.spec_from_file_location("device_check", Path(__file__).resolve().parents[1] / "benchmarks" / "device_check.py")
device_check = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(device_check)

def test_dry_run_on_the_cpu_is_exact(tmp_path):
    rep = device_check.main("cpu", tmp_path / "report.json", only=("critics", "encoders", "actor"))
    assert json.loads((tmp_path / "report.json").read_text()) == json.loads(json.dumps(rep))
    assert all(rep[k]["ok"] for k in ("critics", "encoders", "actor")), {k: rep[k].get("error") for k in ("critics", "encoders", "actor")}
    for m in ("iql", "aloe", "mc"):                     # the same device twice: identical curves and values
        assert rep["critics"][m]["resume_max_loss_gap"] == 0 and rep["critics"][m]["v_max_abs_diff_cpu"] == 0
    assert rep["encoders"]["dtype"] == "torch.float32"
    assert min(v for k, v in rep["encoders"].items() if k.endswith("_cos")) > 0.9999
    assert rep["actor"]["resume_max_loss_gap"] == 0

def test_a_failing_check_is_recorded_and_the_rest_go_on(tmp_path, monkeypatch):
    monkeypatch.setitem(device_check.CHECKS, "critics", lambda device: 1 / 0)
    rep = device_check.main("cpu", tmp_path / "report.json", only=("critics", "actor"))
    assert not rep["critics"]["ok"] and "ZeroDivisionError" in rep["critics"]["error"] and rep["actor"]["ok"]
