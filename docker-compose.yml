# A calibration line: the central PostgreSQL, the dashboard, and two station services with two simulated bays
# each. docs/operations.md explains it; tests/test_deployment.py checks it statically (no Docker engine there).
#
#   export NTARS_DB_PASSWORD=...  NTARS_ADMIN_PASSWORD=...    # or put them in .env next to this file
#   docker compose up -d --build
#   open http://localhost:8080 and log in as admin
#
# The database password reaches the programs as PGPASSWORD (libpq reads it), never inside a URL or a config file.

x-station-image: &station-image
  build:
    context: .
    dockerfile: Dockerfile
  image: ntars-station:0.1.0
  init: true  # a real PID 1: signals are forwarded, the analysis worker's zombies reaped

x-db-env: &db-env
  PGPASSWORD: ${NTARS_DB_PASSWORD:?set NTARS_DB_PASSWORD (see docs/operations.md)}

services:
  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: ntars
      POSTGRES_DB: records
      POSTGRES_PASSWORD: ${NTARS_DB_PASSWORD:?set NTARS_DB_PASSWORD (see docs/operations.md)}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -h 127.0.0.1 -U ntars -d records"]
      interval: 5s
      timeout: 5s
      retries: 20

  dashboard:
    <<: *station-image
    restart: unless-stopped
    # opening the records store runs the schema migrations, so the dashboard upgrades the central schema
    command: ["web", "--db", "postgresql://ntars@postgres:5432/records", "--host", "0.0.0.0", "--port", "8080",
              "--recordings", "/data/station-a", "--recordings", "/data/station-b"]
    environment:
      <<: *db-env
    ports:
      - "8080:8080"
    volumes:
      - line-data:/data:ro  # the stations' runs/ directories: MCAP downloads
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/healthz', timeout=4)"]
      interval: 5s
      timeout: 5s
      retries: 24
      start_period: 10s

  init:
    <<: *station-image
    # one-shot and idempotent: the first admin, the station accounts and their API token files
    entrypoint: ["/bin/sh", "/opt/ntars/init.sh"]
    restart: "no"
    environment:
      <<: *db-env
      NTARS_DB: postgresql://ntars@postgres:5432/records
      NTARS_ADMIN_USER: admin
      NTARS_ADMIN_PASSWORD: ${NTARS_ADMIN_PASSWORD:?set NTARS_ADMIN_PASSWORD (see docs/operations.md)}
      NTARS_STATIONS: station-a station-b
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
    environment:
      <<: *db-env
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
      <<: *db-env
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
