"""Run one workflow stage for one case: logging, clear errors, failure records.

Every `workflow/scripts/*.py` calls `run_stage(snakemake, "<stage>", body)`; `body` receives
a `StageContext` and does the work. On failure the reason is logged, written to
`<results>/<case>/status/<stage>.failed` (read by the cohort summary) and the job exits
non-zero with a one-line message naming the case and the stage.
"""

from __future__ import annotations

import logging
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from .atomic import write_text
from .errors import StageError

LOG_FORMAT = "%(asctime)s %(levelname)s [%(name)s] %(message)s"


@dataclass
class StageContext:
    case: str
    stage: str
    frame: str | None               # the job's frame; a per-case stage sets the one it works on
    logger: logging.Logger
    threads: int = 1
    warnings: list[str] = field(default_factory=list)

    def warn(self, message: str) -> None:
        """A warning worth surfacing in QC (e.g. a trimming distance that had to be reduced)."""
        self.warnings.append(message)
        self.logger.warning(message)


def status_dir(results: str | os.PathLike, case: str) -> Path:
    return Path(results) / case / "status"


def failure_marker(results: str | os.PathLike, case: str, stage: str, frame: str | None = None) -> Path:
    name = f"{stage}_frame{frame}" if frame is not None else stage
    return status_dir(results, case) / f"{name}.failed"


def configure_logging(log_file: str | os.PathLike | None, name: str) -> logging.Logger:
    root = logging.getLogger()
    root.handlers.clear()
    root.setLevel(logging.INFO)
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if log_file:
        Path(log_file).parent.mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(log_file, mode="w"))
    for handler in handlers:
        handler.setFormatter(logging.Formatter(LOG_FORMAT))
        root.addHandler(handler)
    return logging.getLogger(name)


def limit_threads(threads: int) -> None:
    """Keep numerical libraries within the cores the scheduler gave the job."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "ITK_GLOBAL_DEFAULT_NUMBER_OF_THREADS"):
        os.environ[var] = str(threads)
    try:
        import SimpleITK as sitk

        sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(threads)
    except ImportError:  # pragma: no cover - SimpleITK is a hard dependency
        pass


def run_stage(smk: Any, stage: str, body: Callable[[StageContext], Any]) -> Any:
    """Execute `body` as stage `stage` of the case in `smk.wildcards.case`."""
    wildcards = dict(smk.wildcards.items()) if hasattr(smk.wildcards, "items") else {}
    case = wildcards.get("case", "cohort")
    frame = wildcards.get("frame")
    log_file = smk.log[0] if len(smk.log) else None
    logger = configure_logging(log_file, f"{stage}:{case}" + (f":frame{frame}" if frame else ""))
    threads = int(getattr(smk, "threads", 1) or 1)
    limit_threads(threads)
    results = smk.config.get("results", "results")
    marker = failure_marker(results, case, stage, frame)
    ctx = StageContext(case=case, stage=stage, frame=frame, logger=logger, threads=threads)
    start = time.perf_counter()
    logger.info("start")
    try:
        result = body(ctx)
    except Exception as exc:  # every failure becomes one clear line + a record
        reason = exc.reason if isinstance(exc, StageError) else f"{type(exc).__name__}: {exc}"
        # ctx.frame: a per-case stage that works through its frames names the one that failed
        message = f"case '{case}' stage '{stage}'" + (f" frame {ctx.frame}" if ctx.frame else "") + f": {reason}"
        logger.debug(traceback.format_exc())
        logger.error(message)
        if not isinstance(exc, StageError):
            logger.error("traceback:\n%s", traceback.format_exc())
        write_text(marker, message + "\n")
        print(f"ERROR {message}", file=sys.stderr)
        raise SystemExit(1) from None
    if marker.exists():
        marker.unlink()
    logger.info("done in %.1f s", time.perf_counter() - start)
    return result
