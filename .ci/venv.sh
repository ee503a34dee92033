#!/usr/bin/env bash
# Create .venv with Python 3.12 and install advguide (editable) with its pinned dependencies.
# Idempotent: re-running only installs what is missing. Cost on a cold machine: ~6.5 GB, ~5 min.
set -euo pipefail
cd "$(dirname "$0")/.."
# torchcodec (lerobot's video decoder) needs FFmpeg's shared libraries; without them lerobot prints a traceback and
# falls back to pyav. Best effort: only where we are root with apt-get (Debian 12 names; ~20 s).
if ! ldconfig -p 2>/dev/null | grep -q 'libavutil\.so\.5[6-9]\|libavutil\.so\.60'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4 >/dev/null) \
      || echo "note: FFmpeg libraries not installed; lerobot will fall back to pyav for video"
  fi
fi
if [ ! -x .venv/bin/python ]; then
  py=$(bash .ci/find-python)
  echo "creating .venv with $py"
  "$py" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
fi
.venv/bin/python -m pip install -q -e ".[all,dev]"
# papermill runs notebooks through a registered `python3` kernel; register the venv's own.
.venv/bin/python -m ipykernel install --sys-prefix --name python3 --display-name "Python 3 (advguide)" >/dev/null
touch .venv/.installed
