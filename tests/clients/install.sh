#!/usr/bin/env bash
# The clients the real-client tests drive our servers with, as a user's machine gets them:
# the pinned Python packages (requirements.txt: the OpenAI client, the MCP SDK, Playwright) and
# Debian's Chromium, the browser Playwright drives for the console tests (no browser download:
# Playwright is pointed at the system one). Run by the README's test command and by .ci/run.
set -euo pipefail
cd "$(dirname "$0")"

PIP_ROOT_USER_ACTION=ignore python3 -m pip install -q -r requirements.txt

CHROMIUM="${LIGHTPLANNER_CHROMIUM:-/usr/bin/chromium}"
if [ -x "$CHROMIUM" ]; then
    echo "chromium: $("$CHROMIUM" --version 2>/dev/null || echo "$CHROMIUM")"
    exit 0
fi
if ! command -v apt-get >/dev/null; then
    echo "chromium: no apt-get here: install Chromium and set LIGHTPLANNER_CHROMIUM to its binary" >&2
    exit 1
fi
sudo=()
[ "$(id -u)" -ne 0 ] && sudo=(sudo)
echo "chromium: installing Debian's chromium"
export DEBIAN_FRONTEND=noninteractive
"${sudo[@]}" apt-get install -y -q chromium >/dev/null ||
    { "${sudo[@]}" apt-get update -q >/dev/null && "${sudo[@]}" apt-get install -y -q chromium >/dev/null; }
[ -x "$CHROMIUM" ] || { echo "chromium: $CHROMIUM is still missing" >&2; exit 1; }
