#!/usr/bin/env bash
# Run the workflow on a throw-away one-node Slurm cluster on this machine, through
# `--workflow-profile profiles/slurm`, and check that
#   1. every job of a non-local rule went through sbatch (one submission per job, or per group
#      job, seen in the slurmctld log and in `scontrol show job`), completed, and ran its srun
#      step;
#   2. the results equal those of a local run of the same cohort (files compared by value).
# A tiny cohort is generated (default: 2 cases, 3 small oblique noise frames, enough for the
# preprocessing stages; --pipeline: 2 small phantom hearts and coarse meshes, for every stage);
# results, logs, Slurm state and the munge key live in a temporary folder.
#
# What it changes outside the temporary folder, and how it undoes it:
#   - installs Debian's slurm-wlm and munge when missing (apt-get; left installed);
#   - writes /etc/slurm/slurm.conf, because `srun` inside the jobs finds its configuration
#     only there (the jobstep plugin drops SLURM_CONF); a file that was there before is
#     backed up and put back on exit, one that was not is removed again;
#   - starts munged (own key and socket), slurmctld and slurmd, and stops them by PID on
#     exit (trap), after cancelling any job still queued.
# It refuses (exit 77) when a Slurm daemon is already running here or /etc/slurm/slurm.conf
# belongs to a real installation (override: HEARTMODEL_SLURM_REPLACE_CONF=1), and waits for
# the lock /tmp/heartmodel-slurm-test.lock so that two runs never overlap.
#
# Usage: tests/cluster/run_slurm_test.sh [--pipeline] [--target T]... [--forcerun RULE]...
#                                         [--cohort DIR] [--timeout S] [--summary FILE] [--keep]
#                                         [--no-install] [-- SNAKEMAKE ARGS...]
#   --pipeline     generate phantom cases for the whole pipeline: a labelled 3-frame time series
#                  (label import, motion, solver input) and a CT frame for the networks, run with
#                  coarse meshes (tests/cluster/make_cohort.py --pipeline); use with no --target
#   --target T     Snakemake target, repeatable; default: the workflow's default target. A rule
#                  without wildcards, or a file where {results} stands for the run's results
#                  folder, e.g. --target '{results}/single/network/frame00.nii.gz'
#   --forcerun R   afterwards rerun rule R (and what depends on it) for the whole cohort on
#                  Slurm with `--forcerun R`, and check those submissions and results too
#   --cohort DIR   run this cohort instead of the generated one (the default target of the
#                  full pipeline needs real-looking cases, e.g. ones with label maps)
#   --timeout S    limit for each Snakemake run in seconds (default 1800: a safety net against a
#                  hang, far above the few minutes a run takes; timings are printed at the end)
#   --summary F    write a JSON summary (checks, comparison, timings, daemon PIDs) to F
#   --keep         keep the temporary folder (results, logs, Slurm logs) for inspection
#   --no-install   do not install missing packages (skip instead)
#   -- ARGS...     passed on to every Snakemake run, e.g. -- --groups a=g b=g --group-components g=2
# Exit status: 0 passed, 1 a check failed, 2 usage or setup error, 77 cannot run here.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
HERE=$ROOT/tests/cluster
export PATH=$PATH:/usr/sbin:/sbin
if [[ -z ${PYTHON:-} ]]; then
    if [[ -x $ROOT/.venv/bin/python ]]; then PYTHON=$ROOT/.venv/bin/python; else PYTHON=$(command -v python3); fi
fi

TARGETS=()
EXTRA_ARGS=()
FORCERUN=()
COHORT=""
PIPELINE=0
RUN_TIMEOUT=1800
SUMMARY=""
KEEP=0
INSTALL=1
while [[ $# -gt 0 ]]; do
    case $1 in
        --target) TARGETS+=("$2"); shift 2 ;;
        --forcerun) FORCERUN+=("$2"); shift 2 ;;
        --cohort) COHORT=$(realpath "$2"); shift 2 ;;
        --pipeline) PIPELINE=1; shift ;;
        --timeout) RUN_TIMEOUT=$2; shift 2 ;;
        --summary) SUMMARY=$(realpath -m "$2"); shift 2 ;;
        --keep) KEEP=1; shift ;;
        --no-install) INSTALL=0; shift ;;
        --) shift; EXTRA_ARGS=("$@"); break ;;
        -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        *) echo "unknown option $1 (see --help)" >&2; exit 2 ;;
    esac
