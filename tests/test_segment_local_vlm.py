"""LocalVLMSegmenter end to end on a tiny random SmolVLM built offline: load, chat template, images, generate, decode, cache."""
import json, os
import numpy as np
import pytest

os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
pytest.importorskip("transformers")
from advguide.segment import LocalVLMSegmenter, VLMConfig, EpisodeInput, Failure, Segment, parse_reply
from advguide.tiny import make_tiny_smolvlm

GOOD = {"segments": [{"subtask": 0, "start": 0, "end": 3, "completed": True}, {"subtask": 1, "start": 4, "end": 7, "completed": False}]}

@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return make_tiny_smolvlm(tmp_path_factory.mktemp("models") / "smolvlm", seed=0)

@pytest.fixture
def episode():
    rng = np.random.default_rng(0)
    img = lambda: rng.integers(0, 256, (16, 24, 3), dtype=np.uint8)
    return EpisodeInput(3, 8, False, {"base": [(0, img()), (4, img())], "left_wrist": [(0, img())]}, "gripper open")

def segmenter(path, cache):
    return LocalVLMSegmenter("pack the box", ["grasp the box", "fold the flaps"], str(path),
                             config=VLMConfig(max_attempts=2, backoff=0, cache_dir=str(cache)), max_new_tokens=16)

def record(monkeypatch, obj, name, wrap=None):
    "Replace `obj.name` by a wrapper that records (args, kwargs, result) of each call and returns `wrap(result)`."
    calls, real = [], getattr(obj, name)
    def f(*a, **kw):
        out = real(*a, **kw)
        calls.append((a, kw, out))
        return wrap(out) if wrap else out
    monkeypatch.setattr(obj, name, f)
    return calls

def test_random_model_reply_is_generated_then_rejected(tiny, episode, tmp_path, monkeypatch):
    s = segmenter(tiny, tmp_path / "cache")
    replies = record(monkeypatch, s, "_complete")
    out = s.segment_episode(episode)
    assert isinstance(out, Failure) and out.episode == 3 and out.attempts == 2
    assert out.error.startswith("invalid reply:"), out.error
    assert len(replies) == 2 and all(isinstance(r, str) for *_, r in replies)        # two real generations, decoded
    with pytest.raises(ValueError) as e: parse_reply(replies[-1][2], episode.n_chunks, 2)
    assert out.error == f"invalid reply: {e.value}"
    assert type(s._model).__name__ == "SmolVLMForConditionalGeneration" and type(s._proc).__name__ == "SmolVLMProcessor"
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").glob("*.json"))   # failures are not cached

def test_valid_output_after_real_generate_is_accepted_and_cached(tiny, episode, tmp_path, monkeypatch):
    s = segmenter(tiny, tmp_path / "cache")
    s._load()
    gens = record(monkeypatch, s._model, "generate")
    decoded = record(monkeypatch, s._proc, "batch_decode", wrap=lambda texts: [json.dumps(GOOD)] * len(texts))
    out = s.segment_episode(episode)
    assert out == [Segment(3, 0, 0, 3, "advancing", True), Segment(3, 1, 4, 7, "stalled", False)]
    assert len(gens) == 1 and len(decoded) == 1
    (_, kw, seq), ((new,), _, texts) = gens[0], decoded[0]
    prompt = kw["input_ids"]
    assert tuple(kw["pixel_values"].shape) == (1, 3, 3, 32, 32)                         # 3 images, resized to 32 px
    assert int((prompt == s._model.config.image_token_id).sum()) == 3 * s._proc.image_seq_len
    assert seq.shape[1] - prompt.shape[1] == new.shape[1] <= 16 and isinstance(texts[0], str)   # only the new tokens decoded
    cached = list((tmp_path / "cache").glob("episode-3-*.json"))
    assert len(cached) == 1 and json.loads(cached[0].read_text())["segments"] == GOOD["segments"]
    again = segmenter(tiny, tmp_path / "cache")
    assert again.segment_episode(episode) == out and again._model is None             # from the cache: no model loaded
