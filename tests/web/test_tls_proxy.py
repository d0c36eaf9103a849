"""The shipped TLS proxy (deploy/Caddyfile, run by the Debian package's `caddy` binary, the one docker-compose.yml
runs as `caddy:2`) in front of a live dashboard on 127.0.0.1: a station trusting Caddy's internal CA reports
through it and one trusting only the system's CAs is refused; the session cookies are Secure and HSTS is on;
and the dashboard sees the client's own address, whatever X-Forwarded-For the client makes up, so the per-address
login limit holds behind the proxy. Skipped where there is no caddy binary (`apt-get install caddy`)."""

from __future__ import annotations

import os
import socket
import subprocess
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest

from station.service.link import LinkError, tls_context
from tests.tools import require_tool
from tests.web.live import live_dashboard, password_of, station_token
from tests.web.test_transport import _link_report
from web.security import LoginThrottle

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def proxied(web_store, tmp_path):
    caddy = require_tool("caddy", "caddy")
    with live_dashboard(web_store, https=True, trusted_proxies=["127.0.0.1"]) as (base, app):
        port = _free_port()
        env = {**os.environ, "XDG_DATA_HOME": str(tmp_path / "data"), "XDG_CONFIG_HOME": str(tmp_path / "config"),
               "NTARS_DASHBOARD_HOST": "localhost", "NTARS_DASHBOARD_UPSTREAM": urlsplit(base).netloc,
               "NTARS_HTTPS_PORT": str(port), "NTARS_CADDY_ADMIN": "off"}
        log = (tmp_path / "caddy.log").open("w")
        proc = subprocess.Popen([caddy, "run", "--config", str(ROOT / "deploy/Caddyfile"), "--adapter", "caddyfile"],
                                env=env, stdout=log, stderr=subprocess.STDOUT)
        ca = tmp_path / "data" / "caddy" / "pki" / "authorities" / "local" / "root.crt"
        try:
            deadline = time.monotonic() + 30
            while True:
                try:
                    if ca.is_file() and httpx.get(f"https://localhost:{port}/healthz",
                                                  verify=tls_context(ca)).is_success:
                        break
                except httpx.HTTPError:
                    pass
                assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "caddy.log").read_text()
                time.sleep(0.1)
            yield f"https://localhost:{port}", ca, app
        finally:
            proc.terminate()
            proc.wait(10)
            log.close()


def test_stations_and_browsers_reach_the_dashboard_through_the_proxy(proxied, web_store):
    url, ca, _ = proxied
    token = station_token(web_store, "st1", "svc.st1")
    assert _link_report(url, token, ca) == []
    with pytest.raises(LinkError, match="CERTIFICATE_VERIFY_FAILED"):
        _link_report(url, token, None)
    r = httpx.post(f"{url}/api/v1/session", json={"username": "olga", "password": password_of("olga")},
                   verify=tls_context(ca))
    assert r.status_code == 200 and r.headers["strict-transport-security"].startswith("max-age=")
    assert all("; secure" in c.lower() for c in r.headers.get_list("set-cookie"))


def test_behind_the_proxy_the_address_limit_is_the_clients(proxied):
    url, ca, app = proxied
    app.state.sessions.throttle = LoginThrottle(max_failures=5, max_per_address=3)
    codes = [httpx.post(f"{url}/api/v1/session", json={"username": f"user{i}", "password": "wrong-guess-123"},
                        headers={"X-Forwarded-For": f"10.7.0.{i}"}, verify=tls_context(ca)).status_code
             for i in range(5)]
    assert codes == [401, 401, 401, 429, 429], codes  # the made-up addresses did not count as others
