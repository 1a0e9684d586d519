"""Run utilities: run directories and JSON artifacts, loggers, checkpoints, timers."""
from .checkpoint import CHECKPOINT_FILE, load_checkpoint, read_torch_file, save_checkpoint
from .run import (CorruptFileError, Interrupted, RefusedError, RunDir, denormals_flushed, log_scalars, make_logger, read_json, replace_atomically,
                  seed_everything, seeded, to_jsonable, write_json_atomic)
from .timing import SectionTimer, UpdateStats

__all__ = [
    "CHECKPOINT_FILE",
    "CorruptFileError",
    "Interrupted",
    "RefusedError",
    "RunDir",
    "SectionTimer",
    "UpdateStats",
    "denormals_flushed",
    "load_checkpoint",
    "log_scalars",
    "make_logger",
    "read_json",
    "read_torch_file",
    "replace_atomically",
    "save_checkpoint",
    "seed_everything",
    "seeded",
    "to_jsonable",
    "write_json_atomic",
]
