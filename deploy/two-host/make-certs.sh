#!/usr/bin/env bash
# Make the TLS material of the two-host graph with openssl: a private CA, the robot router's server
# certificate and the operator router's client certificate (mutual TLS). All X.509 v3 (rustls, which
# Zenoh uses, rejects v1) with subjectAltNames (the operator router checks the robot router's name).
#
#   deploy/two-host/make-certs.sh [-o DIR] [-d DAYS] [SAN ...]
#
#   -o DIR   where to write them (default: deploy/two-host/certs)
#   -d DAYS  validity in days (default: 365)
#   SAN      extra names of the robot host the operator connects to, as openssl writes them:
#            DNS:robot.lab, IP:192.168.1.20 (DNS:localhost and IP:127.0.0.1 are always included)
#
# Writes: ca.pem ca.key (keep ca.key offline: whoever holds it can mint operator certificates),
#         robot-router.pem robot-router.key       (CN locoman-robot-router, serverAuth, the SANs),
#         operator-router.pem operator-router.key (CN locoman-operator, clientAuth; the robot router's
#                                                  access-control list matches this CN).
# An existing CA in DIR is reused (so re-running it only renews the leaf certificates).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
out="$here/certs"
days=365
while getopts "o:d:h" opt; do
  case "$opt" in
    o) out="$OPTARG" ;;
    d) days="$OPTARG" ;;
    *) sed -n '2,17p' "${BASH_SOURCE[0]}"; exit 2 ;;
  esac
done
shift $((OPTIND - 1))
command -v openssl >/dev/null || { echo "make-certs.sh: openssl not found (apt-get install openssl)" >&2; exit 1; }

sans="DNS:localhost,IP:127.0.0.1"
for s in "$@"; do
  case "$s" in
    DNS:*|IP:*) sans="$sans,$s" ;;
    *) echo "make-certs.sh: SAN '$s' must look like DNS:name or IP:address" >&2; exit 2 ;;
  esac
done

mkdir -p "$out"
umask 077
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

if [ ! -f "$out/ca.pem" ] || [ ! -f "$out/ca.key" ]; then
  key "$out/ca.key"
  cat > "$tmp/ca.ext" <<EXT
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
EXT
  openssl req -new -key "$out/ca.key" -subj "/O=locoman/CN=locoman-ca" -out "$tmp/ca.csr"
  openssl x509 -req -in "$tmp/ca.csr" -signkey "$out/ca.key" -days "$((days * 5))" -sha256 \
    -extfile "$tmp/ca.ext" -out "$out/ca.pem" 2>/dev/null
fi

# leaf NAME CN EKU SANS
leaf() {
  key "$out/$1.key"
  cat > "$tmp/$1.ext" <<EXT
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature, keyAgreement
extendedKeyUsage = $3
subjectAltName = $4
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid:always
EXT
  openssl req -new -key "$out/$1.key" -subj "/O=locoman/CN=$2" -out "$tmp/$1.csr"
  openssl x509 -req -in "$tmp/$1.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -set_serial "0x$(openssl rand -hex 16)" \
    -days "$days" -sha256 -extfile "$tmp/$1.ext" -out "$out/$1.pem" 2>/dev/null
  openssl verify -CAfile "$out/ca.pem" "$out/$1.pem" >/dev/null
}

leaf robot-router locoman-robot-router serverAuth "$sans"
leaf operator-router locoman-operator clientAuth "DNS:locoman-operator"
chmod 600 "$out"/*.key
chmod 644 "$out"/*.pem
echo "certificates in $out (robot router SANs: $sans)"
