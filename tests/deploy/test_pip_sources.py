"""deploy/pip_sources.py: the machine's pip configuration served on loopback for image builds.
Its rewriting checked on a made-up configuration, and a real pip fetching a wheel through a
real server started from the command line."""

from __future__ import annotations

import configparser
import importlib.util
import os
import socket
import subprocess
import sys
import urllib.error
import urllib.request
import zipfile
from pathlib import Path
from types import ModuleType

from fcooper.lab.services import free_port

from .conftest import REPO

SCRIPT = REPO / "deploy/pip_sources.py"


def _module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("pip_sources", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _served(root: Path) -> dict[str, str]:
    parser = configparser.ConfigParser()
    parser.read(root / "pip.conf")
    return dict(parser["global"])


def test_local_paths_become_urls_of_the_server_and_the_cert_a_path_in_the_build(
    tmp_path: Path,
) -> None:
    pip_sources = _module()
    wheels = tmp_path / "wheels"
    index = tmp_path / "mirror" / "simple"
    index.mkdir(parents=True)
    wheels.mkdir()
    (tmp_path / "ca.pem").write_text("-----BEGIN CERTIFICATE-----\n")
    (tmp_path / "constraints.txt").write_text("numpy<3\n")
    root = tmp_path / "served"
    root.mkdir()
    url = "http://127.0.0.1:3141"
    config = {
        "find-links": str(wheels),
        "extra-index-url": f"file://{index} https://pypi.example/simple {tmp_path}/gone",
        "cert": str(tmp_path / "ca.pem"),
        "constraint": str(tmp_path / "constraints.txt"),
        "default-timeout": "180",
        "trusted-host": "pypi.example",
    }
    pip_sources.build_tree(root, url, config)
    served = _served(root)
    assert served["find-links"] == f"{url}/0/"
    # the index's parent is served (its pages link to ../files); a path that is gone is dropped
    assert served["extra-index-url"] == f"{url}/1/simple/ https://pypi.example/simple"
    assert served["cert"] == "/etc/fcooper-pip/ca.pem"
    assert served["constraint"] == f"{url}/2"
    assert served["default-timeout"] == "180"
    assert served["trusted-host"] == "pypi.example 127.0.0.1"  # plain http on loopback only
    assert (root / "ca.pem").read_text() == "-----BEGIN CERTIFICATE-----\n"
    assert (root / "0").resolve() == wheels and (root / "1").resolve() == index.parent
    assert sorted(p.name for p in root.iterdir()) == ["0", "1", "2", "ca.pem", "pip.conf"]


def _wheel(folder: Path) -> Path:
    """A minimal pure-Python wheel, ``fcooper_probe`` 1.0."""
    path = folder / "fcooper_probe-1.0-py3-none-any.whl"
    info = "fcooper_probe-1.0.dist-info"
    with zipfile.ZipFile(path, "w") as wheel:
        wheel.writestr("fcooper_probe/__init__.py", "")
        wheel.writestr(
            f"{info}/METADATA", "Metadata-Version: 2.1\nName: fcooper-probe\nVersion: 1.0\n"
        )
        wheel.writestr(
            f"{info}/WHEEL", "Wheel-Version: 1.0\nRoot-Is-Purelib: true\nTag: py3-none-any\n"
        )
        wheel.writestr(f"{info}/RECORD", "")
    return path


def test_pip_fetches_a_local_wheel_through_the_server(tmp_path: Path) -> None:
    """What a build does: fetch pip.conf from the server, then pip finds the machine's local
    wheel through it (over HTTP, the folder itself out of its reach)."""
    wheels = tmp_path / "wheels"
    wheels.mkdir()
    _wheel(wheels)
    config = tmp_path / "host-pip.conf"
    config.write_text(f"[global]\nfind-links = {wheels}\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PIP_")}
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, str(SCRIPT), "--port", str(port)],
        env={**env, "PIP_CONFIG_FILE": str(config)},
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert server.stdout is not None
        assert server.stdout.readline().strip() == f"http://127.0.0.1:{port}"
        served = tmp_path / "build-pip.conf"
        served.write_bytes(urllib.request.urlopen(f"http://127.0.0.1:{port}/pip.conf").read())
        parser = configparser.ConfigParser()
        parser.read(served)
        assert parser["global"]["find-links"].startswith(f"http://127.0.0.1:{port}/")
        assert "config-file" not in parser["global"]
        out = tmp_path / "out"
        fetched = subprocess.run(
            [sys.executable, "-m", "pip", "download", "--no-index", "--no-deps",
             "--dest", str(out), "fcooper-probe==1.0"],
            env={**env, "PIP_CONFIG_FILE": str(served)},
            capture_output=True,
            text=True,
            timeout=120,
        )  # fmt: skip
        assert fetched.returncode == 0, fetched.stderr
        assert [p.name for p in out.iterdir()] == ["fcooper_probe-1.0-py3-none-any.whl"]
        # nothing of the machine but what the configuration names
        for path in ("/etc/passwd", "/../etc/passwd", "/0/../../etc/passwd"):
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}{path}")
                raise AssertionError(f"{path} was served")
            except urllib.error.HTTPError as error:
                assert error.code == 404
    finally:
        server.terminate()
        server.wait(timeout=10)


def test_a_busy_port_is_one_line_and_exit_1() -> None:
    port = free_port()
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", port))
        busy.listen()
        run = subprocess.run(
            [sys.executable, str(SCRIPT), "--port", str(port)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert run.returncode == 1
    assert (
        run.stderr.strip()
        == f"pip_sources: cannot listen on 127.0.0.1:{port}: Address already in use"
    )
