#!/usr/bin/env bash
# Install the pinned toolchains that build skill packs in C, Python and JavaScript
# (`lightplanner build`). Rust packs need only rustup's wasm32-wasip2 target.
#
#   bash sdk/toolchains.sh            # all three
#   bash sdk/toolchains.sh c python   # some of them
#
# C:          Debian's clang, lld and wasi-libc (+ compiler-rt builtins for wasm32), via apt-get
#             (as root, or through sudo). Elsewhere, install a wasi-sdk and set
#             LIGHTPLANNER_CLANG=/path/to/wasi-sdk/bin/clang WASI_SYSROOT=/path/to/wasi-sdk/share/wasi-sysroot.
# Python:     componentize-py, in a virtual environment (PyPI).
# JavaScript: jco + componentize-js, in a local node_modules (npm; needs Node.js 20+).
#
# The Python and JavaScript tools go to $LIGHTPLANNER_TOOLCHAINS (default
# ~/.cache/lightplanner/toolchains), where `lightplanner build` looks first; a rerun with the
# pinned versions already there does nothing.
set -euo pipefail

COMPONENTIZE_PY=0.25.1
JCO=1.42.0
COMPONENTIZE_JS=0.23.0
DEBIAN_C_PACKAGES=(clang lld wasi-libc libclang-rt-14-dev-wasm32)

DIR="${LIGHTPLANNER_TOOLCHAINS:-${LIGHTPLANNER_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/lightplanner}/toolchains}"
langs=("$@")
[ ${#langs[@]} -eq 0 ] && langs=(c python js)

have_c() {
    printf 'int main(void){return 0;}\n' | clang --target=wasm32-wasi -x c - -o /dev/null 2>/dev/null
}

install_c() {
    if have_c; then
        echo "c: clang with wasi-libc already works ($(clang --version | head -n1))"
        return
    fi
    if ! command -v apt-get >/dev/null; then
        echo "c: no apt-get here: install clang, lld and wasi-libc (or a wasi-sdk, then set LIGHTPLANNER_CLANG and WASI_SYSROOT)" >&2
        return 1
    fi
    local sudo=()
    [ "$(id -u)" -ne 0 ] && sudo=(sudo)
    echo "c: installing ${DEBIAN_C_PACKAGES[*]}"
    "${sudo[@]}" apt-get install -y -q "${DEBIAN_C_PACKAGES[@]}" >/dev/null ||
        { "${sudo[@]}" apt-get update -q >/dev/null && "${sudo[@]}" apt-get install -y -q "${DEBIAN_C_PACKAGES[@]}" >/dev/null; }
    have_c || { echo "c: clang still cannot build for wasm32-wasi" >&2; return 1; }
}

install_python() {
    local tool="$DIR/py/bin/componentize-py"
    if [ -x "$tool" ] && [ "$("$tool" --version 2>/dev/null)" = "componentize-py $COMPONENTIZE_PY" ]; then
        echo "python: componentize-py $COMPONENTIZE_PY already in $DIR/py"
        return
    fi
    echo "python: installing componentize-py $COMPONENTIZE_PY into $DIR/py"
    mkdir -p "$DIR"
    python3 -m venv "$DIR/py"
    "$DIR/py/bin/pip" install -q --disable-pip-version-check "componentize-py==$COMPONENTIZE_PY"
}

install_js() {
    local tool="$DIR/js/node_modules/.bin/jco"
    if [ -x "$tool" ] && grep -q "\"version\": \"$JCO\"" "$DIR/js/node_modules/@bytecodealliance/jco/package.json" 2>/dev/null &&
        grep -q "\"version\": \"$COMPONENTIZE_JS\"" "$DIR/js/node_modules/@bytecodealliance/componentize-js/package.json" 2>/dev/null; then
        echo "js: jco $JCO and componentize-js $COMPONENTIZE_JS already in $DIR/js"
        return
    fi
    command -v npm >/dev/null || { echo "js: npm not found: install Node.js 20 or later" >&2; return 1; }
    echo "js: installing jco $JCO and componentize-js $COMPONENTIZE_JS into $DIR/js"
    mkdir -p "$DIR/js"
    [ -f "$DIR/js/package.json" ] || echo '{"private": true}' >"$DIR/js/package.json"
    (cd "$DIR/js" && npm install --no-audit --no-fund --silent \
        "@bytecodealliance/jco@$JCO" "@bytecodealliance/componentize-js@$COMPONENTIZE_JS")
}

for lang in "${langs[@]}"; do
    case "$lang" in
    c) install_c ;;
    python) install_python ;;
    js) install_js ;;
    rust) rustup target add wasm32-wasip2 ;;
    *) echo "unknown language '$lang' (expected c, python, js or rust)" >&2; exit 2 ;;
    esac
done
