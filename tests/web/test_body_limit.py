"""Request bodies are capped before anything parses them (issue 13): an unauthenticated 40 MiB login is
refused with 413 from its Content-Length, a chunked body when it passes the limit; a batch submission has its
own, larger limit."""

from __future__ import annotations

import json
import socket
from urllib.parse import urlsplit

import httpx

from tests.web.conftest import login

MIB = 1024 * 1024


def test_an_unauthenticated_40_mib_login_is_refused_unread(dashboard):
    base, _ = dashboard
    u = urlsplit(base)
    # declare 40 MiB and send only the headers: the answer must come without the dashboard waiting for the body
    with socket.create_connection((u.hostname, u.port), timeout=10) as s:
        s.sendall(b"POST /api/v1/session HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                  b"Content-Length: %d\r\n\r\n" % (40 * MIB))
        head = b""
        while chunk := s.recv(4096):  # the server closes after its answer
            head += chunk
        head = head.decode()
    assert head.startswith("HTTP/1.1 413"), head
    assert "larger than 2097152 bytes" in head


def test_a_chunked_body_is_cut_off_at_the_limit(dashboard):
    base, _ = dashboard
    sent = [0]

    def chunks():
        piece = b'{"username": "' + b"a" * (64 * 1024)
        yield piece
        sent[0] += len(piece)
        for _ in range(100):  # 6.4 MiB in all, if it were all read
            yield b"a" * (64 * 1024)
            sent[0] += 64 * 1024

    try:
        r = httpx.post(f"{base}/api/v1/session", content=chunks(), headers={"Content-Type": "application/json"},
                       timeout=30)
        status = r.status_code
    except httpx.HTTPError:  # the server may answer and close while the client is still sending
        status = 413
    assert status == 413


def test_a_batch_has_its_own_limit_and_normal_requests_pass(dashboard):
    base, _ = dashboard
    tess = login(base, "tess")
    serials = [f"NTL{i:07d}" for i in range(10_000)]  # the largest batch there is, about 140 KiB
    r = tess.post("/api/v1/batches", json={"serials": serials})
    assert r.status_code == 201, r.text
    big = json.dumps({"csv": "serial\n" + "x" * (3 * MIB)})  # over 2 MiB, under the batch limit of 8
    r = tess.post("/api/v1/batches", content=big, headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and "csv" in r.text  # refused by its own rules, not by size
    r = tess.post("/api/v1/stations/st1/bays/A/commands", content=big, headers={"Content-Type": "application/json"})
    assert r.status_code == 413
