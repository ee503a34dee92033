"""The VLM segmenter against a real chat-completions server on loopback: retries, validation, cache, secrets."""
import json, logging, time
import numpy as np
import pytest
from advguide.segment import VLMSegmenter, VLMConfig, EpisodeInput, Failure
from conftest import ChatEndpoint

pytest.importorskip("openai")
KEY = "sk-test-SECRET-1234567890"
GOOD = {"segments": [{"subtask": 0, "start": 0, "end": 3, "completed": True}, {"subtask": 1, "start": 4, "end": 7, "completed": False}]}

class ChatServer(ChatEndpoint):
    "The endpoint, scripted: each request pops the next behaviour (a reply text, an HTTP status, or a sleep, then a good reply)."
    def __init__(self):
        self.script = []
        super().__init__(self._next)

    def _next(self, body):
        kind, arg = self.script.pop(0) if self.script else ("status", 503)
        if kind == "sleep":
            time.sleep(arg)
            return 200, json.dumps(GOOD)
        return (arg, f"scripted {arg}") if kind == "status" else (200, arg)

@pytest.fixture
def server():
    s = ChatServer()
    yield s
    s.close()

@pytest.fixture
def episode():
    img = np.full((8, 8, 3), 120, np.uint8)
    return EpisodeInput(3, 8, False, {"base": [(0, img), (4, img)], "left_wrist": [(0, img)]}, "gripper open")

def seg(server, tmp_path, monkeypatch, **kw):
    monkeypatch.setenv("TEST_VLM_KEY", KEY)
    cfg = VLMConfig(base_url=server.url, model="test-vlm", api_key_env="TEST_VLM_KEY", backoff=0.01, cache_dir=str(tmp_path / "cache"), **kw)
    return VLMSegmenter("pack the box", ["grasp the box", "fold the flaps"], cfg)

def test_malformed_json_is_retried_then_accepted_and_cached(server, episode, tmp_path, monkeypatch, caplog):
    server.script = [("reply", "{not json"), ("reply", json.dumps(GOOD))]
    with caplog.at_level(logging.WARNING, logger="advguide.segment"):
        out = seg(server, tmp_path, monkeypatch).segment_episode(episode)
    assert [s.status for s in out] == ["advancing", "stalled"] and len(server.requests) == 2
    assert server.requests[0]["path"] == "/v1/chat/completions" and server.requests[0]["auth"] == f"Bearer {KEY}"
    content = server.requests[0]["body"]["messages"][0]["content"]
    assert sum(c["type"] == "image_url" for c in content) == 3 and "fold the flaps" in content[0]["text"]
    assert "not JSON" in caplog.text
    cached = list((tmp_path / "cache").glob("*.json"))
    assert len(cached) == 1
    for text in [cached[0].read_text(), caplog.text, repr(out)]: assert KEY not in text
    n = len(server.requests)
    again = seg(server, tmp_path, monkeypatch).segment_episode(episode)      # a rerun costs no API call
    assert again == out and len(server.requests) == n

def test_out_of_order_boundaries_end_in_a_recorded_failure(server, episode, tmp_path, monkeypatch):
    bad = {"segments": [{"subtask": 1, "start": 0, "end": 3, "completed": True}, {"subtask": 0, "start": 4, "end": 7, "completed": False}]}
    server.script = [("reply", json.dumps(bad))] * 3
    out = seg(server, tmp_path, monkeypatch, max_attempts=3).segment_episode(episode)
    assert isinstance(out, Failure) and out.episode == 3 and out.attempts == 3 and "out of order" in out.error
    assert not list((tmp_path / "cache").glob("*.json")) and KEY not in out.error   # failures are not cached
    server.script = [("reply", json.dumps(GOOD))]
    assert not isinstance(seg(server, tmp_path, monkeypatch).segment_episode(episode), Failure)

def test_http_429_and_500_are_retried(server, episode, tmp_path, monkeypatch):
    server.script = [("status", 429), ("status", 500), ("reply", json.dumps(GOOD))]
    out = seg(server, tmp_path, monkeypatch).segment_episode(episode)
    assert not isinstance(out, Failure) and len(server.requests) == 3

def test_persistent_errors_become_a_failure_naming_the_status(server, episode, tmp_path, monkeypatch):
    server.script = [("status", 500)] * 2
    out = seg(server, tmp_path, monkeypatch, max_attempts=2).segment_episode(episode)
    assert isinstance(out, Failure) and "500" in out.error and KEY not in out.error

