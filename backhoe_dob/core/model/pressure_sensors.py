"""Chamber pressure transducers of the hydraulic plant (docs/hydraulics.md, "Sensors")."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .hydraulics import HydraulicParams

Array = NDArray[np.float64]


class PressureSensors:
    """Chamber pressure transducers: ``clip(Q(p + offset + noise), 0, full scale)``.

    Offsets are drawn once per :meth:`reset` (standard deviation ``pressure_offset``), the
    noise per reading (``pressure_noise``), ``Q`` rounds to ``pressure_quantization``.  The
    generator is seeded from the plant's seed apart from the encoders' (so adding pressure
    noise leaves the encoder noise of a run unchanged).
    """

    def __init__(self, params: HydraulicParams, count: int, seed: int) -> None:
        self.noise = params.pressure_noise
        self.offset_std = params.pressure_offset
        self.step = params.pressure_quantization
        self.full_scale = params.pressure_full_scale
        self.count = count
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng([self.seed, 0x485944])  # 'HYD'
        self.offset = (self.rng.normal(0.0, self.offset_std, self.count)
                       if self.offset_std > 0.0 else np.zeros(self.count))

    @property
    def exact(self) -> bool:
        return self.noise == 0.0 and self.offset_std == 0.0 and self.step == 0.0

    def read(self, p: Array) -> Array:
        """A reading of the true pressures ``p`` (count,) [Pa]."""
        if self.exact:
            return np.clip(p, 0.0, self.full_scale)
        y = p + self.offset
        if self.noise > 0.0:
            y = y + self.draw()
        if self.step > 0.0:
            y = self.step * np.round(y / self.step)
        return np.clip(y, 0.0, self.full_scale)

    def draw(self) -> Array | None:
        """This reading's noise (count,) [Pa], ``0 + σ z`` as :meth:`read` adds it; None
        without noise (the compiled plant draws it here and adds it in C)."""
        return self.rng.normal(0.0, self.noise, self.count) if self.noise > 0.0 else None

    def draw_run(self, steps: int) -> Array | None:
        """The noise of the next ``steps`` readings, (steps, count), drawn as ``steps``
        calls of :meth:`draw` would draw it (the fused loop takes it whole); None without
        noise."""
        if not self.noise > 0.0:
            return None
        return 0.0 + self.noise * self.rng.standard_normal((steps, self.count))
