#!/usr/bin/env bash
# Runs the {{ segments|length }} phase segments of case {{ case }} in order; each continues from the
# previous one's restart file.
#   SVMP     solver command (default {{ executable }})
#   NPROC    MPI ranks (default 1)
#   MPIEXEC  MPI launcher (default mpiexec; empty: run the solver without one)
# Each segment's solver output goes to logs/<segment>.log and its convergence history to
# logs/<segment>.histor.dat; the first failing segment stops the run and names its log.
# Results: results/ (result_NNN.vtu, histor.dat, the restart file).
set -euo pipefail
cd "$(dirname "$0")"
SVMP="${SVMP:-{{ executable }}}"
NPROC="${NPROC:-1}"
MPIEXEC="${MPIEXEC-mpiexec}"
RESTART="results/{{ restart_name }}_last.bin"
launch=()
if [ -n "$MPIEXEC" ]; then launch=("$MPIEXEC" -n "$NPROC"); fi
# Open MPI refuses to start as root (containers, some clusters) unless told; other MPIs ignore these
if [ "$(id -u)" = 0 ]; then export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1; fi
mkdir -p logs

run_segment() {  # number, xml, continues from the restart file (0/1)
  local log="logs/${2%.xml}.log"
  if [ "$3" = 1 ] && [ ! -s "$RESTART" ]; then
    # the solver would silently start from rest instead
    echo "segment $1 ($2): no restart file $RESTART from the previous segment" >&2
    exit 1
  fi
  rm -f "$log"
  echo "segment $1/{{ segments|length }}: $2 (log $log)"
  if ! "${launch[@]}" "$SVMP" "$2" > "$log" 2>&1 || grep -q "Exception" "$log"; then
    echo "segment $1 ($2) failed; its log: $PWD/$log" >&2
    tail -n 15 "$log" >&2
    exit 1
  fi
  # each run rewrites histor.dat: keep every segment's history
  if [ -f results/histor.dat ]; then cp results/histor.dat "logs/${2%.xml}.histor.dat"; fi
}

{% for seg in segments %}
run_segment {{ seg.index }} {{ seg.xml_name }} {{ 1 if seg.continue_previous else 0 }}   # {{ seg.phase }}, steps {{ seg.first_step }}-{{ seg.last_step }}
{% endfor %}
echo "all {{ segments|length }} segments done; results in $PWD/results"
