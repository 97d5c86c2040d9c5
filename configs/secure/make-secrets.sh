#!/bin/sh
# Make the secrets of configs/secure/: a certificate authority, the router's TLS certificate, a
# random password per zenoh identity (the router's users.txt and each role's client config), and a
# MAVLink 2 signing key per vessel. Nothing here is committed (.gitignore); run it once per
# deployment, keep ca-key.pem offline, and hand each role only its own file.
#
#   configs/secure/make-secrets.sh [DIR] [HOST ...]
#
# DIR defaults to configs/secure/secrets; the router's certificate names every HOST (default:
# localhost 127.0.0.1 zenohd), the names the clients connect to (tls/HOST:7447). Needs openssl.
set -eu

here=$(cd "$(dirname "$0")" && pwd)
dir=${1:-$here/secrets}
[ $# -gt 0 ] && shift
[ $# -gt 0 ] || set -- localhost 127.0.0.1 zenohd
mkdir -p "$dir"
chmod 700 "$dir"
umask 077

names=""
for host in "$@"; do
    case $host in
        *[!0-9.]*) names="${names:+$names,}DNS:$host" ;;
        *) names="${names:+$names,}IP:$host" ;;
    esac
done

openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 825 \
    -subj "/CN=auvloc deployment CA" -keyout "$dir/ca-key.pem" -out "$dir/ca.pem" 2>/dev/null
openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
    -subj "/CN=$1" -keyout "$dir/router-key.pem" -out "$dir/router.csr" 2>/dev/null
printf 'subjectAltName=%s\nextendedKeyUsage=serverAuth\n' "$names" > "$dir/router.ext"
openssl x509 -req -in "$dir/router.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca-key.pem" \
    -CAcreateserial -days 825 -extfile "$dir/router.ext" -out "$dir/router.pem" 2>/dev/null
rm -f "$dir/router.csr" "$dir/router.ext" "$dir/ca.srl"

# One zenoh identity per role; the router's access control (router.json5) grants each its keys.
: > "$dir/users.txt"
for role in planner operator sim tracker vessel; do
    password=$(openssl rand -hex 24)
    printf '%s:%s\n' "$role" "$password" >> "$dir/users.txt"
    cat > "$dir/$role.json5" <<JSON5
// zenoh client config of the "$role" identity (made by make-secrets.sh; secret).
{
  mode: "client",
  connect: { endpoints: ["tls/$1:7447"] },
  transport: {
    link: { tls: { root_ca_certificate: "ca.pem" } },
    auth: { usrpwd: { user: "$role", password: "$password" } },
  },
}
JSON5
done

for vessel in asv1 asv2 asv3; do
    openssl rand 32 > "$dir/$vessel.key"
done
echo "secrets written to $dir"
