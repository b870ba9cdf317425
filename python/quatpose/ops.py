"""The op spec: every kernel op of quatpose described once, as data.

Each :class:`Op` says what a backend's function-table entry takes and
returns, in the order it takes them: the arrays with their trailing
(per-element) shapes, the per-call options (an Euler sequence, a tolerance),
whether the op checks its elements (``check=``), which per-element
parameters are range-checked on the host, and how a bad element is worded.
The public layer (:mod:`quatpose._api`) validates and dispatches from it, the
backends build their function tables from it, and the conformance suite, the
fuzz suite, the benchmark's byte counts and docs/architecture.md's op list
read it.

Conventions, for every op: quaternions (x, y, z, w), scalar last; Hamilton
product; active rotations of column vectors (``to_matrix(q) @ v ==
rotate(q, v)``); radians.  A backend sees C-contiguous arrays of one float
dtype with the flat batch first: an argument of trailing shape ``(4,)`` is
``(N, 4)``, ``()`` is ``(N,)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable, Literal

Explain = Literal["none", "quaternions", "finite", "matrix", "dual"]


@dataclass(frozen=True)
class Arg:
    """One argument of an op's function-table entry.

    ``trailing`` is the per-element shape of an array argument, ``None`` for a
    per-call option (passed to the backend as it is).  ``parameter`` marks a
    per-element scalar (``t``, ``angle``) that broadcasts with the batch and
    takes the compute dtype the geometric arguments decide.  ``shared`` marks
    an input that is not split along the batch: the times of the slerp grid,
    the same ``M`` for every pair.
    """

    name: str
    trailing: tuple[int, ...] | None
    parameter: bool = False
    shared: bool = False

    @property
    def is_array(self) -> bool:
        return self.trailing is not None


@dataclass(frozen=True)
class Op:
    """One op of the function table (see the module docstring)."""

    name: str
    group: Literal["algebra", "rotation", "pose", "interpolation"]
    args: tuple[Arg, ...]
    outputs: tuple[tuple[int, ...], ...]
    """Trailing shapes of the outputs; a grid op's outputs are (N, M, *shape)."""
    summary: str
    checked: bool = True
    """Takes ``check=``: finds its bad elements in the kernel (else there are none)."""
    bounded: tuple[str, ...] = ()
    """Parameters that must be finite and at most ``PARAMETER_LIMIT[dtype]`` in magnitude."""
    explain: Explain = "quaternions"
    """How a bad element is worded: the quaternion arguments' problem, the non-finite value, the matrix,
    the real part of a dual quaternion."""

    @property
    def arrays(self) -> tuple[Arg, ...]:
        return tuple(a for a in self.args if a.is_array)

    @property
    def batched(self) -> tuple[Arg, ...]:
        """The array arguments split along the batch (all but the grid's shared times)."""
        return tuple(a for a in self.arrays if not a.shared)

    @property
    def grid(self) -> bool:
        return any(a.shared for a in self.args)

    @property
    def widest(self) -> int:
        """Scalars per element of the widest input or output (a launch's index range)."""
        sizes = [_size(a.trailing) for a in self.batched] + [_size(s) for s in self.outputs]
        return max(sizes)

    @property
    def words_read(self) -> int:
        """Scalars read per batch row (a grid's row is one pair; its shared times are read once per call)."""
        return sum(_size(a.trailing) for a in self.batched)

    @property
    def words_written(self) -> int:
        """Scalars written per output element (a grid's element is one (pair, time))."""
        return sum(_size(s) for s in self.outputs)


def _size(shape: tuple[int, ...] | None) -> int:
    size = 1
    for n in shape or ():
        size *= n
    return size


Q, V, M3, S, DQ = (4,), (3,), (3, 3), (), (8,)