done

log() { echo "[slurm-test $(date +%T)] $*"; }
skip() { echo "SKIP: $*" >&2; exit 77; }
fail() { echo "FAIL: $*" >&2; exit 1; }
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }
CHILD_PID=""
# Run "$@" under a time limit in the background and wait for it: a TERM/INT then reaches our
# trap at once (bash runs traps only after a foreground command ends).
bounded() {  # seconds, command...
    local limit=$1 rc=0
    shift
    timeout --kill-after=20 "$limit" "$@" &
    CHILD_PID=$!
    wait "$CHILD_PID" || rc=$?
    CHILD_PID=""
    return $rc
}

# --- clean-up (set before anything is changed) ----------------------------------------------
TMP=""
SYSTEM_CONF=/etc/slurm/slurm.conf
MUNGED_PID="" SLURMCTLD_PID="" SLURMD_PID=""
CONF_BACKUP="" CONF_WRITTEN=0 CREATED_ETC_SLURM=0

stop_pid() {  # name pid: TERM, up to 10 s, then KILL; always by PID
    local name=$1 pid=$2
    [[ -n $pid ]] && kill -0 "$pid" 2> /dev/null || return 0
    kill -TERM "$pid" 2> /dev/null
    for _ in $(seq 50); do kill -0 "$pid" 2> /dev/null || break; sleep 0.2; done
    if kill -0 "$pid" 2> /dev/null; then log "$name ($pid) ignored TERM, killing"; kill -KILL "$pid" 2> /dev/null; fi
    wait "$pid" 2> /dev/null || true
}

