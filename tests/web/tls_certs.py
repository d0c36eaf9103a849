"""Throwaway certificate authorities for the transport tests, made with the `openssl` command line (the venv has
no `cryptography`): a CA, a server certificate it signs for 127.0.0.1 and localhost, and a second, unrelated CA."""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest


@dataclass(frozen=True)
class Certs:
    ca: Path
    cert: Path
    key: Path
    other_ca: Path
    misnamed_cert: Path  # signed by `ca` with the same key, for another host name only


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _ca(d: Path, name: str) -> None:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-days", "2",
             "-subj", f"/CN={name}", "-keyout", f"{name}.key", "-out", f"{name}.crt",
             "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign",
             cwd=d)


def make_certs(d: Path) -> Certs:
    if shutil.which("openssl") is None:
        pytest.fail("the transport tests need the openssl command line")
    _ca(d, "line-ca")
    _ca(d, "other-ca")
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-subj", "/CN=dashboard",
             "-keyout", "server.key", "-out", "server.csr", cwd=d)
    for name, san in (("server", "IP:127.0.0.1,DNS:localhost"), ("misnamed", "DNS:dashboard.elsewhere")):
        (d / f"{name}.cnf").write_text(f"subjectAltName={san}\nextendedKeyUsage=serverAuth\n"
                                       "basicConstraints=CA:FALSE\n")
        _openssl("x509", "-req", "-in", "server.csr", "-CA", "line-ca.crt", "-CAkey", "line-ca.key",
                 "-CAcreateserial", "-days", "2", "-extfile", f"{name}.cnf", "-out", f"{name}.crt", cwd=d)
    return Certs(d / "line-ca.crt", d / "server.crt", d / "server.key", d / "other-ca.crt", d / "misnamed.crt")
