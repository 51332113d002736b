"""Check that every non-local job of a Snakemake run went through sbatch and completed.

Inputs are the texts the cluster test collects: the dry run's output (what was planned),
the Slurm run's output, the part of the slurmctld log written during that run, the slurmd
log and `scontrol show job -o`.
A rule is local when the Slurm run printed `localrule <name>:` for it; every other planned
job must have been sent to the cluster, alone (one Slurm job whose log folder names its rule)
or inside a group job (one Slurm job per group job), and every Slurm job of the run must
have one sbatch submission, a job step started by slurmd (the plugin's `srun` inside the
job) and end COMPLETED with exit code 0:0.
Usage: python check_submissions.py --dry-run F --run F --slurmctld-log F --slurmd-log F
       --scontrol F [--json OUT]      (exit status 0 when all checks pass)
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import Counter
from pathlib import Path


def planned_jobs(dry_run: str) -> dict[str, int]:
    """The 'Job stats' table of a dry run, without its total."""
    jobs: dict[str, int] = {}
    lines = dry_run.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("Job stats"):
            for row in lines[i + 3:]:
                parts = row.split()
                if len(parts) != 2 or not parts[1].isdigit():
                    break
                if parts[0] != "total":
                    jobs[parts[0]] = int(parts[1])
            break
    return jobs


def local_rules(run_output: str) -> set[str]:
    return set(re.findall(r"^localrule (\S+):$", run_output, flags=re.M))


def dispatched(run_output: str) -> tuple[Counter, int, int]:
    """Rule jobs sent to the cluster (alone or inside a group job), and the number of
    submissions that needs: one per ungrouped rule job plus one per group job."""
    rule_jobs = Counter(re.findall(r"^\s*rule (\S+):$", run_output, flags=re.M))
    single = len(re.findall(r"^rule \S+:$", run_output, flags=re.M))
    groups = len(re.findall(r"Group job \S+ \(jobs in lexicogr\. order\):", run_output))
    return rule_jobs, single, groups


def slurm_jobs(scontrol: str) -> list[dict[str, str]]:
    """One dict per line of `scontrol show job -o` (key=value fields)."""
    jobs = []
    for line in scontrol.splitlines():
        fields = dict(re.findall(r"(\w+)=(\S*)", line))
        if "JobId" in fields:
            jobs.append(fields)
    return jobs


def unit_of(job: dict[str, str]) -> str:
    """'rule <name>' or 'group <id>' from the job's Slurm log path, which the plugin builds as
    <slurm logdir>/rule_<rule>/<wildcards>/<jobid>.log or <logdir>/group_<...>/<jobid>.log."""
    for part in Path(job.get("StdOut", "")).parts:
        if part.startswith("rule_"):
            return f"rule {part[5:]}"
        if part.startswith("group_"):
            return f"group {part[6:]}"
    return "unknown"


def check(dry_run: str, run_output: str, slurmctld_log: str, slurmd_log: str, scontrol: str) -> dict:
    """slurmctld_log must cover this run only; Slurm jobs of other runs are told apart by name."""
    planned = planned_jobs(dry_run)
    local = local_rules(run_output) & set(planned)
    expected = {rule: n for rule, n in planned.items() if rule not in local}
    rule_jobs, single, groups = dispatched(run_output)
    # The plugin names every job of one Snakemake run after that run's id.
    run_id = re.search(r"^SLURM run ID: (\S+)$", run_output, flags=re.M)
    jobs = [job for job in slurm_jobs(scontrol) if run_id and job.get("JobName") == run_id.group(1)]
    units = Counter(unit_of(job) for job in jobs)
    submitted_ids = re.findall(r"_slurm_rpc_submit_batch_job: JobId=(\d+)", slurmctld_log)
    stepped_ids = set(re.findall(r"launch task StepId=(\d+)\.0\b", slurmd_log))
    announced = re.findall(r"has been submitted with SLURM jobid (\d+)", run_output)
    not_completed = {job["JobId"]: f"{job.get('JobState')} exit {job.get('ExitCode')}" for job in jobs
                     if job.get("JobState") != "COMPLETED" or job.get("ExitCode") != "0:0"}
    problems = []
    if not expected:
        problems.append("the dry run planned no job that runs on the cluster")
    if dict(rule_jobs) != expected:
        problems.append(f"planned cluster jobs {expected}, sent to the cluster {dict(rule_jobs)}")
    for rule in expected:
        top_level = len(re.findall(rf"^rule {re.escape(rule)}:$", run_output, flags=re.M))
        if units.get(f"rule {rule}", 0) != top_level:
            problems.append(f"rule {rule}: {top_level} job(s) submitted alone, "
                            f"{units.get(f'rule {rule}', 0)} Slurm job(s) seen")
    if len(jobs) != single + groups or units.get("unknown"):
        problems.append(f"{len(jobs)} Slurm job(s) of this run, expected {single + groups} "
                        f"({single} rule job(s), {groups} group job(s)): {dict(units)}")
    if len(submitted_ids) != single + groups:
        problems.append(f"slurmctld logged {len(submitted_ids)} sbatch submission(s), expected {single + groups}")
    if sorted(announced) != sorted(submitted_ids):
        problems.append(f"Snakemake reported Slurm job ids {sorted(announced)}, slurmctld {sorted(submitted_ids)}")
    if missing_steps := sorted(set(submitted_ids) - stepped_ids):
        problems.append(f"no job step (srun) launched by slurmd for job(s) {missing_steps}")
    if not_completed:
        problems.append(f"jobs not completed cleanly: {not_completed}")
    return {"run_id": run_id.group(1) if run_id else None, "planned": planned,
            "local_rules": sorted(local), "expected_cluster_jobs": expected,
            "group_jobs": groups, "slurm_jobs": dict(units),
            "sbatch_submissions": len(submitted_ids), "slurm_job_ids": submitted_ids,
            "problems": problems, "ok": not problems}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name in ("dry-run", "run", "slurmctld-log", "slurmd-log", "scontrol"):
        parser.add_argument(f"--{name}", type=Path, required=True)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    texts = [Path(p).read_text(errors="replace") for p in
             (args.dry_run, args.run, args.slurmctld_log, args.slurmd_log, args.scontrol)]
    report = check(*texts)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    print(f"planned {report['planned']}, local {report['local_rules']}, "
          f"sbatch submissions {report['sbatch_submissions']}, Slurm jobs {report['slurm_jobs']}")
    for problem in report["problems"]:
        print(f"  PROBLEM: {problem}")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