exec 3>&1 4>&2   # the script's own output: a trap can fire inside a redirected command
cleanup() {
    local rc=$?
    set +e
    exec 1>&3 2>&4
    trap - EXIT
    trap "" INT TERM   # finish cleaning up even when signalled again
    if [[ -n $CHILD_PID ]]; then  # interrupted: stop the running command (timeout passes TERM
                                  # on and KILLs 20 s later)
        kill -TERM "$CHILD_PID" 2> /dev/null
        wait "$CHILD_PID" 2> /dev/null
    fi
    if [[ -n $SLURMCTLD_PID ]] && kill -0 "$SLURMCTLD_PID" 2> /dev/null; then
        local ids=()
        read -r -a ids <<< "$(timeout 10 squeue -h -o %i 2> /dev/null | xargs)"
        if [[ ${#ids[@]} -gt 0 ]]; then
            log "cancelling Slurm jobs still queued or running: ${ids[*]}"
            timeout 10 scancel "${ids[@]}"
            for _ in $(seq 30); do [[ -z $(timeout 5 squeue -h -o %i 2> /dev/null) ]] && break; sleep 0.5; done
        fi
    fi
    stop_pid watcher "${WATCHER_PID:-}"
    if [[ -n ${LOCAL_PID:-} ]] && kill -0 "$LOCAL_PID" 2> /dev/null; then  # the background local run
        pkill -TERM -P "$LOCAL_PID" 2> /dev/null
        stop_pid "local run" "$LOCAL_PID"
    fi
    stop_pid slurmd "$SLURMD_PID"
    stop_pid slurmctld "$SLURMCTLD_PID"
    stop_pid munged "$MUNGED_PID"
    if [[ -n $CONF_BACKUP ]]; then
        cp -p "$CONF_BACKUP" "$SYSTEM_CONF" && log "restored the previous $SYSTEM_CONF"
    elif [[ $CONF_WRITTEN == 1 ]]; then
        rm -f "$SYSTEM_CONF" && log "removed $SYSTEM_CONF (there was none before)"
        [[ $CREATED_ETC_SLURM == 1 ]] && rmdir /etc/slurm 2> /dev/null
    fi
    for pid in $MUNGED_PID $SLURMCTLD_PID $SLURMD_PID; do
        kill -0 "$pid" 2> /dev/null && { echo "WARNING: daemon $pid still running" >&2; rc=1; }
    done
    if [[ -n $TMP ]]; then
        if [[ $KEEP == 1 ]]; then log "kept $TMP"; else rm -rf "$TMP"; fi
    fi
    exit $rc
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

[[ $(uname -s) == Linux ]] || skip "needs Linux (runs a local Slurm cluster)"
[[ $(id -u) == 0 ]] || skip "needs root (installs slurm-wlm/munge, runs slurmctld and slurmd)"

# One cluster test at a time on a machine: they would share /etc/slurm/slurm.conf.
if command -v flock > /dev/null; then
    exec 9> /tmp/heartmodel-slurm-test.lock
    flock -w 600 9 || skip "another cluster test has held /tmp/heartmodel-slurm-test.lock for 10 minutes"
fi

# --- temporary folder -----------------------------------------------------------------------
TMP=$(mktemp -d /tmp/heartmodel-slurm.XXXXXX)
chmod 711 "$TMP"   # munged wants execute permission for all on every folder above its socket
mkdir -p "$TMP"/{munge,state,spool,daemons,run}
chmod 755 "$TMP/munge"

TIMINGS=()
T0=$(now)
TOOLS=(sbatch squeue scontrol sinfo scancel slurmctld slurmd munged mungekey)
missing_tools() { for t in "${TOOLS[@]}"; do command -v "$t" > /dev/null || echo "$t"; done; }
if [[ -n $(missing_tools) ]]; then
    [[ $INSTALL == 1 ]] || skip "missing: $(missing_tools | xargs) (and --no-install given)"
    command -v apt-get > /dev/null \
        || skip "missing: $(missing_tools | xargs), and no apt-get to install slurm-wlm/munge"
    log "installing slurm-wlm and munge (apt-get) ..."
    export DEBIAN_FRONTEND=noninteractive
    APT_LOG=$TMP/apt.log
    if ! { bounded 300 apt-get update -qq && bounded 600 apt-get install -y -qq --no-install-recommends \
               slurm-wlm munge; } > "$APT_LOG" 2>&1; then
        tail -n 20 "$APT_LOG" >&2
        echo "apt-get failed" >&2
        exit 2
    fi
    [[ -z $(missing_tools) ]] || { echo "still missing after install: $(missing_tools | xargs)" >&2; exit 2; }
fi
TIMINGS+=("install_s=$(since "$T0")")

if pids=$(for d in slurmctld slurmd slurmdbd; do pgrep -x "$d"; done | xargs); [[ -n $pids ]]; then
    skip "a Slurm daemon is already running here (PIDs $pids); refusing to replace its configuration"
fi
MARKER="# written by heartmodel tests/cluster/run_slurm_test.sh"
if [[ -e $SYSTEM_CONF && ${HEARTMODEL_SLURM_REPLACE_CONF:-0} != 1 ]] && ! grep -qF "$MARKER" "$SYSTEM_CONF"; then
    skip "$SYSTEM_CONF belongs to another Slurm setup; HEARTMODEL_SLURM_REPLACE_CONF=1 replaces it" \
        "for the test (backed up and restored)"
fi


# --- configuration -----------------------------------------------------------------------
NODE=$(uname -n)
NODE=${NODE%%.*}   # the short host name, as slurmd sees itself
free_port() {
    "$PYTHON" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}
CTLD_PORT=$(free_port)
SLURMD_PORT=$(free_port)
[[ $CTLD_PORT != "$SLURMD_PORT" ]] || SLURMD_PORT=$((CTLD_PORT + 1))
# The node as slurmd measures it; memory 5 % lower so a kernel's rounding cannot drain it.
HARDWARE=$(slurmd -C 2> /dev/null | grep '^NodeName=' | sed -E 's/^NodeName=\S+ //')
[[ -n $HARDWARE ]] || { echo "slurmd -C printed no node line" >&2; exit 2; }
MEMORY=$(sed -nE 's/.*RealMemory=([0-9]+).*/\1/p' <<< "$HARDWARE")
HARDWARE=$(sed -E "s/RealMemory=[0-9]+/RealMemory=$((MEMORY * 95 / 100))/" <<< "$HARDWARE")
MUNGE_SOCKET=$TMP/munge/munge.socket.2

cat > "$TMP/slurm.conf" << EOF
$MARKER (removed or restored on exit; state in $TMP)
ClusterName=heartmodeltest
SlurmctldHost=$NODE(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$MUNGE_SOCKET
StateSaveLocation=$TMP/state
SlurmdSpoolDir=$TMP/spool
SlurmctldPidFile=$TMP/run/slurmctld.pid
SlurmdPidFile=$TMP/run/slurmd.pid
SlurmctldLogFile=$TMP/daemons/slurmctld.log
SlurmdLogFile=$TMP/daemons/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
MailProg=/bin/true
# No cgroups: processes tracked through /proc, no task binding. Accounting, job completion
# logging and job accounting gathering are left at their defaults: none (no slurmdbd).
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
ReturnToService=2
# Finished jobs stay visible to squeue/scontrol this long (the status checks use squeue, and the
# submission check reads \`scontrol show job\` after the run): longer than a whole run may take
# (--timeout, 1800 s), since at 600 a 677 s run on a busy machine had its first job purged.
MinJobAge=3600
KillWait=5
NodeName=$NODE NodeAddr=127.0.0.1 $HARDWARE State=UNKNOWN
PartitionName=debug Nodes=$NODE Default=YES MaxTime=INFINITE State=UP
EOF

if [[ -e $SYSTEM_CONF ]]; then
    if grep -qF "$MARKER" "$SYSTEM_CONF"; then
        log "$SYSTEM_CONF is left over from an interrupted run of this test; replacing it, removing it on exit"
    else
        CONF_BACKUP=$TMP/slurm.conf.before
        cp -p "$SYSTEM_CONF" "$CONF_BACKUP"
        log "backed up $SYSTEM_CONF to $CONF_BACKUP (restored on exit)"
    fi
fi
[[ -d /etc/slurm ]] || { mkdir -p /etc/slurm; CREATED_ETC_SLURM=1; }
CONF_WRITTEN=1
cp "$TMP/slurm.conf" "$SYSTEM_CONF"
export SLURM_CONF=$SYSTEM_CONF

# --- daemons -----------------------------------------------------------------------------
T1=$(now)
mungekey --create --keyfile="$TMP/munge/munge.key"
# Each daemon in its own session: a signal to this script's process group (Ctrl-C, a test
# runner's timeout) reaches only the script, whose EXIT trap cancels jobs, then stops them.
setsid munged --foreground --key-file="$TMP/munge/munge.key" --socket="$MUNGE_SOCKET" \
    --pid-file="$TMP/run/munged.pid" --seed-file="$TMP/munge/munged.seed" \
    > "$TMP/daemons/munged.log" 2>&1 &
MUNGED_PID=$!
for _ in $(seq 50); do [[ -S $MUNGE_SOCKET ]] && break; sleep 0.2; done
[[ -S $MUNGE_SOCKET ]] || { cat "$TMP/daemons/munged.log" >&2; echo "munged did not start" >&2; exit 2; }

setsid slurmctld -D -f "$SYSTEM_CONF" > "$TMP/daemons/slurmctld.out" 2>&1 &
SLURMCTLD_PID=$!
setsid slurmd -D -f "$SYSTEM_CONF" -N "$NODE" > "$TMP/daemons/slurmd.out" 2>&1 &
SLURMD_PID=$!
log "started munged ($MUNGED_PID), slurmctld ($SLURMCTLD_PID), slurmd ($SLURMD_PID); node $NODE: $HARDWARE"

STATE=""
for _ in $(seq 120); do
    STATE=$(timeout 5 sinfo -h -n "$NODE" -o %T 2> /dev/null || true)
    [[ $STATE == idle ]] && break
    if ! kill -0 "$SLURMCTLD_PID" 2> /dev/null || ! kill -0 "$SLURMD_PID" 2> /dev/null; then break; fi
    sleep 0.5
done
if [[ $STATE != idle ]]; then
    tail -n 20 "$TMP"/daemons/*.log "$TMP"/daemons/*.out >&2 || true
    echo "the Slurm node did not become idle (state '$STATE')" >&2
    exit 2
fi
TIMINGS+=("cluster_start_s=$(since "$T1")")

# --- the workflow, locally and on Slurm ----------------------------------------------------
cd "$ROOT"
export OMP_NUM_THREADS=1
if [[ -z $COHORT && $PIPELINE == 1 ]]; then
    COHORT=$TMP/cohort
    "$PYTHON" "$HERE/make_cohort.py" "$COHORT" --pipeline --config-out "$TMP/pipeline.yaml" > /dev/null
    # after --config (which takes every word up to the next option)
    EXTRA_ARGS=(--configfile "$ROOT/config/config.yaml" "$TMP/pipeline.yaml" ${EXTRA_ARGS[@]+"${EXTRA_ARGS[@]}"})
elif [[ -z $COHORT ]]; then
    COHORT=$TMP/cohort
    "$PYTHON" "$HERE/make_cohort.py" "$COHORT" > /dev/null
fi
settings() { echo "results=$TMP/$1/results" "logs=$TMP/$1/logs" "cohort=$COHORT"; }
# A job asking for more CPUs or memory than the one test node has would wait for ever
# (Reason=PartitionConfig): cancel it at once and say why, instead of timing out.
WATCHER_PID=""
watch_impossible_jobs() {
    while sleep 3; do
        timeout 5 squeue -h -t PENDING -o '%i %r' 2> /dev/null | while read -r id reason; do
            [[ $reason == PartitionConfig ]] || continue
            echo "Slurm job $id can never start on the test node ($NODE: $HARDWARE):" \
                "$(timeout 5 scontrol show job "$id" | grep -oE 'NumCPUs=\S+|MinMemoryNode=\S+|Comment=\S+' | xargs)" \
                >> "$TMP/impossible_jobs.txt"
            timeout 5 scancel "$id"
        done
    done
}
snakemake_run() {  # label, then snakemake arguments; output to $TMP/<label>.out
    local label=$1 rc=0 results=$TMP/slurm/results target targets=()
    shift
    [[ $label == local ]] && results=$TMP/local/results
    for target in ${TARGETS[@]+"${TARGETS[@]}"}; do targets+=("${target//\{results\}/$results}"); done
    if [[ $label != local && $label != *-plan ]]; then
        watch_impossible_jobs &
        WATCHER_PID=$!
    fi
    # Targets first: --config and --forcerun take every word after them.
    bounded "$RUN_TIMEOUT" "$PYTHON" -m snakemake ${targets[@]+"${targets[@]}"} "$@" \
        ${EXTRA_ARGS[@]+"${EXTRA_ARGS[@]}"} > "$TMP/$label.out" 2>&1 || rc=$?
    stop_pid watcher "$WATCHER_PID"
    WATCHER_PID=""
    if [[ -s $TMP/impossible_jobs.txt ]]; then
        cat "$TMP/impossible_jobs.txt" >&2
        fail "jobs ask for more than the test node has: choose smaller targets or --set-threads/--set-resources"
    fi
    if [[ $rc != 0 ]]; then
        tail -n 40 "$TMP/$label.out" >&2
        fail "snakemake ($label) exited with $rc$([[ $rc == 124 ]] && echo ", timed out after ${RUN_TIMEOUT}s")"
    fi
}
# Test-only settings of the Slurm runs: Slurm logs in the temporary folder; squeue for job
# status (there is no slurmdbd, so sacct cannot answer); early and frequent status checks, as
# the jobs take seconds. Everything else comes from profiles/slurm.
SLURM_ARGS=(--executor slurm --workflow-profile profiles/slurm --slurm-logdir "$TMP/slurm_logs"
            --slurm-status-command squeue --slurm-init-seconds-before-status-checks 2
            --seconds-between-status-checks 2)
RC=0
slurm_run_and_check() {  # label, then extra snakemake arguments (e.g. --forcerun RULE)
    local label=$1 start ctld_lines
    shift
    # shellcheck disable=SC2046
    snakemake_run "$label-plan" --dry-run "${SLURM_ARGS[@]}" --config $(settings slurm) "$@"
    ctld_lines=$(wc -l < "$TMP/daemons/slurmctld.log")
    start=$(now)
    log "Slurm run '$label' (${SLURM_ARGS[*]:0:4} $*) ..."
    # shellcheck disable=SC2046
    snakemake_run "$label" "${SLURM_ARGS[@]}" --config $(settings slurm) "$@"
    TIMINGS+=("${label}_run_s=$(since "$start")")
    tail -n +"$((ctld_lines + 1))" "$TMP/daemons/slurmctld.log" > "$TMP/$label-slurmctld.log"
    timeout 20 scontrol show job -o > "$TMP/$label-scontrol.txt" 2>&1 || true
    "$PYTHON" "$HERE/check_submissions.py" --dry-run "$TMP/$label-plan.out" --run "$TMP/$label.out" \
        --slurmctld-log "$TMP/$label-slurmctld.log" --slurmd-log "$TMP/daemons/slurmd.log" \
        --scontrol "$TMP/$label-scontrol.txt" --json "$TMP/$label-submissions.json" || RC=1
    wait_local_run
    "$PYTHON" "$HERE/compare_results.py" "$TMP/local/results" "$TMP/slurm/results" \
        --alias "$TMP/local" "$TMP/slurm" \
        --json "$TMP/$label-comparison.json" || RC=1
}

# The local run goes in the background while the Slurm run, which mostly waits for job
# start-up and status checks, goes on: the results are compared once both have finished.
LOCAL_PID=""
T2=$(now)
log "local run (profiles/default), in the background ..."
# shellcheck disable=SC2046
( snakemake_run local --cores 2 --config $(settings local); since "$T2" > "$TMP/local_run_s" ) &
LOCAL_PID=$!
wait_local_run() {
    local rc=0
    [[ -n $LOCAL_PID ]] || return 0
    wait "$LOCAL_PID" || rc=$?
    LOCAL_PID=""
    [[ $rc == 0 ]] || fail "the local run failed (see above)"
    TIMINGS+=("local_run_s=$(cat "$TMP/local_run_s")")
}

slurm_run_and_check slurm
wait_local_run
# The rules' own logs must exist for the same jobs in both runs.
LOGS_LOCAL=$(cd "$TMP/local/logs" && find . -type f | sort)
LOGS_SLURM=$(cd "$TMP/slurm/logs" && find . -type f | sort)
if [[ $LOGS_LOCAL != "$LOGS_SLURM" || -z $LOGS_LOCAL ]]; then
    echo "  PROBLEM: rule logs differ between the runs:" >&2
    diff <(echo "$LOGS_LOCAL") <(echo "$LOGS_SLURM") >&2 || true
    RC=1
fi
# Rerunning one stage for the whole cohort, as docs/cluster.md describes.
RUNS=(slurm)
for rule in ${FORCERUN[@]+"${FORCERUN[@]}"}; do
    slurm_run_and_check "forcerun-$rule" --forcerun "$rule"
    RUNS+=("forcerun-$rule")
done

TIMINGS+=("total_s=$(since "$T0")")
if [[ -n $SUMMARY ]]; then
    "$PYTHON" - "$SUMMARY" "$TMP" "$RC" "runs=${RUNS[*]}" "${TIMINGS[@]}" \
        "pids=$MUNGED_PID,$SLURMCTLD_PID,$SLURMD_PID" "targets=${TARGETS[*]:-}" << 'EOF'
import json, sys
out, tmp, rc, *pairs = sys.argv[1:]
extra = dict(p.split("=", 1) for p in pairs)
summary = {"ok": rc == "0",
           "runs": {run: {"submissions": json.load(open(f"{tmp}/{run}-submissions.json")),
                          "comparison": json.load(open(f"{tmp}/{run}-comparison.json"))}
                    for run in extra["runs"].split()},
           "timings_s": {k[:-2]: float(v) for k, v in extra.items() if k.endswith("_s")},
           "daemon_pids": [int(p) for p in extra["pids"].split(",") if p],
           "targets": extra["targets"].split() or ["<default target>"]}
json.dump(summary, open(out, "w"), indent=1)
EOF
fi
log "timings: ${TIMINGS[*]}"
[[ $RC == 0 ]] || fail "see the problems above$([[ $KEEP == 1 ]] && echo "; files in $TMP")"
log "PASSED: every cluster job went through sbatch and the results equal the local run"
