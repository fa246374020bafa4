"""A real mosquitto broker for tests: 127.0.0.1 on a free port, a password file and an ACL.

Users (password = name + "-pw"): ``mission`` reads and writes ``fleetctl/#``; ``operator``
reads ``fleetctl/#`` and writes ``fleetctl/+/cmd``; ``viewer`` only reads. Anonymous clients
are refused.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

USERS = ("mission", "operator", "viewer")
ACL = """\
user mission
topic readwrite fleetctl/#

user operator
topic read fleetctl/#
topic write fleetctl/+/cmd

user viewer
topic read fleetctl/#
"""


def _binary(name: str) -> str | None:
    return shutil.which(name) or next(
        (str(p) for d in ("/usr/sbin", "/usr/bin") if (p := Path(d) / name).exists()), None
    )


def _make_certificates(workdir: Path) -> tuple[Path, Path, Path]:
    """A throw-away CA and a server certificate for 127.0.0.1 (openssl, EC P-256, 2 days)."""
    openssl = _binary("openssl")
    if openssl is None:
        pytest.fail("openssl is not installed (Debian's openssl package)")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    ca_key, ca, key, csr, cert = (
        workdir / n for n in ("ca.key", "ca.crt", "server.key", "server.csr", "server.crt")
    )
    ext = workdir / "server.ext"
    ext.write_text("subjectAltName=IP:127.0.0.1\n")
    run = {"check": True, "capture_output": True}
    subprocess.run(
        [
            openssl,
            "req",
            "-x509",
            *ec,
            "-days",
            "2",
            "-subj",
            "/CN=fleetctl test CA",
            "-keyout",
            str(ca_key),
            "-out",
            str(ca),
        ],
        **run,
    )
    subprocess.run(
        [openssl, "req", *ec, "-subj", "/CN=127.0.0.1", "-keyout", str(key), "-out", str(csr)],
        **run,
    )
    subprocess.run(
        [
            openssl,
            "x509",
            "-req",
            "-in",
            str(csr),
            "-CA",
            str(ca),
            "-CAkey",
            str(ca_key),
            "-CAcreateserial",
            "-days",
            "2",
            "-extfile",
            str(ext),
            "-out",
            str(cert),
        ],
        **run,
    )
    return ca, cert, key


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def password(user: str) -> str:
    return f"{user}-pw"


class Broker:
    """One mosquitto process; ``stop()`` and ``start()`` again on the same port."""

    def __init__(self, workdir: Path, *, tls: bool = False) -> None:
        mosquitto = _binary("mosquitto")
        passwd = _binary("mosquitto_passwd")
        if mosquitto is None or passwd is None:
            pytest.fail("mosquitto is not installed (apt-get install mosquitto; .ci/run does)")
        self.mosquitto = mosquitto
        self.port = free_tcp_port()
        self.workdir = workdir
        workdir.mkdir(parents=True, exist_ok=True)
        pw_file = workdir / "passwords"
        for i, user in enumerate(USERS):
            flags = ["-b", "-c"] if i == 0 else ["-b"]
            subprocess.run([passwd, *flags, str(pw_file), user, password(user)], check=True)
        pw_file.chmod(0o600)
        (workdir / "acl").write_text(ACL)
        (workdir / "acl").chmod(0o600)
        lines = [
            f"listener {self.port} 127.0.0.1",
            "allow_anonymous false",
            f"password_file {pw_file}",
            f"acl_file {workdir / 'acl'}",
            "persistence false",
            f"log_dest file {workdir / 'mosquitto.log'}",
        ]
        self.tls_port: int | None = None
        self.ca_file: Path | None = None
        if tls:  # a second listener with a certificate for 127.0.0.1 from a test CA
            self.tls_port = free_tcp_port()
            self.ca_file, cert, key = _make_certificates(workdir)
            lines += [
                f"listener {self.tls_port} 127.0.0.1",
                f"certfile {cert}",
                f"keyfile {key}",
            ]
        if os.geteuid() == 0:
            lines.append("user root")  # else it drops to user mosquitto, who cannot read tmp
        self.conf = workdir / "mosquitto.conf"
        self.conf.write_text("\n".join(lines) + "\n")
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    @property
    def tls_url(self) -> str:
        return f"mqtts://127.0.0.1:{self.tls_port}"

    def start(self) -> None:
        self.process = subprocess.Popen(
            [self.mosquitto, "-c", str(self.conf)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                log = (self.workdir / "mosquitto.log").read_text(errors="replace")
                pytest.fail(f"mosquitto exited with {self.process.returncode}: {log[-500:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.02)
        pytest.fail(f"mosquitto did not listen on port {self.port} within 10 s")

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
        self.process = None
