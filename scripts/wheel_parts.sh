#!/usr/bin/env bash
# The file side of an offline bundle (scripts/offline_wheels.sh makes one, scripts/setup.sh --offline
# installs one): MANIFEST.sha256, the splitting of large files into parts for size-capped transfers,
# and on the other side the reassembly of the parts and the check of every sha256.
# Sourced by both scripts; runnable on its own too:
#   scripts/wheel_parts.sh split DIR MB   # write DIR/MANIFEST.sha256, split files over MB MiB
#   scripts/wheel_parts.sh join DIR       # reassemble the parts, check every sha256
# A split file NAME becomes NAME.part000, NAME.part001, ...; the manifest keeps the sha256 of each part
# and of NAME itself, so a corrupted part is named, and so is a reassembly that went wrong.

wp_die() { echo "error: $*" >&2; exit 2; }

wp_sha() { sha256sum -- "$1" | cut -d' ' -f1; }

# wp_split DIR MB: hash every file of DIR into DIR/MANIFEST.sha256, then split each file over MB MiB
# (MB empty or 0: no splitting).
wp_split() {
  local dir=$1 mb=${2:-0} f name
  local manifest=$dir/MANIFEST.sha256 tmp=$dir/.MANIFEST.sha256.tmp
  : >"$tmp"
  for f in "$dir"/*; do
    [ -f "$f" ] || continue
    name=${f##*/}
    [ "$name" = MANIFEST.sha256 ] && continue
    echo "$(wp_sha "$f")  $name" >>"$tmp"
    if [ "$mb" -gt 0 ] && [ "$(stat -c %s -- "$f")" -gt $((mb * 1024 * 1024)) ]; then
      split -b "${mb}M" -d -a 3 -- "$f" "$f.part"
      rm -- "$f"
      for p in "$f".part[0-9][0-9][0-9]; do echo "$(wp_sha "$p")  ${p##*/}" >>"$tmp"; done
    fi
  done
  LC_ALL=C sort -k2 "$tmp" >"$manifest"
  rm -- "$tmp"
}

# wp_join DIR: put every split file of DIR/MANIFEST.sha256 back together (parts in order), then check
# the sha256 of every file the manifest names; the first problem is one line on stderr and exit 2.
wp_join() {
  local dir=$1 sum name base p
  local manifest=$dir/MANIFEST.sha256
  [ -f "$manifest" ] || wp_die "$manifest not found (make the folder with scripts/offline_wheels.sh)"
  declare -A want=() split=()
  local -a names=()
  while read -r sum name; do
    [ -z "$sum$name" ] && continue
    # a line is a sha256 and a plain file name of DIR, nothing else
    [[ $sum =~ ^[0-9a-f]{64}$ && $name =~ ^[A-Za-z0-9][A-Za-z0-9._+-]*$ ]] \
      || wp_die "$manifest: malformed line '$sum $name'"
    want[$name]=$sum
    names+=("$name")
    [[ $name =~ ^(.+)\.part[0-9]{3}$ ]] && split[${BASH_REMATCH[1]}]=1
  done <"$manifest"
  for base in "${!split[@]}"; do
    [ -n "${want[$base]-}" ] || wp_die "$manifest lists parts of $base but not $base itself"
    # already put together on an earlier run
    [ -f "$dir/$base" ] && [ "$(wp_sha "$dir/$base")" = "${want[$base]}" ] && continue
    # the parts in order, 000, 001, ... (a gap shows up as a mismatch of the whole file below)
    local -a parts=()
    local i=0
    while name=$(printf '%s.part%03d' "$base" "$i") && [ -n "${want[$name]-}" ]; do
      p=$dir/$name
      [ -f "$p" ] || wp_die "missing part $p (listed in $manifest)"
      [ "$(wp_sha "$p")" = "${want[$name]}" ] || wp_die "sha256 mismatch: $p is not the part $manifest lists (corrupted transfer?)"
      parts+=("$p")
      i=$((i + 1))
    done
    [ ${#parts[@]} -gt 0 ] || wp_die "$manifest lists parts of $base but no $base.part000"
    cat -- "${parts[@]}" >"$dir/.$base.joining"
    mv -- "$dir/.$base.joining" "$dir/$base"
  done
  for name in "${names[@]}"; do
    [[ $name =~ \.part[0-9]{3}$ ]] && continue
    [ -f "$dir/$name" ] || wp_die "missing $dir/$name (listed in $manifest)"
    [ "$(wp_sha "$dir/$name")" = "${want[$name]}" ] || wp_die "sha256 mismatch: $dir/$name is not the file $manifest lists (corrupted transfer?)"
  done
}

if [ "${BASH_SOURCE[0]}" = "$0" ]; then
  set -euo pipefail
  case "${1-}" in
    split)
      [ $# -eq 3 ] && [ -d "$2" ] && [[ $3 =~ ^[0-9]+$ ]] || wp_die "usage: $0 split DIR MB (MB a whole number of MiB)"
      wp_split "$2" "$3" ;;
    join)
      [ $# -eq 2 ] && [ -d "$2" ] || wp_die "usage: $0 join DIR"
      wp_join "$2" ;;
    *) wp_die "unknown command '${1-}'; the choices: split DIR MB, join DIR" ;;
  esac
fi
