"""Static checks of the deployment (there is no Docker engine here to run it): docker-compose.yml, the
Dockerfile, deploy/ (station configs, the init script, systemd units) and docs/operations.md agree with each
other and with the code: every `station ...` command parses with the real parser, every config loads with
`load_config`, every file mounted or copied exists, every URL points at a service listening on that port, and
the operations docs name every configuration field with its real default."""

from __future__ import annotations

import fnmatch
import os
import re
import shlex
import subprocess
import tomllib
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from urllib.parse import urlsplit

import pytest
import yaml
from pydantic import BaseModel

from station.service.config import (
    BayConfig,
    DashboardSection,
    QueueSection,
    SimBayConfig,
    StationConfig,
    StationSection,
    load_config,
)
from tests.tools import require_tool

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
DOCS = ROOT / "docs" / "operations.md"
SYSTEMD = ROOT / "deploy" / "systemd"
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SERVICES = {"postgres", "migrate", "dashboard", "proxy", "tls-export", "init", "station-a", "station-b"}
CADDYFILE = ROOT / "deploy" / "Caddyfile"
POSTGRES_PORT = 5432  # the postgres image listens there unless its command says otherwise
# what a variable the compose file requires stands for in these checks
# (each its own value, so a test can tell which password reaches which program)
COMPOSE_ENV = {"NTARS_PG_SUPERUSER_PASSWORD": "su-secret", "NTARS_OWNER_DB_PASSWORD": "owner-secret",
               "NTARS_DASHBOARD_DB_PASSWORD": "dash-secret", "NTARS_STATION_A_DB_PASSWORD": "sta-secret",
               "NTARS_STATION_B_DB_PASSWORD": "stb-secret", "NTARS_ADMIN_PASSWORD": "Admin-secret-42"}
ROLE_PREFIX = "ntars_"  # deploy/db-roles.sh's default


# ---- parsing helpers -------------------------------------------------------------------------------------

_VAR = re.compile(r"\$\$|\$\{(\w+)(?:(:?[-?])([^}]*))?\}|\$(\w+)")


def compose_variables(text: str) -> dict[str, str | None]:
    """Variables the compose file interpolates: name -> the operator used (`:?`, `:-`, ...) or None."""
    out = {}
    for m in _VAR.finditer(text):
        if m.group(0) != "$$":
            out[m.group(1) or m.group(4)] = m.group(2)
    return out


def interpolate(text: str, env: dict[str, str]) -> str:
    def sub(m: re.Match) -> str:
        if m.group(0) == "$$":
            return "$"
        name, op, arg = m.group(1) or m.group(4), m.group(2), m.group(3)
        if name in env:
            return env[name]
        if op and op.endswith("-"):
            return arg
        raise AssertionError(f"docker-compose.yml: ${{{name}}} has no value and no default")

    return _VAR.sub(sub, text)


def load_compose() -> dict:
    return yaml.safe_load(interpolate(COMPOSE.read_text(), COMPOSE_ENV))


@dataclass
class Instruction:
    cmd: str
    args: str
    line: int


def dockerfile_instructions(path: Path = DOCKERFILE) -> list[Instruction]:
    out, buf, start = [], "", 0
    for n, raw in enumerate(path.read_text().splitlines(), 1):
        line = raw.rstrip()
        if not buf and (not line.strip() or line.lstrip().startswith("#")):
            continue
        if buf and line.lstrip().startswith("#"):
            continue  # comments inside a continued instruction
        if not buf:
            start = n
        buf += line[:-1] + " " if line.endswith("\\") else line
        if not line.endswith("\\"):
            cmd, _, args = buf.strip().partition(" ")
            out.append(Instruction(cmd.upper(), args.strip(), start))
            buf = ""
    return out


def exec_form(args: str) -> list[str]:
    import json

    return json.loads(args) if args.startswith("[") else shlex.split(args)


def dockerignore_patterns() -> list[str]:
    path = ROOT / ".dockerignore"
    if not path.exists():
        return []
    return [p.strip() for p in path.read_text().splitlines() if p.strip() and not p.strip().startswith("#")]


def ignored(rel: str, patterns: list[str]) -> bool:
    """Is a context path (or a parent of it) excluded by .dockerignore (last matching pattern wins)?"""
    parts = PurePosixPath(rel).parts
    prefixes = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    result = False
    for pat in patterns:
        neg = pat.startswith("!")
        pat = pat.lstrip("!").strip("/")
        pats = {pat, pat[3:]} if pat.startswith("**/") else {pat}
        if any(fnmatch.fnmatchcase(p, q) for p in prefixes for q in pats):
            result = not neg
    return result