def test_timeout_is_retried(server, episode, tmp_path, monkeypatch):
    server.script = [("sleep", 1.5), ("reply", json.dumps(GOOD))]
    t0 = time.time()
    out = seg(server, tmp_path, monkeypatch, timeout=0.4).segment_episode(episode)
    assert not isinstance(out, Failure) and len(server.requests) == 2 and time.time() - t0 < 10

def test_missing_key_or_model_is_a_clear_error(server, episode, tmp_path, monkeypatch):
    monkeypatch.delenv("NO_SUCH_KEY", raising=False)
    monkeypatch.delenv("ADVGUIDE_VLM_MODEL", raising=False)
    with pytest.raises(ValueError, match="no VLM model"): VLMSegmenter("t", ["a"], VLMConfig())
    s = VLMSegmenter("t", ["a"], VLMConfig(model="m", api_key_env="NO_SUCH_KEY", base_url=server.url, max_attempts=1))
    with pytest.raises(ValueError, match=r"no API key: set \$NO_SUCH_KEY"): s.segment_episode(episode)
    assert server.requests == []

def test_a_key_echoed_by_the_endpoint_is_hidden_in_failures_and_logs(server, episode, tmp_path, monkeypatch, caplog):
    server.reply = lambda body: (500, f"bad upstream; you sent Authorization: Bearer {KEY}")
    with caplog.at_level(logging.WARNING, logger="advguide.segment"):
        out = seg(server, tmp_path, monkeypatch, max_attempts=2).segment_episode(episode)
    assert isinstance(out, Failure) and "500" in out.error and "Bearer [hidden]" in out.error
    assert KEY not in out.error and KEY not in caplog.text and KEY[:12] not in caplog.text and "attempt 2 failed" in caplog.text

@pytest.mark.parametrize("status", [401, 403])
def test_a_refused_key_stops_the_run_at_the_first_request(server, episode, tmp_path, monkeypatch, status):
    from advguide.segment import VLMConfigError
    server.reply = lambda body: (status, f"invalid key {KEY}")
    s = seg(server, tmp_path, monkeypatch)
    with pytest.raises(VLMConfigError, match=f"refused the request with HTTP {status}") as e: s.segment([episode] * 3)
    assert len(server.requests) == 1 and KEY not in str(e.value) and "TEST_VLM_KEY" in str(e.value)

def test_a_base_url_without_a_scheme_is_refused_before_any_request(server, episode, tmp_path, monkeypatch):
    from advguide.segment import VLMConfigError
    s = seg(server, tmp_path, monkeypatch)
    s.cfg.base_url = server.url.removeprefix("http://")
    with pytest.raises(VLMConfigError, match="is not an http.s. URL: give it with its scheme"): s.segment([episode] * 2)
    assert server.requests == []

def test_html_with_http_200_is_a_failure_of_that_episode_not_of_the_run(server, episode, tmp_path, monkeypatch):
    server.reply = lambda body: (200, b"<html><body>login</body></html>", "text/html")
    segs, fails = seg(server, tmp_path, monkeypatch, max_attempts=2).segment([episode])
    assert segs == [] and len(fails) == 1 and "without a chat-completions JSON reply" in fails[0].error
    server.reply = lambda body: (200, b"<html>not json</html>", "application/json")
    out = seg(server, tmp_path, monkeypatch, max_attempts=1).segment_episode(episode)
    assert isinstance(out, Failure) and "is the base URL the API root" in out.error and "<html>not json" in out.error
    echoed = b"<html>" + b"x" * 48 + KEY.encode() + b"</html>"                      # the key across the 60-character cut
    server.reply = lambda body: (200, echoed, "application/json")
    out = seg(server, tmp_path, monkeypatch, max_attempts=1).segment_episode(episode)
    assert isinstance(out, Failure) and KEY[:6] not in out.error and "[API key hidden]"[:4] in out.error

def test_a_cached_reply_is_validated_again_and_a_bad_file_is_asked_again(server, episode, tmp_path, monkeypatch):
    server.script = [("reply", json.dumps(GOOD))] * 3
    first = seg(server, tmp_path, monkeypatch).segment_episode(episode)
    f = next((tmp_path / "cache").glob("*.json"))
    obj = json.loads(f.read_text())
    obj["segments"][1].update(subtask=9, end=50)                                # edited on disk
    f.write_text(json.dumps(obj))
    assert seg(server, tmp_path, monkeypatch).segment_episode(episode) == first and len(server.requests) == 2
    f.write_text(f.read_text()[:25])                                            # truncated
    segs, fails = seg(server, tmp_path, monkeypatch).segment([episode])
    assert fails == [] and len(segs) == 2 and len(server.requests) == 3
    assert len(list((tmp_path / "cache").glob("*.json.bad-*"))) >= 1 and json.loads(f.read_text())["segments"] == GOOD["segments"]
