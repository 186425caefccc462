"""A kernel launched again and again with new scalar arguments, past Taichi's Python.

Taichi 1.7's ``Kernel.__call__`` re-derives the template key, type-checks and converts
every argument, and builds a fresh launch context on each call: on the 2-core test
machines a launch with ten scalars and one numpy array took 100-130 us against 17 us
for the same launch from a kept context (``PreparedLaunch``), a tenth of a 2D 5k WCSPH
step. A ``PreparedLaunch`` is made after one ordinary call of the kernel (which compiles
it); it keeps the compiled variant of that call's template arguments and its own launch
context, sets the scalars straight into it, and a numpy array's address only when the
array is another. It takes scalar and numpy-array arguments only and kernels that return
nothing (the team step: results come back through its array), and it is made only where
Taichi's internals are the ones it was written for: ``prepare`` returns None otherwise,
and the caller keeps calling the kernel the ordinary way.
"""

import numpy as np
from taichi.lang import impl
from taichi.types import primitive_types
from taichi.types.annotations import Template
from taichi.types.ndarray_type import NdarrayType
from taichi.types.utils import is_signed


def prepare(kernel, owner, args: tuple):
    """A ``PreparedLaunch`` of ``kernel`` (the class attribute, e.g. ``Solver._team_step``)
    for ``owner`` and the template arguments among ``args``, which it must have been
    called with once already; None where it cannot be made."""
    try:
        primal = kernel._primal
        key = primal.ensure_compiled(owner, *args)
        kernel_cpp = primal.compiled_kernels[key]
        params = [a.annotation for a in primal.arguments]
        if primal.return_type is not None or getattr(primal, "has_print", False):
            return None
        return PreparedLaunch(kernel_cpp, params[1:], args)  # (params[0]: the owner, a template)
    except (AttributeError, KeyError, TypeError, IndexError):
        return None


class PreparedLaunch:
    def __init__(self, kernel_cpp, params: list, args: tuple):
        if len(params) != len(args):
            raise TypeError("argument count")
        prog = impl.get_runtime().prog
        self._prog = prog
        self._compiled = prog.compile_kernel(prog.config(), prog.get_device_caps(), kernel_cpp)
        self._ctx = kernel_cpp.make_launch_context()
        # per argument: what sets it (None: a template, compiled in), by position
        self._setters, self._arrays = [], {}
        slot = 0
        for k, (param, value) in enumerate(zip(params, args)):
            if isinstance(param, Template):
                self._setters.append(None)
                continue
            if id(param) in primitive_types.real_type_ids:
                self._setters.append((self._ctx.set_arg_float, (slot,)))
            elif id(param) in primitive_types.integer_type_ids and is_signed(param):
                self._setters.append((self._ctx.set_arg_int, (slot,)))
            elif isinstance(param, NdarrayType) and isinstance(value, np.ndarray):
                self._setters.append((self._set_array, (slot,)))
            else:
                raise TypeError(f"argument {k}: not a scalar or numpy array")
            slot += 1

    def _set_array(self, indices, a: np.ndarray) -> None:
        if self._arrays.get(indices) is not a:
            if not a.flags.c_contiguous:
                raise ValueError("a PreparedLaunch takes C-contiguous arrays only")
            self._ctx.set_arg_external_array_with_shape(indices, int(a.ctypes.data), a.nbytes, a.shape, 0)
            self._arrays[indices] = a  # (kept alive: the context holds its address)

    def __call__(self, *args) -> None:
        """Launch with ``args`` in the kernel's order; the template arguments must be the
        ones it was prepared with (they are compiled in, not read)."""
        for setter, value in zip(self._setters, args):
            if setter is not None:
                setter[0](setter[1], value)
        self._prog.launch_kernel(self._compiled, self._ctx)
