"""A line on 127.0.0.1 without Docker: the dashboard (`station web`) and station services (`station serve`)
as separate processes against one PostgreSQL, the topology docker-compose.yml describes. Every process is
killed and reaped on exit, whatever happens."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from db.store import RecordStore
from tests.service import helpers
from tests.service.helpers import fast_recipe
from tests.web.live import FAST_PASSWORDS

ROOT = Path(__file__).resolve().parents[2]
STATION = [sys.executable, "-m", "station.cli"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Line:
    """`role_urls`: the dashboard's and each station's own login role (tests.db.pg.login_roles), as a line
    runs them; without, everyone logs in as `pg_url`'s user and the stations are told to allow it."""

    def __init__(self, tmp: Path, pg_url: str, speed: float = 3.0, role_urls: dict[str, str] | None = None) -> None:
        self.tmp, self.pg_url, self.speed = tmp, pg_url, speed
        self.role_urls = role_urls or {}
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.procs: dict[str, subprocess.Popen] = {}
        self.recipe = fast_recipe(tmp)
        self.store = RecordStore(pg_url)  # migrates the central database once, before anyone else opens it
        if self.store.get_user("lead") is None:
            self.store.create_user("lead", "technician", FAST_PASSWORDS.hash("lead-pw-123"), actor="test")
        self.tokens = {"lead": self.store.create_api_token("lead", "line test", actor="test")}
        for name in ("st-a", "st-b"):  # station accounts, each bound to its station (as deploy/init.sh makes them)
            if self.store.get_user(name) is None:
                self.store.create_user(name, "station", "!", actor="test", station=name)
            self.tokens[name] = self.store.create_api_token(name, "line test", actor="test")
        self.api = httpx.Client(base_url=self.base, headers={"Authorization": f"Bearer {self.tokens['lead']}"},
                                timeout=10)

    def _spawn(self, name: str, args: list[str], env: dict | None = None) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "ab")  # noqa: SIM115 - kept open for the child's life
        p = subprocess.Popen(STATION + args, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                             env={**os.environ, **(env or {})}, start_new_session=True)
        self.procs[name] = p
        return p

    def start_dashboard(self) -> None:
        db = self.role_urls.get("dashboard", self.pg_url)
        self._spawn("web", ["web", "--db", db, "--port", str(self.port), "--offline-after", "3",
                            "--recordings", str(self.tmp)])
        deadline = time.monotonic() + 30
        while True:
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{self.base}/healthz", timeout=2).status_code == 200:
                    return
            if time.monotonic() > deadline or self.procs["web"].poll() is not None:
                raise RuntimeError(f"the dashboard did not start:\n{self.log('web')}")
            time.sleep(0.2)

    def station_config(self, name: str, bays: int = 2, units: int = 8, seed: int = 1) -> Path:
        d = self.tmp / name
        d.mkdir(exist_ok=True)
        lines = ["[station]", f'name = "{name}"', f'data_dir = "{d}"', f'recipe = "{self.recipe}"',
                 f'central = "{self.role_urls.get(name, self.pg_url)}"', f"speed = {self.speed}",
                 "shutdown_grace_s = 60", f"allow_privileged_db = {'false' if name in self.role_urls else 'true'}",
                 "[dashboard]", f'url = "{self.base}"', 'token_env = "STATION_TOKEN"', "heartbeat_s = 0.5"]
        for i in range(bays):
            lines += ["[[bay]]", f'name = "bay-{i + 1}"', f"sim = {{ units = {units}, seed = {seed + i} }}"]
        path = d / "station.toml"
        path.write_text("\n".join(lines) + "\n")
        # the bays' fixtures are known already: the line's point is distribution and durability, and four first
        # starts' characterisations were a tenth of the whole suite's CPU (test_service tests that one)
        helpers.store_true_fixture_models(d, [(units, seed + i) for i in range(bays)])
        return path

    def start_station(self, name: str, **kw) -> subprocess.Popen:
        cfg = self.station_config(name, **kw)
        return self._spawn(name, ["serve", "--config", str(cfg)], env={"STATION_TOKEN": self.tokens[name]})

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        p = self.procs[name]
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, sig)
        p.wait(30)

    def line(self) -> dict:
        return self.api.get("/api/v1/line").json()

    def stations_online(self) -> set[str]:
        return {s["station"] for s in self.line()["stations"] if s["online"]}

    def log(self, name: str) -> str:
        path = self.tmp / f"{name}.log"
        return path.read_text(errors="replace")[-4000:] if path.exists() else ""

    def check_alive(self) -> None:
        for name, p in self.procs.items():
            if p.poll() is not None and name not in getattr(self, "expected_dead", set()):
                raise AssertionError(f"{name} exited with {p.returncode}:\n{self.log(name)}")

    def close(self) -> None:
        for name in list(self.procs):
            p = self.procs[name]
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
        self.api.close()
        self.store.close()


def wait_until(cond, timeout: float, what: str, line: Line | None = None, period: float = 0.5):
    return helpers.wait_until(cond, timeout, what, period, check=line.check_alive if line is not None else None)
