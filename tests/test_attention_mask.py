"""The block-marker mask rule, the paper's group-causal layout, and what the Transformer can see through it."""

import pytest
import torch

from dt_gym.models.attention import format_mask, group_causal_markers, make_attention_mask, suffix_labels
from dt_gym.models.transformer import ExpertTransformer, attention_bias


def _expected(n_prefix: int, H: int, guided: bool) -> torch.Tensor:
    """The group-causal rule written out by token kind (independent of the cumsum implementation)."""
    kinds = [("p", i) for i in range(n_prefix)] + ([("t", i) for i in range(H)] if guided else [])
    kinds += [("a", i) for i in range(H)]
    N = len(kinds)
    m = torch.zeros(N, N, dtype=torch.bool)
    for qi, (qk, qpos) in enumerate(kinds):
        for ki, (kk, kpos) in enumerate(kinds):
            if qk == "p":
                ok = kk == "p"  # the prefix never attends to the suffix
            elif qk == "t":
                ok = kk == "p" or (kk == "t" and kpos <= qpos)  # prefix + trajectory up to its own position
            else:
                ok = kk in ("p", "t") or kpos <= qpos  # prefix + whole trajectory + actions up to its own position
            m[qi, ki] = ok
    return m


@pytest.mark.parametrize("guided", [True, False])
def test_group_causal_mask_cell_by_cell(guided):
    n_prefix, H = 3, 4
    markers = group_causal_markers(n_prefix, H, trajectory_guidance=guided)
    assert markers.tolist() == [0] * n_prefix + [1] * (H * (2 if guided else 1))
    mask = make_attention_mask(markers)[0]
    labels = suffix_labels(n_prefix, H, guided)
    print(format_mask(mask, labels))
    expected = _expected(n_prefix, H, guided)
    assert mask.shape == expected.shape
    for i in range(mask.shape[0]):
        for j in range(mask.shape[1]):
            assert bool(mask[i, j]) == bool(expected[i, j]), f"query {labels[i]} key {labels[j]}"


def test_format_mask_text():
    text = format_mask(make_attention_mask([0, 1, 1]), ["p", "t", "a"])
    assert text == "  p t a\np 1 . .\nt 1 1 .\na 1 1 1"
    with pytest.raises(ValueError, match="labels"):
        format_mask(make_attention_mask([0, 1]), ["x"])


def test_mask_rule_examples_and_padding():
    causal = make_attention_mask([1, 1, 1, 1])[0]
    assert torch.equal(causal, torch.tril(torch.ones(4, 4, dtype=torch.bool)))
    prefix_lm = make_attention_mask([0, 0, 1, 1])[0]
    assert prefix_lm[:2, :2].all() and not prefix_lm[:2, 2:].any() and prefix_lm[3].all() and not prefix_lm[2, 3]
    pad = torch.tensor([[True, False, True, True]])
    m = make_attention_mask(torch.tensor([[0, 0, 1, 1]]), pad)[0]
    assert not m[:, 1].any() and not m[1].any()  # a padded token neither attends nor is attended
    assert m[3, 0] and m[3, 2] and m[3, 3]
    with pytest.raises(ValueError, match="0 or 1"):
        make_attention_mask([0, 2])
    with pytest.raises(ValueError, match="pad_mask"):
        make_attention_mask([0, 1], torch.ones(3, dtype=torch.bool))


def _streams(seed: int, n_prefix: int = 5, H: int = 4, D: int = 32):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(2, n_prefix + 2 * H, D, generator=g)


