"""Call a casadi.Function on numpy arrays with (almost) no Python overhead.

``f(*arrays)`` converts every numpy array to a DM and every result back, which for the
batched knot functions of a solver costs far more than the evaluation itself.
``CompiledFunction`` instead uses CasADi's buffer API (``Function.buffer()``, CasADi >=
3.6): the function reads its inputs from and writes its outputs into numpy memory.

Measured on a compiled 113-knot map with 5 inputs of 50x113 and outputs of 50x5650 (x2)
and 50x113, per call (machine under load, so +-15 %):

=====================================  ==========
``F(*arrays)`` + ``np.asarray``         15-17 ms
``F.call([arrays])``                    15-26 ms
``F.call([DM, ...])`` + ``.full()``     29-30 ms
buffer API, evaluation only (floor)    0.62-0.87 ms
``CompiledFunction``                    floor + 10-50 us
=====================================  ==========

so the DM round trip costs ~20x the evaluation, ``CompiledFunction`` a few percent.

Memory layout. CasADi stores the nonzeros of a matrix column by column (Fortran order).
Each input and output owns one flat float64 buffer holding exactly those values, and the
arrays a caller sees are numpy views of it:

- unbatched, a ``(r, c)`` matrix is the Fortran-ordered view ``(r, c)``, and a column
  vector ``(r, 1)`` the 1-D view ``(r,)``;
- batched over ``n`` knots (see ``batched``: CasADi stacks knots horizontally, so the
  matrix is ``(r, n*c)``), knot ``k`` is ``view[k]`` of shape ``(r, c)``, i.e. the view has
  shape ``(n, r, c)``, or ``(n, r)`` for vectors. For vectors this is a C-contiguous
  ``(n, r)`` array, the natural "one row per knot" layout of trajectories.

Sparse outputs are scattered into dense arrays (structural zeros stay 0); compiling with
``compile_function(densify=True)`` avoids that extra copy.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi
import numpy as np

_FLOAT64 = np.dtype(np.float64)


class CompiledFunction:
    """Fast ``__call__(*arrays) -> tuple[np.ndarray, ...]`` around a casadi.Function.

    ``batch`` is the number of knots if ``function`` is a map (e.g. from ``batched``);
    arrays are then knot-major, see the module docstring. ``function`` is typically the
    result of ``compile_function``, but any casadi.Function works (also interpreted ones).

    The returned arrays are views of buffers owned by this object and are OVERWRITTEN by
    the next call: copy them (``np.copy``) to keep a result. Inputs are copied into the
    object's own input buffers, except float64 arrays that already have the buffer's
    memory layout, which are read in place (no copy); in both cases the caller's arrays
    may be changed freely after the call returns. One object evaluates one call at a
    time; do not share it between threads (create one per thread instead: the function
    itself may be shared).
    """

    def __init__(self, function: casadi.Function, batch: int | None = None) -> None:
        if not isinstance(function, casadi.Function):
            raise TypeError(f"expected a casadi.Function, got {type(function).__name__}")
        if batch is not None and (
            isinstance(batch, bool) or not isinstance(batch, int) or batch < 1
        ):
            raise ValueError(
                f"batch={batch!r} must be a positive integer (number of knots) or None"
            )
        self.function = function
        self.batch = batch
        self.names_in: tuple[str, ...] = tuple(function.name_in())
        self.names_out: tuple[str, ...] = tuple(function.name_out())

        self._buffer, self._evaluate = function.buffer()
        self._inputs: list[np.ndarray] = []  # per input: our own buffer, caller-shaped view
        self._input_memory: list[memoryview] = []  # ... and its flat memory, bound by default
        self._input_axes: list[tuple[int, ...]] = []  # transpose making a view C-contiguous
        self._input_shapes: list[tuple[tuple[int, ...], ...]] = []  # shapes accepted
        for i, name in enumerate(self.names_in):
            sp = function.sparsity_in(i)
            if not sp.is_dense():
                raise ValueError(
                    f"input {name!r} of {function.name()!r} is sparse ({sp.nnz()} of "
                    f"{sp.numel()} entries); CompiledFunction needs dense inputs"
                )
            flat = np.zeros(sp.nnz())
            self._input_memory.append(memoryview(flat))
            self._buffer.set_arg(i, self._input_memory[-1])
            view = self._view(flat, sp.size1(), sp.size2(), f"input {name!r}")
            self._inputs.append(view)
            self._input_axes.append(tuple(int(a) for a in np.argsort(view.strides)[::-1]))
            self._input_shapes.append(self._accepted_shapes(view.shape, sp.size1(), sp.size2()))
        self._borrowed = [False] * len(self._inputs)  # input i bound to a caller's array?

        self._outputs: list[np.ndarray] = []
        self._scatters: list[tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]] = []
        owners: list[np.ndarray] = []
        for i, name in enumerate(self.names_out):
            sp = function.sparsity_out(i)
            dense = np.zeros(sp.numel())
            owners.append(dense)
            view = self._view(dense, sp.size1(), sp.size2(), f"output {name!r}")
            if sp.is_dense():
                self._buffer.set_res(i, memoryview(dense))
            else:
                nonzeros = np.zeros(sp.nnz())
                owners.append(nonzeros)
                self._buffer.set_res(i, memoryview(nonzeros))
                rows, cols = sp.get_triplet()
                full = dense.reshape((sp.size1(), sp.size2()), order="F")
                self._scatters.append((nonzeros, full, (np.asarray(rows), np.asarray(cols))))
            self._outputs.append(view)
        self._results = tuple(self._outputs)
        self._output_owners = frozenset(id(a) for a in owners)

    def _view(self, flat: np.ndarray, rows: int, cols: int, what: str) -> np.ndarray:
        """The caller-facing view of a flat, column-major buffer (see module docstring)."""
        if self.batch is None:
            if cols == 1:
                return flat
            return flat.reshape((rows, cols), order="F")
        n = self.batch
        if cols % n:
            raise ValueError(
                f"{what} of {self.function.name()!r} has {cols} columns, which is not a "
                f"multiple of batch={n}; is this function a map over {n} knots?"
            )
        per_knot = cols // n
        if per_knot == 1:
            return flat.reshape((n, rows))
        return flat.reshape((n, per_knot, rows)).transpose(0, 2, 1)

    def _accepted_shapes(
        self, shape: tuple[int, ...], rows: int, cols: int
    ) -> tuple[tuple[int, ...], ...]:
        """The natural shape plus the equivalent ones with a unit dimension kept/dropped."""
        shapes = [shape]
        if self.batch is None:
            shapes += [(rows, cols)] if cols == 1 else []
            shapes += [()] if rows == cols == 1 else []
        elif len(shape) == 2:  # batched vectors (n, r)
            shapes += [(*shape, 1)]
            shapes += [(self.batch,)] if rows == 1 else []
        return tuple(dict.fromkeys(shapes))

    @property
    def shapes_in(self) -> tuple[tuple[int, ...], ...]:
        """Shape of each input as __call__ expects it."""
        return tuple(v.shape for v in self._inputs)

    @property
    def shapes_out(self) -> tuple[tuple[int, ...], ...]:
        """Shape of each returned array."""
        return tuple(v.shape for v in self._outputs)

    def __call__(self, *arrays: np.ndarray | Sequence[float] | float) -> tuple[np.ndarray, ...]:
        """Evaluate; returns views that the next call overwrites (see class docstring)."""
        if len(arrays) != len(self._inputs):
            raise TypeError(
                f"{self.function.name()!r} takes {len(self._inputs)} inputs "
                f"{list(self.names_in)}, got {len(arrays)}"
            )
        for i, array in enumerate(arrays):
            target = self._inputs[i]
            if (
                type(array) is np.ndarray
                and array.dtype == _FLOAT64
                and array.shape == target.shape
                and array.strides == target.strides
                and array.flags.aligned
                and id(array if array.base is None else array.base) not in self._output_owners
            ):
                # Same memory layout as our buffer: let CasADi read the caller's memory.
                # (Never our own outputs: those are overwritten while inputs are read.)
                flat = array.transpose(self._input_axes[i]).reshape(-1)
                self._buffer.set_arg(i, memoryview(flat))
                self._borrowed[i] = True
                continue
            if self._borrowed[i]:
                self._buffer.set_arg(i, self._input_memory[i])
                self._borrowed[i] = False
            shape = np.shape(array)
            if shape != target.shape:
                if shape not in self._input_shapes[i]:
                    raise ValueError(
                        f"input {self.names_in[i]!r} of {self.function.name()!r} must have "
                        f"shape {target.shape}, got {shape}"
                    )
                array = np.reshape(array, target.shape)
            try:
                np.copyto(target, array, casting="same_kind")
            except TypeError as exc:
                raise TypeError(
                    f"input {self.names_in[i]!r} of {self.function.name()!r} has dtype "
                    f"{np.asarray(array).dtype}, which does not convert to float64: {exc}"
                ) from exc
        self._evaluate()
        if self._buffer.ret():
            raise RuntimeError(
                f"evaluation of {self.function.name()!r} failed (return code {self._buffer.ret()})"
            )
        for nonzeros, full, index in self._scatters:
            full[index] = nonzeros
        return self._results

    def __repr__(self) -> str:
        batch = "" if self.batch is None else f", batch={self.batch}"
        return f"CompiledFunction({self.function.name()!r}{batch})"
