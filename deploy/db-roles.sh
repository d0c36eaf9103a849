#!/bin/sh
# The line's PostgreSQL roles and database, made by a superuser (docs/operations.md, "Security model"):
#   ${P}owner       LOGIN, owns the database, its schema and (after `station records migrate`) every table
#   ${P}dashboard   LOGIN, owns nothing; `station records grant` gives it what the dashboard uses
#   ${P}<station>   LOGIN, one per station (station-a -> ntars_station_a), owns nothing; INSERT/SELECT on records
# None is a superuser or may create roles, databases or replication; PUBLIC may not create in the schema.
# docker-compose.yml mounts this into the postgres image's /docker-entrypoint-initdb.d (run at its first start);
# on a systemd line run it once as the superuser: sudo -u postgres env ... sh deploy/db-roles.sh
# Idempotent: existing roles get their attributes and passwords set again, nothing else changes.
# Environment: NTARS_STATIONS (names, space separated), NTARS_OWNER_DB_PASSWORD, NTARS_DASHBOARD_DB_PASSWORD,
# NTARS_<STATION>_DB_PASSWORD per station (station-a: NTARS_STATION_A_DB_PASSWORD); optional NTARS_DB_NAME
# (records), NTARS_ROLE_PREFIX (ntars_); psql's own PGHOST, PGUSER, ... for the server.
# Passwords reach psql through its environment (\getenv), never its command line.
set -eu

: "${NTARS_STATIONS:?}" "${NTARS_DB_NAME:=records}" "${NTARS_ROLE_PREFIX:=ntars_}"
export PGUSER="${PGUSER:-${POSTGRES_USER:-postgres}}"  # the image's superuser when run from initdb.d
export NTARS_OWNER_DB_PASSWORD="${NTARS_OWNER_DB_PASSWORD:?}"
export NTARS_DASHBOARD_DB_PASSWORD="${NTARS_DASHBOARD_DB_PASSWORD:?}"

sql() {
    psql -X -q -v ON_ERROR_STOP=1 "$@"
}

login_role() {  # name, the environment variable holding its password
    sql --dbname postgres -v name="$1" -v envname="$2" <<'SQL'
\getenv pw :envname
SELECT format('CREATE ROLE %I', :'name') WHERE NOT EXISTS (SELECT FROM pg_roles WHERE rolname = :'name') \gexec
SELECT format('ALTER ROLE %I LOGIN NOSUPERUSER NOCREATEDB NOCREATEROLE NOREPLICATION NOBYPASSRLS INHERIT '
              'PASSWORD %L', :'name', :'pw') \gexec
SQL
}

owner="${NTARS_ROLE_PREFIX}owner"
login_role "$owner" NTARS_OWNER_DB_PASSWORD
login_role "${NTARS_ROLE_PREFIX}dashboard" NTARS_DASHBOARD_DB_PASSWORD
for name in $NTARS_STATIONS; do
    var="NTARS_$(printf '%s' "$name" | tr 'a-z.-' 'A-Z__')_DB_PASSWORD"
    eval "pw=\${$var:-}"
    [ -n "$pw" ] || { echo "db-roles: set $var (the database password of station $name)" >&2; exit 1; }
    export "$var=$pw"
    login_role "${NTARS_ROLE_PREFIX}$(printf '%s' "$name" | tr -- '-.' '__')" "$var"
done

sql --dbname postgres -v db="$NTARS_DB_NAME" -v owner="$owner" <<'SQL'
SELECT format('CREATE DATABASE %I OWNER %I', :'db', :'owner')
 WHERE NOT EXISTS (SELECT FROM pg_database WHERE datname = :'db') \gexec
SELECT format('ALTER DATABASE %I OWNER TO %I', :'db', :'owner') \gexec
SQL
# the schema belongs to the owner, and no one else may create objects in it (a table of one's own would shadow
# nothing, but a function or a view could be made to run with another role's rights)
sql --dbname "$NTARS_DB_NAME" -v owner="$owner" <<'SQL'
SELECT format('ALTER SCHEMA public OWNER TO %I', :'owner') \gexec
REVOKE CREATE ON SCHEMA public FROM PUBLIC;
SQL
echo "db-roles: $owner owns $NTARS_DB_NAME; login roles ${NTARS_ROLE_PREFIX}dashboard and one per station are set"