def image_files() -> dict[str, Path]:
    """Container path -> the project path the Dockerfile copies it from."""
    workdir, out = PurePosixPath("/"), {}
    for ins in dockerfile_instructions():
        if ins.cmd == "WORKDIR":
            workdir = workdir / ins.args
        elif ins.cmd == "COPY":
            words = [w for w in exec_form(ins.args) if not w.startswith("--")]
            *srcs, dest = words
            d = workdir / dest
            for src in srcs:
                target = d / PurePosixPath(src).name if dest.endswith("/") or len(srcs) > 1 else d
                out[str(target)] = ROOT / src
    return out


def station_commands(text: str, env: dict[str, str] | None = None) -> list[tuple[str, list[str]]]:
    """Every `station ...` invocation in shell text: (the line, its arguments), variables substituted from
    env (others become `placeholder`, a valid user name and a valid path)."""
    env = env or {}
    text = re.sub(r"\\\n\s*", " ", text)
    found = []
    for line in text.splitlines():
        if not re.search(r"(^|[\s/(|])station(\s|$)", line) or line.lstrip().startswith("#"):
            continue
        lex = shlex.shlex(line, posix=True, punctuation_chars=True)
        lex.whitespace_split = True
        try:
            tokens = list(lex)
        except ValueError:  # an unbalanced quote: not shell
            continue
        words: list[str] = []
        for tok in [*tokens, ";"]:
            if re.fullmatch(r"[|&;<>()]+", tok):
                if words:
                    for i, w in enumerate(words):
                        if w == "station" or w.endswith("/bin/station"):
                            args = [re.sub(r"\$\{?(\w+)\}?", lambda m: env.get(m.group(1), "placeholder"), a)
                                    for a in words[i + 1:]]
                            found.append((line.strip(), args))
                            break
                words = []
            else:
                words.append(tok)
    return found


@pytest.fixture(scope="module")
def parser():
    from station.cli import build_parser

    return build_parser()


def parse(parser, args: list[str], where: str):
    try:
        return parser.parse_args(args)
    except SystemExit as exc:
        raise AssertionError(f"{where}: `station {' '.join(args)}` does not parse (exit {exc.code})") from None


def caddy_default(name: str, env: dict[str, str]) -> str:
    """A `{$NAME:default}` of deploy/Caddyfile as the proxy's environment sets it."""
    m = re.search(r"\{\$" + name + r"(?::([^}]*))?\}", CADDYFILE.read_text())
    assert m is not None, f"deploy/Caddyfile has no {{${name}}}"
    return env.get(name, m.group(1) or "")


def caddy_listens(env: dict[str, str]) -> dict[int, str]:
    admin = caddy_default("NTARS_CADDY_ADMIN", env)
    host, _, port = admin.rpartition(":")
    return {int(caddy_default("NTARS_HTTPS_PORT", env)): "0.0.0.0",
            int(port): "127.0.0.1" if host in ("localhost", "127.0.0.1") else host}


# ---- the compose model -----------------------------------------------------------------------------------

@dataclass
class Mount:
    source: str
    target: str
    read_only: bool

    @property
    def bind(self) -> bool:
        return self.source.startswith((".", "/", "~"))


@dataclass
class Service:
    name: str
    spec: dict
    mounts: list[Mount] = field(default_factory=list)
    listens: dict[int, str] = field(default_factory=dict)  # port -> host address
    args: object = None  # the parsed `station` command, if it runs one
    config: StationConfig | None = None

    @property
    def env(self) -> dict[str, str]:
        e = self.spec.get("environment") or {}
        if isinstance(e, list):
            e = dict(x.split("=", 1) for x in e)
        return {k: str(v) for k, v in e.items()}

    def networks(self) -> list[str]:
        n = self.spec.get("networks") or ["default"]
        return list(n) if isinstance(n, (list, dict)) else [n]

    def mount_for(self, path: str) -> Mount | None:
        best = None
        for m in self.mounts:
            if (path == m.target or path.startswith(m.target.rstrip("/") + "/")) and (
                    best is None or len(m.target) > len(best.target)):
                best = m
        return best

    def project_path(self, path: str) -> Path | None:
        """Where a container path comes from in the project: a bind mount, else a file the image copies."""
        m = self.mount_for(path)
        if m is not None:
            return (ROOT / m.source / PurePosixPath(path).relative_to(m.target)) if m.bind else None
        for dest, src in sorted(image_files().items(), key=lambda kv: -len(kv[0])):
            if path == dest or path.startswith(dest + "/"):
                return src / PurePosixPath(path).relative_to(dest)
        return None


def station_image(spec: dict) -> bool:
    build = spec.get("build")
    if build is None:
        return False
    ctx = build if isinstance(build, str) else build.get("context", ".")
    dockerfile = "Dockerfile" if isinstance(build, str) else build.get("dockerfile", "Dockerfile")
    return (ROOT / ctx / dockerfile).resolve() == DOCKERFILE


