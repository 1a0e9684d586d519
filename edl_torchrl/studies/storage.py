"""A sweep's trial directories in shared storage, for clusters whose nodes share no disk.

``SweepStorage(uri)`` is a directory on any filesystem pyarrow opens (the ones Ray Tune's ``storage_path``
takes: a local or NFS path, ``s3://``, ``gs://``), holding one sweep's trials in the layout of its ``--out``:
``<storage>/<setting>/seed_<s>/``. A trial runs in its Ray trial directory on whatever node Ray picks, pulls
its earlier files from storage first (so it resumes from its last checkpoint), and pushes what changed as it
runs (:class:`Mirror`), its checkpoint as soon as the recipe writes it. The driver pulls every trial back
into ``--out``, where summaries, figures and resume read it as on one machine.

Files go up in the order the recipe wrote them (oldest first), each written under a temporary name and then
moved into place, so a push cut short by a dying node leaves storage as the run directory was a moment
earlier, never a half-written checkpoint. Tune's own experiment state lives beside the trials (``_ray``),
so Tune's ``storage_path`` and the trials are in one place. Ray Tune's artifact syncing is not used: its
trial directories are named per Tune experiment, while a sweep's trials keep their names over every rerun
(that is what lets a rerun find and resume them).
"""
from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterable
from pathlib import Path

__all__ = ["Mirror", "SweepStorage", "TUNE_DIR"]

#: Where Ray Tune keeps its experiment state inside the storage.
TUNE_DIR = "_ray"
#: Never mirrored: a run's lock names a process on one node (elsewhere it would read as held), and
#: temporary files of atomic writes are half-written by definition.
_LOCAL_ONLY = ("run.lock",)
_PARTIAL = ".partial"


def _local_only(relative: str) -> bool:
    name = relative.rsplit("/", 1)[-1]
    return name in _LOCAL_ONLY or name.endswith(_PARTIAL) or (name.startswith(".") and name.endswith(".tmp"))


def local_files(directory: Path) -> dict[str, tuple[int, int]]:
    """``relative path -> (size, mtime in ns)`` of every file under ``directory`` that is mirrored."""
    files = {}
    for root, _, names in os.walk(directory):
        for name in names:
            path = Path(root) / name
            relative = path.relative_to(directory).as_posix()
            if _local_only(relative):
                continue
            try:
                stat = path.stat()
            except FileNotFoundError:  # replaced while we looked
                continue
            files[relative] = (stat.st_size, stat.st_mtime_ns)
    return files


