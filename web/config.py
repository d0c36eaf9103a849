"""The dashboard's settings: from the command line, a config file or the environment (NTARS_WEB_*)."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, Field, model_validator


class WebConfig(BaseModel):
    db_url: str = "sqlite:///var/station.db"
    host: str = "127.0.0.1"
    port: int = Field(8080, ge=0, le=65535)
    session_ttl_s: float = Field(12 * 3600, gt=0)
    # reached over HTTPS (its own certificate below, or a TLS proxy): Secure cookies and HSTS, so neither the
    # session nor the CSRF cookie ever travels in clear and browsers stop trying plain HTTP
    https: bool = False
    tls_cert: Path | None = None  # serve HTTPS itself (PEM certificate chain and key); implies https
    tls_key: Path | None = None
    # the TLS proxy's addresses (IPs or CIDRs): only their X-Forwarded-For/-Proto are believed (web/serving.py)
    trusted_proxies: list[str] = Field(default_factory=list)
    hsts_max_age_s: int = Field(365 * 24 * 3600, ge=0)
    offline_after_s: float = Field(3.0, gt=0)  # a station silent this long shows offline
    # where recordings may be served from: the stations' data directories (a shared volume on a line)
    recordings_roots: list[Path] = Field(default_factory=lambda: [Path("var")])
    # request bodies: anything larger is refused (413) before it is parsed; batch submissions have their own
    max_body_bytes: int = Field(2 * 1024 * 1024, ge=1024)
    max_batch_body_bytes: int = Field(8 * 1024 * 1024, ge=1024)
    public_api_docs: bool = False  # /openapi.json and /api/docs without a login

    @model_validator(mode="after")
    def _tls(self):
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key go together")
        if self.tls_cert is not None:
            self.https = True
        return self
