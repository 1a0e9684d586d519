"""Run utilities: run directories and JSON artifacts, loggers, checkpoints, seeding, progress, timers."""
from .checkpoint import load_checkpoint, save_checkpoint
from .progress import Progress, SectionTimer, format_duration
from .run import RunDir, log_scalars, make_logger, seed_everything, to_jsonable, write_json_atomic

__all__ = [
    "RunDir",
    "make_logger",
    "log_scalars",
    "save_checkpoint",
    "load_checkpoint",
    "seed_everything",
    "Progress",
    "SectionTimer",
    "format_duration",
    "to_jsonable",
    "write_json_atomic",
]
