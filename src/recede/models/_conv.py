"""Convolutional frame encoder and decoder (PlaNet's), and the pixel preprocessing that feeds them.

Frames are ``uint8 [..., 3, S, S]`` until :func:`preprocess` turns them into floats centred on zero.
The networks, with ``d`` the channel multiplier (``depth``; PlaNet: 32), all convolutions stride 2,
ReLU between layers::

    S = 64 (PlaNet):  encoder 4x4 convs  d, 2d, 4d, 8d   64 -> 31 -> 14 -> 6 -> 2    embedding 2*2*8d = 32d
                      decoder dense -> 32d as [32d, 1, 1]; transposed 5, 5, 6, 6: 4d, 2d, d, 3
                      1 -> 5 -> 13 -> 30 -> 64
    S = 32 (CPU):     encoder 4x4 convs  d, 2d, 4d       32 -> 15 -> 6 -> 2          embedding 2*2*4d = 16d
                      decoder dense -> 16d; transposed 5, 6, 6: 2d, d, 3             1 -> 5 -> 14 -> 32
    S = 16 (tests):   encoder 4x4 convs  d, 2d           16 -> 7 -> 2                embedding 2*2*2d = 8d
                      decoder dense -> 8d; transposed 6, 6: d, 3                     1 -> 6 -> 16

The 32 and 16 pixel pairs drop PlaNet's first layers (one stride-2 stage per halving of the frame) and
keep its kernel sizes, so every pair ends on the same 2 x 2 grid and the decoder starts from 1 x 1.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ConvEncoder", "ConvDecoder", "preprocess", "postprocess", "IMAGE_SIZES", "embedding_dim"]

# frame size -> (encoder channel multipliers, decoder kernel sizes); the decoder's channels mirror the encoder's
_LAYOUT: dict[int, tuple[tuple[int, ...], tuple[int, ...]]] = {
    64: ((1, 2, 4, 8), (5, 5, 6, 6)),
    32: ((1, 2, 4), (5, 6, 6)),
    16: ((1, 2), (6, 6)),
}
IMAGE_SIZES = tuple(sorted(_LAYOUT))


def embedding_dim(image_size: int, depth: int) -> int:
    """The encoder's output size for ``S = image_size``: a ``2 x 2`` grid of the last layer's channels."""
    return 4 * depth * _LAYOUT[image_size][0][-1]


class ConvEncoder(nn.Module):
    """Preprocessed frames ``[M, 3, S, S]`` -> embeddings ``[M, embedding_dim(S, depth)]``."""

    def __init__(self, image_size: int, depth: int) -> None:
        super().__init__()
        mults = _LAYOUT[image_size][0]
        layers: list[nn.Module] = []
        cin = 3
        for m in mults:
            layers += [nn.Conv2d(cin, m * depth, 4, stride=2), nn.ReLU()]
            cin = m * depth
        self.net = nn.Sequential(*layers, nn.Flatten())
        self.out_dim = embedding_dim(image_size, depth)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.net(frames)


class ConvDecoder(nn.Module):
    """Features ``[M, F]`` -> frame means ``[M, 3, S, S]`` in the preprocessed (centred) pixel scale."""

    def __init__(self, in_dim: int, image_size: int, depth: int) -> None:
        super().__init__()
        mults, kernels = _LAYOUT[image_size]
        self.width = embedding_dim(image_size, depth)
        self.dense = nn.Linear(in_dim, self.width)
        channels = [m * depth for m in reversed(mults[:-1])] + [3]
        layers: list[nn.Module] = []
        cin = self.width
        for i, (k, cout) in enumerate(zip(kernels, channels, strict=True)):
            layers.append(nn.ConvTranspose2d(cin, cout, k, stride=2))
            if i + 1 < len(kernels):
                layers.append(nn.ReLU())
            cin = cout
        self.net = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(self.dense(features).reshape(-1, self.width, 1, 1))


def preprocess(frames: torch.Tensor, bits: int = 5, *, noise: bool = False,
               generator: torch.Generator | None = None) -> torch.Tensor:
    """``uint8`` frames ``[...]`` -> float32 pixels in ``[-0.5, 0.5)``, quantised to ``bits`` bits.

    PlaNet's preprocessing: keep the top ``bits`` bits of each value (``2**bits`` levels), scale to
    ``[0, 1)``, add uniform dequantisation noise over one level (``noise=True``, for training) and centre
    on zero. Without noise each level maps to its centre (the noise's mean), so that planning sees the
    frames training saw on average. ``generator`` drives the noise (``None``: torch's global generator).
    """
    if frames.dtype != torch.uint8:
        raise TypeError(f"preprocess: frames must be uint8, got {frames.dtype}")
    if not 1 <= bits <= 8:
        raise ValueError(f"preprocess: bits must be in [1, 8], got {bits!r}")
    levels = 2 ** bits
    x = torch.div(frames, 2 ** (8 - bits), rounding_mode="floor").to(torch.float32)
    if noise:
        x = x + torch.rand(x.shape, generator=generator, device=x.device)
    else:
        x = x + 0.5
    return x / levels - 0.5


def postprocess(pixels: torch.Tensor, bits: int = 5) -> torch.Tensor:
    """Float pixels in the preprocessed scale (e.g. :meth:`~recede.models.RSSM.decode`) -> ``uint8`` frames."""
    levels = 2 ** bits
    q = torch.floor((pixels.detach().float() + 0.5) * levels).clamp_(0, levels - 1)
    return (q * 2 ** (8 - bits) + (2 ** (8 - bits) - 1) // 2).to(torch.uint8)
