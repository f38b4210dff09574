#!/usr/bin/env bash
# Screenshot of TensorBoard's loss curves for a run's logs (the README's docs/images/tensorboard_catcher.png).
# Needs Debian's chromium (apt-get install -y chromium). Usage: scripts/tensorboard_screenshot.sh [LOGDIR] [OUT.png]
set -euo pipefail
logdir=${1:-runs/catcher}
out=${2:-docs/images/tensorboard_catcher.png}
snapshot=$(mktemp -d)
cp -r "$logdir"/. "$snapshot"
.venv/bin/tensorboard --logdir "$snapshot" --host 127.0.0.1 --port 6006 > "$snapshot/tensorboard.log" 2>&1 &
tb_pid=$!
trap 'kill $tb_pid 2>/dev/null || true; rm -rf "$snapshot"' EXIT
until curl -s -o /dev/null http://127.0.0.1:6006; do sleep 2; done
python3 scripts/tensorboard_screenshot.py 'http://127.0.0.1:6006/?darkMode=false&forceSVG=true&tagFilter=train%2F.*loss#timeseries' \
    "$out" 1600 1900
