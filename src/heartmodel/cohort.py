"""Cohort discovery: which cases there are, their frames, label maps and modality.

Each sub-folder of the cohort folder is a case. A case holds one of: a single 3D image; several
3D images (time frames, natural sort order); one 4D NIfTI (4th axis = time); sub-folders that are
DICOM series (one per frame); or one DICOM series (a 3D volume, or every phase of the cycle:
slice positions repeated, phases told apart by their temporal tags). Image files whose name
matches the label pattern are label maps to import instead of predicting; the pattern is matched
on what tells a file from its case's other files (the name without the case name and without the
prefix all the case's image files share), and where that and the whole name disagree, or no image
would be left, the voxels decide (`looks_like_label_map`). An optional samples sheet (TSV)
defines the cases and beats auto-discovery; its `label_map` column names a case's label maps
outright. Problems are collected per case, never
raised, so one bad case does not stop the others.
"""

from __future__ import annotations

import csv
import fnmatch
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from . import dicomio
from .errors import InputError
from .imageio import (check_image_layout, dicom_modality, dicom_series_ids, image_header,
                      is_image_file, nifti_time_points, read_image)
from .modality import MODALITIES, ModalityParams, choose_modality  # noqa: F401  (MODALITIES re-exported)

CASE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
SHEET_COLUMNS = ("case", "modality", "reference_frame", "label_map", "cycle_duration_s", "path")
LABEL_MAX_VALUES = 64           # a label map holds whole numbers, at most this many distinct ones
LABEL_SAMPLE_VOXELS = 1_000_000  # voxels looked at to tell a label map from an image


@dataclass(frozen=True)
class FrameSource:
    """Where one 3D frame comes from: a file (with a time index for 4D files) or a DICOM folder
    (with a phase index when its series holds every phase)."""

    path: str
    index: int = 0

    def __str__(self) -> str:
        return f"{self.path}[{self.index}]" if self.index else self.path


@dataclass
class Case:
    name: str
    folder: str
    modality: str
    images: list[FrameSource]
    label_maps: list[FrameSource] = field(default_factory=list)
    reference_frame: str | None = None
    cycle_duration_s: float = 1.0
    overrides: dict[str, str] = field(default_factory=dict)
    modality_decision: dict = field(default_factory=dict)   # how `modality` was chosen: source, reason, stats

    @property
    def frames(self) -> list[str]:
        return [frame_id(i) for i in range(len(self.images))]

    @property
    def is_time_series(self) -> bool:
        return len(self.images) > 1

    @property
    def has_label_maps(self) -> bool:
        return bool(self.label_maps)


@dataclass(frozen=True)
class CohortProblem:
    case: str
    path: str
    message: str

    def __str__(self) -> str:
        return f"case '{self.case}' stage 'discovery' ({self.path}): {self.message}"


def frame_id(index: int) -> str:
    return f"{index:02d}"


def natural_key(text: str) -> list:
    """Sort key so that 'phase2' comes before 'phase10'."""
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", text)]


def natural_sorted(items, key=lambda x: x):
    return sorted(items, key=lambda x: natural_key(key(x)))


def discover_cohort(cohort_dir: str | Path, samples: str | Path | None = None,
                    label_pattern: str = "*label*", default_modality: str = "auto",
                    cycle_duration_s: float = 1.0, cache_dir: str | Path | None = None,
                    modality_detection: dict | ModalityParams | None = None,
                    modality_cache_dir: str | Path | None = None,
                    ) -> tuple[dict[str, Case], list[CohortProblem]]:
    """Return the valid cases (by name) and the problems found with the others. `cache_dir`:
    where to remember the phase counts of DICOM series (see `dicomio.phase_count`);
    `default_modality` `auto`: detected from frame 00 (`heartmodel.modality`) with the
    `modality_detection` settings, remembered in `modality_cache_dir`."""
    if not isinstance(modality_detection, ModalityParams):
        modality_detection = ModalityParams.from_config(modality_detection)
    cohort_dir = Path(cohort_dir)
    cases: dict[str, Case] = {}
    problems: list[CohortProblem] = []
    if samples:
        rows = read_samples_sheet(samples)
        entries = [(row["case"], Path(row.get("path") or cohort_dir / row["case"]), row) for row in rows]
    else:
        if not cohort_dir.is_dir():
            return {}, [CohortProblem("*", str(cohort_dir), "cohort folder does not exist")]
        entries = [(p.name, p, {}) for p in natural_sorted(cohort_dir.iterdir(), key=lambda p: p.name)
                   if p.is_dir() and not p.name.startswith(".")]
    for name, folder, row in entries:
        try:
            cases[name] = discover_case(name, folder, row, label_pattern, default_modality, cycle_duration_s,
                                        cache_dir, modality_detection, modality_cache_dir)
        except InputError as exc:
            problems.append(CohortProblem(name, str(folder), exc.reason))
        except Exception as exc:    # a malformed file must not stop the other cases
            problems.append(CohortProblem(name, str(folder), f"could not be read ({type(exc).__name__}: {exc})"))
    return cases, problems


