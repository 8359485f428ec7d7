#!/usr/bin/env bash
# Certificates for a TLS-secured hdsac network (docs/SECURITY.md): a CA, and for each identity
# a key and a certificate signed by that CA whose common name is the identity.
#
#   scripts/make-certs.sh [-o DIR] [--host NAME_OR_IP]... [IDENTITY[@HOST,HOST...]]...
#
# IDENTITY defaults to: learner vehicle-sim-0 human-sim-0 recorder intruder (intruder is for
# trying out the access control: a valid certificate whose name the ACL does not allow). DIR
# defaults to certs/. An existing DIR/ca.pem + DIR/ca.key is reused, so running the script
# again with a new name adds an identity to the same network; existing identity files are
# never overwritten.
#
# Every certificate is valid as TLS server and client (an hdsac node both listens and
# connects) and names, as subject alternative names, the identity, localhost, 127.0.0.1, the
# hosts after its @ and every --host (added to all). A node that connects checks that the
# listener's certificate names the host it dialled, so give each listening identity the
# names or addresses its peers use: `vehicle-sim-0@vehicle1.lan,10.0.0.5`.
#
# Keys are ECDSA P-256, certificates valid for DAYS (env, default 365), the CA for 10 years.
# The CA key (DIR/ca.key) signs identities: keep it off the vehicles.
set -euo pipefail

out=certs
hosts=()
names=()
while [ $# -gt 0 ]; do
  case "$1" in
    -o) out="$2"; shift 2 ;;
    --host) hosts+=("$2"); shift 2 ;;
    -h|--help) sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) echo "make-certs.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
    *) names+=("$1"); shift ;;
  esac
done
[ ${#names[@]} -gt 0 ] || names=(learner vehicle-sim-0 human-sim-0 recorder intruder)
days="${DAYS:-365}"

command -v openssl >/dev/null || { echo "make-certs.sh: openssl not found" >&2; exit 1; }
mkdir -p "$out"
umask 077

if [ ! -f "$out/ca.pem" ] || [ ! -f "$out/ca.key" ]; then
  openssl req -x509 -new -nodes -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 \
    -keyout "$out/ca.key" -out "$out/ca.pem" -days 3650 -subj "/CN=hdsac CA" \
    -addext "basicConstraints=critical,CA:TRUE" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
  echo "CA: $out/ca.pem (key $out/ca.key)"
fi

for spec in "${names[@]}"; do
  name="${spec%%@*}"
  own_hosts=()
  if [[ "$spec" == *@* ]]; then IFS=, read -r -a own_hosts <<< "${spec#*@}"; fi
  if ! [[ "$name" =~ ^[A-Za-z0-9._-]+$ ]]; then
    echo "make-certs.sh: identity '$name' must be [A-Za-z0-9._-]" >&2; exit 2
  fi
  if [ -e "$out/$name.pem" ] || [ -e "$out/$name.key" ]; then
    echo "$name: $out/$name.pem exists, kept"
    continue
  fi
  san="DNS:$name,DNS:localhost,IP:127.0.0.1"
  for h in "${own_hosts[@]}" "${hosts[@]}"; do
    [ -n "$h" ] || continue
    if [[ "$h" =~ ^[0-9.]+$ || "$h" == *:* ]]; then san="$san,IP:$h"; else san="$san,DNS:$h"; fi
  done
  ext="$(mktemp)"
  printf '%s\n' "basicConstraints=critical,CA:FALSE" \
    "keyUsage=critical,digitalSignature" \
    "extendedKeyUsage=serverAuth,clientAuth" \
    "subjectAltName=$san" > "$ext"
  openssl req -new -nodes -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 \
    -keyout "$out/$name.key" -out "$out/$name.csr" -subj "/CN=$name" 2>/dev/null
  openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
    -CAcreateserial -out "$out/$name.pem" -days "$days" -extfile "$ext" 2>/dev/null
  rm -f "$out/$name.csr" "$ext"
  echo "$name: $out/$name.pem (key $out/$name.key; names $san)"
done
