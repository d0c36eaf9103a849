# A calibration line: the central PostgreSQL, the dashboard, and two station services with two simulated bays
# each. docs/operations.md explains it; tests/test_deployment.py checks it statically (no Docker engine there).
#
#   export NTARS_PG_SUPERUSER_PASSWORD=... NTARS_OWNER_DB_PASSWORD=... NTARS_DASHBOARD_DB_PASSWORD=... \
#          NTARS_STATION_A_DB_PASSWORD=... NTARS_STATION_B_DB_PASSWORD=... NTARS_ADMIN_PASSWORD=...  # or in .env
#   docker compose up -d --build
#   open https://localhost and log in as admin (trust the line's CA first: docs/operations.md, "Transport")
#
# Database roles (docs/operations.md, "Security model"): the image's superuser only makes the roles
# (deploy/db-roles.sh, at the database's first start); ntars_owner owns the tables and runs the migrations
# (`migrate`); the dashboard (ntars_dashboard) and each station (ntars_station_a, ntars_station_b) log in as
# roles that own nothing and may only INSERT and SELECT records. Each password reaches its program as PGPASSWORD
# (libpq reads it), never inside a URL or a config file.
#
# Transport: only the TLS proxy (`proxy`, Caddy, deploy/Caddyfile) is published, on 443. The dashboard speaks
# plain HTTP on the inside network `front` only to the proxy (which it trusts for X-Forwarded-For, by its fixed
# address) and sets Secure cookies and HSTS; the stations reach it through the proxy as https://proxy and verify
# its certificate against the line's CA, which `tls-export` copies out of the proxy (the certificate only).

x-station-image: &station-image
  build:
    context: .
    dockerfile: Dockerfile
  image: ntars-station:0.1.0
  init: true  # a real PID 1: signals are forwarded, the analysis worker's zombies reaped

x-stations: &stations "station-a station-b"
x-proxy-address: &proxy-address 172.31.250.2  # on `front` below; change both if the subnet is taken

