"""Transport (issue 13): the dashboard over HTTPS sets Secure cookies and HSTS, plain HTTP (127.0.0.1, the demo)
does neither; a station verifies the dashboard's certificate against its `ca_bundle` and refuses a server its
CA did not sign, or any server when it trusts only the system's CAs. Real TLS: uvicorn's ssl options on
127.0.0.1, certificates from the openssl command line."""

from __future__ import annotations

import asyncio
import time

import httpx
import pytest

from station.service.config import ConfigError, load_config
from station.service.link import HttpLink, LinkError
from tests.web.live import live_dashboard, password_of, station_token
from tests.web.tls_certs import make_certs


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return make_certs(tmp_path_factory.mktemp("tls"))


def _report(station: str) -> dict:
    return {"station": station, "time": time.time(), "bays": []}


def _link_report(base: str, token: str, ca) -> list[dict]:
    async def go():
        link = HttpLink(base, token, "st1", timeout_s=10, ca_bundle=ca)
        try:
            return await link.report(_report("st1"))
        finally:
            await link.close()

    return asyncio.run(go())


def test_the_station_verifies_the_dashboards_certificate(web_store, certs):
    with live_dashboard(web_store, tls_cert=certs.cert, tls_key=certs.key) as (base, _):
        assert base.startswith("https://127.0.0.1:")
        token = station_token(web_store, "st1", "svc.st1")
        assert _link_report(base, token, certs.ca) == []  # the line's CA: accepted, the report went through
        for wrong in (None, certs.other_ca):  # the system's CAs, another CA: refused before the token is sent
            with pytest.raises(LinkError, match="CERTIFICATE_VERIFY_FAILED"):
                _link_report(base, token, wrong)
    # the name is checked too: the line's CA signed this one, but for another host
    with (live_dashboard(web_store, tls_cert=certs.misnamed_cert, tls_key=certs.key) as (base, _),
          pytest.raises(LinkError, match=r"CERTIFICATE_VERIFY_FAILED.*mismatch")):
        _link_report(base, token, certs.ca)


def _login(base: str, verify) -> httpx.Response:
    return httpx.post(f"{base}/api/v1/session", json={"username": "olga", "password": password_of("olga")},
                      verify=verify, timeout=10)


def test_over_https_cookies_are_secure_and_hsts_is_on(web_store, certs):
    import ssl

    with live_dashboard(web_store, tls_cert=certs.cert, tls_key=certs.key) as (base, _):
        r = _login(base, ssl.create_default_context(cafile=str(certs.ca)))
        assert r.status_code == 200
        cookies = r.headers.get_list("set-cookie")
        assert len(cookies) == 2 and all("; secure" in c.lower() for c in cookies), cookies
        assert r.headers["strict-transport-security"] == "max-age=31536000"
    # behind a TLS proxy the app itself speaks HTTP: the setting alone turns both on
    with live_dashboard(web_store, https=True) as (base, _):
        r = httpx.get(f"{base}/healthz")
        assert r.headers["strict-transport-security"] == "max-age=31536000"
        assert all("; secure" in c.lower() for c in _login(base, True).headers.get_list("set-cookie"))


def test_plain_http_for_127_0_0_1_and_the_demo_has_neither(dashboard):
    base, _ = dashboard
    r = _login(base, True)
    assert r.status_code == 200 and "strict-transport-security" not in r.headers
    assert not any("secure" in c.lower() for c in r.headers.get_list("set-cookie"))


def _station_toml(tmp_path, dashboard: str) -> str:
    p = tmp_path / "station.toml"
    p.write_text(f'[station]\nname = "st1"\ndata_dir = "data"\n[dashboard]\n{dashboard}\ntoken = "t"\n'
                 '[[bay]]\nname = "bay-1"\nsim = {units = 2}\n')
    return str(p)


def test_ca_bundle_config(tmp_path):
    cfg = load_config(_station_toml(tmp_path, 'url = "https://dash.line:8443"\nca_bundle = "tls/ca.crt"'))
    assert cfg.dashboard.ca_bundle == tmp_path / "tls" / "ca.crt"  # relative to the config file
    with pytest.raises(ConfigError, match="ca_bundle is for an https:// url"):
        load_config(_station_toml(tmp_path, 'url = "http://dash.line:8080"\nca_bundle = "ca.crt"'))
    with pytest.raises(FileNotFoundError):  # a missing bundle stops the station, it does not fall back
        HttpLink("https://dash.line:8443", "t", "st1", ca_bundle=tmp_path / "missing.crt")


def test_a_plain_http_dashboard_off_this_host_is_warned_about(caplog):
    async def make(url: str) -> None:
        await HttpLink(url, "t", "st1").close()

    for url in ("http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080", "https://dash.line"):
        asyncio.run(make(url))
    assert "in clear" not in caplog.text
    asyncio.run(make("http://dashboard:8080"))
    assert "the station's token crosses the network in clear" in caplog.text
