#!/bin/sh
# docker-compose.yml's one-shot `tls-export`: copies the CA certificate the stations verify the dashboard's
# certificate with into the volume they mount read-only. Only the certificate: the CA's key stays with the
# proxy. With Caddy's internal CA (NTARS_TLS=internal, the default) that is its root, which Caddy writes at its
# first start; with the operator's own certificate, deploy/tls/ca.crt.
set -eu
if [ "${NTARS_TLS:-internal}" = internal ]; then
    src=/data/caddy/pki/authorities/local/root.crt
else
    src=/etc/caddy/certs/ca.crt
fi
i=0
until [ -s "$src" ]; do
    i=$((i + 1))
    if [ "$i" -gt 60 ]; then
        echo "tls-export: no CA certificate at $src after 60 s" >&2
        exit 1
    fi
    sleep 1
done
cp "$src" /ca/ca.crt.new
chmod 0644 /ca/ca.crt.new
mv /ca/ca.crt.new /ca/ca.crt
echo "tls-export: the stations trust $src"