def read_samples_sheet(path: str | Path) -> list[dict[str, str]]:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"samples sheet {path} does not exist")
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader((line for line in fh if line.strip() and not line.startswith("#")),
                                delimiter="\t")
        if not reader.fieldnames or "case" not in reader.fieldnames:
            raise InputError(f"samples sheet {path}: needs a tab-separated header with a 'case' column")
        rows = [{k.strip(): (v or "").strip() for k, v in row.items() if k} for row in reader]
    seen = set()
    for row in rows:
        if row["case"] in seen:
            raise InputError(f"samples sheet {path}: case '{row['case']}' is listed twice")
        seen.add(row["case"])
    return rows


def discover_case(name: str, folder: Path, row: dict[str, str], label_pattern: str,
                  default_modality: str, cycle_duration_s: float, cache_dir: str | Path | None = None,
                  modality_detection: ModalityParams = ModalityParams(),
                  modality_cache_dir: str | Path | None = None) -> Case:
    if not CASE_NAME.match(name):
        raise InputError("illegal case name: use letters, digits, '_', '-' or '.', starting with a letter or digit")
    if not folder.is_dir():
        raise InputError("case folder does not exist")
    sheet_labels = ([Path(p.strip()) if Path(p.strip()).is_absolute() else folder / p.strip()
                     for p in row["label_map"].split(",") if p.strip()] if row.get("label_map") else None)
    images, labels = _find_frames(folder, label_pattern, cache_dir, case=name, sheet_labels=sheet_labels)
    if labels and len(labels) not in (len(images),):
        raise InputError(f"{len(labels)} label map frame(s) for {len(images)} image frame(s); "
                         "give one label map per frame")
    sheet_modality = row.get("modality")
    decision = choose_modality(sheet_modality, None if sheet_modality else _dicom_modality_of(images),
                               default_modality, images[0], modality_detection, modality_cache_dir)
    reference = row.get("reference_frame") or None
    if reference is not None:
        if not reference.isdigit() or int(reference) >= len(images):
            raise InputError(f"reference_frame '{reference}' is not a frame index below {len(images)}")
        reference = frame_id(int(reference))
    duration = (float(row["cycle_duration_s"]) if row.get("cycle_duration_s")
                else _dicom_cycle_duration_of(images) or cycle_duration_s)
    if not duration > 0:
        raise InputError(f"cycle_duration_s must be positive, got {duration}")
    overrides = {k: v for k, v in row.items() if k not in SHEET_COLUMNS and v}
    return Case(name=name, folder=str(folder), modality=decision.modality, images=images, label_maps=labels,
                modality_decision={k: v for k, v in decision.to_dict().items() if k != "modality"},
                reference_frame=reference, cycle_duration_s=duration, overrides=overrides)


def _find_frames(folder: Path, label_pattern: str, cache_dir: str | Path | None = None, case: str | None = None,
                 sheet_labels: list[Path] | None = None) -> tuple[list[FrameSource], list[FrameSource]]:
    """The case's image frames and label maps. `sheet_labels`: the label maps the samples sheet
    names (then every other image file is an image and the label pattern is not used)."""
    entries = [p for p in natural_sorted(folder.iterdir(), key=lambda p: p.name) if not p.name.startswith(".")]
    files = [p for p in entries if p.is_file() and is_image_file(p)]
    series_ids = {p: dicom_series_ids(p) for p in entries if p.is_dir()}    # a GDCM scan each
    series_dirs = [p for p, ids in series_ids.items() if ids]
    if sheet_labels is not None:
        named = {p.resolve() for p in sheet_labels}
        label_files = sheet_labels
        image_files = [p for p in files if p.resolve() not in named]
    else:
        label_files = split_label_maps(files, label_pattern, names=(case or folder.name, folder.name),
                                       other_images=lambda: bool(series_dirs) or bool(dicom_series_ids(folder)))
        image_files = [p for p in files if p not in label_files]
    if image_files and series_dirs:
        raise InputError("holds both image files and DICOM series folders; keep one kind per case")
    if image_files:
        images = _image_sources(image_files)
    elif series_dirs:
        for p in series_dirs:
            if dicomio.phase_count(p, cache_dir) > 1:
                raise InputError(f"{p.name}: a DICOM series folder of a frame holds several time frames; "
                                 "give either one series per frame or one series with every phase")
        images = [FrameSource(str(p)) for p in series_dirs]
    elif dicom_series_ids(folder):
        # one series or stack: a 3D volume, or every phase of the cycle
        n_frames = dicomio.phase_count(folder, cache_dir)
        images = [FrameSource(str(folder), i) for i in range(n_frames)]
    else:
        raise InputError("no readable image (.nii, .nii.gz, .mha, .mhd, .nrrd or DICOM series) found")
    return images, _label_sources(label_files)


