# A calibration line: the central PostgreSQL, the dashboard, and two station services with two simulated bays
# each. docs/operations.md explains it; tests/test_deployment.py checks it statically (no Docker engine there).
#
#   export NTARS_PG_SUPERUSER_PASSWORD=... NTARS_OWNER_DB_PASSWORD=... NTARS_DASHBOARD_DB_PASSWORD=... \
#          NTARS_STATION_A_DB_PASSWORD=... NTARS_STATION_B_DB_PASSWORD=... NTARS_ADMIN_PASSWORD=...  # or in .env
#   docker compose up -d --build
#   open http://localhost:8080 and log in as admin
#
# Database roles (docs/operations.md, "Security model"): the image's superuser only makes the roles
# (deploy/db-roles.sh, at the database's first start); ntars_owner owns the tables and runs the migrations
# (`migrate`); the dashboard (ntars_dashboard) and each station (ntars_station_a, ntars_station_b) log in as
# roles that own nothing and may only INSERT and SELECT records. Each password reaches its program as PGPASSWORD
# (libpq reads it), never inside a URL or a config file.

x-station-image: &station-image
  build:
    context: .
    dockerfile: Dockerfile
  image: ntars-station:0.1.0
  init: true  # a real PID 1: signals are forwarded, the analysis worker's zombies reaped

x-stations: &stations "station-a station-b"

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
    # its role may not change the schema: `migrate` has brought it up to date
    command: ["web", "--db", "postgresql://ntars_dashboard@postgres:5432/records", "--host", "0.0.0.0",
              "--port", "8080", "--recordings", "/data/station-a", "--recordings", "/data/station-b"]
    environment:
      PGPASSWORD: ${NTARS_DASHBOARD_DB_PASSWORD:?set NTARS_DASHBOARD_DB_PASSWORD (see docs/operations.md)}
    ports:
      - "8080:8080"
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
      - line-data:/data
    depends_on:
      postgres:
        condition: service_healthy
      dashboard:
        condition: service_healthy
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
      - line-data:/data
    depends_on:
      postgres:
        condition: service_healthy
      dashboard:
        condition: service_healthy
      init:
        condition: service_completed_successfully

volumes:
  pgdata:      # the central records
  line-data:   # /data/<station>: each station's local SQLite, runs/ (MCAP) and in-flight journal
  tokens:      # the stations' API tokens, written by init
