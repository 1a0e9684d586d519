"""Test configuration: one thread (small-network work collapses 30-100x with two threads on two busy cores),
and the ``cpu_compile`` fixture for tests of ``torch.compile`` paths."""
import functools

import pytest
import torch

torch.set_num_threads(1)


@functools.cache
def _cpu_compile_error() -> str | None:
    """Why ``torch.compile`` cannot build CPU kernels here (no C++ compiler, no Python headers), or None."""
    try:
        torch.compile(lambda x: x * 2 + 1)(torch.ones(3))
    except Exception as error:  # noqa: BLE001 - any failure to build means: skip the compiled tests
        return f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
    return None


@pytest.fixture
def cpu_compile():
    """Skips the test when ``torch.compile`` cannot build CPU kernels on this machine."""
    error = _cpu_compile_error()
    if error is not None:
        pytest.skip(f"torch.compile cannot build CPU kernels here ({error})")
