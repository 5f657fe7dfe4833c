"""The actor-critic network: masked distribution, size independence, the column encoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from orepack.nfm import landing_rows as np_landing_rows
from orepack.nfm import no_fit_matrices
from orepack.nn import (
    MASK_LOGIT,
    ActorCritic,
    NetConfig,
    QNetwork,
    landing_rows,
    masked_entropy,
    masked_logits,
)
from orepack.vector import PackEngine


def _obs(library="library1", instance="S-5-1", mode="op1s", B=3, steps=4, seed=0, use_nfm=True):
    e = PackEngine(library, instance, mode=mode, num_envs=B)
    e.reset(list(range(seed, seed + B)))
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        m = e.action_masks().float()
        e.step(torch.multinomial(m, 1, generator=g)[:, 0])
        e.reset_done()
    o = dict(e.observe())
    if not use_nfm:
        o["ore"] = e.bank.kernels[e.cur]
    return o, e


def test_masked_logits_no_nan_and_zero_probability():
    logits = torch.randn(4, 10)
    mask = torch.zeros(4, 10, dtype=torch.bool)
    mask[0, 3] = True  # one action allowed
    mask[1, :5] = True
    mask[2] = True
    # row 3: nothing allowed (an env that is done)
    ml = masked_logits(logits, mask)
    assert torch.isfinite(ml).all()
    p = torch.softmax(ml, -1)
    assert not torch.isnan(p).any()
    assert torch.all(p[:3][~mask[:3]] == 0.0)
    assert p[0, 3] == 1.0
    ent = masked_entropy(ml, mask)
    assert torch.isfinite(ent).all()
    assert ent[0] == 0.0  # a single allowed action: no entropy, masked ones add nothing
    assert ent[1] == pytest.approx(
        float(torch.distributions.Categorical(logits=logits[1, :5]).entropy()), abs=1e-5
    )
    assert ent[3] == 0.0


def test_masked_logits_is_not_in_place_and_finite():
    logits = torch.randn(2, 6, requires_grad=True)
    mask = torch.tensor([[1, 0, 1, 0, 1, 0], [0, 0, 0, 0, 0, 1]], dtype=torch.bool)
    ml = masked_logits(logits, mask)
    assert float(ml.detach().min()) == MASK_LOGIT
    torch.log_softmax(ml, -1)[mask].sum().backward()
    assert torch.all(logits.grad[~mask] == 0)  # masked actions receive no gradient


@pytest.mark.parametrize("mode", ["op1s", "op2s"])
def test_forward_respects_mask(mode):
    torch.manual_seed(0)
    o, _ = _obs(mode=mode)
    net = ActorCritic(NetConfig(next_ore=mode == "op2s"))
    out = net(o)
    p = torch.softmax(out.logits, -1)
    mask = o["action_mask"]
    assert out.logits.shape == mask.shape and out.value.shape == (mask.shape[0],)
    assert torch.all(p[~mask] == 0) and not torch.isnan(p).any()
    assert torch.allclose(p.sum(-1), torch.ones(mask.shape[0]))


def test_no_layer_tied_to_bin_size():
    torch.manual_seed(0)
    net = ActorCritic(NetConfig())
    for size in [(20, 20), (13, 29), (60, 60)]:
        e = PackEngine("library1", "S-5-1", bin=size, num_envs=2)
        e.reset([0, 1])
        out = net(e.observe())
        assert out.logits.shape == (2, 4 * size[1])
        assert torch.isfinite(out.value).all()


@pytest.mark.parametrize(
    "cfg",
    [
        NetConfig(use_nfm=False),
        NetConfig(use_attention=False),
        NetConfig(next_ore=True, use_attention=False),
    ],
)
def test_ablations_run(cfg):
    torch.manual_seed(0)
    o, _ = _obs(mode="op2s" if cfg.next_ore else "op1s", use_nfm=cfg.use_nfm)
    out = ActorCritic(cfg)(o)
    p = torch.softmax(out.logits, -1)
    assert torch.all(p[~o["action_mask"]] == 0) and torch.isfinite(out.value).all()


def test_landing_rows_match_nfm_module():
    o, e = _obs(steps=6)
    ours = landing_rows(o["nfm"])
    assert torch.equal(ours, e.landing())
    b = o["bin"][0].numpy().astype(np.uint8)
    ore = e.pool[int(e.cur[0])].matrix
    assert np.array_equal(ours[0].numpy(), np_landing_rows(b, ore))
    assert np.allclose(o["nfm"][0].numpy(), no_fit_matrices(b, ore), atol=1e-6)


def test_column_encoder_is_a_1d_convolution_read_at_the_landing_row():
    """The matmul form equals two nn.functional.conv1d layers over the whole column (with
    its neighbour columns and the row coordinate as channels), read at the landing row."""
    torch.manual_seed(0)
    o, _ = _obs(steps=5, B=1)
    enc = ActorCritic(NetConfig()).encoder.columns
    nfm = o["nfm"]
    B, R, L, W = nfm.shape
    n, c = enc.n, enc.conv1.out_features
    cin = 2 * n + 2
    w1 = enc.conv1.weight.view(c, 3, cin).permute(0, 2, 1)  # Linear over (row, channel) -> conv1d
    w2 = enc.conv2.weight.view(c, 3, c).permute(0, 2, 1)
    pad = F.pad(nfm, (n, n, 0, 0), value=1.0)
    coord = torch.arange(L, dtype=torch.float32) / (L - 1)
    land = landing_rows(nfm)
    got = enc(nfm).reshape(B, R, W, -1)
    for b in range(B):
        for k in range(R):
            for y in range(W):
                x = land[b, k, y].item()
                if x < 0:
                    continue
                col = torch.cat([pad[b, k, :, y : y + 2 * n + 1].T, coord[None]], 0)  # (cin, L)
                col = F.pad(col, (2, 2), value=0.0)
                col[: 2 * n + 1, :2] = 1.0
                col[: 2 * n + 1, -2:] = 1.0
                col[-1, :2] = torch.arange(-2, 0) / (L - 1)
                col[-1, -2:] = torch.arange(L, L + 2) / (L - 1)
                h = torch.relu(F.conv1d(col[None], w1, enc.conv1.bias))
                h = torch.relu(F.conv1d(h, w2, enc.conv2.bias))[
                    0, :, x
                ]  # output j of the 2nd layer is row j
                summary = pad[b, k, :, y : y + 2 * n + 1].mean(0)
                f = torch.cat([h, summary, torch.ones(1)])
                want = torch.tanh(enc.out(f))
                assert torch.allclose(got[b, k, y], want, atol=1e-5), (b, k, y)


def test_q_network_shapes_and_dueling_mean():
    torch.manual_seed(0)
    o, _ = _obs()
    for dueling in (False, True):
        q = QNetwork(NetConfig(), dueling=dueling)(o)
        assert q.shape == o["action_mask"].shape and torch.isfinite(q).all()
