"""Which modality a case is (CT or MR), and why.

The samples sheet's `modality` column wins, then the DICOM Modality tag, then an explicit
`default_modality: CT|MR` in the config. With `default_modality: auto` (the default) the first
frame's intensities decide (`detect_modality`):

1. CT when at least `air_fraction` of the voxels are at or below `air_hu` (-500): air, lung
   or padding (-1000, -1024, -2048, -3024) in Hounsfield units. A chest field of view always
   holds plenty of them; MR is non-negative.
2. CT when at least `negative_fraction` of the voxels are clearly negative: at or below
   `negative_hu` (-50). That is fat (about -100 HU) in a tight crop with little air. Z-scored
   MR values (a few units) never reach -50.
   Both levels are lowered to -`negative_relative` x the 99th percentile where that is lower:
   MR values that dip below zero from interpolation or reconstruction are small against the
   image's range (a B-spline or sinc resampling of a hard-edged MR phantom: at most 0.25 % of
   the voxels below -0.1 x the 99th percentile, whatever the scale), CT air and fat are not.
3. Otherwise MR: non-negative (or nearly), arbitrary scale. A CT stored without its rescale
   (HU + 1024: air near 0, soft tissue near 1024) looks like that too; the reason then says
   so (where at least `air_fraction` is at or below 1024 + `air_hu` and the median above that
   lies at -50..150 HU after taking 1024 off; the MR phantom's lies near 700). It is normalised by percentiles like MR, the one normalisation that does not need the
   offset; give it in HU (RescaleIntercept applied) to have it normalised as CT.
4. A volume without spread (constant, or unreadable here): `fallback` (CT), said so.

The statistics come from a regular subsample of at most `sample_voxels` voxels. Discovery runs
at every Snakemake start, so a decision is remembered on disk (`cache_dir`) per image file (its
name, size and time) and the detection settings; one decision per case, from frame 00, so
every frame of a case is normalised alike.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from .atomic import write_json
from .errors import InputError

MODALITIES = ("CT", "MR")
DEFAULTS = ("auto",) + MODALITIES
UNSIGNED_CT_OFFSET = 1024.0          # HU + 1024: CT stored without RescaleIntercept
UNSIGNED_CT_BODY_HU = (-50.0, 150.0)  # ... the median of its body (no air, no lung) in HU: soft tissue, blood


@dataclass(frozen=True)
class ModalityParams:
    air_hu: float = -500.0
    air_fraction: float = 0.01
    negative_hu: float = -50.0
    negative_relative: float = 0.1
    negative_fraction: float = 0.01
    sample_voxels: int = 2_000_000
    fallback: str = "CT"

    @classmethod
    def from_config(cls, section: dict | None) -> "ModalityParams":
        known = {k: v for k, v in (section or {}).items() if k in cls.__dataclass_fields__}
        return cls(**known)


@dataclass(frozen=True)
class ModalityDecision:
    modality: str
    source: str                      # sheet | dicom | config | image | fallback
    reason: str
    stats: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def intensity_stats(array: np.ndarray, params: ModalityParams = ModalityParams()) -> dict:
    """Robust statistics of a volume's finite voxels (a regular subsample of at most
    `params.sample_voxels`)."""
    array = np.asarray(array)
    if array.size > params.sample_voxels > 0:
        step = int(math.ceil((array.size / params.sample_voxels) ** (1.0 / max(array.ndim, 1))))
        array = array[(slice(None, None, step),) * array.ndim]
    values = array.astype(np.float64, copy=False).ravel()
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"voxels": 0}
    p1, p50, p99 = (float(v) for v in np.percentile(values, [1.0, 50.0, 99.0]))
    relative = -params.negative_relative * abs(p99)
    air_level, negative_level = min(params.air_hu, relative), min(params.negative_hu, relative)
    stats = {"voxels": int(values.size), "min": float(values.min()), "p1": p1, "median": p50, "p99": p99,
             "max": float(values.max()), "air_level": air_level, "air_fraction": float(np.mean(values <= air_level)),
             "negative_level": negative_level, "negative_fraction": float(np.mean(values <= negative_level))}
    body = values[values > UNSIGNED_CT_OFFSET + params.air_hu]
    stats["unsigned_air_fraction"] = float(np.mean(values <= UNSIGNED_CT_OFFSET + params.air_hu))
    stats["unsigned_body_median"] = float(np.median(body)) if body.size else None
    return stats


def detect_modality(array: np.ndarray, params: ModalityParams = ModalityParams()) -> ModalityDecision:
    """CT or MR from a volume's intensities, with the reason (see the module docstring)."""
    s = intensity_stats(array, params)
    if s["voxels"] == 0 or s["p99"] <= s["p1"]:
        spread = "no finite voxels" if s["voxels"] == 0 else f"1st and 99th percentiles both {s['p1']:.4g}"
        return ModalityDecision(_fallback(params), "fallback",
                                f"intensities tell nothing ({spread}): {_fallback(params)} assumed "
                                "(modality_detection.fallback)", s)
    summary = f"min {s['min']:.4g}, median {s['median']:.4g}, 99th percentile {s['p99']:.4g}"
    if s["air_fraction"] >= params.air_fraction:
        return ModalityDecision("CT", "image", f"CT: {_pct(s['air_fraction'])} of the voxels at or below "
                                f"{s['air_level']:.4g} (air, lung or padding in Hounsfield units); {summary}", s)
    if s["negative_fraction"] >= params.negative_fraction:
        return ModalityDecision("CT", "image", f"CT: little air ({_pct(s['air_fraction'])} at or below "
                                f"{s['air_level']:.4g}) but {_pct(s['negative_fraction'])} of the voxels at or below "
                                f"{s['negative_level']:.4g}, far below zero for their range (fat in Hounsfield "
                                f"units; MR is non-negative); {summary}", s)
    values = ("non-negative values of arbitrary scale" if s["min"] >= 0 else
              "values of arbitrary scale, their negatives small against their range (interpolation, "
              "reconstruction or a normalised scale)")
    reason = (f"MR: no Hounsfield air or fat ({_pct(s['air_fraction'])} at or below {s['air_level']:.4g}, "
              f"{_pct(s['negative_fraction'])} at or below {s['negative_level']:.4g}): {values}; {summary}")
    s["unsigned_ct_like"] = _looks_unsigned_ct(s, params)
    if s["unsigned_ct_like"]:
        reason += (f"; note: air near 0 and the body's median {s['unsigned_body_median']:.4g} near "
                   f"{UNSIGNED_CT_OFFSET:g}, as in a CT stored without its rescale (HU + {UNSIGNED_CT_OFFSET:g}): "
                   "normalised by percentiles either way; give such a CT in Hounsfield units to have it "
                   "normalised as CT")
    return ModalityDecision("MR", "image", reason, s)


