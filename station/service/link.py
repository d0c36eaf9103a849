"""The station's side of the dashboard link: POST a report, get commands back. A dashboard that is down
costs nothing but a warning: the bays and the local queue keep working, records go to the local store.

Over https the dashboard's certificate is always verified, against `ca_bundle` when given (the line's internal
CA) or the system's CAs; a station never sends its token to a server it has not authenticated."""

from __future__ import annotations

import ipaddress
import logging
import ssl
from pathlib import Path
from urllib.parse import urlsplit

import httpx

log = logging.getLogger(__name__)


class LinkError(RuntimeError):
    pass


class HttpLink:
    def __init__(self, url: str, token: str, station: str, timeout_s: float = 5.0,
                 ca_bundle: Path | None = None) -> None:
        self.station = station
        if not url.startswith("https://") and not _local(url):
            log.warning("the dashboard %s is plain HTTP: the station's token crosses the network in clear "
                        "(docs/operations.md, \"Transport\")", url)
        self.client = httpx.AsyncClient(base_url=url.rstrip("/"), timeout=timeout_s, verify=tls_context(ca_bundle),
                                        headers={"Authorization": f"Bearer {token}"})
        self.up: bool | None = None  # unknown until the first report

    async def report(self, report: dict) -> list[dict]:
        try:
            r = await self.client.post(f"/api/v1/stations/{self.station}/report", json=report)
        except httpx.HTTPError as exc:
            self._down(f"{type(exc).__name__}: {exc}")
            raise LinkError(str(exc)) from exc
        if r.status_code != 200:
            self._down(f"HTTP {r.status_code}: {r.text[:300]}")
            raise LinkError(f"the dashboard answered {r.status_code}: {r.text[:300]}")
        if self.up is not True:
            log.info("dashboard link up")
        self.up = True
        return r.json().get("commands", [])

    def _down(self, why: str) -> None:
        if self.up is not False:  # say it once per outage, not every heartbeat
            log.warning("dashboard unreachable (%s); the station carries on and keeps trying", why)
        self.up = False

    async def close(self) -> None:
        await self.client.aclose()


def tls_context(ca_bundle: Path | None) -> ssl.SSLContext:
    """Certificate and host name checked; with `ca_bundle`, only its CAs are trusted (a missing or unreadable
    file is an error at start, not a silent fall-back to no verification)."""
    return ssl.create_default_context(cafile=str(ca_bundle) if ca_bundle else None)


def _local(url: str) -> bool:
    host = urlsplit(url).hostname or ""
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
