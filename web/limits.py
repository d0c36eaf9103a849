"""A cap on request bodies, before anything parses them: an unauthenticated 40 MiB POST must cost the dashboard
no more than its first `limit` bytes. A declared Content-Length over the limit is refused at once; a chunked
body is counted as it arrives and refused when it passes the limit (413 either way). Batch submissions (a CSV
of up to 10,000 serials) have their own, larger limit."""

from __future__ import annotations

import json

from fastapi import HTTPException

MIB = 1024 * 1024


class BodyLimit:
    def __init__(self, app, default_bytes: int = 2 * MIB, per_path: dict[str, int] | None = None) -> None:
        self.app = app
        self.default_bytes = default_bytes
        self.per_path = per_path or {}  # exact request path -> its own limit

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.per_path.get(scope.get("path", ""), self.default_bytes)
        declared = dict(scope.get("headers") or ()).get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            await _too_large(send, limit)
            return
        seen = 0

        async def counted():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    # FastAPI passes an HTTPException raised while reading the body on as it is
                    raise HTTPException(413, f"the request body is larger than {limit} bytes")
            return message

        await self.app(scope, counted, send)


async def _too_large(send, limit: int) -> None:
    body = json.dumps({"detail": f"the request body is larger than {limit} bytes"}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})
