"""Reading and writing VTK meshes atomically."""

from __future__ import annotations

import os
from pathlib import Path

import vtk

from .atomic import atomic_path

_WRITERS = {".vtp": vtk.vtkXMLPolyDataWriter, ".vtu": vtk.vtkXMLUnstructuredGridWriter}
_READERS = {".vtp": vtk.vtkXMLPolyDataReader, ".vtu": vtk.vtkXMLUnstructuredGridReader}


def write_mesh(mesh, path: str | os.PathLike, binary: bool = True) -> None:
    path = Path(path)
    writer = _WRITERS[path.suffix]()
    with atomic_path(path) as tmp:
        writer.SetFileName(str(tmp))
        writer.SetInputData(mesh)
        if binary:
            writer.SetDataModeToAppended()
            writer.SetCompressorTypeToZLib()
        else:
            writer.SetDataModeToAscii()
        if not writer.Write():
            raise OSError(f"could not write {path}")


def read_mesh(path: str | os.PathLike):
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(path)
    reader = _READERS[path.suffix]()
    reader.SetFileName(str(path))
    reader.Update()
    return reader.GetOutput()
