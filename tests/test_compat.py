"""The private upstream symbols of ``edl_torchrl.utils.compat``: present on the pinned versions (this test is
what fails, naming the symbol and its user, when an upgrade removes one), and their wrappers' behaviour."""
import pytest
import torch

from edl_torchrl.utils.compat import (PRIVATE_SYMBOLS, TESTED_VERSIONS, bound_size, capture_scalar_outputs,
                                      inductor_options, missing_symbols)


def test_every_private_symbol_exists_on_the_pinned_versions():
    missing = missing_symbols()
    assert not missing, "; ".join(f"{name} is gone from torch {torch.__version__} (used by {PRIVATE_SYMBOLS[name]})"
                                  for name in missing)
    assert torch.__version__.split("+")[0] == TESTED_VERSIONS["torch"]


def test_the_wrappers_behave_as_the_symbols():
    bound_size(True)
    with pytest.raises(RuntimeError):
        bound_size(False)
    with capture_scalar_outputs() as captured:
        assert captured and torch._dynamo.config.capture_scalar_outputs
    assert not torch._dynamo.config.capture_scalar_outputs  # restored after the block
    assert inductor_options(fallback_random=True, cpp_wrapper=True, no_such_option=1) == {"fallback_random": True,
                                                                                         "cpp_wrapper": True}
