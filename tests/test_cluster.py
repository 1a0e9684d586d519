"""Sweeps on a Ray cluster whose nodes share no disk: the code travels with Ray's runtime_env, trials live in
the sweep's storage, and the driver ends with every trial in --out.

The two-node test starts a head node with no CPUs and a worker node in a private mount namespace, where
tmpfs hides this checkout (code, recipes, the editable install) and the driver's --out. Only the storage
directory is seen by both, as an NFS mount would be. Every node runs in its own PID namespace, so killing
its ``unshare`` ends all its processes; nothing the test starts outlives it.
"""
from __future__ import annotations

import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from edl_torchrl.studies import ClusterOptions, SweepError, SweepSpec, run_sweep
from edl_torchrl.studies.cluster import (PROJECT_ROOT, ClusterInputError, code_runtime_env, pinned_dependencies,
                                         shipped_argv)
from edl_torchrl.studies.storage import Mirror, SweepStorage

SWEEP = PROJECT_ROOT / "recipes" / "sweep.py"
EPOCHS = 10
TINY = ("--maze", "square", "--epochs", str(EPOCHS), "--updates-per-epoch", "2", "--batch-episodes", "8",
        "--eval-rollouts", "2")


# ------------------------------------------------------------------------------------------ the pieces
def test_runtime_env_ships_the_checkout_without_results_or_environments():
    env = code_runtime_env()
    assert env["working_dir"] == str(PROJECT_ROOT) and "pip" not in env
    assert {".git", ".venv", "runs"} <= set(env["excludes"])
    pinned = code_runtime_env(pip=True)["pip"]["packages"]
    assert pinned == pinned_dependencies()
    assert "torch==2.13.0" in pinned and "torchrl==0.14.1" in pinned and "ray[tune]==2.61.0" in pinned
    assert "matplotlib>=3.7" in pinned  # not pinned in constraints.txt: the project's own bound
    with pytest.raises(ClusterInputError, match="not a checkout"):
        code_runtime_env(Path("/"))


def test_flags_naming_checkout_files_are_rewritten_and_ignored_ones_refused(tmp_path):
    anchors = PROJECT_ROOT / "docs" / "anchors" / "original_bottleneck_run1_centroids.json"
    argv = ["--centroids", str(anchors), "--maze", "tree", "--smm-buffer", str(tmp_path)]
    assert shipped_argv(argv) == ["--centroids", "docs/anchors/original_bottleneck_run1_centroids.json", "--maze",
                                  "tree", "--smm-buffer", str(tmp_path)]  # outside the checkout: left as is
    ignored = PROJECT_ROOT / "runs" / "test_cluster_probe"
    ignored.mkdir(parents=True, exist_ok=True)
    try:
        with pytest.raises(ClusterInputError, match="not sent to the cluster"):
            shipped_argv(["--smm-buffer", str(ignored)])
    finally:
        ignored.rmdir()


def test_storage_round_trip_is_incremental_and_leaves_locks_behind(tmp_path):
    storage = SweepStorage(str(tmp_path / "storage"))
    run = tmp_path / "run"
    (run / "sub").mkdir(parents=True)
    (run / "a.json").write_text("1")
    (run / "sub" / "b.pt").write_bytes(b"x" * 10)
    (run / "run.lock").write_text("{}")
    (run / ".metrics.json.abc.tmp").write_text("half")
    with Mirror(storage, "default/seed_0", run, urgent=("a.json",), period=60, poll=0.05) as mirror:
        (run / "a.json").write_text("22")
        deadline = time.time() + 10
        while storage.remote_files("default/seed_0").get("a.json", (0,))[0] != 2 and time.time() < deadline:
            time.sleep(0.05)
        assert storage.remote_files("default/seed_0")["a.json"][0] == 2  # urgent: pushed before the period
        (run / "c.txt").write_text("late")
    assert mirror.error is None
    assert set(storage.remote_files("default/seed_0")) == {"a.json", "sub/b.pt", "c.txt"}
    back = tmp_path / "back"
    assert sorted(storage.pull("default/seed_0", back)) == ["a.json", "c.txt", "sub/b.pt"]
    assert (back / "a.json").read_text() == "22" and (back / "sub" / "b.pt").read_bytes() == b"x" * 10
    assert storage.pull("default/seed_0", back) == []  # nothing changed: nothing fetched


def test_bad_cluster_options_are_refused_before_anything_runs(tmp_path):
    spec = SweepSpec("reverse_mi", (0,), extra=TINY)
    with pytest.raises(SweepError, match="needs --address"):
        run_sweep(spec, tmp_path / "a", cluster=ClusterOptions(pip=True))
    with pytest.raises(SweepError, match="--retries must be >= 0"):
        run_sweep(spec, tmp_path / "b", cluster=ClusterOptions(retries=-1))
    with pytest.raises(SweepError, match="cannot read the storage"):
        run_sweep(spec, tmp_path / "c", cluster=ClusterOptions(storage="nosuchscheme://bucket/x"))
    other = SweepStorage(str(tmp_path / "storage" / "d"))
    other.write_text("sweep.json", json.dumps(SweepSpec("smm", (0,)).to_json()))
    with pytest.raises(SweepError, match="holds another sweep"):
        run_sweep(spec, tmp_path / "d", cluster=ClusterOptions(storage=str(tmp_path / "storage")))
    assert not (tmp_path / "a").exists() and not (tmp_path / "d").exists()


