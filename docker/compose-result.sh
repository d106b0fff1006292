#!/bin/sh
# compose.yaml's one-shot `result` service (skidsim/services image): starts once the
# time-master and the recorder have exited 0, and says where the run's files are on the host.
# Mounts /out, the run's output folder (read-only); SKIDSIM_HOST_OUT is its path as compose.yaml
# gives it (relative to the folder of compose.yaml).
set -eu
field() { # a top-level value of summary.json (pretty-printed: its keys are indented by two)
    sed -n "s/^  \"$1\": \"\{0,1\}\([^\",]*\)\"\{0,1\},\{0,1\}\$/\1/p" /out/summary.json | head -n 1
}
[ -s /out/summary.json ] || { echo "result: the recorder wrote no summary.json" >&2; exit 1; }
[ "$(field completed)" = true ] || { echo "result: the run did not complete: $(field error)" >&2; exit 1; }
echo "run ${SKIDSIM_RUN_ID:-?} completed: $(field steps) steps, digest $(field digest)"
echo "results in ${SKIDSIM_HOST_OUT:-/out}: samples.csv, summary.json, events.json, the plots"
