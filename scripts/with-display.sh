#!/usr/bin/env bash
# Run a command with an X display: the current one if set, else a virtual one (Xvfb).
set -euo pipefail
if [ -n "${DISPLAY:-}" ]; then
  exec "$@"
fi
if ! command -v xvfb-run >/dev/null 2>&1; then
  echo "with-display: no DISPLAY and no xvfb-run; run scripts/bootstrap.sh as root first" >&2
  exit 1
fi
exec xvfb-run -a -s "-screen 0 1280x1024x24 -nolisten tcp" "$@"
