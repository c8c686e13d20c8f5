#!/usr/bin/env bash
# Make a test certificate authority and one certificate per fesgate identity (mTLS).
#   scripts/make_certs.sh DIR [NAME ...]      default names: gateway bci eog console ergo replay
# Each certificate's CN is the identity the access-control policy names
# (examples/zenoh-acl.json5). The gateway's certificate also holds localhost / 127.0.0.1.
# For a clinic: use your own CA, keep ca-key.pem offline, one key per device, short lifetimes.
set -euo pipefail
dir=${1:?usage: make_certs.sh DIR [NAME ...]}
shift
names=("$@")
[ ${#names[@]} -gt 0 ] || names=(gateway bci eog console ergo replay)
mkdir -p "$dir"
cd "$dir"
days=${CERT_DAYS:-365}
if [ ! -f ca.pem ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout ca-key.pem \
    -out ca.pem -days "$days" -subj "/CN=fesgate test CA" 2>/dev/null
fi
for name in "${names[@]}"; do
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$name-key.pem" \
    -out "$name.csr" -subj "/CN=$name" 2>/dev/null
  printf 'subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n' > "$name.ext"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial \
    -out "$name.pem" -days "$days" -extfile "$name.ext" 2>/dev/null
  rm -f "$name.csr" "$name.ext"
done
echo "certificates for ${names[*]} in $dir"
