#!/bin/bash
# The peer and taichi_sph timed in turn on the same machine, each case's whole first second
# (3D 101k WCSPH: 0.25 s), so that both see the same drift of the VM. Run from the
# taichi_sph checkout with its venv active; the peer as in README.md (/tmp/peer).
# WCSPH's dt is capped at taichi_sph's acoustic bound (the peer's CFL has no sound speed),
# PCISPH's and DFSPH's at 1 ms, taichi_sph's dt_max; everything else is the peer's default.
# The peer's wall sheet sits 2r from the first fluid row (SHEET_GAP, default 2); the
# re-timing with its fluid at rest (TIMING.md, last section) ran with SHEET_GAP=3.
here=$(cd "$(dirname "$0")" && pwd)
cp "$here/run_case.py" "$here/make_scenes.py" "$here/time.sh" /tmp/peer/
mkdir -p /tmp/peer/logs /tmp/peer/ours
ours() { python "$here/ours.py" /tmp/peer/ours/$1_$2_$4.json $3 $1 $2; }
peer() { /tmp/peer/time.sh "$@"; }
while read -r who a b c d e f; do
  if [ "$who" = ours ]; then ours "$a" "$b" "$c" "$d"; else peer "$a" "$b" "$c" "$d" "$e" "$f"; fi
done <<'LIST'
peer p_wc2d5k 2 0.005 0 1.0 8.2e-5
ours 2d_5k wcsph 1 a
peer p_pci2d5k 2 0.005 1 1.0 0.001
ours 2d_5k pcisph 1 a
peer p_df2d5k 2 0.005 4 1.0 0.001
ours 2d_5k wcsph 1 b
peer p_wc2d5k_b 2 0.005 0 1.0 8.2e-5
ours 2d_5k pcisph 1 b
peer p_pci2d5k_b 2 0.005 1 1.0 0.001
peer p_df3d21k 3 0.011 4 1.0 0.001
ours 3d_21k pcisph 1 a
peer p_pci3d21k 3 0.011 1 1.0 0.001
ours 3d_21k wcsph 1 a
peer p_wc3d21k 3 0.011 0 1.0 1.8e-4
ours 3d_21k pcisph 1 b
peer p_pci2d20k 2 0.0025 1 1.0 0.001
ours 2d_20k pcisph 1 a
peer p_wc2d20k 2 0.0025 0 1.0 4.1e-5
ours 2d_20k wcsph 1 a
peer p_pci3d101k 3 0.00665 1 1.0 0.001
ours 3d_101k pcisph 1 a
peer p_wc3d101k 3 0.00665 0 0.25 1.09e-4
ours 3d_101k wcsph 0.25 a
LIST