def test_transformer_respects_group_causal_mask():
    torch.manual_seed(0)
    n_prefix, H = 5, 4
    net = ExpertTransformer(32, num_layers=2, num_heads=4).eval()
    mask = make_attention_mask(group_causal_markers(n_prefix, H).expand(2, -1))
    x = _streams(0)
    y = net(x, mask)
    act = slice(n_prefix + H, None)
    # changing every action-token input leaves the prefix and trajectory outputs bit-identical
    x_a = x.clone()
    x_a[:, act] += torch.randn_like(x_a[:, act])
    y_a = net(x_a, mask)
    assert torch.equal(y_a[:, :n_prefix + H], y[:, :n_prefix + H])
    assert not torch.allclose(y_a[:, act], y[:, act])
    # changing trajectory token 1 changes later trajectory tokens and every action token, not earlier ones
    x_t = x.clone()
    x_t[:, n_prefix + 1] += torch.randn(2, 32)  # not a constant: LayerNorm removes those
    y_t = net(x_t, mask)
    assert torch.equal(y_t[:, : n_prefix + 1], y[:, : n_prefix + 1])
    assert not torch.allclose(y_t[:, n_prefix + 1 : n_prefix + H], y[:, n_prefix + 1 : n_prefix + H])
    assert (y_t[:, act] - y[:, act]).abs().amax(-1).min() > 0  # every action token sees the whole trajectory
    # a later action token never influences an earlier one
    x_l = x.clone()
    x_l[:, -1] += torch.randn(2, 32)
    y_l = net(x_l, mask)
    assert torch.equal(y_l[:, :-1], y[:, :-1])


def test_prefix_kv_cache_matches_full_pass():
    torch.manual_seed(1)
    n_prefix, H = 6, 3
    net = ExpertTransformer(32, num_layers=3, num_heads=2).eval()
    x = _streams(2, n_prefix, H)
    pad = torch.ones(2, x.shape[1], dtype=torch.bool)
    pad[1, n_prefix - 2 : n_prefix] = False  # two padded prefix tokens (short instruction) in sample 1
    mask = make_attention_mask(group_causal_markers(n_prefix, H).expand(2, -1), pad)
    full = net(x, mask)
    assert torch.isfinite(full).all()
    cache = net.prefill(x[:, :n_prefix], mask[:, :n_prefix, :n_prefix])
    assert len(cache) == 3 and cache[0][0].shape == (2, 2, n_prefix, 16)
    suffix = net.forward_suffix(x[:, n_prefix:], cache, mask[:, n_prefix:])
    torch.testing.assert_close(suffix, full[:, n_prefix:], atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="mask must be bool"):
        net.forward_suffix(x[:, n_prefix:], cache, mask[:, n_prefix:, 1:])
    # the additive bias made once for all Euler steps is the same attention, bit for bit in fp32
    bias = attention_bias(mask[:, n_prefix:], torch.float32)
    assert bias.shape == (2, 1, 2 * H, n_prefix + 2 * H)
    assert torch.equal(bias[1, 0, 0, n_prefix - 2:n_prefix], torch.full((2,), float("-inf")))  # the pads
    assert torch.equal(bias[0, 0, 0, :n_prefix + 1], torch.zeros(n_prefix + 1))  # t0 sees prefix + itself
    assert torch.equal(net.forward_suffix(x[:, n_prefix:], cache, bias), suffix)
    with pytest.raises(ValueError, match="attention bias must be"):
        net.forward_suffix(x[:, n_prefix:], cache, bias[:, :, :, 1:])


def test_training_under_cpu_bf16_autocast_uses_explicit_attention_equal_to_sdpa(monkeypatch):
    """The written-out attention (CPU bf16 training) computes what scaled_dot_product_attention does, with a
    boolean mask or an additive bias, and is the path taken only there."""
    from torch.nn import functional as F

    from dt_gym.models import transformer
    from dt_gym.models.transformer import SelfAttention, _explicit_attention, _no_empty_rows, attention_bias

    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(2, 2, 5, 8, generator=g) for _ in range(3))
    mask = _no_empty_rows(torch.rand(2, 5, 5, generator=g) > 0.4)
    ref = F.scaled_dot_product_attention(q, k, v, attn_mask=mask[:, None])
    torch.testing.assert_close(_explicit_attention(q, k, v, mask[:, None], 0.0), ref, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(_explicit_attention(q, k, v, attention_bias(mask, torch.float32), 0.0), ref,
                               atol=1e-6, rtol=1e-5)
    attn = SelfAttention(16, 2)
    calls = []
    real = transformer._explicit_attention
    monkeypatch.setattr(transformer, "_explicit_attention", lambda *a: calls.append(1) or real(*a))
    attn.attend(q, k, v, mask)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        attn.attend(q, k, v, mask)  # inference under autocast: SDPA
    assert not calls
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = attn.attend(q, k, v, mask)
    assert calls and torch.isfinite(y).all()