def _looks_unsigned_ct(s: dict, params: ModalityParams) -> bool:
    median = s.get("unsigned_body_median")
    return (s["min"] >= 0 and median is not None and s["unsigned_air_fraction"] >= params.air_fraction
            and UNSIGNED_CT_BODY_HU[0] <= median - UNSIGNED_CT_OFFSET <= UNSIGNED_CT_BODY_HU[1])


def _fallback(params: ModalityParams) -> str:
    value = str(params.fallback).upper()
    if value not in MODALITIES:
        raise InputError(f"modality_detection.fallback '{params.fallback}' is not one of {', '.join(MODALITIES)}")
    return value


def _pct(fraction: float) -> str:
    return f"{100.0 * fraction:.3g} %"


def choose_modality(sheet: str | None, dicom: str | None, default: str, first_frame,
                    params: ModalityParams = ModalityParams(),
                    cache_dir: str | os.PathLike | None = None) -> ModalityDecision:
    """The case's modality: the sheet's, else the DICOM tag's, else the config's `CT`/`MR`, else
    (`auto`) detected from `first_frame` (a `cohort.FrameSource`: `path`, `index`)."""
    if sheet:
        value = sheet.strip().upper()
        if value not in MODALITIES:
            raise InputError(f"modality '{value}' is not one of {', '.join(MODALITIES)}")
        return ModalityDecision(value, "sheet", "the samples sheet's modality column")
    if dicom:
        return ModalityDecision(dicom, "dicom", "the DICOM Modality tag")
    value = str(default).strip()
    if value.upper() in MODALITIES:
        return ModalityDecision(value.upper(), "config", "default_modality in the config")
    if value.lower() != "auto":
        raise InputError(f"default_modality '{default}' is not one of {', '.join(DEFAULTS)}")
    return detect_frame_modality(first_frame, params, cache_dir)


def detect_frame_modality(source, params: ModalityParams = ModalityParams(),
                          cache_dir: str | os.PathLike | None = None) -> ModalityDecision:
    """`detect_modality` of one frame (`source.path`, `source.index`), remembered in `cache_dir`.
    An image that cannot be read here gets the fallback: preprocessing reports why it cannot."""
    try:
        cache = Path(cache_dir) / f"{_source_stamp(source, params)}.json" if cache_dir is not None else None
    except OSError:
        cache = None
    if cache is not None:
        try:
            return ModalityDecision(**json.loads(cache.read_text(encoding="utf-8"))["decision"])
        except (OSError, ValueError, KeyError, TypeError):
            pass
    try:
        decision = detect_modality(read_frame_array(source), params)
    except Exception as exc:                        # noqa: BLE001  (the preprocess stage says what is wrong)
        return ModalityDecision(_fallback(params), "fallback",
                                f"image not readable to decide ({type(exc).__name__}: {exc}): "
                                f"{_fallback(params)} assumed (modality_detection.fallback)")
    if cache is not None:
        try:
            write_json(cache, {"source": f"{os.path.abspath(source.path)}[{source.index}]",
                               "decision": decision.to_dict()})
        except OSError:
            pass                                    # a read-only results folder only costs time
    return decision


def read_frame_array(source) -> np.ndarray:
    """The voxels of frame `source.index` of `source.path` (a 4D file: only that frame is read;
    DICOM with its rescale applied), without preprocessing's checks."""
    from .imageio import read_frame

    return sitk.GetArrayFromImage(read_frame(source.path, int(source.index)))


def _source_stamp(source, params: ModalityParams) -> str:
    """Hash of the frame's path and index, its file's (or folder's files') sizes and times, and
    the detection settings: a rewritten image or a changed setting decides again."""
    path = os.path.abspath(source.path)
    digest = hashlib.sha1(f"{path}\n{source.index}\n{json.dumps(asdict(params), sort_keys=True)}".encode())
    if os.path.isdir(path):
        with os.scandir(path) as entries:
            for entry in sorted(entries, key=lambda e: e.name):
                info = entry.stat()
                digest.update(f"\n{entry.name}\t{info.st_size}\t{info.st_mtime_ns}".encode())
    else:
        info = os.stat(path)
        digest.update(f"\n{info.st_size}\t{info.st_mtime_ns}".encode())
    return digest.hexdigest()
