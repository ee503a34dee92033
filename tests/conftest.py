import os
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import json, threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

class ChatEndpoint:
    """An OpenAI-compatible /v1/chat/completions server on loopback: `reply(body)` gives (HTTP status, message text), or
    (HTTP status, raw body bytes, content type) to send a body as it is."""
    def __init__(self, reply):
        srv, self.requests, self.reply = self, [], reply
        class H(BaseHTTPRequestHandler):
            def log_message(self, *a): pass
            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                srv.requests.append({"path": self.path, "auth": self.headers.get("Authorization"), "body": body})
                status, text, *raw = srv.reply(body)     # (status, text) or (status, raw body bytes, content type)
                out = {"error": {"message": text, "type": "server_error"}} if status != 200 else {
                    "id": "c1", "object": "chat.completion", "created": 0, "model": body["model"],
                    "choices": [{"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}],
                    "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}}
                data = text if raw else json.dumps(out).encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", raw[0] if raw else "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError): pass      # the client gave up (a timeout test)
        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), H)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()