@pytest.fixture(scope="module")
def line(parser) -> dict[str, Service]:
    compose = load_compose()
    services = {}
    for name, spec in compose["services"].items():
        svc = Service(name, spec)
        for v in spec.get("volumes", []):
            if isinstance(v, dict):
                svc.mounts.append(Mount(v["source"], v["target"], bool(v.get("read_only"))))
            else:
                src, target, *mode = v.split(":")
                svc.mounts.append(Mount(src, target, "ro" in (mode[0].split(",") if mode else [])))
        if str(spec.get("image", "")).startswith("postgres:") and "command" not in spec:
            svc.listens[POSTGRES_PORT] = "0.0.0.0"
        if str(spec.get("image", "")).startswith("caddy:") and "entrypoint" not in spec:
            svc.listens.update(caddy_listens(svc.env))
        if station_image(spec) and "entrypoint" not in spec:
            cmd = spec.get("command")
            assert isinstance(cmd, list), f"{name}: give the command as a list, so it reaches argparse unchanged"
            svc.args = parse(parser, [str(c) for c in cmd], f"docker-compose.yml {name}")
            if svc.args.command == "web":
                svc.listens[svc.args.port] = svc.args.host
        services[name] = svc
    return services


@pytest.fixture(scope="module")
def stations(line) -> list[Service]:
    out = []
    for svc in line.values():
        if svc.args is not None and svc.args.command == "serve":
            path = svc.project_path(svc.args.config)
            assert path is not None and path.is_file(), f"{svc.name}: --config {svc.args.config} is not mounted " \
                                                        "from a file of the project"
            svc.config = load_config(path)
            out.append(svc)
    return out


# ---- docker-compose.yml ----------------------------------------------------------------------------------

def test_compose_parses_and_has_the_line(line):
    assert set(line) == SERVICES


def test_compose_variables_are_required_or_defaulted_and_documented():
    docs = DOCS.read_text()
    for name, op in compose_variables(COMPOSE.read_text()).items():
        assert op in (":?", "?", ":-", "-"), f"${{{name}}} neither required (:?) nor defaulted (:-)"
        assert name in docs, f"docs/operations.md does not say what ${name} is"
    assert set(COMPOSE_ENV) <= set(compose_variables(COMPOSE.read_text()))


def test_images_and_build_contexts_exist(line):
    for svc in line.values():
        assert "image" in svc.spec or "build" in svc.spec, svc.name
        build = svc.spec.get("build")
        if build is not None:
            ctx = ROOT / (build if isinstance(build, str) else build.get("context", "."))
            assert ctx.is_dir(), f"{svc.name}: build context {ctx} is missing"
            dockerfile = "Dockerfile" if isinstance(build, str) else build.get("dockerfile", "Dockerfile")
            assert (ctx / dockerfile).is_file(), f"{svc.name}: {dockerfile} is missing"
    assert sum(1 for s in line.values() if station_image(s.spec)) == 5  # migrate, dashboard, init, two stations
    assert {s.name for s in line.values() if s.spec.get("image") == "caddy:2"} == {"proxy", "tls-export"}


def test_mounts_exist_and_named_volumes_are_declared(line):
    declared = set(load_compose().get("volumes") or {})
    used = set()
    for svc in line.values():
        for m in svc.mounts:
            assert m.target.startswith("/"), f"{svc.name}: mount target {m.target} is not absolute"
            if m.bind:
                assert m.source.startswith("./"), f"{svc.name}: bind mount {m.source} is outside the project"
                assert (ROOT / m.source).exists(), f"{svc.name}: {m.source} does not exist"
            else:
                assert m.source in declared, f"{svc.name}: volume {m.source} is not declared"
                used.add(m.source)
    assert used == declared, f"declared but unused volumes: {declared - used}"


def test_depends_on(line):
    for svc in line.values():
        deps = svc.spec.get("depends_on") or {}
        for dep, how in (deps.items() if isinstance(deps, dict) else ((d, {}) for d in deps)):
            assert dep in line, f"{svc.name} depends on an unknown service {dep}"
            condition = (how or {}).get("condition", "service_started")
            if condition == "service_healthy":
                assert "healthcheck" in line[dep].spec, f"{svc.name} waits for {dep} to be healthy: no healthcheck"
            elif condition == "service_completed_successfully":
                assert line[dep].spec.get("restart", "no") == "no", f"{dep} is waited for as a one-shot"
            else:
                assert condition == "service_started", condition


