"""advguide-train: the weights file, the SampleWeighter inside lerobot-train, the global-batch weighted step (one vs two
processes), tiny pi0.5 / SmolVLA trained by lerobot's own loop and reloaded by lerobot's loader."""
import json, shutil
import numpy as np
import pandas as pd
import pytest
torch = pytest.importorskip("torch")
from advguide.core import data_fingerprint
from advguide.data import DatasetError, load_chunks, example_root
from advguide.lerobot import weight_frames, write_weights, read_weights, FRAME_COLUMNS

META = {"construction": {"critic": "iql", "advantage": "nstep", "n": 10, "gamma": 0.96},
        "calibration": {"rule": "value", "bins": 8, "key": "v"}, "critic": {"hidden": 256}}

@pytest.fixture(scope="module")
def example_weights(tmp_path_factory):
    root = example_root()
    table = load_chunks(root)
    u = np.sin(np.arange(len(table)) / 3.0)
    frames = weight_frames(table, u, 2 * u, root)
    path = write_weights(tmp_path_factory.mktemp("w") / "weights.parquet", frames, root, META)
    return root, table, frames, path

def test_weights_file_round_trip_and_frame_values(example_weights):
    root, table, frames, path = example_weights
    back, meta = read_weights(path, root)
    pd.testing.assert_frame_equal(back, frames)
    assert list(back.columns) == list(FRAME_COLUMNS) and back["index"].is_monotonic_increasing
    assert meta["dataset_fingerprint"] == data_fingerprint(root) and meta["chunk_len"] == table.attrs["chunk_len"]
    assert meta["mapping"] == "chunk" and meta["critic"] == {"hidden": 256}
    start = table["index"].to_numpy()                                     # every frame of a chunk carries its u and z
    row = np.searchsorted(start, back["index"].to_numpy(), side="right") - 1
    np.testing.assert_array_equal(row, back.row)
    np.testing.assert_array_equal(back.u, np.sin(row / 3.0))
    ex = json.loads((path.parent / "weights.exposure.json").read_text())
    assert set(ex["conditions"]) == {"dagger", "weight", "filter"} and ex["beta"] == 1.0 and ex["clip"] == 2.0
    assert 0 < ex["conditions"]["weight"]["ess_frac"] <= 1

def test_stale_and_foreign_weights_files_are_refused(example_weights, tmp_path):
    root, table, frames, path = example_weights
    stale = tmp_path / "stale"
    shutil.copytree(root, stale)
    read_weights(path, stale)                                             # an identical copy is the same data
    ep = next((stale / "data").rglob("*.parquet"))
    ep.write_bytes(ep.read_bytes() + b"\0")
    with pytest.raises(DatasetError, match="another version of the data"): read_weights(path, stale)
    frames.to_parquet(tmp_path / "plain.parquet")
    with pytest.raises(DatasetError, match="not an advguide weights file"): read_weights(tmp_path / "plain.parquet")
    with pytest.raises(DatasetError, match="no such weights file"): read_weights(tmp_path / "none.parquet")
