"""Login throttling (issue 13): an attempt is counted before its password is checked, atomically, so
simultaneous guesses cannot all get through; limits per username and per client address; a locked key is never
forgotten to make room for others."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import httpx

from tests.web.live import FAST_PASSWORDS, live_dashboard, password_of
from web.security import LoginThrottle, Passwords


class SlowPasswords(Passwords):
    """The real hash, plus a pause: simultaneous logins all sit in the check at once, as with argon2 under load."""

    def __init__(self) -> None:
        super().__init__(FAST_PASSWORDS.hasher)

    def verify(self, stored_hash, password) -> bool:
        time.sleep(0.3)
        return super().verify(stored_hash, password)


def test_simultaneous_wrong_logins_get_no_more_tries_than_the_limit(dashboard):
    base, app = dashboard
    app.state.passwords = SlowPasswords()
    n = 20
    barrier = threading.Barrier(n)

    def guess(i: int) -> int:
        with httpx.Client(base_url=base, timeout=30) as c:
            barrier.wait()
            return c.post("/api/v1/session", json={"username": "olga", "password": f"guess-{i}-wrong"}).status_code

    with ThreadPoolExecutor(n) as pool:
        codes = sorted(pool.map(guess, range(n)))
    assert codes.count(401) == 5 and codes.count(429) == n - 5, codes
    r = httpx.post(f"{base}/api/v1/session", json={"username": "olga", "password": password_of("olga")})
    assert r.status_code == 429  # even the right password, until the window has passed


def test_limits_per_username_and_per_address():
    now = [100.0]
    t = LoginThrottle(max_failures=5, max_per_address=3, window_s=60, clock=lambda: now[0])
    for user in ("u1", "u2", "u3"):
        assert t.attempt(user, "10.0.0.9") == (None, 100.0)
    wait, _ = t.attempt("u4", "10.0.0.9")
    assert wait == 60  # the address has spent its tries
    assert t.attempt("u4", "10.0.0.7")[0] is None  # another terminal may
    # a success gives the address its try back and clears the username
    wait, ticket = t.attempt("u5", "10.0.0.8")
    t.succeeded("u5", "10.0.0.8", ticket)
    assert t.retry_after("u5", "10.0.0.8") is None
    now[0] += 61
    assert t.attempt("u4", "10.0.0.9")[0] is None  # the window passed


def test_a_locked_name_is_never_evicted_and_a_full_table_fails_closed():
    t = LoginThrottle(max_failures=2, max_per_address=1000, max_keys=4, window_s=300)
    for _ in range(2):
        t.attempt("victim")
    assert t.attempt("victim")[0] is not None
    for i in range(50):  # an attacker's stream of made-up names, each tried once
        t.attempt(f"noise{i}")
    assert t.attempt("victim")[0] is not None  # still locked: the noise pushed out only unlocked names
    for name in ("l1", "l2", "l3"):  # now fill the table with locked names
        t.attempt(name)
        t.attempt(name)
    assert t.attempt("newcomer")[0] is not None  # nothing may go: refuse rather than forget a lock
    assert t.attempt("victim")[0] is not None


def _wrong(base: str, username: str, forwarded_for: str) -> int:
    return httpx.post(f"{base}/api/v1/session", json={"username": username, "password": "wrong-guess-123"},
                      headers={"X-Forwarded-For": forwarded_for}, timeout=10).status_code


def test_a_client_cannot_pose_as_other_addresses(dashboard):
    """No proxy is trusted by default: a made-up X-Forwarded-For does not give each guess a fresh address (uvicorn's
    own default believed it from 127.0.0.1, and every guess here got through)."""
    base, app = dashboard
    app.state.sessions.throttle = LoginThrottle(max_failures=5, max_per_address=3)
    codes = [_wrong(base, f"user{i}", f"10.9.0.{i}") for i in range(6)]
    assert codes == [401] * 3 + [429] * 3, codes


def test_behind_the_trusted_proxy_each_client_has_its_own_address_limit(web_store):
    """Behind the TLS proxy every login comes from the proxy's address: unless the proxy is trusted, one
    attacker's failures would lock every terminal out."""
    with live_dashboard(web_store, trusted_proxies=["127.0.0.1"]) as (base, app):
        app.state.sessions.throttle = LoginThrottle(max_failures=5, max_per_address=3)
        assert [_wrong(base, f"user{i}", "10.0.0.5") for i in range(4)] == [401, 401, 401, 429]
        r = httpx.post(f"{base}/api/v1/session", json={"username": "olga", "password": password_of("olga")},
                       headers={"X-Forwarded-For": "10.0.0.6"}, timeout=10)
        assert r.status_code == 200  # another terminal behind the same proxy is not locked out
        # the proxy appends the peer it saw; what the client wrote before it is not believed
        assert _wrong(base, "user9", "10.0.0.6, 10.0.0.5") == 429
