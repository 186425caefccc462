"""odop.data_oriented: kernels of a class and of its subclass still bind to the instance
(through Taichi's hook); properties and plain attributes read as on any object (without
the hook; its cost is measured in the README, not timed here)."""

import taichi as ti

from taichi_sph.odop import data_oriented


@data_oriented
class Scaled:
    def __init__(self, n: int, scale: float):
        self.values = ti.field(float, n)
        self.scale = scale

    @ti.kernel
    def fill(self, v: float):
        for i in self.values:
            self.values[i] = v * self.scale

    @property
    def total(self) -> float:
        return float(self.values.to_numpy().sum())


@data_oriented
class Shifted(Scaled):
    @ti.kernel
    def shift(self, dv: float):
        for i in self.values:
            self.values[i] += dv


def test_kernels_bind_and_plain_attributes_read_directly():
    s = Shifted(4, 2.0)
    s.fill(1.5)  # the base class's kernel, through the subclass
    s.shift(0.25)
    assert s.values.to_numpy().tolist() == [3.25] * 4
    assert s.total == 13.0 and s.scale == 2.0  # a property and a plain float
    s.scale = 3.0
    assert s.scale == 3.0 and s.values.shape == (4,)
    # kernel names go through Taichi's hook, which binds them to the instance
    assert type(s.fill).__name__ == "_BoundedDifferentiableMethod"
    assert type(s.shift).__name__ == "_BoundedDifferentiableMethod"
