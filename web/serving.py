"""How `station web` (and the tests' live dashboard) put the app on a socket: uvicorn with the transport
settings of a WebConfig.

Proxy headers (X-Forwarded-For/-Proto) are believed only from the addresses in `trusted_proxies`, none by
default: uvicorn's own default believes 127.0.0.1, so any local process could pose as any client address and
walk past the per-address login limit; and behind a TLS proxy that is not trusted every login would share the
proxy's address, one attacker's failures locking everyone out."""

from __future__ import annotations

from typing import Literal

import uvicorn

from web.config import WebConfig


def server_config(app, cfg: WebConfig, lifespan: Literal["auto", "on", "off"] = "auto") -> uvicorn.Config:
    return uvicorn.Config(app, host=cfg.host, port=cfg.port, log_level="warning", lifespan=lifespan,
                          proxy_headers=bool(cfg.trusted_proxies),
                          forwarded_allow_ips=",".join(cfg.trusted_proxies) or None,
                          ssl_certfile=str(cfg.tls_cert) if cfg.tls_cert else None,
                          ssl_keyfile=str(cfg.tls_key) if cfg.tls_key else None)
