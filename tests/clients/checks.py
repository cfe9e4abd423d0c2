"""The one way the client scripts of this folder report: each check printed as it passes, the
first failure printed with its detail and the script ended with exit 1."""

import sys

CHECKS = []


def check(name, ok, detail=""):
    CHECKS.append(name)
    if not ok:
        print(f"FAILED: {name}: {detail}", file=sys.stderr)
        sys.exit(1)
    print(f"ok: {name}")
