#!/usr/bin/env bash
# Run every demo and convergence study at its default resolution, serially,
# and regenerate the README gallery (docs/gallery/*.png, downscaled to at most
# 800 px wide).  Outputs (pictures, ParaView .vtu files, tables) go to
# demos/output/ (or $QCFEM_DEMO_OUTPUT), one log per script in its logs/ folder
# with the wall time.  Usage:
#
#   bash tools/run-demos.sh                 # everything (about 20-30 minutes)
#   bash tools/run-demos.sh demo_cylinder   # only the scripts whose names contain these words
#   QCFEM_DEMO_FAST=1 bash tools/run-demos.sh   # quick mode (the test suite's sizes)
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
py=${QCFEM_PYTHON_BIN:-.venv/bin/python}
out=${QCFEM_DEMO_OUTPUT:-demos/output}
export QCFEM_DEMO_OUTPUT=$out PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}"
mkdir -p "$out/logs"
scripts=(demos/demo_*.py demos/convergence_*.py)
status=0
for script in "${scripts[@]}"; do
  name=$(basename "$script" .py)
  if [ "$#" -gt 0 ]; then
    keep=0
    for word in "$@"; do [[ "$name" == *"$word"* ]] && keep=1; done
    [ "$keep" -eq 1 ] || continue
  fi
  start=$(date +%s.%N)
  if "$py" "$script" >"$out/logs/$name.txt" 2>&1; then result=ok; else result=FAILED; status=1; fi
  seconds=$(echo "$(date +%s.%N) - $start" | bc)
  printf '%-32s %-7s %7.1f s\n' "$name" "$result" "$seconds" | tee -a "$out/logs/times.txt"
  echo "wall seconds: $seconds" >>"$out/logs/$name.txt"
done
# the gallery: the pictures the README shows, at most 800 px wide
"$py" - "$out" docs/gallery <<'PY'
import sys
from pathlib import Path

from PIL import Image

source, target = Path(sys.argv[1]), Path(sys.argv[2])
names = """
planar_fold_mu.png cylinder_mu.png cylinder_mu1.png face_mu.png torus_with_boundary_mu.png
intersection_mu.png intersection_mu12.png fertility_mu.png fertility_hist.png moai_mu.png
kitten_equiangular_mu.png kitten_valence_mu.png double_torus_mu.png double_torus_mu1.png
double_torus_hist.png history_1.png history_4.png convergence_lsqc.png
convergence_teichmuller_mu.png convergence_teichmuller_map.png
fig23_mu_abs.png fig23_mu_re.png fig24_mu_abs.png
""".split()
target.mkdir(parents=True, exist_ok=True)
for name in names:
    path = source / name
    if not path.exists():
        print(f"gallery: {name} not made (demo not run or failed)")
        continue
    image = Image.open(path).convert("RGB")
    if image.width > 800:
        image = image.resize((800, round(image.height * 800 / image.width)), Image.LANCZOS)
    image.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(target / name, optimize=True)
total = sum(p.stat().st_size for p in target.glob("*.png"))
print(f"gallery: {len(list(target.glob('*.png')))} pictures, {total / 1e6:.2f} MB in {target}")
PY
exit $status
