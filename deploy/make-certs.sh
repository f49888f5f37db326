#!/usr/bin/env bash
# Make the TLS material of one hmi-teleop deployment (README, "Across networks"):
# a private certificate authority (CA) and a router certificate signed by it.
#
#   deploy/make-certs.sh [-o DIR] [-d DAYS] [-n NAME] [-f] NAME_OR_IP [NAME_OR_IP ...]
#
# Every NAME_OR_IP is a host name or an IPv4/IPv6 address by which station and
# site reach the router; each becomes a subjectAltName of the router
# certificate (the first is also its common name). Zenoh's TLS and QUIC
# clients check the router's name against these (verify_name_on_connect), so
# list exactly what the clients put in their connect endpoints.
#
# Files written to DIR (default ./certs):
#   ca.pem       CA certificate: copy to the station and the site
#                (transport/link/tls/root_ca_certificate)
#   ca.key       CA private key: keep it off the router, offline if you can
#   router.pem   router certificate (transport/link/tls/listen_certificate)
#   router.key   router private key (transport/link/tls/listen_private_key), mode 600
#
# With -n NAME the router's files are NAME.pem and NAME.key and its common name
# is NAME: each of two linked routers (docs: README "Linked routers") gets its
# own certificate under the same CA, and the other router's access control
# recognises it by that name (access_control subjects, cert_common_names).
#
# An existing CA in DIR is reused, so running the script again with other names
# re-issues the router certificate under the same CA; the clients keep their
# ca.pem. An existing router certificate is kept unless -f is given.
# Keys are ECDSA P-256 in PKCS#8 PEM; signatures SHA-256.
set -euo pipefail

usage() {
    cat <<EOF
usage: $(basename "$0") [-o DIR] [-d DAYS] [-n NAME] [-f] NAME_OR_IP [NAME_OR_IP ...]

Make a CA (if DIR has none) and a router certificate for the router's host
names / IP addresses. Options:
  -o DIR   output directory (default: ./certs)
  -d DAYS  validity of the router certificate in days (default: 825; CA: 3650)
  -n NAME  name of this router: files NAME.pem / NAME.key, common name NAME
           (default: files router.pem / router.key, common name the first NAME_OR_IP)
  -f       overwrite an existing router certificate and key
  -h       show this help
EOF
}

die() { echo "make-certs: $*" >&2; exit 2; }

out=./certs
days=825
force=0
name=
while getopts ":o:d:n:fh" opt; do
    case $opt in
        o) out=$OPTARG ;;
        d) days=$OPTARG ;;
        n) name=$OPTARG ;;
        f) force=1 ;;
        h) usage; exit 0 ;;
        :) usage >&2; die "option -$OPTARG needs a value" ;;
        *) usage >&2; die "unknown option -$OPTARG" ;;
    esac
done
shift $((OPTIND - 1))
[ $# -ge 1 ] || { usage >&2; die "give at least one host name or IP address of the router"; }
[[ $days =~ ^[1-9][0-9]{0,4}$ ]] || die "-d: expected a number of days (1-99999), got '$days'"
[ -z "$name" ] || [[ $name =~ ^[A-Za-z0-9][A-Za-z0-9_-]{0,62}$ ]] \
    || die "-n: expected a name of letters, digits, '_' or '-' (at most 63), got '$name'"
command -v openssl >/dev/null || die "openssl not found"
base=${name:-router}
cn=${name:-$1}

# Each argument -> one subjectAltName entry.
sans=()
for name in "$@"; do
    if [[ $name =~ ^[0-9]{1,3}(\.[0-9]{1,3}){3}$ ]]; then
        IFS=. read -r a b c d <<<"$name"
        for octet in "$a" "$b" "$c" "$d"; do
            [ "$octet" -le 255 ] || die "'$name': not an IPv4 address"
        done
        sans+=("IP:$name")
    elif [[ $name == *:* ]]; then
        [[ $name =~ ^[0-9A-Fa-f:.]+$ ]] || die "'$name': not an IPv6 address"
        sans+=("IP:$name")
    elif [[ $name =~ ^[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$ ]]; then
        sans+=("DNS:$name")
    else
        die "'$name': not a host name or an IP address"
    fi
done
san_list=$(IFS=,; echo "${sans[*]}")

mkdir -p "$out"
cd "$out"
umask 077

if [ -f ca.pem ] && [ -f ca.key ]; then
    echo "make-certs: reusing the CA in $out/ca.pem" >&2
else
    [ ! -e ca.pem ] && [ ! -e ca.key ] || die "$out has only one of ca.pem / ca.key; remove it or restore the other"
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out ca.key 2>/dev/null
    openssl req -new -x509 -sha256 -days 3650 -key ca.key -out ca.pem \
        -subj "/O=hmi-teleop/CN=hmi-teleop deployment CA" \
        -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -addext "subjectKeyIdentifier=hash"
    chmod 644 ca.pem
    echo "make-certs: new CA in $out/ca.pem" >&2
fi

if [ -e "$base.pem" ] || [ -e "$base.key" ]; then
    [ "$force" = 1 ] || die "$out/$base.pem exists; use -f to replace it"
fi
ext=$(mktemp)
csr=$(mktemp)
trap 'rm -f "$ext" "$csr"' EXIT
cat >"$ext" <<EOF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=serverAuth
subjectAltName=$san_list
subjectKeyIdentifier=hash
authorityKeyIdentifier=keyid
EOF
openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$base.key" 2>/dev/null
openssl req -new -sha256 -key "$base.key" -out "$csr" -subj "/O=hmi-teleop/CN=$cn"
openssl x509 -req -sha256 -days "$days" -in "$csr" -CA ca.pem -CAkey ca.key \
    -CAcreateserial -extfile "$ext" -out "$base.pem" 2>/dev/null
chmod 644 "$base.pem"
chmod 600 "$base.key" ca.key
rm -f ca.srl
openssl verify -CAfile ca.pem "$base.pem" >/dev/null || die "the new router certificate does not verify against ca.pem"
echo "make-certs: router certificate (CN $cn) for $san_list in $out/$base.pem (valid $days days)" >&2
