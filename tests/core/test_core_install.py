"""The numeric core as a core-only install gives it (`pip install advguide`, no extras; `.ci/core_install.sh` runs these
in a fresh Python 3.10 venv against the built wheel). They also run in the full venv with the other tests."""
import importlib.util
import json
import subprocess
import sys

import numpy as np
import pytest

CORE = ("core", "calibrate", "advantage", "weights", "diagnostics", "bootstrap", "trials", "data", "synth", "video")
HAS_TORCH = importlib.util.find_spec("torch") is not None


def test_core_modules_import_without_torch():
    code = "import sys, importlib; [importlib.import_module('advguide.' + m) for m in %r]; print('torch' in sys.modules)" % (CORE,)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_value_bins_and_calibration():
    from advguide.calibrate import Calibrator, value_bins
    np.testing.assert_array_equal(value_bins([0.0, 0.124, 0.125, 0.99, 1.0, 1.7, -3], bins=8), [0, 0, 1, 7, 7, 7, 0])
    u, src = np.array([1.0, 3.0, 10.0, 20.0]), np.array(["demo", "demo", "rollout", "rollout"])
    z = Calibrator("global").fit_transform(u, src)                       # Global: z-scores within each source
    np.testing.assert_allclose(z, [-1.0, 1.0, -1.0, 1.0], atol=1e-9)


def test_nstep_td_by_hand():
    from advguide.advantage import nstep_td
    r, d = np.array([0.0, 0.0, 1.0]), np.array([0, 0, 1])
    v = np.array([0.5, 0.6, 0.7])
    a = nstep_td(r, d, v, v, np.zeros(3, int), n=2, gamma=0.5)
    np.testing.assert_allclose(a, [0.0 + 0.5 * 0.0 + 0.25 * 0.7 - 0.5, 0.0 + 0.5 * 1.0 - 0.6, 1.0 - 0.7])


def test_weights_and_exposure():
    from advguide.weights import batch_weights, effective_sample_size
    w = batch_weights("weight", z=np.array([-5.0, 0.0, 5.0]), beta=1.0, clip=2.0)
    np.testing.assert_allclose(w, np.exp([-2.0, 0.0, 2.0]))
    assert effective_sample_size(np.ones(4)) == pytest.approx(4.0)
    np.testing.assert_array_equal(batch_weights("filter", z=np.array([0.0, 1.0, 2.0, 3.0])), [0, 0, 1, 1])


def test_example_dataset_ships_with_the_package():
    from advguide.data import example_root, load_chunks
    root = example_root()
    info = json.loads((root / "meta" / "info.json").read_text())
    table = load_chunks(root)
    assert table["episode"].nunique() == info["total_episodes"]
    assert {"episode", "t", "source", "human", "reward", "done", "success", "rel_time"} <= set(table.columns)


def test_r_int_with_ci():
    from advguide.data import example_root, load_chunks
    from advguide.diagnostics import r_int
    table = load_chunks(example_root())
    adv = np.where(table["human"].to_numpy(), 1.0, -1.0)               # human chunks score higher: R_int = 1
    res = r_int(adv, table, n_boot=200)
    assert res.value == pytest.approx(1.0)


@pytest.mark.skipif(HAS_TORCH, reason="torch is installed here: the missing-extra message is checked in the core-only venv")
def test_a_module_that_needs_an_extra_names_it():
    with pytest.raises(ImportError, match=r'pip install "advguide\[train\]"'):
        importlib.import_module("advguide.critic")