def test_published_ports_match_what_the_service_listens_on(line):
    for svc in line.values():
        for p in svc.spec.get("ports", []):
            container = int(str(p).split(":")[-1].split("/")[0])
            assert container in svc.listens, f"{svc.name} publishes {p} but listens on {sorted(svc.listens)}"
            assert svc.listens[container] == "0.0.0.0", f"{svc.name} publishes {p} but listens on loopback only"
    # only the TLS proxy is reachable from outside: the dashboard's plain HTTP stays on the inside networks
    published = {svc.name: [str(p) for p in svc.spec.get("ports", [])] for svc in line.values()}
    assert {k: v for k, v in published.items() if v} == {"proxy": ["443:443"]}


def test_healthchecks_probe_the_listening_port(line):
    for svc in line.values():
        hc = svc.spec.get("healthcheck")
        if hc is None:
            continue
        test = hc["test"] if isinstance(hc["test"], str) else " ".join(hc["test"])
        for host, port, path in re.findall(r"https?://([\w.\-]+):(\d+)(/[\w/\-]*)?", test):
            assert host in ("127.0.0.1", "localhost"), f"{svc.name}: its healthcheck probes {host}"
            assert int(port) in svc.listens, f"{svc.name}: healthcheck on {port}, listens on {sorted(svc.listens)}"
            if svc.args is not None and svc.args.command == "web":
                assert path == "/healthz"
                assert '"/healthz"' in (ROOT / "web/api/health.py").read_text()
    pg = line["postgres"]
    env = pg.env
    assert f"-U {env['POSTGRES_USER']}" in " ".join(pg.spec["healthcheck"]["test"])
    assert f"-d {env['POSTGRES_DB']}" in " ".join(pg.spec["healthcheck"]["test"])
    assert any(m.target == "/var/lib/postgresql/data" and not m.bind for m in pg.mounts), "pgdata: a named volume"


def role_of(station: str) -> str:
    """A station's database role, as deploy/db-roles.sh and deploy/migrate.sh name it."""
    return ROLE_PREFIX + station.replace("-", "_").replace(".", "_")


def password_var(station: str) -> str:
    return f"NTARS_{station.upper().replace('-', '_').replace('.', '_')}_DB_PASSWORD"


def check_postgres_url(url: str, line: dict[str, Service], user: Service, where: str, role: str) -> None:
    """`url` is the line's database, logged in as `role` (never the image's superuser), with `role`'s password
    (the variable deploy/db-roles.sh set it from) in the program's PGPASSWORD."""
    u = urlsplit(url)
    assert u.scheme in ("postgresql", "postgres", "postgresql+psycopg"), f"{where}: {url}"
    assert u.hostname in line, f"{where}: {url} names no service"
    pg = line[u.hostname]
    assert str(pg.spec.get("image", "")).startswith("postgres:"), f"{where}: {u.hostname} is not PostgreSQL"
    assert (u.port or POSTGRES_PORT) in pg.listens, f"{where}: {url} is not the port {u.hostname} listens on"
    assert u.path.lstrip("/") == pg.env["POSTGRES_DB"], where
    assert u.username != pg.env["POSTGRES_USER"], f"{where}: logs in as the superuser {u.username}"
    assert u.username == role, f"{where}: logs in as {u.username}, its role is {role}"
    assert u.password is None, f"{where}: keep the password out of the URL (PGPASSWORD)"
    assert "PGPASSWORD" in user.env, f"{where}: {user.name} has no PGPASSWORD for {url}"
    var = {ROLE_PREFIX + "owner": "NTARS_OWNER_DB_PASSWORD", ROLE_PREFIX + "dashboard": "NTARS_DASHBOARD_DB_PASSWORD"}
    expected = var.get(role) or next(password_var(s) for s in pg.env["NTARS_STATIONS"].split() if role_of(s) == role)
    assert user.env["PGPASSWORD"] == pg.env[expected] == COMPOSE_ENV[expected], \
        f"{where}: {user.name}'s PGPASSWORD is not {role}'s password ${expected}"
    deps = user.spec.get("depends_on") or {}
    assert u.hostname in deps or any(u.hostname in (line[d].spec.get("depends_on") or {}) for d in deps), \
        f"{user.name} does not wait for {u.hostname}"


def test_the_dashboard(line):
    dash = line["dashboard"]
    assert dash.args is not None and dash.args.command == "web"
    assert dash.listens == {8080: "0.0.0.0"}
    # behind the TLS proxy: Secure cookies and HSTS; X-Forwarded-For believed from the proxy's address only, and
    # the proxy is on that one network, so its requests come from that address
    assert dash.args.https and not dash.args.tls_cert
    proxy = line["proxy"]
    nets = proxy.spec["networks"]
    assert isinstance(nets, dict) and len(nets) == 1, "the proxy is on exactly one network"
    (net, how), = nets.items()
    assert dash.args.trusted_proxy == [how["ipv4_address"]] and net in dash.networks()
    import ipaddress

    subnet = load_compose()["networks"][net]["ipam"]["config"][0]["subnet"]
    assert ipaddress.ip_address(how["ipv4_address"]) in ipaddress.ip_network(subnet)
    check_postgres_url(dash.args.db, line, dash, "dashboard --db", ROLE_PREFIX + "dashboard")
    for root in dash.args.recordings:
        m = dash.mount_for(root)
        assert m is not None and not m.bind, f"dashboard --recordings {root}: not on a mounted volume"