OPS: dict[str, Op] = {op.name: op for op in (
    # algebra: pure arithmetic on the components, no normalization
    Op("multiply", "algebra", (Arg("a", Q), Arg("b", Q)), (Q,), "Hamilton product a ⊗ b", checked=False),
    Op("conjugate", "algebra", (Arg("q", Q),), (Q,), "(-x, -y, -z, w)", checked=False),
    Op("inverse", "algebra", (Arg("q", Q),), (Q,), "conj(q) / |q|²; zero norm or non-finite is bad"),
    Op("norm", "algebra", (Arg("q", Q),), (S,), "|q| without overflow", checked=False),
    Op("normalize", "algebra", (Arg("q", Q),), (Q,), "q / |q|, sign kept"),
    Op("left_matrix", "algebra", (Arg("q", Q),), ((4, 4),), "L(a) with L(a) @ b == multiply(a, b)", checked=False),
    Op("right_matrix", "algebra", (Arg("q", Q),), ((4, 4),), "R(b) with R(b) @ a == multiply(a, b)",
       checked=False),
    Op("canonical", "algebra", (Arg("q", Q),), (Q,), "±q with w > 0 (w = 0: the first nonzero of x, y, z > 0)",
       checked=False),
    # rotation: q is normalized first; zero norm or non-finite is bad
    Op("rotate", "rotation", (Arg("q", Q), Arg("vectors", V)), (V,), "q v q⁻¹"),
    Op("to_matrix", "rotation", (Arg("q", Q),), (M3,), "rotation matrix; columns are the rotated axes"),
    Op("to_matrix4", "rotation", (Arg("q", Q), Arg("translation", V)), ((4, 4),), "[[R(q), t], [0, 0, 0, 1]]"),
    Op("from_matrix", "rotation", (Arg("matrix", M3), Arg("tol", None)), (Q,),
       "unit q with w >= 0 (Shepperd); bad: non-finite, max|mᵀm − I| > tol, det <= 0", explain="matrix"),
    Op("from_axis_angle", "rotation", (Arg("axis", V), Arg("angle", S, parameter=True)), (Q,),
       "rotation by angle about the normalized axis; bad: zero or non-finite axis, non-finite angle",
       bounded=("angle",), explain="finite"),
    Op("to_axis_angle", "rotation", (Arg("q", Q),), (V, S), "unit axis and angle in [0, π]; identity: (1, 0, 0)"),
    Op("from_euler", "rotation", (Arg("seq", None), Arg("angles", V)), (Q,),
       "SciPy's sequences, lowercase extrinsic; bad: non-finite angle", bounded=("angles",), explain="finite"),
    Op("to_euler", "rotation", (Arg("q", Q), Arg("seq", None)), (V,), "Bernardes & Viollet (2022)"),
    Op("to_rotvec", "rotation", (Arg("q", Q),), (V,), "angle · axis with the angle in [0, π] (the log map)"),
    Op("from_rotvec", "rotation", (Arg("rotvec", V),), (Q,), "rotation by |v| about v (the exp map); bad: non-finite",
       bounded=("rotvec",), explain="finite"),
    Op("angle_between", "rotation", (Arg("a", Q), Arg("b", Q)), (S,), "geodesic angle of a⁻¹ b in [0, π]"),
    # poses (q, p), T = [[R(q), p], [0, 0, 0, 1]]: q is normalized first; zero norm or non-finite q is bad,
    # positions are data (not checked)
    Op("pose_multiply", "pose", (Arg("qa", Q), Arg("pa", V), Arg("qb", Q), Arg("pb", V)), (Q, V),
       "T_a T_b = (q̂a q̂b, R(q̂a) pb + pa)"),
    Op("pose_inverse", "pose", (Arg("q", Q), Arg("p", V)), (Q, V), "T⁻¹ = (conj q̂, −R(q̂)ᵀ p)"),
    Op("relative_pose", "pose", (Arg("qa", Q), Arg("pa", V), Arg("qb", Q), Arg("pb", V)), (Q, V),
       "T_a⁻¹ T_b = (conj(q̂a) q̂b, R(q̂a)ᵀ (pb − pa))"),
    Op("transform_points", "pose", (Arg("q", Q), Arg("p", V), Arg("x", V)), (V,), "R(q̂) x + p"),
    Op("to_dual_quaternion", "pose", (Arg("q", Q), Arg("p", V)), (DQ,), "(q̂, ½ (p, 0) q̂): real part, dual part"),
    Op("from_dual_quaternion", "pose", (Arg("dq", DQ),), (Q, V),
       "(r̂, 2 vec(d conj(r)) / |r|²); bad: zero or non-finite real part r", explain="dual"),
    # interpolation: inputs normalized first; zero norm or non-finite is bad
    Op("nlerp", "interpolation", (Arg("q0", Q), Arg("q1", Q), Arg("t", S, parameter=True)), (Q,),
       "normalize((1 - t) q0 + t q1) along the shorter arc", bounded=("t",)),
    Op("slerp", "interpolation", (Arg("q0", Q), Arg("q1", Q), Arg("t", S, parameter=True)), (Q,),
       "constant angular speed along the shorter arc", bounded=("t",)),
    Op("slerp_grid", "interpolation", (Arg("q0", Q), Arg("q1", Q), Arg("t", S, parameter=True, shared=True)),
       ((4,),), "out[n, m] = slerp(q0[n], q1[n], t[m]) in one launch", bounded=("t",)),
    Op("sclerp", "interpolation",
       (Arg("qa", Q), Arg("pa", V), Arg("qb", Q), Arg("pb", V), Arg("t", S, parameter=True)), (Q, V),
       "screw motion T_a (T_a⁻¹ T_b)^t along the shorter path", bounded=("t",)),
    Op("sclerp_grid", "interpolation",
       (Arg("qa", Q), Arg("pa", V), Arg("qb", Q), Arg("pb", V), Arg("t", S, parameter=True, shared=True)), (Q, V),
       "out[n, m] = sclerp(qa[n], pa[n], qb[n], pb[n], t[m]) in one launch", bounded=("t",)),
)}
"""Every op of the function table, in the order the docs list them."""


