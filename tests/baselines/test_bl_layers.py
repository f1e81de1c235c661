"""Transformer building blocks: the CPU dropout, attention against torch's, the allocator settings."""

from __future__ import annotations

import platform

import torch
from torch import nn

from longcomp_bench.baselines.mtr.layers import Dropout, MultiheadAttention, attention, dropout, mask_bias
from longcomp_bench.baselines.mtr.runtime import configure_cpu_allocator


def test_dropout_rate_scale_gradient_and_seeding():
    x = torch.ones(400, 1000, requires_grad=True)
    torch.manual_seed(0)
    y = dropout(x, 0.1, True)
    kept = y != 0
    assert abs(kept.float().mean().item() - 0.9) < 0.003  # 400k draws: sd 0.0005
    p_rounded = 6554 / 65536  # 0.1 on the 16-bit grid
    torch.testing.assert_close(y[kept], torch.full_like(y[kept], 1 / (1 - p_rounded)))
    y.sum().backward()
    torch.testing.assert_close(x.grad, y.detach())  # d(x * mask * scale)/dx = mask * scale
    torch.manual_seed(0)
    assert torch.equal(dropout(x.detach(), 0.1, True), y.detach())
    assert not torch.equal(dropout(x.detach(), 0.1, True), y.detach())
    # Rows and columns are independent: no lane of the 64-bit words is biased.
    lanes = kept.reshape(-1, 4).float().mean(0)
    assert torch.all((lanes - 0.9).abs() < 0.005)
    assert dropout(x, 0.1, False) is x and dropout(x, 0.0, True) is x
    module = Dropout(0.5).eval()
    assert module(x) is x
    odd = dropout(torch.ones(3, 7), 0.5, True)  # element counts that are not a multiple of 4
    assert odd.shape == (3, 7) and set(odd.unique().tolist()) <= {0.0, 2.0}


def test_attention_matches_softmax_attention_and_blocks_large_batches(monkeypatch):
    torch.manual_seed(1)
    q, k, v = torch.randn(5, 2, 7, 4), torch.randn(5, 2, 9, 4), torch.randn(5, 2, 9, 4)
    allowed = torch.rand(5, 1, 7, 9) > 0.5
    allowed[..., 0] = True
    weights = torch.softmax((q @ k.transpose(-1, -2) / 2.0).masked_fill(~allowed, float("-inf")), -1)
    expected = weights @ v
    got = attention(q, k, v, mask_bias(allowed), 0.1, False)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
    # In blocks of samples (forced small here) the result is the same.
    monkeypatch.setattr("longcomp_bench.baselines.mtr.layers.ATTENTION_BLOCK_ELEMENTS", 2 * 7 * 9 * 2)
    torch.testing.assert_close(
        attention(q, k, v, mask_bias(allowed), 0.1, False), expected, rtol=1e-5, atol=1e-6
    )
    torch.manual_seed(2)
    dropped = attention(q, k, v, mask_bias(allowed), 0.5, True)
    assert dropped.shape == expected.shape and not torch.allclose(dropped, expected)


def test_multihead_attention_is_torch_multihead_attention():
    torch.manual_seed(5)
    ours = MultiheadAttention(16, 2, dropout=0.1)
    torch.manual_seed(5)
    theirs = nn.MultiheadAttention(16, 2, dropout=0.1, batch_first=True)
    # Same initialisation from the same seed, and the same parameter names.
    assert list(ours.state_dict()) == list(theirs.state_dict())
    for name, value in theirs.state_dict().items():
        torch.testing.assert_close(ours.state_dict()[name], value, rtol=0, atol=0)
    ours.eval()
    theirs.eval()
    query, memory = torch.randn(3, 5, 16), torch.randn(3, 6, 16)
    key_valid = torch.rand(3, 6) > 0.4
    key_valid[:, 0] = True
    expected = theirs(query, memory + 1.0, memory, key_padding_mask=~key_valid, need_weights=False)[0]
    torch.testing.assert_close(ours(query, memory + 1.0, memory, key_valid), expected, rtol=1e-5, atol=1e-6)
    expected_self = theirs(query, query, query * 2, need_weights=False)[0]
    torch.testing.assert_close(ours(query, query, query * 2), expected_self, rtol=1e-5, atol=1e-6)


def test_allocator_settings_apply_once():
    first = configure_cpu_allocator()
    assert configure_cpu_allocator() is first
    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        assert first is True
