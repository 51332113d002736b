"""Offscreen VTK pictures of a model coloured by face; run as a child process.

VTK's offscreen rendering can abort the whole process on a machine without a usable
OpenGL/EGL, so `figures.model_figure` runs this module with `python -m` and a timeout
and falls back to matplotlib when it fails.

    python -m heartmodel.qc.render model.vtp OUT_PREFIX anterior+left posterior+right [--size 640]
writes OUT_PREFIX_<n>.png for the n-th view (0, 1, ...).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

# camera directions (from the model towards the camera) in LPS patient axes; a view is one
# name or several joined by '+', e.g. "posterior+right+superior"
DIRECTIONS = {
    "anterior": (0, -1, 0), "posterior": (0, 1, 0), "left": (1, 0, 0), "right": (-1, 0, 0),
    "superior": (0, 0, 1), "inferior": (0, 0, -1),
}


def view_direction(view: str) -> tuple[np.ndarray, np.ndarray]:
    """Unit camera direction and view-up (superior, or anterior when looking along the body axis)."""
    try:
        d = np.sum([DIRECTIONS[name.strip().lower()] for name in view.split("+")], axis=0).astype(float)
    except KeyError:
        raise ValueError(f"view '{view}': use {', '.join(DIRECTIONS)} joined by '+'") from None
    if np.linalg.norm(d) == 0:
        raise ValueError(f"view '{view}': the directions cancel out")
    d /= np.linalg.norm(d)
    up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.95 else np.array([0.0, -1.0, 0.0])
    return d, up


# ModelFaceID -> RGB (1 wall, 2 mitral, 3 aortic)
FACE_COLOURS = {1: (0.85, 0.42, 0.38), 2: (0.23, 0.45, 0.85), 3: (0.25, 0.70, 0.35)}
FACE_NAMES = {1: "wall", 2: "mitral", 3: "aortic"}


def render_views(surface_path: str, out_prefix: str, views: list[str], size: int = 640) -> list[str]:
    import vtk

    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(surface_path)
    reader.Update()
    surface = reader.GetOutput()
    if surface.GetNumberOfCells() == 0:
        raise ValueError(f"{surface_path}: empty surface")
    lut = vtk.vtkLookupTable()
    lut.SetNumberOfTableValues(4)
    lut.SetTableRange(0, 3)
    lut.SetTableValue(0, 0.6, 0.6, 0.6, 1.0)
    for face, rgb in FACE_COLOURS.items():
        lut.SetTableValue(face, *rgb, 1.0)
    lut.Build()
    normals = vtk.vtkPolyDataNormals()
    normals.SetInputData(surface)
    normals.SetFeatureAngle(60.0)   # keep cap rims sharp, smooth shading elsewhere
    mapper = vtk.vtkPolyDataMapper()
    mapper.SetInputConnection(normals.GetOutputPort())
    if surface.GetCellData().GetArray("ModelFaceID") is not None:
        mapper.SetScalarModeToUseCellFieldData()
        mapper.SelectColorArray("ModelFaceID")
        mapper.SetLookupTable(lut)
        mapper.SetScalarRange(0, 3)
        mapper.ScalarVisibilityOn()
    else:
        mapper.ScalarVisibilityOff()
    actor = vtk.vtkActor()
    actor.SetMapper(mapper)
    actor.GetProperty().SetAmbient(0.25)
    actor.GetProperty().SetDiffuse(0.8)
    renderer = vtk.vtkRenderer()
    renderer.AddActor(actor)
    renderer.SetBackground(1.0, 1.0, 1.0)
    window = vtk.vtkRenderWindow()
    window.SetOffScreenRendering(1)
    window.AddRenderer(renderer)
    window.SetSize(size, size)
    centre = surface.GetCenter()
    written = []
    for view in views:
        direction, up = view_direction(view)
        camera = renderer.GetActiveCamera()
        camera.SetFocalPoint(*centre)
        camera.SetPosition(*(c + 500.0 * d for c, d in zip(centre, direction)))
        camera.SetViewUp(*up)
        renderer.ResetCamera()
        window.Render()
        grab = vtk.vtkWindowToImageFilter()
        grab.SetInput(window)
        grab.ReadFrontBufferOff()
        grab.Update()
        writer = vtk.vtkPNGWriter()
        path = f"{out_prefix}_{len(written)}.png"
        writer.SetFileName(path)
        writer.SetInputConnection(grab.GetOutputPort())
        writer.Write()
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("surface")
    parser.add_argument("out_prefix")
    parser.add_argument("views", nargs="+", help="e.g. anterior+left posterior+right+superior")
    parser.add_argument("--size", type=int, default=640)
    args = parser.parse_args(argv)
    render_views(args.surface, args.out_prefix, args.views, args.size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
