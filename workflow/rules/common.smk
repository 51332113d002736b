# Cohort discovery and helpers shared by all rule files.
import sys
from pathlib import Path

from snakemake.exceptions import WorkflowError

# The heartmodel package is installed into the environment Snakemake and its jobs run in
# (`pip install -e .`, README; the rules' conda env installs it too).
try:
    from heartmodel.cohort import discover_cohort
except ModuleNotFoundError as error:
    if error.name != "heartmodel":
        raise
    raise WorkflowError(f"the heartmodel package is not installed in {sys.executable}: run "
                        "`pip install -r requirements.txt -e .` in the repository (README.md)") from error

RESULTS = config["results"]
LOGS = config.get("logs", "logs")
DEMO_COHORT = "resources/demo_cohort"


def _ensure_demo_cohort():
    """The bundled demo cohort is generated from a seed the first time it is needed."""
    if config["cohort"] != DEMO_COHORT or Path(DEMO_COHORT).is_dir() or config.get("samples"):
        return
    from heartmodel.phantom import make_demo_cohort

    print(f"Generating the demo cohort in {DEMO_COHORT} (seed {config['demo']['seed']}) ...", file=sys.stderr)
    make_demo_cohort(DEMO_COHORT, **config["demo"])


_ensure_demo_cohort()
CASES, COHORT_PROBLEMS = discover_cohort(
    config["cohort"],
    samples=config.get("samples") or None,
    label_pattern=config["label_pattern"],
    default_modality=config["default_modality"],
    cycle_duration_s=config["cycle_duration_s"],
    cache_dir=f"{RESULTS}/.cache/dicom_phases",   # each cluster job discovers the cohort again
    modality_detection=config.get("modality_detection"),
    modality_cache_dir=f"{RESULTS}/.cache/modality",   # default_modality auto: frame 00 read once
)
for _problem in COHORT_PROBLEMS:
    print(f"WARNING: skipping {_problem}", file=sys.stderr)
if not CASES:
    print(f"WARNING: no usable case found in cohort '{config['cohort']}'", file=sys.stderr)


wildcard_constraints:
    case="|".join(map(re.escape, CASES)) or "NO_CASE",
    frame=r"\d\d",


def case_frames(wildcards):
    return CASES[wildcards.case].frames


def is_time_series(case):
    return CASES[case].is_time_series


def has_label_maps(case):
    return CASES[case].has_label_maps


def frame_source(wildcards):
    return CASES[wildcards.case].images[int(wildcards.frame)]


def label_source(wildcards):
    return CASES[wildcards.case].label_maps[int(wildcards.frame)]


def case_log(name):
    """Log path for a per-case rule; per-frame rules pass a name ending in `_frame{frame}`."""
    return f"{LOGS}/{{case}}/{name}.log"


def fusion_inputs(wildcards, pattern):
    """`pattern` (a frame's probabilities) for the frame, then its neighbours in the cycle (the last
    frame's next is the first), for `fuse_segmentation`."""
    frames = CASES[wildcards.case].frames
    i = frames.index(wildcards.frame)
    order = [frames[i]] + [f for f in dict.fromkeys((frames[i - 1], frames[(i + 1) % len(frames)])) if f != frames[i]]
    return [pattern.format(case=wildcards.case, frame=f) for f in order]


def segmentation_source(case, fusion):
    """imported (label maps given), fused (a time series with temporal fusion) or predicted."""
    if has_label_maps(case):
        return "imported"
    return "fused" if fusion and is_time_series(case) else "predicted"
