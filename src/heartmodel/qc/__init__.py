"""Quality control: per-case figures and metrics, the cohort summary/report, truth evaluation.

Everything here reads the stage outputs under `results/{case}/...` tolerantly: a missing or
oddly shaped optional file leaves a gap in the report, never an exception, so the summary
can be written after any mix of finished and failed cases.
"""

from .params import QCParams

__all__ = ["QCParams"]
