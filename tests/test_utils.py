"""Tests of edl_torchrl.utils: run directory artifacts, checkpoints, logger, seeding, timers, file errors."""
import dataclasses
import importlib.util
import json
import os

import pytest
import torch

from edl_torchrl.utils import (
    CorruptFileError,
    RunDir,
    SectionTimer,
    denormals_flushed,
    load_checkpoint,
    log_scalars,
    make_logger,
    save_checkpoint,
    seed_everything,
    seeded,
)


@dataclasses.dataclass
class _Config:
    maze: str = "square"
    epochs: int = 50
    lr: float = 3e-4
    device: torch.device = torch.device("cpu")
    loss_class: type = torch.nn.MSELoss


def test_run_dir_config_and_metrics_merge(tmp_path):
    run = RunDir(tmp_path / "a" / "b")
    assert run.path.is_dir() and run / "x.png" == run.path / "x.png"
    run.save_config(_Config())
    assert run.read_config() == {"maze": "square", "epochs": 50, "lr": 3e-4, "device": "cpu",
                                 "loss_class": "torch.nn.modules.loss.MSELoss"}
    run.update_metrics({"final": {"cell_coverage": 0.5}, "env_steps": 10})
    run.update_metrics({"final": {"eval_return": torch.tensor(3.0)}, "env_steps": 20})
    run.append_epoch_metrics({"cell_coverage": 0.25, "eval_return": float("nan")})
    run.append_epoch_metrics({"cell_coverage": 0.5, "eval_return": 1.0})
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics == {
        "final": {"cell_coverage": 0.5, "eval_return": 3.0},
        "env_steps": 20,
        "per_epoch": {"cell_coverage": [0.25, 0.5], "eval_return": [None, 1.0]},
    }
    assert metrics == run.read_metrics()
    # atomic writes leave no temporary files behind
    assert sorted(os.listdir(run.path)) == ["config.json", "metrics.json"]


def test_run_dir_bad_config_and_stages(tmp_path):
    run = RunDir(tmp_path)
    with pytest.raises(TypeError, match="dataclass"):
        run.save_config(["not", "a", "config"])
    with pytest.raises(TypeError, match="JSON"):
        run.update_metrics({"model": torch.nn.Linear(1, 1)})
    assert not run.stage_done("discover") and run.stage_info("discover") is None
    run.mark_stage_done("discover", artifact="vqvae.pt", loss=0.9)
    assert run.stage_done("discover") and not run.stage_done("learn")
    assert run.stage_info("discover")["artifact"] == "vqvae.pt"
    assert RunDir(tmp_path).stage_done("discover")  # persisted


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    net(torch.randn(4, 3)).sum().backward()
    opt.step()
    gen = torch.Generator().manual_seed(7)
    torch.rand(3, generator=gen)
    path = save_checkpoint(tmp_path / "ckpt" / "last.pt", policy=net, optim=opt, generator=gen, epoch=3)
    expected_next = torch.rand(5, generator=gen)
    rng_next = torch.rand(2)

    net2 = torch.nn.Linear(3, 2)
    opt2 = torch.optim.Adam(net2.parameters(), lr=1e-2)
    gen2 = torch.Generator().manual_seed(123)
    torch.manual_seed(99)
    loaded = load_checkpoint(path, policy=net2, optim=opt2, generator=gen2, restore_global_rng=True)
    assert loaded["epoch"] == 3
    for p, q in zip(net.parameters(), net2.parameters()):
        assert torch.equal(p, q)
    assert opt2.state_dict()["state"][0]["step"] == opt.state_dict()["state"][0]["step"]
    assert torch.equal(torch.rand(5, generator=gen2), expected_next)
    assert torch.equal(torch.rand(2), rng_next)
    assert [f for f in os.listdir(path.parent) if f.endswith(".tmp")] == []
    with pytest.raises(CorruptFileError, match="stored"):
        load_checkpoint(path, critic=net2)
    with pytest.raises(ValueError, match="at least one"):
        save_checkpoint(tmp_path / "empty.pt")


def test_logger_writes_csv(tmp_path):
    run = RunDir(tmp_path)
    logger = make_logger(run)
    log_scalars(logger, {"return": 1.5, "skip_list": [1, 2], "acc": torch.tensor(0.25)}, step=100, prefix="eval/")
    log_scalars(logger, {"return": 2.5}, step=200, prefix="eval/")
    rows = (tmp_path / "logs" / "scalars" / "eval" / "return.csv").read_text().split()
    assert rows == ["100,1.5", "200,2.5"]
    assert (tmp_path / "logs" / "scalars" / "eval" / "acc.csv").read_text().strip() == "100,0.25"
    assert not (tmp_path / "logs" / "scalars" / "eval" / "skip_list.csv").exists()
    assert make_logger(run, backend="none") is None
    log_scalars(None, {"x": 1.0}, step=0)  # no-op
    with pytest.raises(ValueError, match="csv"):
        make_logger(run, backend="excel")
    if importlib.util.find_spec("tensorboard") is None:
        with pytest.raises(ImportError, match="backend='csv'"):
            make_logger(run, backend="tensorboard")


def test_seed_everything_reproducible():
    gen = seed_everything(5)
    a, ga = torch.rand(3), torch.rand(3, generator=gen)
    gen = seed_everything(5)
    assert torch.equal(a, torch.rand(3)) and torch.equal(ga, torch.rand(3, generator=gen))
    with pytest.raises(TypeError):
        seed_everything(1.5)


def test_seeded_block_leaves_the_callers_rng_alone():
    torch.manual_seed(1)
    expected_after = torch.rand(3)
    torch.manual_seed(1)
    with seeded(7):
        inside = torch.rand(3)
    assert torch.equal(torch.rand(3), expected_after)  # the caller's stream continues as if nothing happened
    with seeded(7):
        assert torch.equal(torch.rand(3), inside)


def _flushing() -> bool:
    """Whether the CPU treats a float32 denormal as zero right now."""
    return bool(torch.tensor([1e-40]) * 1.0 == 0)


def test_denormals_flushed_inside_the_block_only():
    if not torch.set_flush_denormal(False):
        pytest.skip("this CPU cannot flush denormals")
    assert not _flushing()
    with denormals_flushed():
        assert _flushing()
    assert not _flushing()
    with denormals_flushed(enabled=False):
        assert not _flushing()
    with pytest.raises(RuntimeError), denormals_flushed():
        raise RuntimeError("the block fails")
    assert not _flushing()  # off again after an error too


def test_corrupt_files_are_named_with_a_way_out(tmp_path):
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(CorruptFileError, match="checkpoint.pt cannot be read.*delete"):
        load_checkpoint(bad)
    run = RunDir(tmp_path / "run")
    (run.path / "stages.json").write_text("{truncated")
    with pytest.raises(CorruptFileError, match="stages.json is not valid JSON.*delete"):
        run.stage_done("learn")
    ok = tmp_path / "ok.pt"
    save_checkpoint(ok, model=torch.nn.Linear(2, 2))
    with pytest.raises(CorruptFileError, match="has no entries"):
        load_checkpoint(ok, optimizer=torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0))


def test_section_timer_accumulates():
    timer = SectionTimer()
    for _ in range(3):
        with timer("collect"):
            sum(range(1000))
    timer.add("update", 2.0)
    assert timer.counts["collect"] == 3 and timer.totals["update"] == 2.0
    assert set(timer.todict(prefix="time/")) == {"time/collect", "time/update"}
    assert "update 2.00s" in timer.summary()
    assert timer.reset()["update"] == 2.0 and timer.total == 0.0
