"""The planar chain Hessian's O(N) solve against a dense solve; the numpy (CPU) and torch (GPU) sweeps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from morphnet.hessian import ChainHessian, _ldlt_recurrences


@pytest.mark.parametrize("n", [1, 2, 20, 400])
def test_chain_solve_matches_dense(n: int) -> None:
    g = torch.Generator().manual_seed(n)
    k = torch.rand(n, generator=g, dtype=torch.float64) + 0.5
    s = torch.randn(7, n, generator=g, dtype=torch.float64) * 0.2
    rhs = torch.randn(7, n, generator=g, dtype=torch.float64)
    shift = torch.rand(7, generator=g, dtype=torch.float64)
    h = ChainHessian(k, s)
    x, pd = h.solve_shifted(rhs, shift, k)
    dense = h.dense() + torch.diag_embed(shift[:, None] * k)
    expected = torch.linalg.solve(dense, rhs)
    torch.testing.assert_close(x, expected, rtol=1e-9, atol=1e-9)
    assert torch.equal(pd, torch.linalg.eigvalsh(dense).min(-1).values > 0)


def test_numpy_and_torch_sweeps_are_bit_identical() -> None:
    g = torch.Generator().manual_seed(0)
    d, o, c = (torch.randn(*shape, generator=g, dtype=torch.float64) for shape in ((30, 5), (29, 5), (30, 5)))
    piv_t, z_t = _ldlt_recurrences(torch, d, o, c)
    piv_n, z_n = _ldlt_recurrences(np, d.numpy(), o.numpy(), c.numpy())
    assert torch.equal(piv_t, torch.from_numpy(piv_n))
    assert torch.equal(z_t, torch.from_numpy(z_n))