def test_station_configs_load_and_point_at_the_line(line, stations):
    assert {s.name for s in stations} == {"station-a", "station-b"}
    assert len({s.config.station.name for s in stations}) == len(stations), "two stations with one name"
    dash = line["dashboard"]
    for svc in stations:
        cfg, where = svc.config, f"{svc.name} ({svc.args.config})"
        assert len(cfg.bay) == 2 and all(b.sim is not None for b in cfg.bay), f"{where}: two simulated bays"
        check_postgres_url(cfg.station.central, line, svc, f"{where} central", role_of(cfg.station.name))
        assert not cfg.station.allow_privileged_db, f"{where}: a line never allows a privileged database login"
        assert cfg.station.db is None or not cfg.station.db.startswith("postgres"), f"{where}: db is its own SQLite"
        # the dashboard: through the TLS proxy (listening on that port on all interfaces, waited for), its
        # certificate checked against the CA that tls-export writes into a volume the station mounts
        u = urlsplit(cfg.dashboard.url)
        assert u.scheme == "https" and u.hostname == "proxy", f"{where}: {cfg.dashboard.url} is not the TLS proxy"
        ca = str(cfg.dashboard.ca_bundle)
        m = svc.mount_for(ca)
        assert m is not None and not m.bind and m.read_only, f"{where}: ca_bundle {ca} is not on a read-only volume"
        export = line["tls-export"]
        em = next((x for x in export.mounts if x.source == m.source and not x.read_only), None)
        assert em is not None and PurePosixPath(ca).relative_to(m.target) == PurePosixPath("ca.crt"), \
            f"tls-export does not write {ca}"
        assert svc.spec["depends_on"]["tls-export"]["condition"] == "service_completed_successfully"
        assert set(svc.networks()) & set(line["proxy"].networks()), f"{svc.name} shares no network with the proxy"
        assert u.hostname in line, f"{where}: dashboard url {cfg.dashboard.url} names no service"
        target = line[u.hostname]
        port = u.port or (443 if u.scheme == "https" else 80)
        assert target.listens.get(port) == "0.0.0.0", f"{where}: {cfg.dashboard.url}, {u.hostname} listens on " \
                                                      f"{target.listens}"
        assert u.hostname in svc.spec.get("depends_on", {}), f"{svc.name} does not wait for {u.hostname}"
        # the token: a file the init service writes into a volume the station mounts
        assert cfg.dashboard.token is None, f"{where}: no token in the config file"
        tok = str(cfg.dashboard.token_file)
        m = svc.mount_for(tok)
        assert m is not None and not m.bind, f"{where}: token_file {tok} is not on a volume"
        init = line["init"]
        im = next((x for x in init.mounts if x.source == m.source and not x.read_only), None)
        assert im is not None, f"init does not write the volume {m.source}"
        assert PurePosixPath(im.target) / PurePosixPath(tok).relative_to(m.target).parent \
            == PurePosixPath(init.env["NTARS_TOKEN_DIR"]), f"init writes the tokens elsewhere than {tok}"
        assert PurePosixPath(tok).name in init.env["NTARS_STATIONS"].split(), f"init makes no token for {svc.name}"
        assert "init" in svc.spec.get("depends_on", {})
        # data: on a writable volume the dashboard mounts at the same path and serves recordings from
        data = str(cfg.station.data_dir)
        m = svc.mount_for(data)
        assert m is not None and not m.bind and not m.read_only, f"{where}: data_dir {data} is not on a volume"
        dm = dash.mount_for(data)
        assert dm is not None and dm.source == m.source and dm.target == m.target, \
            f"the dashboard does not see {svc.name}'s recordings at {data}"
        assert any(data == r or data.startswith(r.rstrip("/") + "/") for r in dash.args.recordings), \
            f"the dashboard does not serve recordings from {data}"
        # the recipe is in the image
        recipe = svc.project_path(str(cfg.station.recipe))
        assert recipe is not None and recipe.is_file(), f"{where}: recipe {cfg.station.recipe} is not in the image"
        tomllib.loads(recipe.read_text())
        # SIGKILL only after the cycle in hand had its grace
        assert duration_s(svc.spec.get("stop_grace_period", "10s")) > cfg.station.shutdown_grace_s, \
            f"{svc.name}: stop_grace_period must exceed shutdown_grace_s"


