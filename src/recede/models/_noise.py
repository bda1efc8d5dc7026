"""Seeded noise for stochastic models: one ``torch.Generator`` per device, restartable from a seed."""

from __future__ import annotations

import torch

__all__ = ["SeededNoise"]


class SeededNoise:
    """Mixin: ``generator(device)`` seeded from ``self.seed`` on first use, and ``reseed(seed)``.

    The class using it sets ``self.seed`` and calls :meth:`_init_noise` in its constructor.
    """

    seed: int

    def _init_noise(self) -> None:
        self._generators: dict[torch.device, torch.Generator] = {}

    def generator(self, device: torch.device | str = "cpu") -> torch.Generator:
        """The generator of the model's noise on ``device`` (seeded from ``seed`` on first use)."""
        device = torch.device(device)
        if device not in self._generators:
            self._generators[device] = torch.Generator(device=device).manual_seed(self.seed)
        return self._generators[device]

    def reseed(self, seed: int) -> None:
        """Restart the model's noise from ``seed`` (the weights are not affected)."""
        self.seed = int(seed)
        self._generators.clear()
