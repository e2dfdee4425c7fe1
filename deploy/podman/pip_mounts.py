"""The machine's pip configuration, for `podman build` (deploy/smoke.sh).

Where images are built without an index of their own (this project's machines: a local wheel
folder, file:// indexes, a CA bundle of their own), pip inside the build needs what pip outside
uses. This merges everything `pip config list` reports (files and PIP_* variables) into one
pip.conf at OUT, and prints the `podman build` arguments that mount OUT as /etc/pip.conf and each
existing local path the configuration names (read-only, at the same place).

    python3 deploy/podman/pip_mounts.py OUT
"""

from __future__ import annotations

import ast
import configparser
import subprocess
import sys
from pathlib import Path
from urllib.parse import urlparse


def pip_config() -> dict[str, str]:
    """``pip config list`` as {key: value}; later scopes (env, user) win, as in pip."""
    listed = subprocess.run(
        [sys.executable, "-m", "pip", "config", "list"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    merged: dict[str, str] = {}
    for line in listed.splitlines():
        name, sep, value = line.partition("=")
        if not sep:
            continue
        key = name.rpartition(".")[2]  # global.cert, :env:.cert, install.find-links -> cert
        merged[key] = ast.literal_eval(value)
    return merged


def local_paths(value: str) -> list[Path]:
    """Absolute paths and file:// URLs in a (whitespace-separated) value. A file:// index
    (``.../simple``) links to its files beside it (``../files/...``): its parent is named."""
    paths = []
    for word in value.split():
        if word.startswith("file://"):
            paths.append(Path(urlparse(word).path.rstrip("/")).parent)
        elif word.startswith("/"):
            paths.append(Path(word))
    return paths


def main() -> None:
    out = Path(sys.argv[1])
    config = pip_config()
    parser = configparser.ConfigParser()
    parser["global"] = config
    with out.open("w") as f:
        parser.write(f)
    mounts = {out.resolve(): Path("/etc/pip.conf")}
    for value in config.values():
        for path in local_paths(value):
            # A folder an index lives in, not each of its pages: mount the existing ancestor.
            while not path.exists() and path != path.parent:
                path = path.parent
            if path != Path("/"):
                mounts.setdefault(path, path)
    for source, target in mounts.items():
        print(f"--volume={source}:{target}:ro")


if __name__ == "__main__":
    main()
