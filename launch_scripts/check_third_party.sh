#!/usr/bin/env bash
# Checks that third_party/rustdds is the registry's RustDDS release, unchanged but for
# third_party/patches/rustdds/*.patch applied in name order: the .crate that cargo itself downloads
# (its checksum as crates.io publishes it, pinned below) is unpacked, the patches are applied, and
# the result must equal the folder byte for byte, file modes included. Any other difference fails.
#
#   launch_scripts/check_third_party.sh               # the check
#   launch_scripts/check_third_party.sh --unit-tests  # and RustDDS's own unit tests (the whole
#                                                     # library's), built from the folder
#
# Works on a fresh machine: where cargo's cache lacks the .crate (the [patch] means a normal build
# never downloads it), a throw-away package that depends on the release makes `cargo fetch` get it.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
crate=rustdds
version=0.15.1
# crates.io's checksum of rustdds-0.15.1.crate (the one Cargo.lock named before the [patch])
sha256=42683a88b9dc025d7d45771b88d20846443b4901ec4b045ca78b8dd316ab616f
vendored="$repo/third_party/$crate"
patches="$repo/third_party/patches/$crate"
unit_tests=0
case "${1:-}" in
  --unit-tests) unit_tests=1 ;;
  "") ;;
  *) echo "check_third_party.sh: unknown argument '$1' (expected --unit-tests)" >&2; exit 2 ;;
esac

fail() { echo "check_third_party.sh: $*" >&2; exit 1; }
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

cargo_home="${CARGO_HOME:-$HOME/.cargo}"
find_crate_file() {
  { find "$cargo_home/registry/cache" -maxdepth 2 -name "$crate-$version.crate" 2>/dev/null || true; } | head -n 1
}
crate_file="$(find_crate_file)"
if [ -z "$crate_file" ]; then
  echo "check_third_party.sh: $crate-$version.crate not in cargo's cache; fetching it with cargo" >&2
  mkdir -p "$work/fetch/src"
  printf '[package]\nname = "fetch-%s"\nversion = "0.0.0"\nedition = "2021"\n\n[dependencies]\n%s = "=%s"\n' \
    "$crate" "$crate" "$version" > "$work/fetch/Cargo.toml"
  : > "$work/fetch/src/lib.rs"
  # our lock file keeps the other packages at the versions already downloaded for the build
  cp "$repo/Cargo.lock" "$work/fetch/Cargo.lock"
  host="$(rustc -vV | sed -n 's/^host: //p')"
  (cd "$work/fetch" && cargo fetch --quiet --target "$host") || fail "cargo fetch of $crate $version failed"
  crate_file="$(find_crate_file)"
  [ -n "$crate_file" ] || fail "cargo fetch did not leave $crate-$version.crate in $cargo_home/registry/cache"
fi
got="$(sha256sum "$crate_file" | cut -d' ' -f1)"
[ "$got" = "$sha256" ] || fail "$crate_file has sha256 $got, not crates.io's $sha256"

mkdir "$work/release"
tar -xzf "$crate_file" -C "$work/release"
expected="$work/release/$crate-$version"
[ -d "$expected" ] || fail "$crate_file does not hold $crate-$version/"
shopt -s nullglob
applied=0
for p in "$patches"/*.patch; do
  # git apply: no fuzz, no offset tolerance beyond exact context, fails on a patch already applied
  (cd "$expected" && git apply --unsafe-paths -p1 "$p") || fail "$(basename "$p") does not apply to the release plus the patches before it"
  applied=$((applied + 1))
done
[ "$applied" -gt 0 ] || fail "no patches in $patches: then the folder and the [patch] lines should go"

if ! diff -r --no-dereference "$expected" "$vendored" > "$work/diff" 2>&1; then
  head -n 40 "$work/diff" >&2
  fail "third_party/$crate differs from the $version release plus $applied patch(es) (above)"
fi
modes() { (cd "$1" && find . -type f -perm -u+x | LC_ALL=C sort); }
if [ "$(modes "$expected")" != "$(modes "$vendored")" ]; then
  diff <(modes "$expected") <(modes "$vendored") >&2 || true
  fail "third_party/$crate: executable bits differ from the release"
fi
echo "check_third_party.sh: third_party/$crate = $crate $version (sha256 ${sha256:0:12}…) + $applied patch(es), byte for byte"

if [ "$unit_tests" = 1 ]; then
  # All of the library's unit tests (708, some seconds; those of the patched modules among them),
  # with the crate's own lock file and a target folder of its own, so nothing is written into the
  # vendored folder.
  cd "$vendored"
  CARGO_TARGET_DIR="$repo/target/third_party_$crate" cargo test --locked --lib
fi
