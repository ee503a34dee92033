"""Committed files carry no machine paths (a checkout's or venv's folder, a home folder, a temporary folder)."""
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MACHINE = re.compile("|".join([r"/w" + r"ork/", r"/ro" + r"ot/", r"/ho" + r"me/[a-z]", r"/tmp/t" + r"mp", re.escape(str(ROOT))]))
BINARY = (".parquet", ".png", ".pdf", ".mp4", ".npy", ".pt", ".safetensors")


def test_no_machine_paths_in_committed_files():
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    bad = []
    for f in files:
        p = ROOT / f
        if f.endswith(BINARY) or not p.is_file(): continue
        try: text = p.read_text()
        except UnicodeDecodeError: continue
        for i, line in enumerate(text.splitlines(), 1):
            if MACHINE.search(line): bad.append(f"{f}:{i}: {line.strip()[:120]}")
    assert not bad, "machine paths in committed files:\n" + "\n".join(bad[:20])