class SweepStorage:
    """One sweep's directory in storage (see the module docstring); ``uri`` is a path or a pyarrow URI."""

    def __init__(self, uri: str) -> None:
        import pyarrow.fs

        self.uri = str(uri)
        if "://" in self.uri:
            try:
                self.fs, self.root = pyarrow.fs.FileSystem.from_uri(self.uri)
            except pyarrow.ArrowInvalid as err:  # an unknown scheme, or a filesystem pyarrow was built without
                raise ValueError(f"{self.uri}: {err}") from None
        else:  # a plain path, relative or absolute
            self.fs, self.root = pyarrow.fs.LocalFileSystem(), str(Path(self.uri).resolve())
        self.root = self.root.rstrip("/")

    def __repr__(self) -> str:
        return f"SweepStorage({self.uri!r})"

    def path(self, *parts: str) -> str:
        return "/".join([self.root, *(p.strip("/") for p in parts if p)])

    @property
    def tune_path(self) -> str:
        """Ray Tune's ``storage_path`` for this sweep (a URI when the storage is one)."""
        return f"{self.uri.rstrip('/')}/{TUNE_DIR}" if "://" in self.uri else str(Path(self.root) / TUNE_DIR)

    def remote_files(self, key: str) -> dict[str, tuple[int, int]]:
        """``relative path -> (size, mtime in ns)`` of the files stored under ``key``."""
        import pyarrow.fs

        base = self.path(key)
        infos = self.fs.get_file_info(pyarrow.fs.FileSelector(base, recursive=True, allow_not_found=True))
        files = {}
        for info in infos:
            if info.type == pyarrow.fs.FileType.File:
                relative = info.path[len(base):].lstrip("/")
                if not _local_only(relative):
                    files[relative] = (info.size, info.mtime_ns or 0)
        return files

    def read_text(self, name: str) -> str | None:
        """The text of the stored file ``name`` (None when there is none)."""
        import pyarrow.fs

        if self.fs.get_file_info(self.path(name)).type != pyarrow.fs.FileType.File:
            return None
        with self.fs.open_input_stream(self.path(name)) as source:
            return source.read().decode()

    def write_text(self, name: str, text: str) -> None:
        target = self.path(name)
        self.fs.create_dir(target.rsplit("/", 1)[0], recursive=True)
        with self.fs.open_output_stream(target + _PARTIAL) as sink:
            sink.write(text.encode())
        self.fs.move(target + _PARTIAL, target)

    def push(self, key: str, directory: Path, names: Iterable[str]) -> None:
        """Uploads ``names`` (paths relative to ``directory``) to ``key``, oldest first, each atomically."""
        directory = Path(directory)
        stamped = []
        for name in names:
            try:
                stamped.append((os.stat(directory / name).st_mtime_ns, name))
            except FileNotFoundError:
                continue
        for _, name in sorted(stamped):
            target = self.path(key, name)
            self.fs.create_dir(target.rsplit("/", 1)[0], recursive=True)
            try:
                with open(directory / name, "rb") as source, self.fs.open_output_stream(target + _PARTIAL) as sink:
                    while chunk := source.read(1 << 20):
                        sink.write(chunk)
            except FileNotFoundError:
                continue
            self.fs.move(target + _PARTIAL, target)

    def pull(self, key: str, directory: Path) -> list[str]:
        """Downloads the files of ``key`` that ``directory`` lacks or holds in another size or age; returns
        their names. Each local file takes its stored modification time, so an unchanged file is not
        fetched again."""
        directory = Path(directory)
        have = local_files(directory) if directory.exists() else {}
        fetched = []
        for name, (size, mtime) in sorted(self.remote_files(key).items()):
            if have.get(name) == (size, mtime):
                continue
            target = directory / name
            target.parent.mkdir(parents=True, exist_ok=True)
            partial = target.with_name(target.name + _PARTIAL)
            with self.fs.open_input_stream(self.path(key, name)) as source, open(partial, "wb") as sink:
                while chunk := source.read(1 << 20):
                    sink.write(chunk)
            os.replace(partial, target)
            if mtime:
                os.utime(target, ns=(mtime, mtime))
            fetched.append(name)
        return fetched


class Mirror:
    """Pushes a running trial's directory to storage: right away when one of ``urgent`` changes (the
    checkpoint, the stage record), everything else that changed at least every ``period`` seconds.
    A context manager; on exit it pushes whatever is left."""

    def __init__(self, storage: SweepStorage, key: str, directory: Path, urgent: Iterable[str],
                 period: float = 30.0, poll: float = 1.0) -> None:
        self.storage, self.key, self.directory = storage, key, Path(directory)
        self.urgent, self.period, self.poll = tuple(urgent), period, poll
        self.pushed: dict[str, tuple[int, int]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def sync(self) -> list[str]:
        """Pushes every file changed since the last push; returns their names."""
        now = local_files(self.directory)
        changed = [name for name, stamp in now.items() if self.pushed.get(name) != stamp]
        self.storage.push(self.key, self.directory, changed)
        self.pushed.update({name: now[name] for name in changed})
        return changed

    def _urgent_changed(self) -> bool:
        for name in self.urgent:
            try:
                stat = os.stat(self.directory / name)
            except FileNotFoundError:
                continue
            if self.pushed.get(name) != (stat.st_size, stat.st_mtime_ns):
                return True
        return False

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.poll):
            try:
                if self._urgent_changed() or time.monotonic() - last >= self.period:
                    self.sync()
                    last = time.monotonic()
            except Exception as err:  # storage unreachable for a moment: try again at the next poll
                self.error = err

    def __enter__(self) -> "Mirror":
        stored = self.storage.remote_files(self.key)  # what is there already (e.g. just pulled) is not sent again
        local = local_files(self.directory) if self.directory.exists() else {}
        self.pushed = {name: stamp for name, stamp in local.items() if stored.get(name) == stamp}
        self._thread = threading.Thread(target=self._run, name=f"mirror {self.key}", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.sync()
