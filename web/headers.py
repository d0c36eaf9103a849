"""Security headers on every answer: no sniffing of content types, no referrer leaving the site, no framing
(clickjacking), and a content security policy that lets the pages load only their own scripts. The pages have
no inline scripts; inline styles stay allowed (the charts set them). FastAPI's /api/docs loads Swagger UI from
a CDN, so it gets only the framing rules. Served over HTTPS (`https`), every answer also carries HSTS: a
browser that has seen the dashboard once never again sends it a request, or a cookie, in clear."""

from __future__ import annotations

CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
       "connect-src 'self'; object-src 'none'; base-uri 'self'; form-action 'self'; frame-ancestors 'none'")
COMMON = [(b"x-content-type-options", b"nosniff"), (b"referrer-policy", b"no-referrer"),
          (b"x-frame-options", b"DENY")]
DOCS_PATHS = ("/api/docs",)


class SecurityHeaders:
    def __init__(self, app, hsts_max_age_s: int | None = None) -> None:
        self.app = app
        self.always = list(COMMON)
        if hsts_max_age_s is not None:
            self.always.append((b"strict-transport-security", f"max-age={hsts_max_age_s}".encode()))

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        docs = scope.get("path", "").startswith(DOCS_PATHS)
        extra = [*self.always, (b"content-security-policy", b"frame-ancestors 'none'" if docs else CSP.encode())]

        async def with_headers(message):
            if message["type"] == "http.response.start":
                have = {k.lower() for k, _ in message.get("headers", [])}
                message = {**message, "headers": [*message.get("headers", []),
                                                  *((k, v) for k, v in extra if k not in have)]}
            await send(message)

        await self.app(scope, receive, with_headers)
