# Workflow profile for a SLURM cluster (snakemake-executor-plugin-slurm 2.8):
#
#     snakemake --workflow-profile profiles/slurm --config cohort=/path/to/cohort
#
# Run it from the repository root on a login node, inside the project's virtual
# environment; jobs run the same python, so the environment and the repository must lie
# on a file system the compute nodes share. This file REPLACES profiles/default (a
# workflow profile is used instead of the default one, never merged with it), so every
# local setting that also matters on the cluster is repeated below. Command-line options
# override the same top-level key here (e.g. `--default-resources ...` replaces the whole
# `default-resources` block). See docs/cluster.md.

executor: slurm

# At most this many Slurm jobs queued or running at once, and at most this many
# sbatch calls per timespan (be kind to the scheduler).
jobs: 100
max-jobs-per-timespan: 10/1s

# As in profiles/default: finish every case that can be finished; why outputs rerun.
keep-going: true
printshellcmds: true
rerun-triggers: [mtime, params, input, software-env, code]

# A job killed for memory or time is resubmitted once; rules ask for more memory
# (and, where they say so, more time) on the second attempt (`attempt` in resources).
retries: 1

# Shared file systems (NFS, Lustre) can show a job's output late on the login node.
latency-wait: 60

# Used by rules that declare no resources of their own (every pipeline rule does).
default-resources:
  mem_mb: 2000
  runtime: 30        # minutes of wall time (sbatch -t)
  # Set these two for your cluster (`sinfo -s` lists partitions, `sacctmgr show assoc
  # user=$USER` your accounts). Without slurm_partition the cluster's default
  # partition (marked * in `sinfo`) is used. Without slurm_account the plugin guesses
  # it from your recent jobs (sacct) or submits without one. A slurm_account that
  # sacctmgr/sshare cannot confirm stops the run before the first submission.
  # slurm_partition: "compute"
  # slurm_account: "my_project"

# Slurm's own output of a job (.snakemake/slurm_logs/rule_<rule>/<wildcards>/<jobid>.log)
# is kept only when the job failed; the rule's own log is always in logs/{case}/.
slurm-keep-successful-logs: false
# Old Slurm logs (days) are removed at the end of a run; 0 keeps them all.
slurm-delete-logfiles-older-than: 10

# Seconds before the first status query (the plugin's default is 40; our jobs are short).
slurm-init-seconds-before-status-checks: 20

# Clusters without accounts: leave slurm_account unset. The flag below exists in the
# plugin's command line but has no effect in version 2.8 (it is read nowhere).
# slurm-no-account: true

# Clusters without job accounting (slurmdbd), where `sacct` fails: query with squeue,
# and ask the admin for MinJobAge >= 120 s so finished jobs stay visible long enough.
# slurm-status-command: squeue