def duration_s(text: str) -> float:
    total, pos = 0.0, 0
    for m in re.finditer(r"(\d+(?:\.\d+)?)(ms|us|h|m|s)", str(text)):
        assert m.start() == pos, text
        total += float(m.group(1)) * {"h": 3600, "m": 60, "s": 1, "ms": 1e-3, "us": 1e-6}[m.group(2)]
        pos = m.end()
    assert pos == len(str(text)) and pos, text
    return total


def test_init_script_commands_parse(line, parser):
    init = line["init"]
    entry = init.spec["entrypoint"]
    script = next(a for a in entry if a.endswith(".sh"))
    path = init.project_path(script)
    assert path is not None and path.is_file(), f"init: {script} is not mounted from the project"
    env = init.env
    commands = station_commands(path.read_text(), env)
    verbs = set()
    for text, args in commands:
        ns = parse(parser, args, f"{path.name}: {text}")
        assert ns.command == "users"
        check_postgres_url(ns.db, line, init, f"{path.name}: {text}", ROLE_PREFIX + "dashboard")
        verbs.add(ns.users_cmd)
        if ns.users_cmd == "add":
            assert ns.role == "station" and ns.station, f"{path.name}: a station's account has the station role"
    assert {"create-admin", "add", "token", "list"} <= verbs
    assert "--password-stdin" in path.read_text()
    assert env["NTARS_ADMIN_PASSWORD"] == COMPOSE_ENV["NTARS_ADMIN_PASSWORD"], "the admin password from the env"


def test_database_roles_are_made_migrated_and_used(line, stations, parser):
    pg = line["postgres"]
    # the roles: made by deploy/db-roles.sh at the database's first start, for every station of the line
    roles_script = pg.project_path("/docker-entrypoint-initdb.d/10-ntars-roles.sh")
    assert roles_script is not None and roles_script.is_file() and roles_script.name == "db-roles.sh"
    names = pg.env["NTARS_STATIONS"].split()
    assert sorted(names) == sorted(s.config.station.name for s in stations)
    for name in names:
        assert password_var(name) in pg.env, f"postgres: db-roles.sh needs ${password_var(name)}"
    assert {"NTARS_OWNER_DB_PASSWORD", "NTARS_DASHBOARD_DB_PASSWORD"} <= set(pg.env)
    text = roles_script.read_text()
    for attr in ("NOSUPERUSER", "NOCREATEROLE", "NOCREATEDB", "NOBYPASSRLS", "REVOKE CREATE ON SCHEMA public"):
        assert attr in text, f"db-roles.sh does not say {attr}"
    # the owner migrates and grants, before the dashboard starts
    mig = line["migrate"]
    script = mig.project_path(next(a for a in mig.spec["entrypoint"] if a.endswith(".sh")))
    assert script is not None and script.is_file()
    assert mig.env["NTARS_STATIONS"] == pg.env["NTARS_STATIONS"] == line["init"].env["NTARS_STATIONS"]
    verbs = set()
    for text_line, args in station_commands(script.read_text(), mig.env):
        ns = parse(parser, args, f"{script.name}: {text_line}")
        assert ns.command == "records", text_line
        check_postgres_url(ns.db, line, mig, f"{script.name}: {text_line}", ROLE_PREFIX + "owner")
        verbs.add(ns.records_cmd)
    assert verbs == {"migrate", "grant"}
    assert "--dashboard \"${NTARS_ROLE_PREFIX}dashboard\"" in script.read_text()
    assert "--station" in script.read_text()
    assert line["dashboard"].spec["depends_on"]["migrate"]["condition"] == "service_completed_successfully"
    # nobody but postgres itself holds the superuser's password
    for svc in line.values():
        if svc.name != "postgres":
            assert COMPOSE_ENV["NTARS_PG_SUPERUSER_PASSWORD"] not in svc.env.values(), svc.name


