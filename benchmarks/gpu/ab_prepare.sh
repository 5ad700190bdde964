#!/usr/bin/env bash
# Local, before a device call of gpu/ab.sh (the device's copy of the tree has no .git):
#   bash benchmarks/gpu/ab_prepare.sh REV "PATH ..." [ALT_PATCH]
# writes ab/<basename> of each PATH (from the repository's root) as at REV (ab.sh's "ref"
# run, REF="PATH ..."), and with ALT_PATCH (a patch of this tree's files) ab/alt/<basename>
# of each file it patches (ab.sh's "alt" run, ALT="those paths"). Prints the REF and ALT
# lines to pass to ab.sh.
set -euo pipefail
rev=$1 paths=$2 patch=${3:+$(realpath "$3")}
cd "$(dirname "$0")/../.."
rm -rf ab && mkdir -p ab
for f in $paths; do git show "$rev:$f" > "ab/$(basename "$f")"; done
echo "REF=\"$paths\""
if [ -n "$patch" ]; then
  mkdir -p ab/alt
  alt=$(grep '^+++ b/' "$patch" | sed 's|^+++ b/||')
  tmp=$(mktemp -d)
  for f in $alt; do mkdir -p "$tmp/$(dirname "$f")" && cp "$f" "$tmp/$f"; done
  (cd "$tmp" && git apply "$patch")  # outside a repository: plain patching
  for f in $alt; do cp "$tmp/$f" "ab/alt/$(basename "$f")"; done
  rm -rf "$tmp"
  echo "ALT=\"$(echo $alt)\""
fi
