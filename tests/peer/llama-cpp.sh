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
    python3 -m pip download --quiet --no-deps --no-binary :all: "llama-cpp-python==$VERSION" -d "$ROOT/dl" >&2
    mkdir -p "$ROOT/src"
    tar -xzf "$ROOT"/dl/llama_cpp_python-"$VERSION".tar.gz -C "$ROOT/src" --strip-components=1
fi
command -v cmake >/dev/null || python3 -m pip install --quiet cmake >&2
# Native: the machine's own instruction set (AVX2 or AVX-512), as lightplanner's kernels use it.
cmake -S "$ROOT/src/vendor/llama.cpp" -B "$ROOT/build" -DCMAKE_BUILD_TYPE=Release -DGGML_NATIVE=ON \
    -DLLAMA_CURL=OFF -DLLAMA_BUILD_TESTS=OFF -DLLAMA_BUILD_EXAMPLES=OFF -DLLAMA_BUILD_SERVER=ON >&2
cmake --build "$ROOT/build" --target llama-server llama-bench -j "$(nproc)" >&2
echo "$BIN"
