"""`station.toml`: the station service's configuration, validated with file/field/problem errors.

[station]   name, data_dir, db (local store), central (the line's PostgreSQL, store-and-forward), recipe,
            speed (simulated bays only: at most this fast; a bay's own world clock times its runs), shutdown_grace_s,
            allow_privileged_db (run even when the central login is a superuser or the tables' owner),
            heads_file, key_file (signed chain heads, db/signing.py)
[dashboard] url, token (or token_env / token_file), heartbeat_s, ca_bundle (the CAs an https url's certificate
            must chain to; default: the system's)
[queue]     file (CSV of serial numbers), generate (the demo's endless feeder), idle_s
[retention] max_age_days, max_total_mb (the recordings under data_dir/runs; oldest removed first, audited;
            records are never removed), interval_s
[[bay]]     name, plate_size, accepts_batch, and either sim = {units, seed, defects, fixture_seed,
            ideal_fixture} or gimbal + units;
            fixture_check (production needs a passing fixture check; default: on for hardware bays only),
            check_interval_h (default 24)
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

NAME = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$"


class ConfigError(ValueError):
    pass


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SimBayConfig(_Strict):
    units: int = Field(8, ge=1, le=8)
    seed: int = 1
    defects: dict[str, str] = Field(default_factory=dict)  # serial or 1-based slot -> defect mode
    transport: str = Field("pty", pattern="^(pty|socket)$")
    # the realistic fixture drawn from this seed (default: `seed`), or the ideal one; with no stored model the
    # service characterises the simulated fixture at start (docs/simulator.md)
    fixture_seed: int | None = None
    ideal_fixture: bool = False

    @model_validator(mode="after")
    def _one_fixture(self):
        if self.ideal_fixture and self.fixture_seed is not None:
            raise ValueError("an ideal fixture takes no fixture_seed")
        return self


class BayConfig(_Strict):
    name: str = Field(pattern=NAME)
    plate_size: int = Field(8, ge=1, le=64)
    accepts_batch: bool = True
    fixture_id: str | None = Field(None, max_length=64)
    sim: SimBayConfig | None = None
    gimbal: str | None = None  # tcp://host:port or rtu:///dev/ttyX
    units: list[str] = Field(default_factory=list)  # serial ports, one per slot
    # a plate only after a passing `station fixture check` within check_interval_h (station/service/fixture_gate.py);
    # None: on for a hardware bay, off for a simulated one (the demo's and the tests' bays have no reference unit)
    fixture_check: bool | None = None
    check_interval_h: float = Field(24.0, gt=0.0, le=8784.0)

    @property
    def fixture_check_required(self) -> bool:
        return self.sim is None if self.fixture_check is None else self.fixture_check

    @model_validator(mode="after")
    def _hardware_or_sim(self):
        if (self.sim is None) == (self.gimbal is None):
            raise ValueError("a bay needs exactly one of `sim` or `gimbal` (with `units`)")
        if self.gimbal is not None and not self.units:
            raise ValueError("a hardware bay needs `units`, one serial port per slot")
        if self.sim is not None:
            self.plate_size = min(self.plate_size, self.sim.units)
        else:
            self.plate_size = min(self.plate_size, len(self.units))
        return self


class StationSection(_Strict):
    name: str = Field(pattern=NAME)
    data_dir: Path = Path("var")
    db: str | None = None  # default: SQLite in data_dir
    central: str | None = None
    recipe: Path = Path("recipes/nt-ars-standard.toml")
    speed: float = Field(1.0, ge=1.0, le=100.0)  # an upper bound: a simulated bay's runs read its world's clock
    shutdown_grace_s: float = Field(300.0, ge=0.0)  # wall seconds to let the cycle in hand finish
    # a central PostgreSQL login that is a superuser or owns the tables is refused unless this says otherwise
    allow_privileged_db: bool = False
    # the append-only file of signed chain heads (db/signing.py); default: beside data_dir, <data_dir>.heads.jsonl
    heads_file: Path | None = None
    # the station's Ed25519 signing key (made on first start, mode 0600); default: data_dir/station-key.pem
    key_file: Path | None = None


class DashboardSection(_Strict):
    url: str = Field(pattern=r"^https?://")
    token: str | None = None
    token_env: str | None = None
    token_file: Path | None = None
    heartbeat_s: float = Field(1.0, gt=0.05, le=60.0)
    # a PEM file of the CA certificates the dashboard's certificate must chain to (the line's internal CA);
    # only these are trusted then, not the system's
    ca_bundle: Path | None = None

    @model_validator(mode="after")
    def _ca_needs_https(self):
        if self.ca_bundle is not None and not self.url.startswith("https://"):
            raise ValueError("ca_bundle is for an https:// url")
        return self

    def resolve_token(self) -> str:
        if self.token:
            return self.token
        if self.token_env and os.environ.get(self.token_env):
            return os.environ[self.token_env].strip()
        if self.token_file and self.token_file.is_file():
            return self.token_file.read_text().strip()
        raise ConfigError("[dashboard] needs an API token: set token, token_env (a set variable) or token_file")


class QueueSection(_Strict):
    file: Path | None = None
    generate: bool = False  # make up serial numbers and keep calibrating (the demo)
    generate_prefix: str = Field("NTD", pattern=r"^[A-Z]{3}$")
    idle_s: float = Field(0.0, ge=0.0)  # wall seconds a bay rests between queued plates


class RetentionSection(_Strict):
    """The recordings' retention policy (station/recording/retention.py); no key set: recordings are kept."""
    max_age_days: float | None = Field(None, gt=0.0)
    max_total_mb: float | None = Field(None, gt=0.0)
    interval_s: float = Field(3600.0, ge=1.0, le=86400.0)  # wall seconds between applications


class StationConfig(_Strict):
    station: StationSection
    dashboard: DashboardSection | None = None
    queue: QueueSection = Field(default_factory=QueueSection)
    retention: RetentionSection = Field(default_factory=RetentionSection)
    bay: list[BayConfig] = Field(min_length=1, max_length=16)

    @model_validator(mode="after")
    def _unique_bays(self):
        names = [b.name for b in self.bay]
        if len(set(names)) != len(names):
            raise ValueError(f"bay names must be unique, got {names}")
        return self


def load_config(path: str | Path, overrides: dict | None = None) -> StationConfig:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: no such file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    for section, values in (overrides or {}).items():
        raw.setdefault(section, {}).update(values)
    try:
        cfg = StationConfig.model_validate(raw)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors())
        raise ConfigError(f"{path}: {problems}") from exc
    base = path.parent
    # relative paths in the file are relative to the file, so a config works from any directory
    recipe = _rel(base, cfg.station.recipe)
    cfg.station.recipe = recipe if recipe.exists() or not cfg.station.recipe.exists() else cfg.station.recipe
    cfg.station.data_dir = _rel(base, cfg.station.data_dir)
    if cfg.queue.file is not None:
        cfg.queue.file = _rel(base, cfg.queue.file)
    if cfg.dashboard and cfg.dashboard.token_file:
        cfg.dashboard.token_file = _rel(base, cfg.dashboard.token_file)
    if cfg.dashboard and cfg.dashboard.ca_bundle:
        cfg.dashboard.ca_bundle = _rel(base, cfg.dashboard.ca_bundle)
    return cfg


def _rel(base: Path, p: Path) -> Path:
    return p if p.is_absolute() else (base / p)
