#!/usr/bin/env bash
# Reconstruct every sample pair of sample_slices/ at s = 1 and s = 0.5: a mesh, a JSON
# report and a picture each, and one line per run in a summary table.
#
#   bash docs/batch_example.sh [OUTPUT_FOLDER]      # from the repository root
#
# A failed run is listed in OUTPUT_FOLDER/failed.txt and the loop goes on; the script
# exits 1 at the end if any run failed.
set -euo pipefail

out=${1:-batch_out}
mkdir -p "$out"
: > "$out/failed.txt"
printf 'case\ts\tbodies\tvolume_mm3\titerations\n' > "$out/summary.tsv"

for bottom in sample_slices/*_bottom.png; do
    name=$(basename "$bottom" _bottom.png)
    top="sample_slices/${name}_top.png"
    for s in 1 0.5; do
        run="$out/${name}_s${s}"
        if fracrecon run "$bottom" "$top" --s "$s" -q --force \
            -o "$run.stl" --json "$run.json" --preview "$run.png"; then
            # one line of the summary from the JSON report
            python - "$run.json" "$name" "$s" >> "$out/summary.tsv" <<'PY'
import json, sys
report = json.load(open(sys.argv[1]))
result = report["results"][0]
iterations = sum(gap["iterations"] for gap in result["gaps"])
print(sys.argv[2], sys.argv[3], result["mesh"]["bodies"], round(result["mesh"]["volume"]),
      iterations, sep="\t")
PY
        else
            echo "$name s=$s (exit code $?)" >> "$out/failed.txt"
        fi
    done
done

column -t "$out/summary.tsv" 2>/dev/null || cat "$out/summary.tsv"
if [ -s "$out/failed.txt" ]; then
    echo "failed runs:" >&2
    cat "$out/failed.txt" >&2
    exit 1
fi
