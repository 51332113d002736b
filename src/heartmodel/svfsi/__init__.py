"""svMultiPhysics (svFSI) solver input: prescribed-motion files, solver XML, simulation folder."""

from .displacement import read_displacement_file, write_displacement_file
from .simulation import SimulationParams, build_simulation, phase_segments

__all__ = ["read_displacement_file", "write_displacement_file", "SimulationParams", "build_simulation",
           "phase_segments"]
