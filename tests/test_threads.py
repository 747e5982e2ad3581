"""Process threads: torch's pool as asked, numpy's BLAS held to one thread."""

from __future__ import annotations

import pytest
import torch
from threadpoolctl import threadpool_info

from avio.errors import ConfigError
from avio.threads import set_threads


def test_set_threads_sets_torch_and_holds_blas_to_one() -> None:
    before = torch.get_num_threads()
    try:
        set_threads(2)
        assert torch.get_num_threads() == 2
        blas = [p for p in threadpool_info() if p["user_api"] == "blas"]
        assert blas and all(p["num_threads"] == 1 for p in blas)
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ConfigError, match="threads must be >= 1"):
        set_threads(0)
