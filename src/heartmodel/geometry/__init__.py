"""Stages 3-7: label map -> cleaned mask -> surface -> trimmed, capped, remeshed, tetrahedral LV model.

In-memory API (no Snakemake needed):

    from heartmodel.geometry import build_model
    model = build_model(label_map)            # every stage at its defaults
    model.tets.points, model.tets.tets        # the TetModel; write_mesh_complete(model.tets, folder)

Stage functions: cleanup.cleanup_label_map, surface.mask_surface, trim.trim_and_cap,
remesh.remesh_model, tetmesh.tetrahedralize, meshcomplete.write_mesh_complete,
meshqc.mesh_quality_record. Reusable measures live in `quality`; plane fitting and the valve
planes in `planes`.
"""

from .pipeline import GeometryParams, ModelResult, build_model

__all__ = ["GeometryParams", "ModelResult", "build_model"]
