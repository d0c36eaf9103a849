#!/bin/sh
# One-shot line setup (docker-compose.yml's `init`, or by hand on a systemd line): the first admin, one
# station account per station (role station, bound to that station's name: its token reports only as it), and
# each station's API token in $NTARS_TOKEN_DIR/<station>.
# Idempotent: an existing admin, account or token file is left alone, so `docker compose up` may rerun it.
# Environment: NTARS_DB (the central PostgreSQL URL; the password in PGPASSWORD), NTARS_ADMIN_USER,
# NTARS_ADMIN_PASSWORD, NTARS_STATIONS (names, space separated), NTARS_TOKEN_DIR.
set -eu

: "${NTARS_DB:?}" "${NTARS_ADMIN_USER:=admin}" "${NTARS_STATIONS:?}" "${NTARS_TOKEN_DIR:?}"
umask 077
mkdir -p "$NTARS_TOKEN_DIR"
users=$(station users --db "$NTARS_DB" list | awk 'NR > 1 {print $1}')  # no word splitting in an assignment

has_user() {
    printf '%s\n' "$users" | grep -qx "$1"
}

if has_user "$NTARS_ADMIN_USER"; then
    echo "init: admin $NTARS_ADMIN_USER exists"
else
    : "${NTARS_ADMIN_PASSWORD:?set NTARS_ADMIN_PASSWORD for the first admin}"
    printf '%s\n' "$NTARS_ADMIN_PASSWORD" | station users --db "$NTARS_DB" create-admin "$NTARS_ADMIN_USER" --password-stdin
fi

for name in $NTARS_STATIONS; do
    if ! has_user "$name"; then
        # a station account has no password: it reports with its token, only as station $name
        station users --db "$NTARS_DB" add "$name" --role station --station "$name" > /dev/null
        echo "init: created the station account $name"
    fi
    file="$NTARS_TOKEN_DIR/$name"
    if [ -s "$file" ]; then
        echo "init: $file exists"
    else
        station users --db "$NTARS_DB" token "$name" --label "station service $name" > "$file.tmp"
        mv "$file.tmp" "$file"
        echo "init: wrote the API token of $name to $file"
    fi
done
