"""Where the stage outputs of a case live, and tolerant readers for them.

Other stages own these files and their exact shape may change: every reader here returns
None / empty for a missing or unreadable file and accepts a few spellings of each field.
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

FRAME_FILE = re.compile(r"^frame(\d\d)\.(nii\.gz|vtu)$")
MARKER = re.compile(r"^(?P<stage>.+?)(?:_frame(?P<frame>\d\d))?\.failed$")
LOG_WARNING = re.compile(r"\bWARNING\b\s*(?:\[[^\]]*\]\s*)?(?P<message>.*)")


@dataclass(frozen=True)
class CasePaths:
    results: Path
    case: str

    @property
    def root(self) -> Path:
        return Path(self.results) / self.case

    def image(self, frame: str) -> Path:
        return self.root / "images" / f"frame{frame}.nii.gz"

    def segmentation(self, frame: str) -> Path:
        return self.root / "segmentation" / f"frame{frame}.nii.gz"

    def cleanup(self, frame: str) -> Path:
        return self.root / "cleanup" / f"frame{frame}.nii.gz"

    def cleanup_record(self, frame: str) -> Path:
        return self.root / "cleanup" / f"frame{frame}.json"

    def motion(self, frame: str) -> Path:
        return self.root / "motion" / f"frame{frame}.vtu"

    @property
    def reference_json(self) -> Path:
        return self.root / "reference.json"

    @property
    def volume_mesh(self) -> Path:
        return self.root / "mesh-complete" / "mesh-complete.mesh.vtu"

    def face(self, name: str) -> Path:
        return self.root / "mesh-complete" / "mesh-surfaces" / f"{name}.vtp"

    @property
    def surface(self) -> Path:
        return self.root / "model" / "remeshed.vtp"

    @property
    def volume_curve(self) -> Path:
        return self.root / "motion" / "volume_curve.csv"

    @property
    def simulation_json(self) -> Path:
        return self.root / "simulation" / "simulation.json"

    @property
    def qc(self) -> Path:
        return self.root / "qc"

    @property
    def mesh_json(self) -> Path:
        return self.qc / "mesh.json"

    @property
    def metrics_json(self) -> Path:
        return self.qc / "metrics.json"

    @property
    def benchmarks(self) -> Path:
        return self.root / "benchmarks"

    @property
    def status(self) -> Path:
        return self.root / "status"

    def frames(self) -> list[str]:
        """Frame ids that reached the results folder (preprocessed images)."""
        return sorted(m.group(1) for p in (self.root / "images").glob("frame*.nii.gz")
                      if (m := FRAME_FILE.match(p.name)))

    def motion_frames(self) -> list[str]:
        return sorted(m.group(1) for p in (self.root / "motion").glob("frame*.vtu")
                      if (m := FRAME_FILE.match(p.name)))


def read_json(path: str | Path) -> dict | None:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def finite(value) -> float | None:
    """A plain float, or None for missing / non-numeric / NaN values."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def per_frame(value) -> dict[str, float]:
    """{'00': v, ...} from a dict keyed by frame id/int, or a list in frame order."""
    if isinstance(value, dict):
        items = value.items()
    elif isinstance(value, (list, tuple)):
        items = enumerate(value)
    else:
        return {}
    out = {}
    for key, v in items:
        key = str(key).removeprefix("frame")
        if key.isdigit() and (number := finite(v)) is not None:
            out[f"{int(key):02d}"] = number
    return dict(sorted(out.items()))


def find_key(data, *names):
    """The first value whose key is one of `names` (case-insensitive), searched depth-first."""
    if isinstance(data, dict):
        lowered = {str(k).lower(): v for k, v in data.items()}
        for name in names:   # in the order asked: the first name is the preferred spelling
            if name.lower() in lowered:
                return lowered[name.lower()]
        for value in data.values():
            found = find_key(value, *names)
            if found is not None:
                return found
    return None


def reference_frame(paths: CasePaths) -> str | None:
    data = read_json(paths.reference_json) or {}
    frame = data.get("frame", data.get("reference_frame"))
    if frame is None:
        return None
    frame = str(frame).removeprefix("frame")
    return f"{int(frame):02d}" if frame.isdigit() else None


def reference_volumes(paths: CasePaths) -> dict[str, float]:
    """LV volumes per frame as recorded by the reference-frame choice."""
    data = read_json(paths.reference_json) or {}
    return per_frame(data.get("lv_volume_ml") or data.get("lv_volumes_ml") or data.get("volumes_ml"))


@dataclass
class Failure:
    stage: str
    frame: str | None
    reason: str
    marker: str

    @property
    def where(self) -> str:
        return self.stage + (f" (frame {self.frame})" if self.frame else "")