def split_label_maps(files: list[Path], label_pattern: str, names: tuple[str, ...] = (),
                     other_images=lambda: False) -> list[Path]:
    """Which of a case folder's image `files` are label maps. The pattern (shell, case-insensitive)
    is matched on the whole file name and on its own part: the name without the case name(s)
    `names` (whole words) and without the prefix every file's name shares (cut at a word
    boundary), so that a case called `oddlabels` or `unlabelled_07` keeps its images. Where the
    two disagree, or every file would be a label map while `other_images()` (DICOM series) says
    there are no other images, the voxels decide (`looks_like_label_map`). Raises InputError when
    even that leaves no image, naming the files and how to tell which is which."""
    pattern = label_pattern.lower()
    whole = {p: fnmatch.fnmatch(p.name.lower(), pattern) for p in files}
    if not any(whole.values()):
        return []
    own_names = distinguishing_names([p.name for p in files], names)
    own = {p: fnmatch.fnmatch(n, pattern) for p, n in zip(files, own_names)}
    checked: dict[Path, bool] = {}

    def by_content(p: Path) -> bool:
        if p not in checked:
            checked[p] = looks_like_label_map(p)
        return checked[p]

    labels = [p for p in files if (by_content(p) if whole[p] != own[p] else whole[p])]
    if labels and len(labels) == len(files) and not other_images():
        labels = [p for p in labels if by_content(p)]
        if len(labels) == len(files):
            listed = ", ".join(p.name for p in files)
            raise InputError(
                f"cannot tell the label maps from the images: every image file ({listed}) is a label map "
                f"by its name (label_pattern '{label_pattern}') and its voxels (few whole-number values), "
                "so no image is left; name the label map(s) in the samples sheet's label_map column (the "
                "case's other files are then its images), or rename the files so that only the label maps' "
                "names match label_pattern outside the case name")
    return labels


def distinguishing_names(file_names: list[str], names: tuple[str, ...] = ()) -> list[str]:
    """Lower-case file names without the case name(s) (as whole words) and without the prefix
    they all share (cut back to a word boundary; only with several files), leading '_', '-' or
    spaces left out."""
    out = [n.lower() for n in file_names]
    for name in sorted({n.lower() for n in names if n}, key=len, reverse=True):
        word = re.compile(rf"(?<![a-z0-9]){re.escape(name)}(?![a-z0-9])")
        out = [word.sub("", n).lstrip("_- ") for n in out]
    if len(out) > 1:
        prefix = len(os.path.commonprefix(out))
        while prefix and out[0][prefix - 1].isalnum() and any(prefix < len(n) and n[prefix].isalnum() for n in out):
            prefix -= 1
        out = [n[prefix:].lstrip("_- ") for n in out]
    return out


def looks_like_label_map(path: str | Path) -> bool:
    """Whether an image file's voxels look like a label map: one component, whole numbers, at
    most LABEL_MAX_VALUES distinct values (judged on an even sample of the voxels)."""
    try:
        header = image_header(Path(path))
    except InputError:
        return False        # unreadable: left to the image reader to report
    if header.GetNumberOfComponents() != 1:
        return False
    image = read_image(path, labels=True)       # kept: the view below does not keep the image alive
    array = sitk.GetArrayViewFromImage(image).ravel()
    sample = array[::max(1, array.size // LABEL_SAMPLE_VOXELS)]
    if sample.dtype.kind == "f" and not (np.isfinite(sample).all() and np.all(sample == np.round(sample))):
        return False
    return len(np.unique(sample)) <= LABEL_MAX_VALUES


def _image_sources(files: list[Path]) -> list[FrameSource]:
    counts = [check_image_layout(p) for p in files]
    if len(files) == 1 and counts[0] == 1 and _is_4d(files[0]):
        raise InputError(f"{files[0].name} is a 4D image with a single time frame; "
                         "save it as a 3D volume or add the missing frames")
    if len(files) == 1:
        return [FrameSource(str(files[0]), i) for i in range(counts[0])]
    if any(c > 1 for c in counts):
        raise InputError("several image files, some of them 4D; give one 4D file or several 3D files")
    return [FrameSource(str(p)) for p in files]


def _is_4d(path: Path) -> bool:
    return nifti_time_points(path) is not None


def _label_sources(files: list[Path]) -> list[FrameSource]:
    if not files:
        return []
    for p in files:
        if not p.exists():
            raise InputError(f"label map {p} does not exist")
    return _image_sources(files)


def _dicom_modality_of(images: list[FrameSource]) -> str | None:
    first = Path(images[0].path)
    if not first.is_dir():
        return None
    modality = dicom_modality(first)
    return {"CT": "CT", "MR": "MR", "MRI": "MR"}.get((modality or "").upper())


def write_problems(problems: list[CohortProblem], path: str | Path) -> None:
    """A TSV of cases that could not be set up, for the cohort summary."""
    from .atomic import write_text

    lines = ["case\tpath\treason"] + [f"{p.case}\t{p.path}\t{p.message}" for p in problems]
    write_text(path, "\n".join(lines) + "\n")


def _dicom_cycle_duration_of(images: list[FrameSource]) -> float | None:
    """R-R interval recorded in a time series' DICOM headers (beats the config default)."""
    first = Path(images[0].path)
    return dicomio.cycle_duration_s(first) if len(images) > 1 and first.is_dir() else None
