#!/usr/bin/env bash
# Certificates for zenoh with TLS and mutual authentication (configs/zenoh/secure/).
#
#   scripts/zenoh_certs.sh [DIR]        # DIR defaults to configs/zenoh/secure/certs
#
# Makes, in DIR:
#   ca.pem, ca-key.pem                   the certificate authority that every side trusts
#   router.pem, router-key.pem           CN octscan-router, SAN DNS:localhost, IP:127.0.0.1
#                                        (+ the names in ZENOH_ROUTER_SANS, e.g.
#                                        "IP:192.168.10.2,DNS:ws01.lab"), server auth
#   service.pem, service-key.pem         CN octscan-service, client auth
#   bridge.pem, bridge-key.pem           CN octscan-bridge, client auth
#
# The router's access control (configs/zenoh/secure/router.json5) grants rights by the common
# name (CN) of the client certificate, so whoever holds ca-key.pem can mint any identity: keep
# it off the robot and the workstation once the certificates are made.
#
# Idempotent: a file that exists is kept (delete it to make it again); a certificate that the
# CA in DIR did not sign (the CA was made again) is made again. Private keys are EC P-256 in PKCS#8,
# mode 0600. Nothing here is meant to be committed: DIR is gitignored.
set -euo pipefail

OPENSSL=${OPENSSL:-openssl}
DAYS=${ZENOH_CERT_DAYS:-825}
DIR=${1:-configs/zenoh/secure/certs}
ROUTER_SANS="DNS:localhost,IP:127.0.0.1${ZENOH_ROUTER_SANS:+,$ZENOH_ROUTER_SANS}"

command -v "$OPENSSL" >/dev/null || { echo "zenoh_certs.sh: $OPENSSL not found" >&2; exit 1; }
mkdir -p "$DIR"
chmod 0700 "$DIR"
umask 077

made=0
note() { echo "zenoh_certs.sh: $*"; }

key() {  # key FILE: an EC P-256 private key, 0600
    local file=$1
    if [[ -f $file ]]; then
        note "kept $file"
        return
    fi
    "$OPENSSL" genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$file" 2>/dev/null
    chmod 0600 "$file"
    note "made $file"
    made=$((made + 1))
}

ca() {
    key "$DIR/ca-key.pem"
    if [[ -f $DIR/ca.pem ]]; then
        note "kept $DIR/ca.pem"
        return
    fi
    "$OPENSSL" req -x509 -new -key "$DIR/ca-key.pem" -sha256 -days "$DAYS" \
        -subj "/O=octscan/CN=octscan zenoh CA" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -addext "subjectKeyIdentifier=hash" \
        -out "$DIR/ca.pem"
    chmod 0644 "$DIR/ca.pem"
    note "made $DIR/ca.pem (CA 'octscan zenoh CA', $DAYS days)"
    made=$((made + 1))
}

leaf() {  # leaf NAME CN USAGE [SAN]: NAME.pem signed by the CA, NAME-key.pem
    local name=$1 cn=$2 usage=$3 san=${4:-}
    local crt=$DIR/$name.pem csr ext
    key "$DIR/$name-key.pem"
    if [[ -f $crt ]]; then
        if "$OPENSSL" verify -CAfile "$DIR/ca.pem" "$crt" >/dev/null 2>&1; then
            note "kept $crt"
            return
        fi
        note "$crt is not signed by $DIR/ca.pem (a new CA?): making it again"
    fi
    csr=$(mktemp) ext=$(mktemp)
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature"
        echo "extendedKeyUsage=$usage"
        echo "subjectKeyIdentifier=hash"
        echo "authorityKeyIdentifier=keyid,issuer"
        if [[ -n $san ]]; then echo "subjectAltName=$san"; fi
    } >"$ext"
    "$OPENSSL" req -new -key "$DIR/$name-key.pem" -subj "/O=octscan/CN=$cn" -out "$csr"
    "$OPENSSL" x509 -req -in "$csr" -CA "$DIR/ca.pem" -CAkey "$DIR/ca-key.pem" \
        -CAcreateserial -CAserial "$DIR/ca.srl" -days "$DAYS" -sha256 \
        -extfile "$ext" -out "$crt" 2>/dev/null
    rm -f "$csr" "$ext"
    chmod 0644 "$crt"
    note "made $crt (CN $cn${san:+, $san})"
    made=$((made + 1))
}

ca
leaf router octscan-router serverAuth "$ROUTER_SANS"
leaf service octscan-service clientAuth
leaf bridge octscan-bridge clientAuth
note "$made file(s) made in $DIR"