def read_failures(paths: CasePaths) -> list[Failure]:
    failures = []
    for marker in sorted(paths.status.glob("*.failed")):
        match = MARKER.match(marker.name)
        try:
            reason = marker.read_text(encoding="utf-8").strip().splitlines()[0]
        except (OSError, IndexError):
            reason = "(empty failure record)"
        # the marker line repeats "case 'X' stage 'Y' [frame NN]: " before the reason
        reason = re.sub(r"^case '[^']*' stage '[^']*'(?: frame \d+)?:\s*", "", reason)
        failures.append(Failure(match.group("stage"), match.group("frame"), reason, str(marker)))
    return failures


def read_benchmarks(paths: CasePaths) -> dict[str, dict[str, float]]:
    """{rule[_frameNN]: {'s': seconds, 'max_rss_mb': MB}} from Snakemake benchmark TSVs."""
    out = {}
    for tsv in sorted(paths.benchmarks.glob("*.tsv")):
        try:
            with tsv.open(newline="", encoding="utf-8") as fh:
                rows = list(csv.DictReader(fh, delimiter="\t"))
        except OSError:
            continue
        if not rows:
            continue
        last = rows[-1]   # with `repeat()` there are several rows: the last run counts
        seconds, rss = finite(last.get("s")), finite(last.get("max_rss"))
        if seconds is not None:
            out[tsv.stem] = {"s": seconds, "max_rss_mb": rss}
    return out


def stage_of(benchmark_name: str) -> str:
    """'segment_frame03' -> 'segment' (per-frame rules are summed per rule)."""
    return re.sub(r"_?frame\d\d$", "", benchmark_name)


def log_warnings(logs_dir: str | Path, case: str, limit: int = 200) -> list[str]:
    """'<log name>: message' for every WARNING line of the case's logs."""
    found = []
    for log in sorted(Path(logs_dir, case).glob("*.log")):
        try:
            lines = log.read_text(errors="replace").splitlines()
        except OSError:
            continue
        for line in lines:
            match = LOG_WARNING.search(line)
            if match:
                found.append(f"{log.stem}: {match.group('message').strip()}")
                if len(found) >= limit:
                    return found
    return found


@dataclass
class VolumeCurve:
    frames: dict[str, float] = field(default_factory=dict)   # frame id -> mL
    frame_times_s: dict[str, float] = field(default_factory=dict)
    times_s: list[float] = field(default_factory=list)       # dense (interpolated) curve
    volumes_ml: list[float] = field(default_factory=list)
    ef: float | None = None
    source: str = ""


def _column(header: list[str], *needles: str, avoid: tuple[str, ...] = ()) -> str | None:
    for needle in needles:
        for name in header:
            low = name.lower()
            if needle in low and not any(a in low for a in avoid):
                return name
    return None


def read_volume_curve(paths: CasePaths) -> VolumeCurve | None:
    """The motion stage's volume curve: frame samples and, when given, the interpolated curve."""
    path = paths.volume_curve
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError:
        return None
    if not rows:
        return None
    header = list(rows[0])
    vol = _column(header, "lv_volume", "volume", "vol", avoid=("error", "truth"))
    time = _column(header, "time", "t_s")
    frame = _column(header, "frame")
    kind = _column(header, "kind", "source", "interpolated", "type")
    if vol is None:
        return None
    curve = VolumeCurve(source=str(path))
    for row in rows:
        v = finite(row.get(vol))
        if v is None:
            continue
        t = finite(row.get(time)) if time else None
        f = (row.get(frame) or "").strip() if frame else ""
        is_sample = f.replace(".0", "").isdigit() and (
            not kind or str(row.get(kind, "")).lower() in ("frame", "sample", "false", "0", "measured", ""))
        if is_sample:
            fid = f"{int(float(f)):02d}"
            curve.frames[fid] = v
            if t is not None:
                curve.frame_times_s[fid] = t
        if t is not None:
            curve.times_s.append(t)
            curve.volumes_ml.append(v)
    ef_col = next((h for h in header if h.lower() in ("ef", "ef_percent", "ef_pct") or "ejection" in h.lower()), None)
    if ef_col:
        curve.ef = next((x for r in rows if (x := finite(r.get(ef_col))) is not None), None)
    for extra in sorted(path.parent.glob("*.json")):
        data = read_json(extra) or {}
        value = finite(find_key(data, "ef", "ejection_fraction"))
        if value is not None and curve.ef is None:
            curve.ef = value
    if curve.ef is not None and curve.ef > 1.5:   # given in percent
        curve.ef /= 100.0
    order = sorted(range(len(curve.times_s)), key=curve.times_s.__getitem__)
    curve.times_s = [curve.times_s[i] for i in order]
    curve.volumes_ml = [curve.volumes_ml[i] for i in order]
    return curve if curve.frames or curve.volumes_ml else None
