"""``ti.data_oriented`` with cheap attribute reads.

Taichi 1.7's decorator gives the class a Python ``__getattribute__`` that, on every
attribute read of an instance, looks the name up in the class, tests for a property and
for a kernel, and wraps kernels as bound methods; each decorated class of the MRO adds
one more such layer. Measured on the test machine: reading a float attribute of a
PCISPH solver took 0.55 us, reading its grid 2.2 us, against 0.01 us on a plain object.
A solver's Python step reads some 80 attributes, about 0.1 ms of a 1 ms WCSPH step.

``data_oriented`` here applies Taichi's decorator, then sends only the names that are
kernels (or properties and static methods wrapping one) through Taichi's hook; every
other name is read the ordinary way, which is what Taichi's hook returns for it.
"""

import taichi as ti


def _wraps_kernel(member) -> bool:
    for obj in (member, getattr(member, "fget", None), getattr(member, "__func__", None)):
        if obj is not None and hasattr(obj, "_is_wrapped_kernel"):
            return True
    return False


def data_oriented(cls):
    cls = ti.data_oriented(cls)
    taichi_getattribute = cls.__getattribute__
    kernels = frozenset(name for klass in cls.__mro__ for name, member in vars(klass).items() if _wraps_kernel(member))

    def __getattribute__(self, item):
        if item in kernels:
            return taichi_getattribute(self, item)
        return object.__getattribute__(self, item)

    cls.__getattribute__ = __getattribute__
    return cls
