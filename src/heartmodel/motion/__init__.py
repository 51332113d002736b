"""Motion of the reference mesh over the cardiac cycle (stages 8-9).

- `registration`: reference frame -> frame displacement fields (elastix, SimpleITK demons / B-spline, ANTs SyN)
- `propagate`: reference tet mesh moved by a field, caps planar, collapsed tets repaired
- `interpolate` / `cycle`: periodic interpolation in time, checks of every state, outputs
- `volume`: LV volume curve, ejection fraction, systole/diastole
- `synthetic`: a small heart with known motion for tests and benchmarks
"""

from .model import MeshModel, load_mesh_model, moved_grid
from .propagate import PropagationParams, propagate_mesh
from .registration import RegistrationParams, identity_field, register_frame, register_to_reference

__all__ = ["MeshModel", "load_mesh_model", "moved_grid", "PropagationParams", "propagate_mesh",
           "RegistrationParams", "identity_field", "register_frame", "register_to_reference"]
