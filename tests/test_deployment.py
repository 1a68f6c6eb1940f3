"""Deployment files, tested without a Docker engine: lint, parse, run the entry command."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import httpx
import yaml

from tests.conftest import free_port, wait_for

ROOT = Path(__file__).resolve().parent.parent
DOCKERFILE = ROOT / "docker" / "Dockerfile"


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def test_hadolint_passes() -> None:
    exe = shutil.which("hadolint") or str(Path(sys.executable).parent / "hadolint")
    out = subprocess.run([exe, str(DOCKERFILE)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


def test_dockerfile_shape() -> None:
    ins = instructions()
    words = [w for w, _ in ins]
    assert ins[0][0] == "FROM" and "slim" in ins[0][1]
    user = [a for w, a in ins if w == "USER"]
    assert user and not user[-1].startswith("0") and user[-1] != "root"
    assert ("VOLUME", '["/data"]') in ins
    assert "HEALTHCHECK" in words and "/healthz" in dict(ins)["HEALTHCHECK"]


def test_compose_file_parses() -> None:
    doc = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    services = doc["services"]
    assert set(services) >= {"hfrr", "postgres"}
    env = services["hfrr"]["environment"]
    assert env["HFRR_DATABASE_URL"].startswith("postgresql")
    assert services["hfrr"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert services["hfrr"]["build"]["dockerfile"] == "docker/Dockerfile"
    assert "hfrr-data" in doc["volumes"]
    text = (ROOT / "docker" / "compose.yaml").read_text()
    assert '--rig", "serial"' in text and "/dev/ttyUSB0" in text  # the commented variant


def test_image_entry_command_and_healthcheck_run_from_a_plain_install(tmp_path: Path) -> None:
    ins = instructions()
    cmd = json.loads(dict(ins)["CMD"])
    env = dict(os.environ)
    for word, args in ins:
        if word == "ENV":
            for key, value in re.findall(r"(\w+)=(\S+)", args):
                env[key] = value
    port = free_port()
    cmd = [a if a != "8000" else str(port) for a in cmd]
    cmd = [a if a != "/data" else str(tmp_path) for a in cmd]
    env["HFRR_DATA_DIR"] = str(tmp_path)
    assert env["HFRR_WEB_DIR"] == "/app/web" and ("COPY", "web ./web") in ins
    env["HFRR_WEB_DIR"] = str(ROOT / "web")  # what COPY puts at /app/web
    env["NUMBA_CACHE_DIR"] = os.environ.get("NUMBA_CACHE_DIR", env["NUMBA_CACHE_DIR"])
    assert cmd[0] == "hfrr"
    cmd[0] = str(Path(sys.executable).parent / "hfrr")
    log = (tmp_path / "log").open("wb")
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:

        def up() -> bool:
            assert proc.poll() is None, (tmp_path / "log").read_text()
            try:
                return httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(up, timeout=60, every=0.2)
        health = json.loads(dict(ins)["HEALTHCHECK"].split("CMD", 1)[1])
        probe = [sys.executable if health[0] == "python" else health[0], *health[1:]]
        probe = [a.replace("8000", str(port)) for a in probe]
        assert subprocess.run(probe, timeout=30).returncode == 0
        page = httpx.get(f"http://127.0.0.1:{port}/", timeout=5)
        assert page.status_code == 200 and "HFRR Dashboard" in page.text
        assert (tmp_path / "tokens.json").exists()
        assert "login?token=" in (tmp_path / "log").read_text()
    finally:
        proc.terminate()
        proc.wait(15)