def kernel_scalars(op: Op, options: dict) -> tuple[int | float, ...]:
    """The scalar kernel parameters of ``op``'s options, in the form every backend's kernels take.

    ``from_matrix``: ``(tol,)``; ``from_euler``: the axes as written and whether
    the sequence is extrinsic; ``to_euler``: Bernardes & Viollet's ``(i, j, k,
    parity, symmetric, extrinsic)`` (see :func:`quatpose._backends._table.euler_axes`).
    """
    from ._backends._table import euler_axes

    if op.name == "from_matrix":
        return (float(options["tol"]),)
    if op.name == "from_euler":
        a = euler_axes(options["seq"])
        return (*a.axes, int(a.extrinsic))
    if op.name == "to_euler":
        a = euler_axes(options["seq"])
        return (a.i, a.j, a.k, a.parity, int(a.symmetric), int(a.extrinsic))
    return ()


def function_table(run: Callable[..., Any], ops: Iterable[str] | None = None) -> dict[str, Callable[..., Any]]:
    """Function-table entries ``name(device, *args[, check])`` that call ``run(device, op, args, check)``.

    A backend whose ops all go through one generic launch builds its table with
    this (``globals().update(function_table(_run))``); ``ops`` limits it to
    the ops the backend does not write by hand.
    """
    table = {}
    for name in ops if ops is not None else OPS:
        table[name] = _entry(OPS[name], run)
    return table


def _entry(op: Op, run: Callable[..., Any]) -> Callable[..., Any]:
    if op.checked:
        def entry(device, *args, check=False):
            return run(device, op, args, bool(check))
    else:
        def entry(device, *args):
            return run(device, op, args, None)
    entry.__name__ = entry.__qualname__ = op.name
    entry.__doc__ = f"{op.name}{_signature(op)}: {op.summary}."
    return entry


def _signature(op: Op) -> str:
    args = ", ".join(["device", *(a.name for a in op.args)] + (["check=False"] if op.checked else []))
    outs = ", ".join("(N, M, " + ", ".join(map(str, s)) + ")" if op.grid else "(N" + "".join(f", {d}" for d in s) + ")"
                     for s in op.outputs)
    return f"({args}) -> {outs}"
