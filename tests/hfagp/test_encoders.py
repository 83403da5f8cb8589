"""The three drivers' encoders: the shapes they take and give, a start at alpha = 0, and one
line for inputs of the wrong shape."""
from __future__ import annotations

import pytest
import torch


@pytest.mark.parametrize("size", [16, 64, 256])
def test_rgb_encoder_halves_down_to_four_by_four(size):
    from pica_mi.hfagp.encoders import RGBEncoder

    enc = RGBEncoder(k=7, size=size, width=4, max_width=16, hidden=16)
    x = torch.randn(2, 3, size, size)
    feats = enc.blocks(enc.stem(x))
    assert feats.shape[2:] == (4, 4) and len(enc.blocks) == 6
    out = enc(x)
    assert out.shape == (2, 7) and torch.count_nonzero(out) == 0     # the last layer is zero
    with pytest.raises(ValueError, match="power of two"):
        RGBEncoder(k=7, size=48)
    with pytest.raises(ValueError, match=r"\(N, 3, 16, 16\)"):
        RGBEncoder(k=7, size=16)(torch.zeros(1, 3, 8, 8))


def test_expression_and_audio_encoders_learn_from_their_inputs():
    from pica_mi.hfagp.encoders import AudioEncoder, ExpressionEncoder

    torch.manual_seed(0)
    expr = ExpressionEncoder(n_coefficients=5, k=3, hidden=16)
    assert sum(isinstance(m, torch.nn.Linear) for m in expr.net) == 6
    audio = AudioEncoder(k=3, window=4)
    mel = torch.randn(2, 4, 32, 80) * 20 - 40
    assert audio(mel).shape == (2, 3)
    # one step of gradient on the zero-initialised last layers moves the outputs
    for enc, x in ((expr, torch.rand(2, 5)), (audio, mel)):
        opt = torch.optim.SGD(enc.parameters(), lr=0.1)
        target = torch.ones(2, 3)
        before = float(((enc(x) - target) ** 2).sum())
        ((enc(x) - target) ** 2).sum().backward()
        opt.step()
        assert float(((enc(x) - target) ** 2).sum()) < before
    with pytest.raises(ValueError, match=r"\(N, 5\)"):
        expr(torch.zeros(2, 4))
    with pytest.raises(ValueError, match="windows must be"):
        audio(torch.zeros(2, 3, 32, 80))