def test_the_tls_proxy(line):
    proxy, export = line["proxy"], line["tls-export"]
    assert proxy.project_path("/etc/caddy/Caddyfile") == CADDYFILE  # where caddy:2 reads it
    # it forwards to the dashboard's port, and serves the name the stations use
    upstream = caddy_default("NTARS_DASHBOARD_UPSTREAM", proxy.env)
    host, _, port = upstream.partition(":")
    assert host == "dashboard" and int(port) in line["dashboard"].listens
    assert re.search(r"^\{\$NTARS_DASHBOARD_HOST:localhost\}, proxy \{", CADDYFILE.read_text(), re.M)
    assert proxy.spec["depends_on"]["dashboard"]["condition"] == "service_healthy"
    # the internal CA's keys are in the proxy's volume only; tls-export reads it and writes the certificate
    data = next(m for m in proxy.mounts if m.target == "/data")
    assert [s.name for s in line.values() if any(m.source == data.source for m in s.mounts)] == \
        ["proxy", "tls-export"]
    assert next(m for m in export.mounts if m.source == data.source).read_only
    script = export.project_path(next(a for a in export.spec["entrypoint"] if a.endswith(".sh")))
    assert script is not None and script.is_file()
    text = script.read_text()
    assert f"{data.target}/caddy/pki/authorities/local/root.crt" in text and "/etc/caddy/certs/ca.crt" in text
    assert proxy.project_path("/etc/caddy/certs/ca.crt") == ROOT / "deploy" / "tls" / "ca.crt"
    assert export.env["NTARS_TLS"] == proxy.env["NTARS_TLS"] == "internal"
    assert export.spec["depends_on"]["proxy"]["condition"] == "service_healthy"