services:
  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: postgres
      POSTGRES_DB: records
      POSTGRES_PASSWORD: ${NTARS_PG_SUPERUSER_PASSWORD:?set NTARS_PG_SUPERUSER_PASSWORD (see docs/operations.md)}
      # read by deploy/db-roles.sh at the first start (an empty pgdata volume)
      NTARS_STATIONS: *stations
      NTARS_OWNER_DB_PASSWORD: ${NTARS_OWNER_DB_PASSWORD:?set NTARS_OWNER_DB_PASSWORD (see docs/operations.md)}
      NTARS_DASHBOARD_DB_PASSWORD: ${NTARS_DASHBOARD_DB_PASSWORD:?set NTARS_DASHBOARD_DB_PASSWORD (see docs/operations.md)}
      NTARS_STATION_A_DB_PASSWORD: ${NTARS_STATION_A_DB_PASSWORD:?set NTARS_STATION_A_DB_PASSWORD (see docs/operations.md)}
      NTARS_STATION_B_DB_PASSWORD: ${NTARS_STATION_B_DB_PASSWORD:?set NTARS_STATION_B_DB_PASSWORD (see docs/operations.md)}
    volumes:
      - pgdata:/var/lib/postgresql/data
      - ./deploy/db-roles.sh:/docker-entrypoint-initdb.d/10-ntars-roles.sh:ro
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -h 127.0.0.1 -U postgres -d records"]
      interval: 5s
      timeout: 5s
      retries: 20

  migrate:
    <<: *station-image
    # one-shot and idempotent, as the owner: the schema migrations, then each program role's privileges
    entrypoint: ["/bin/sh", "/opt/ntars/migrate.sh"]
    restart: "no"
    environment:
      PGPASSWORD: ${NTARS_OWNER_DB_PASSWORD:?set NTARS_OWNER_DB_PASSWORD (see docs/operations.md)}
      NTARS_DB: postgresql://ntars_owner@postgres:5432/records
      NTARS_STATIONS: *stations
    volumes:
      - ./deploy/migrate.sh:/opt/ntars/migrate.sh:ro
    depends_on:
      postgres:
        condition: service_healthy

  dashboard:
    <<: *station-image
    restart: unless-stopped
    # its role may not change the schema: `migrate` has brought it up to date. Reached over HTTPS through the
    # proxy only (nothing published): Secure cookies and HSTS, the proxy's X-Forwarded-For believed
    command: ["web", "--db", "postgresql://ntars_dashboard@postgres:5432/records", "--host", "0.0.0.0",
              "--port", "8080", "--recordings", "/data/station-a", "--recordings", "/data/station-b",
              "--https", "--trusted-proxy", *proxy-address]
    environment:
      PGPASSWORD: ${NTARS_DASHBOARD_DB_PASSWORD:?set NTARS_DASHBOARD_DB_PASSWORD (see docs/operations.md)}
    networks: [default, front]
    volumes:
      - line-data:/data:ro  # the stations' runs/ directories: MCAP downloads
    depends_on:
      postgres:
        condition: service_healthy
      migrate:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/healthz', timeout=4)"]
      interval: 5s
      timeout: 5s
      retries: 24
      start_period: 10s

  proxy:
    image: caddy:2
    restart: unless-stopped
    # TLS for the dashboard (deploy/Caddyfile): Caddy's internal CA by default, or the operator's own
    # certificate from deploy/tls/ (NTARS_TLS="/etc/caddy/certs/server.crt /etc/caddy/certs/server.key")
    environment:
      NTARS_DASHBOARD_HOST: ${NTARS_DASHBOARD_HOST:-localhost}
      NTARS_TLS: ${NTARS_TLS:-internal}
    ports:
      - "443:443"
    volumes:
      - ./deploy/Caddyfile:/etc/caddy/Caddyfile:ro
      - ./deploy/tls:/etc/caddy/certs:ro
      - caddy-data:/data  # the internal CA's keys and the certificates: this service's only
    networks:
      front:  # only here, so its requests to the dashboard come from the address the dashboard trusts
        ipv4_address: *proxy-address
    depends_on:
      dashboard:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:2019/config/"]
      interval: 5s
      timeout: 5s
      retries: 24

  tls-export:
    image: caddy:2
    # one-shot: the CA certificate the stations trust (never a key) into the volume they mount read-only
    entrypoint: ["/bin/sh", "/opt/ntars/tls-export.sh"]
    restart: "no"
    environment:
      NTARS_TLS: ${NTARS_TLS:-internal}
    volumes:
      - ./deploy/tls-export.sh:/opt/ntars/tls-export.sh:ro
      - ./deploy/tls:/etc/caddy/certs:ro
      - caddy-data:/data:ro
      - tls-ca:/ca
    network_mode: none
    depends_on:
      proxy:
        condition: service_healthy

  init:
    <<: *station-image
    # one-shot and idempotent: the first admin, the station accounts and their API token files (as the
    # dashboard's role: users and tokens are the dashboard's tables)
    entrypoint: ["/bin/sh", "/opt/ntars/init.sh"]
    restart: "no"
    environment:
      PGPASSWORD: ${NTARS_DASHBOARD_DB_PASSWORD:?set NTARS_DASHBOARD_DB_PASSWORD (see docs/operations.md)}
      NTARS_DB: postgresql://ntars_dashboard@postgres:5432/records
      NTARS_ADMIN_USER: admin
      NTARS_ADMIN_PASSWORD: ${NTARS_ADMIN_PASSWORD:?set NTARS_ADMIN_PASSWORD (see docs/operations.md)}
      NTARS_STATIONS: *stations
      NTARS_TOKEN_DIR: /var/lib/ntars/tokens
    volumes:
      - ./deploy/init.sh:/opt/ntars/init.sh:ro
      - tokens:/var/lib/ntars/tokens
    depends_on:
      dashboard:
        condition: service_healthy  # the dashboard has migrated the schema

  station-a:
    <<: *station-image
    restart: unless-stopped
    command: ["serve", "--config", "/etc/ntars/station-a.toml"]
    environment:  # its own role (ntars_station_a, the config's central URL)
      PGPASSWORD: ${NTARS_STATION_A_DB_PASSWORD:?set NTARS_STATION_A_DB_PASSWORD (see docs/operations.md)}
    stop_grace_period: 330s  # > shutdown_grace_s: the cycle in hand finishes before Docker sends SIGKILL
    volumes:
      - ./deploy/station-a.toml:/etc/ntars/station-a.toml:ro
      - tokens:/var/lib/ntars/tokens:ro
      - tls-ca:/etc/ntars/tls:ro
      - line-data:/data
    networks: [default, front]  # the database; the proxy
    depends_on:
      postgres:
        condition: service_healthy
      proxy:
        condition: service_healthy
      tls-export:
        condition: service_completed_successfully
      init:
        condition: service_completed_successfully

  station-b:
    <<: *station-image
    restart: unless-stopped
    command: ["serve", "--config", "/etc/ntars/station-b.toml"]
    environment:
      PGPASSWORD: ${NTARS_STATION_B_DB_PASSWORD:?set NTARS_STATION_B_DB_PASSWORD (see docs/operations.md)}
    stop_grace_period: 330s
    volumes:
      - ./deploy/station-b.toml:/etc/ntars/station-b.toml:ro
      - tokens:/var/lib/ntars/tokens:ro
      - tls-ca:/etc/ntars/tls:ro
      - line-data:/data
    networks: [default, front]  # the database; the proxy
    depends_on:
      postgres:
        condition: service_healthy
      proxy:
        condition: service_healthy
      tls-export:
        condition: service_completed_successfully
      init:
        condition: service_completed_successfully

volumes:
  pgdata:      # the central records
  line-data:   # /data/<station>: each station's local SQLite, runs/ (MCAP) and in-flight journal
  tokens:      # the stations' API tokens, written by init
  caddy-data:  # the proxy's internal CA and certificates
  tls-ca:      # the CA certificate stations verify the dashboard with, written by tls-export

networks:
  default:
  front:  # the proxy, the dashboard, the stations' way to the proxy
    ipam:
      config:
        - subnet: 172.31.250.0/24
