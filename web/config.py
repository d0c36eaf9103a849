"""The dashboard's settings: from the command line, a config file or the environment (NTARS_WEB_*)."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, Field


class WebConfig(BaseModel):
    db_url: str = "sqlite:///var/station.db"
    host: str = "127.0.0.1"
    port: int = Field(8080, ge=0, le=65535)
    session_ttl_s: float = Field(12 * 3600, gt=0)
    secure_cookies: bool = False  # set behind TLS so cookies never travel in clear
    offline_after_s: float = Field(3.0, gt=0)  # a station silent this long shows offline
    # where recordings may be served from: the stations' data directories (a shared volume on a line)
    recordings_roots: list[Path] = Field(default_factory=lambda: [Path("var")])
    # request bodies: anything larger is refused (413) before it is parsed; batch submissions have their own
    max_body_bytes: int = Field(2 * 1024 * 1024, ge=1024)
    max_batch_body_bytes: int = Field(8 * 1024 * 1024, ge=1024)
    public_api_docs: bool = False  # /openapi.json and /api/docs without a login
