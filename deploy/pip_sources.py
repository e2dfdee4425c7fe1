"""The machine's pip configuration, served on loopback for an image build (docs/deploy.md).

Where images are built without an index of their own (this project's machines: a local wheel
folder, file:// indexes, a CA bundle of their own for the registry's proxy), pip inside the
build needs what pip outside uses. This reads everything `pip config list` reports (files and
PIP_* variables) and serves, on 127.0.0.1 only, until it is stopped:

- ``/pip.conf``: that configuration with every local path rewritten to a URL of this server
  (a folder of wheels, a file:// index, a constraints file), ``trusted-host`` 127.0.0.1, and
  ``cert`` pointing at ``/etc/fcooper-pip/ca.pem`` inside the build;
- ``/ca.pem``: the CA bundle the configuration names (empty where it names none);
- the local folders and files themselves, read-only, and nothing else of the machine.

A build that is given ``--build-arg PIP_SOURCES=http://127.0.0.1:PORT`` and runs on the host's
network (``--network host``; compose: ``build.network: host``) fetches both files before its
first ``pip install`` and removes them after its last (deploy/Dockerfile). Works the same for
Docker's classic builder, BuildKit and podman: no mounts, no secrets, no registry.

    python3 deploy/pip_sources.py [--port 3141]    # prints the URL, serves until killed

The port is fixed (3141 unless given) on purpose: the URL is a build argument, and a build
argument that changed every run would invalidate every cached layer after it.
"""

from __future__ import annotations

import argparse
import ast
import configparser
import functools
import http.server
import subprocess
import sys
import tempfile
from pathlib import Path
from urllib.parse import urlparse

CERT_IN_BUILD = "/etc/fcooper-pip/ca.pem"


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
        if key != "config-file":  # PIP_CONFIG_FILE: where a configuration came from
            merged[key] = ast.literal_eval(value)
    return merged


class Sources:
    """The local paths a configuration names, each linked into ``root`` under a short name."""

    def __init__(self, root: Path, url: str) -> None:
        self.root, self.url = root, url
        self.links: dict[Path, str] = {}

    def serve(self, path: Path) -> str:
        """The URL of ``path`` (a file or folder) on this server; linked on first use."""
        if path not in self.links:
            name = str(len(self.links))
            (self.root / name).symlink_to(path)
            self.links[path] = name
        return f"{self.url}/{self.links[path]}"

    def rewrite(self, value: str) -> str:
        """``value`` with each local path or file:// URL in it replaced by its URL here. A
        file:// index (``.../simple``) links to its files beside it (``../files/...``): its
        parent is what is served. Paths that do not exist are dropped."""
        words = []
        for word in value.split():
            if word.startswith("file://"):
                index = Path(urlparse(word).path.rstrip("/"))
                if index.parent.is_dir():
                    words.append(f"{self.serve(index.parent)}/{index.name}/")
            elif word.startswith("/"):
                path = Path(word)
                if path.is_dir():
                    words.append(self.serve(path) + "/")
                elif path.is_file():
                    words.append(self.serve(path))
            else:
                words.append(word)
        return " ".join(words)


def build_tree(root: Path, url: str, config: dict[str, str]) -> None:
    """Write ``pip.conf`` and ``ca.pem`` into ``root`` and link what they name."""
    sources = Sources(root, url)
    served: dict[str, str] = {}
    cert = b""
    for key, value in config.items():
        if key == "cert":
            if Path(value).is_file():
                cert = Path(value).read_bytes()
                served[key] = CERT_IN_BUILD
        elif key in ("trusted-host",):
            served[key] = value
        else:
            rewritten = sources.rewrite(value)
            if rewritten:
                served[key] = rewritten
    host = urlparse(url).hostname or "127.0.0.1"
    served["trusted-host"] = " ".join([*served.get("trusted-host", "").split(), host])
    parser = configparser.ConfigParser()
    parser["global"] = served
    with (root / "pip.conf").open("w") as f:
        parser.write(f)
    (root / "ca.pem").write_bytes(cert)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--port", type=int, default=3141, help="loopback port (default 3141)")
    args = parser.parse_args(argv)
    url = f"http://127.0.0.1:{args.port}"
    with tempfile.TemporaryDirectory(prefix="fcooper-pip-") as tmp:
        root = Path(tmp)
        build_tree(root, url, pip_config())
        handler = functools.partial(_Quiet, directory=str(root))
        try:
            server = http.server.ThreadingHTTPServer(("127.0.0.1", args.port), handler)
        except OSError as error:
            sys.exit(f"pip_sources: cannot listen on 127.0.0.1:{args.port}: {error.strerror}")
        print(url, flush=True)
        with server:
            server.serve_forever()


class _Quiet(http.server.SimpleHTTPRequestHandler):
    """Files only, no request log on stderr."""

    def log_message(self, format: str, *args: object) -> None:
        pass


if __name__ == "__main__":
    main()