# ----------------------------------------------------------------------------------- the two-node test
def _namespaces_allowed(probe: Path) -> str | None:
    """None when this machine lets us make mount and PID namespaces and mount tmpfs; else why not."""
    if sys.platform != "linux":
        return "needs Linux namespaces"
    probe.mkdir()
    try:
        done = subprocess.run(["unshare", "-m", "-p", "-f", "--mount-proc", "sh", "-c",
                               f"mount -t tmpfs none {probe}"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"unshare is not available: {err}"
    return None if done.returncode == 0 else f"unshare/mount is not permitted here: {done.stderr.strip()}"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_start(python: str, *args: str) -> list[str]:
    return [python, "-c", "from ray.scripts.scripts import main; main()", "start", "--block", "--disable-usage-stats",
            "--node-ip-address", "127.0.0.1", *args]


class _Nodes:
    """The test's Ray nodes. The head shares the driver's PID namespace (its raylet checks the driver's pid)
    and runs in its own session; each worker runs in its own mount and PID namespaces. :meth:`close` kills
    them all, and then every process left that names this cluster's GCS address."""

    def __init__(self, tmp: Path) -> None:
        self.tmp, self.port, self.procs = tmp, _free_port(), []

    def _spawn(self, command: list[str], log: str) -> subprocess.Popen:
        # a lost node is noticed in about a second rather than Ray's default of tens of seconds
        env = {**os.environ, "RAY_health_check_period_ms": "300", "RAY_health_check_timeout_ms": "300",
               "RAY_health_check_failure_threshold": "3"}
        proc = subprocess.Popen(command, stdout=open(self.tmp / log, "ab"), stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
        self.procs.append(proc)
        return proc

    def head(self) -> None:
        self._spawn(_ray_start(sys.executable, "--head", "--port", str(self.port), "--num-cpus", "0",
                               "--include-dashboard", "false"), "head.log")

    def worker(self, hidden: list[Path]) -> subprocess.Popen:
        """A node with 2 CPUs that sees none of ``hidden`` (its Python is bound elsewhere if it lives there)."""
        prefix, python = Path(sys.prefix), sys.executable
        lines = ["set -e"]
        if any(prefix.is_relative_to(h) for h in hidden):
            bound = self.tmp / "venv"
            bound.mkdir(exist_ok=True)
            lines.append(f"mount --bind {shlex.quote(str(prefix))} {shlex.quote(str(bound))}")
            python = str(bound / Path(sys.executable).relative_to(prefix))
        lines += [f"mount -t tmpfs none {shlex.quote(str(h))}" for h in hidden]
        lines.append("exec " + shlex.join(_ray_start(python, "--address", f"127.0.0.1:{self.port}", "--num-cpus", "2")))
        return self._spawn(["unshare", "-m", "-p", "-f", "--mount-proc", "--kill-child=SIGKILL", "sh", "-c",
                            "\n".join(lines)], "worker.log")

    def wait_for_cpus(self, cpus: float, timeout: float = 90) -> None:
        probe = ("import ray, time; ray.init(address='127.0.0.1:%d', logging_level='ERROR'); t = time.time()\n"
                 "while ray.cluster_resources().get('CPU', 0) < %g and time.time() - t < %g: time.sleep(0.5)\n"
                 "print(ray.cluster_resources().get('CPU', 0))" % (self.port, cpus, timeout))
        done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=timeout + 60,
                              cwd=self.tmp)
        logs = "".join((self.tmp / name).read_text(errors="replace")[-2000:] for name in ("head.log", "worker.log")
                       if (self.tmp / name).exists())
        assert done.returncode == 0 and float(done.stdout.split()[-1]) >= cpus, done.stdout + done.stderr + logs

    def kill(self, proc: subprocess.Popen) -> None:
        """SIGKILL to the process group: a worker's ``unshare`` (and with it, by --kill-child, every process of
        its namespace), or the head's ``ray start`` and the daemons it started."""
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=30)

    def close(self) -> None:
        for proc in self.procs:
            self.kill(proc)
        address = f"127.0.0.1:{self.port}".encode()
        current = Path("/tmp/ray/ray_current_cluster")  # `ray start --head` names itself there; `ray stop` would unname it
        if current.exists() and str(self.port).encode() in current.read_bytes():
            current.unlink()
        for entry in Path("/proc").iterdir():
            try:
                if entry.name.isdigit() and address in (entry / "cmdline").read_bytes():
                    os.kill(int(entry.name), signal.SIGKILL)
            except (OSError, ProcessLookupError):
                continue


def _sweep_command(out: Path, storage: Path, port: int) -> list[str]:
    return [sys.executable, str(SWEEP), "run", "reverse_mi", "--seeds", "0", "1", "--out", str(out), "--address",
            f"127.0.0.1:{port}", "--storage", str(storage), "--sync-period", "1", "--", *TINY]


def _stored_epochs(storage: Path, key: str) -> list[float]:
    try:
        return json.loads((storage / key / "metrics.json").read_text())["per_epoch"]["epoch_time"]
    except (OSError, ValueError, KeyError):
        return []


def test_a_sweep_on_a_worker_without_the_checkout_or_out_survives_losing_that_worker(tmp_path):
    reason = _namespaces_allowed(tmp_path / "probe")
    if reason:
        pytest.skip(reason)
    out, storage = tmp_path / "driver_out", tmp_path / "storage"
    out.mkdir()
    nodes = _Nodes(tmp_path)
    try:
        nodes.head()
        worker = nodes.worker(hidden=[PROJECT_ROOT, out])
        nodes.wait_for_cpus(2)
        # 1. the sweep starts on the worker; once both trials have synced two epochs, the worker dies
        driver = subprocess.Popen(_sweep_command(out, storage, nodes.port), stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True, cwd=tmp_path, start_new_session=True)
        keys = ["default/seed_0", "default/seed_1"]
        deadline = time.time() + 240
        while min(len(_stored_epochs(storage / out.name, k)) for k in keys) < 2 and time.time() < deadline:
            assert driver.poll() is None, driver.stdout.read()
            time.sleep(0.2)
        before = {k: _stored_epochs(storage / out.name, k) for k in keys}
        assert all(2 <= len(v) < EPOCHS for v in before.values()), before
        nodes.kill(worker)
        first = driver.communicate(timeout=180)[0]
        assert driver.returncode != 0 and "failed" in first, first
        # 2. a new worker, the same command: the trials resume from storage and the driver gets the summary
        nodes.worker(hidden=[PROJECT_ROOT, out])
        nodes.wait_for_cpus(2)
        second = subprocess.run(_sweep_command(out, storage, nodes.port), capture_output=True, text=True, timeout=300,
                                cwd=tmp_path, start_new_session=True)
        assert second.returncode == 0, second.stdout + second.stderr
    finally:
        nodes.close()
    assert "summary in" in second.stdout and (out / "summary.md").exists()
    for key in keys:
        run = out / key
        done = json.loads((run / "trial_done.json").read_text())
        assert not Path(done["code"]).is_relative_to(PROJECT_ROOT)  # ran from the shipped copy
        assert done["resumed_from"].endswith(key)
        per_epoch = json.loads((run / "metrics.json").read_text())["per_epoch"]
        assert per_epoch["epoch"] == list(range(1, EPOCHS + 1))
        assert per_epoch["epoch_time"][0] == before[key][0]  # epoch 1 was not trained again
        assert (run / "trial.log").read_text().count("\n$ ") == 2


def _recipe_pids(cwd: Path) -> list[int]:
    """Recipe processes (``recipes/*.py``) running with ``cwd`` as their working directory."""
    pids = []
    for entry in Path("/proc").iterdir():
        try:
            if (entry.name.isdigit() and b"/recipes/" in (entry / "cmdline").read_bytes()
                    and b"sweep.py" not in (entry / "cmdline").read_bytes() and Path(os.readlink(entry / "cwd")) == cwd):
                pids.append(int(entry.name))
        except OSError:
            continue
    return pids


def test_retries_restart_a_failed_trial_from_storage_in_the_same_run(tmp_path):
    """``--retries 1``: a trial whose recipe dies mid-run is restarted by Ray Tune in the same sweep, and it
    resumes from the storage copy (its first epoch is not trained again)."""
    if sys.platform != "linux":
        pytest.skip("finds the recipe process through /proc")
    out, storage = tmp_path / "out", tmp_path / "storage"
    command = [sys.executable, str(SWEEP), "run", "reverse_mi", "--seeds", "0", "--out", str(out), "--storage",
               str(storage), "--retries", "1", "--sync-period", "1", "--", *TINY]
    driver = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
                              start_new_session=True)
    try:
        deadline = time.time() + 240
        while len(_stored_epochs(storage / out.name, "default/seed_0")) < 2 and time.time() < deadline:
            assert driver.poll() is None, driver.stdout.read()
            time.sleep(0.2)
        before = _stored_epochs(storage / out.name, "default/seed_0")
        assert 2 <= len(before) < EPOCHS, before
        for pid in _recipe_pids(tmp_path):
            os.kill(pid, signal.SIGKILL)
        output = driver.communicate(timeout=300)[0]
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
    assert driver.returncode == 0, output
    done = json.loads((out / "default" / "seed_0" / "trial_done.json").read_text())
    assert done["resumed_from"].endswith("default/seed_0")
    per_epoch = json.loads((out / "default" / "seed_0" / "metrics.json").read_text())["per_epoch"]
    assert per_epoch["epoch"] == list(range(1, EPOCHS + 1)) and per_epoch["epoch_time"][0] == before[0]
