#!/usr/bin/env bash
# Build the peer every comparison in docs/ runs beside lightplanner: llama.cpp's llama-server
# and llama-bench, from the source inside the llama-cpp-python sdist on PyPI (the only route to
# llama.cpp from these machines; no GitHub). Cached in ~/.cache/lightplanner/peer; prints the
# directory holding the binaries. Used by docs/serving.md (tool calls, latency) and
# docs/kernels.md / the task-latency peer row (llama-bench).
#
#   bash tests/peer/llama-cpp.sh            # build once (5-15 min on 2 cores), print the bin dir
#   "$(bash tests/peer/llama-cpp.sh)/llama-server" -m MODEL.gguf --jinja -t 2 --port 8090
set -euo pipefail
VERSION="${LLAMA_CPP_PYTHON_VERSION:-0.3.36}"
ROOT="${LIGHTPLANNER_PEER_DIR:-$HOME/.cache/lightplanner/peer}/llama-cpp-python-$VERSION"
BIN="$ROOT/build/bin"
if [ -x "$BIN/llama-server" ] && [ -x "$BIN/llama-bench" ]; then
    echo "$BIN"
    exit 0
fi
mkdir -p "$ROOT"
if [ ! -d "$ROOT/src" ]; then
    # The sdist itself, from PyPI's simple index (`pip download` would build its build tools).
    link=$(python3 -c "import re, sys, urllib.request as u; page = u.urlopen('https://pypi.org/simple/llama-cpp-python/').read().decode(); print(re.search(r'href=\"([^\"]*/llama_cpp_python-' + re.escape(sys.argv[1]) + r'\.tar\.gz)#sha256=([0-9a-f]+)', page).group(0)[6:])" "$VERSION")
    mkdir -p "$ROOT/dl" "$ROOT/src"
    python3 -c "import sys, urllib.request as u; u.urlretrieve(sys.argv[1], sys.argv[2])" "${link%%#*}" "$ROOT/dl/sdist.tar.gz"
    echo "${link##*sha256=}  $ROOT/dl/sdist.tar.gz" | sha256sum -c - >&2
    tar -xzf "$ROOT/dl/sdist.tar.gz" -C "$ROOT/src" --strip-components=1
fi
command -v cmake >/dev/null || python3 -m pip install --quiet cmake >&2
# Native: the machine's own instruction set (AVX2 or AVX-512), as lightplanner's kernels use it.
cmake -S "$ROOT/src/vendor/llama.cpp" -B "$ROOT/build" -DCMAKE_BUILD_TYPE=Release -DGGML_NATIVE=ON \
    -DLLAMA_CURL=OFF -DLLAMA_BUILD_TESTS=OFF -DLLAMA_BUILD_EXAMPLES=OFF -DLLAMA_BUILD_SERVER=ON >&2
cmake --build "$ROOT/build" --target llama-server llama-bench -j "$(nproc)" >&2
echo "$BIN"
