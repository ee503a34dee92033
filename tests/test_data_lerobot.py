"""The chunk table agrees with what lerobot's own `LeRobotDataset` reads from the same datasets."""
import numpy as np
import pandas as pd
import pytest
from advguide.data import load_chunks, example_root
from advguide.synth import write_frames, load_synth

LeRobotDataset = pytest.importorskip("lerobot.datasets.lerobot_dataset").LeRobotDataset

def test_index_points_at_the_chunk_first_frame_in_lerobot():
    ds = LeRobotDataset("advguide/example", root=example_root())
    t = load_synth(example_root())
    for _, row in t.sample(12, random_state=0).iterrows():
        item = ds[int(row["index"])]
        assert int(item["episode_index"]) == row.src_episode and int(item["frame_index"]) == row.frame
        assert int(item["subtask"]) == row.subtask
    assert ds.num_episodes == t.episode.nunique() and ds.num_frames == int(t.n_frames.sum())

def test_frames_only_dataset_opens_in_lerobot(tmp_path):
    fr = pd.DataFrame({"episode_index": np.repeat([0, 1, 2], [31, 60, 7]), "frame_index": np.r_[np.arange(31), np.arange(60), np.arange(7)],
                       "source": np.repeat([0, 1, 2], [31, 60, 7]), "success": np.repeat([True, False, True], [31, 60, 7])})
    root = write_frames(tmp_path / "f", fr)
    ds = LeRobotDataset("advguide/f", root=root)
    assert ds.num_frames == 98 and ds.num_episodes == 3
    t = load_chunks(root, empty_takeover="keep")     # episode 2 is a takeover without a human flag column
    assert t.n_chunks.tolist() == [2, 2, 2, 2, 1]
    for idx, ep, frame in t[["index", "src_episode", "frame"]].itertuples(index=False):
        it = ds[int(idx)]
        assert (int(it["episode_index"]), int(it["frame_index"])) == (ep, frame)
