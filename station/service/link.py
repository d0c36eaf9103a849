"""The station's side of the dashboard link: POST a report, get commands back. A dashboard that is down
costs nothing but a warning: the bays and the local queue keep working, records go to the local store."""

from __future__ import annotations

import logging

import httpx

log = logging.getLogger(__name__)


class LinkError(RuntimeError):
    pass


class HttpLink:
    def __init__(self, url: str, token: str, station: str, timeout_s: float = 5.0) -> None:
        self.station = station
        self.client = httpx.AsyncClient(base_url=url.rstrip("/"), timeout=timeout_s,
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
