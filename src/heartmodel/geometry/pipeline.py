"""All geometry stages in one call (what the rules do one file at a time)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import SimpleITK as sitk

from .cleanup import CleanupParams, cleanup_label_map
from .meshutil import TriMesh
from .remesh import RemeshParams, remesh_model
from .surface import SurfaceParams, mask_surface
from .tetmesh import TetmeshParams, TetModel, tetrahedralize
from .trim import TrimParams, trim_and_cap


@dataclass
class GeometryParams:
    cleanup: CleanupParams = field(default_factory=CleanupParams)
    surface: SurfaceParams = field(default_factory=SurfaceParams)
    trim: TrimParams = field(default_factory=TrimParams)
    remesh: RemeshParams = field(default_factory=RemeshParams)
    tetmesh: TetmeshParams = field(default_factory=TetmeshParams)

    @classmethod
    def from_config(cls, config: dict) -> "GeometryParams":
        return cls(CleanupParams.from_config(config.get("cleanup")), SurfaceParams.from_config(config.get("surface")),
                   TrimParams.from_config(config.get("trim")), RemeshParams.from_config(config.get("remesh")),
                   TetmeshParams.from_config(config.get("tetmesh")))


@dataclass
class ModelResult:
    cleaned: sitk.Image
    surface: TriMesh
    trimmed: TriMesh
    remeshed: TriMesh
    tets: TetModel
    trim_record: dict
    warnings: list[str]
    seconds: dict[str, float]


def build_model(label_map: sitk.Image, params: GeometryParams | None = None, threads: int = 1) -> ModelResult:
    params = params or GeometryParams()
    warnings: list[str] = []
    seconds = {}

    def timed(name, fn, *args, **kwargs):
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        seconds[name] = time.perf_counter() - start
        return out

    cleaned = timed("cleanup", cleanup_label_map, label_map, params.cleanup)
    surface = timed("surface", mask_surface, cleaned, params.surface)
    trimmed, record = timed("trim", trim_and_cap, surface, cleaned, params.trim, warn=warnings.append)
    remeshed = timed("remesh", remesh_model, trimmed, params.remesh)
    tets = timed("tetmesh", tetrahedralize, remeshed, params.tetmesh, threads=threads)
    record["warnings"] = list(warnings)
    return ModelResult(cleaned, surface, trimmed, remeshed, tets, record, warnings, seconds)