def test_caddy_accepts_the_caddyfile(line, tmp_path):
    require_tool("caddy", "caddy")
    env = {**os.environ, **line["proxy"].env, "XDG_DATA_HOME": str(tmp_path), "XDG_CONFIG_HOME": str(tmp_path)}
    r = subprocess.run(["caddy", "validate", "--config", str(CADDYFILE), "--adapter", "caddyfile"], env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "Valid configuration" in r.stdout + r.stderr, r.stdout + r.stderr


def test_docker_compose_accepts_the_file():
    require_tool("docker-compose", "docker-compose")
    r = subprocess.run(["docker-compose", "-f", str(COMPOSE), "config", "-q"], env={**os.environ, **COMPOSE_ENV},
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr


# ---- Dockerfile ------------------------------------------------------------------------------------------

def test_dockerfile():
    ins = dockerfile_instructions()
    assert ins[0].cmd == "FROM" and ins[0].args.startswith("python:3.11-slim"), ins[0]
    patterns = dockerignore_patterns()
    for i in ins:
        if i.cmd in ("COPY", "ADD"):
            words = [w for w in exec_form(i.args) if not w.startswith("--")]
            for src in words[:-1]:
                assert (ROOT / src).exists(), f"Dockerfile:{i.line}: COPY {src}: no such file"
                assert not ignored(src, patterns), f"Dockerfile:{i.line}: COPY {src} is excluded by .dockerignore"
    for needed in (".venv", "var", ".git"):
        assert ignored(needed, patterns), f".dockerignore should exclude {needed}"
    users = [i.args for i in ins if i.cmd == "USER"]
    assert users and users[-1].split(":")[0] not in ("root", "0"), "the image must run as a non-root user"
    entry = [i for i in ins if i.cmd == "ENTRYPOINT"]
    assert entry and exec_form(entry[-1].args) == ["station"]
    assert "station" in PYPROJECT["project"]["scripts"]
    runs = " ".join(i.args for i in ins if i.cmd == "RUN")
    assert re.search(r"pip install (--\S+ )*\.(\s|$)", runs), "the project itself must be pip-installed"
    assert re.search(r"pip install --require-hashes -r \S*lock\.txt", runs), "the dependencies come from the lock"
    assert "requirements/lock.txt" in " ".join(i.args for i in ins if i.cmd == "COPY")
    unpinned = [d for d in PYPROJECT["project"]["dependencies"] if "==" not in d]
    assert not unpinned, f"pyproject.toml dependencies not pinned: {unpinned}"
    # the wheel carries only .py files unless package data is declared: the dashboard's static files
    package_data = PYPROJECT.get("tool", {}).get("setuptools", {}).get("package-data", {})
    if not any("static" in p for p in package_data.get("web", [])):
        assert "web/static" in runs, "web/static is not in the wheel: the Dockerfile must install it"
    assert (ROOT / "web/static").is_dir()


# ---- systemd ---------------------------------------------------------------------------------------------

def systemd_units() -> dict[str, dict[str, str]]:
    units = {}
    for path in sorted(SYSTEMD.glob("*.service")):
        keys = {}
        for line in path.read_text().splitlines():
            if "=" in line and not line.lstrip().startswith(("#", ";", "[")):
                k, _, v = line.partition("=")
                keys[k.strip()] = v.strip()
        units[path.name] = keys
    return units


def test_systemd_units(parser):
    units = systemd_units()
    assert set(units) == {"ntars-station@.service", "ntars-web.service"}
    docs = DOCS.read_text()
    for name, keys in units.items():
        assert name in docs, f"docs/operations.md does not show {name}"
        exe, *args = shlex.split(keys["ExecStart"].replace("%i", "station-a"))
        assert exe.endswith("/bin/station") and exe.startswith("/"), exe
        ns = parse(parser, args, name)
        assert keys.get("User") not in (None, "root"), f"{name}: run as a user"
        if ns.command == "serve":
            assert ns.config.startswith("/etc/ntars/")
            cfg = load_config(ROOT / "deploy" / PurePosixPath(ns.config).relative_to("/etc/ntars"))
            assert keys["KillMode"] == "mixed", "SIGTERM to the service only, not to its analysis worker"
            assert keys.get("KillSignal", "SIGTERM") == "SIGTERM"
            assert duration_s(keys["TimeoutStopSec"] + ("s" if keys["TimeoutStopSec"].isdigit() else "")) > max(
                cfg.station.shutdown_grace_s, StationSection.model_fields["shutdown_grace_s"].default)
        else:
            # behind the TLS proxy on the same host: loopback only, Secure cookies and HSTS, the proxy trusted
            assert ns.command == "web" and ns.host == "127.0.0.1" and ns.https and ns.trusted_proxy == ["127.0.0.1"]


# ---- docs/operations.md ----------------------------------------------------------------------------------

SECTIONS: dict[str, type[BaseModel]] = {
    "station.toml": StationConfig, "[station]": StationSection, "[dashboard]": DashboardSection,
    "[queue]": QueueSection, "[[bay]]": BayConfig, "sim = { ... }": SimBayConfig,
}


def doc_tables() -> dict[str, dict[str, list[str]]]:
    """A `### ` heading naming KEY in backquotes -> {field: [type, default, meaning]} from the table under it."""
    tables, current = {}, None
    for line in DOCS.read_text().splitlines():
        h = re.match(r"^### `([^`]+)`", line)
        if line.startswith("#"):
            current = None
        if h:
            current = h.group(1) if h.group(1) in SECTIONS else None
            if current:
                assert current not in tables, f"two headings `{current}`"
                tables[current] = {}
            continue
        if current and line.startswith("| `"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            tables[current][cells[0].strip("`")] = cells[1:]
    return tables


def default_of(info):
    if info.default_factory is not None:
        return info.default_factory()
    return info.default


def test_docs_config_reference_names_every_field_with_its_default():
    tables = doc_tables()
    assert set(tables) == set(SECTIONS), f"missing reference tables: {set(SECTIONS) - set(tables)}"
    for key, model in SECTIONS.items():
        rows = tables[key]
        assert set(rows) == set(model.model_fields), f"{key}: documented {sorted(rows)}, " \
                                                     f"the model has {sorted(model.model_fields)}"
        for name, info in model.model_fields.items():
            typ, default, meaning = (rows[name] + ["", "", ""])[:3]
            assert typ and meaning, f"{key} {name}: type and meaning, please"
            cell = default.strip("`")
            if info.is_required():
                assert cell == "required", f"{key} {name} is required, the docs say {default}"
                continue
            value = default_of(info)
            if value is None:
                assert cell == "unset", f"{key} {name} defaults to unset, the docs say {default}"
            elif isinstance(value, BaseModel):
                assert cell == "defaults", f"{key} {name}: its section's defaults, the docs say {default}"
            else:
                documented = tomllib.loads(f"v = {cell}")["v"]
                expected = str(value) if isinstance(value, Path) else value
                assert documented == expected and isinstance(documented, bool) == isinstance(expected, bool), \
                    f"{key} {name}: the default is {expected!r}, the docs say {default}"


def test_docs_name_every_dashboard_option(parser):
    docs = DOCS.read_text()
    web = parser._subparsers._group_actions[0].choices["web"]
    for action in web._actions:
        for opt in action.option_strings:
            if opt.startswith("--") and opt != "--help":
                assert f"`{opt}" in docs, f"docs/operations.md does not describe station web {opt}"


def test_docs_station_commands_parse(parser):
    text = DOCS.read_text()
    blocks = re.findall(r"```(?:sh|bash|console|shell)\n(.*?)```", text, re.S)
    commands = [c for b in blocks for c in station_commands(b)]
    assert len(commands) >= 10
    seen = set()
    for line_text, args in commands:
        ns = parse(parser, args, f"docs/operations.md: {line_text}")
        seen.add(ns.command)
    assert {"serve", "web", "users", "records"} <= seen
    assert "--head-out" in text and "SCHEMA_HEAD" in text


def test_docs_show_the_systemd_units_as_they_are():
    docs = DOCS.read_text()
    blocks = re.findall(r"```ini\n(.*?)```", docs, re.S)
    for path in sorted(SYSTEMD.glob("*.service")):
        body = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        shown = [[ln for ln in b.splitlines() if ln.strip()] for b in blocks]
        assert body in shown, f"docs/operations.md does not show {path.name} as it is (comments aside)"
