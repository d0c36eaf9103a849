#!/bin/sh
# One-shot, as the owner role (docker-compose.yml's `migrate`, or by hand on a systemd line before the services
# start): bring the central schema up to date, then give the dashboard's and each station's login role exactly
# their privileges again (a migration's new tables start with none). Idempotent.
# Environment: NTARS_DB (the central PostgreSQL URL with the owner role; its password in PGPASSWORD),
# NTARS_STATIONS (names, space separated), optional NTARS_ROLE_PREFIX (ntars_), as deploy/db-roles.sh.
set -eu

: "${NTARS_DB:?}" "${NTARS_STATIONS:?}" "${NTARS_ROLE_PREFIX:=ntars_}"
station records --db "$NTARS_DB" migrate
station records --db "$NTARS_DB" grant --dashboard "${NTARS_ROLE_PREFIX}dashboard"
for name in $NTARS_STATIONS; do
    # the role may write this station's runs only (the database checks runs.station against the login)
    station records --db "$NTARS_DB" grant --station "${NTARS_ROLE_PREFIX}$(printf '%s' "$name" | tr -- '-.' '__')=$name"
done
