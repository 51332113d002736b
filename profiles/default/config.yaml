# Workflow profile for local runs. Snakemake reads it by itself whenever it runs this
# workflow (from the repository root or with -s path/to/Snakefile); nothing to pass.
# A `--workflow-profile` (e.g. profiles/slurm) REPLACES this file, it is not merged
# with it; `--workflow-profile none` switches it off. Any option given on the command
# line overrides the same top-level key here. See docs/cluster.md.

# Plain `snakemake` uses every core of this machine; `--cores N` overrides it.
cores: all

# One bad case or frame must not stop the rest of the cohort.
keep-going: true

# Print the command behind each job (rules that use `shell:`) in the log.
printshellcmds: true

# Why a finished output is rebuilt: changed input file times, changed params
# (config sections), changed input file set, changed software environment, or an
# edited rule script. This is Snakemake's full default, spelled out so it is on record;
# use `--rerun-triggers mtime` on the command line to rebuild only what is missing/older.
rerun-triggers: [mtime, params, input, software-env, code]

# Local failures are deterministic (bad input, a bug): retrying only costs time.
# The cluster profile retries, because there a job can also die of its memory or
# time limit, and rules ask for more memory on each attempt.
retries: 0

# Only for rules that declare no resources of their own (every pipeline rule does).
default-resources:
  mem_mb: 2000
  runtime: 30

# Seconds to wait for an output to appear after its job ended (slow file systems).
latency-wait: 5

# After an interruption (kill, power cut) rerun the jobs that were cut off instead of
# stopping with "incomplete files": a plain rerun of the same command resumes the cohort.
rerun-incomplete: true
