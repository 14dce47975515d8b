"""Input validation shared by every public function.

One small pattern language, in the spirit of einops: a shape is written as a string of
space-separated dimension names or integers (``"B D H W"``, ``"B 3 3"``). Names are bound on
first use and must agree everywhere after; integers must match exactly. Errors name the
argument, the pattern, the shape seen and the bindings so far.

The off switch (Kornia-style): the *value* checks, which read tensor values and so cost a host
synchronisation each (:func:`check_intrinsics`, :func:`check_rigid`, :func:`check_planes` and the
range checks of the public functions), run only while :func:`enabled` is true. It is true unless
the environment variable ``MVSGEOM_CHECKS`` is ``0``, ``false``, ``no`` or ``off`` (read at every
check, not cached at import) or a :func:`disabled` block is active; a ``disabled(False)`` block
turns the checks back on inside, whatever the variable says. The state is one
:class:`contextvars.ContextVar`, so a block holds for its thread or task only and is restored on
exit, also on an exception. Shape, dtype and device checks read only metadata and always run.
With valid inputs the results are identical with the checks on and off; with invalid ones and
the checks off, the results are unspecified (NaN, wrong geometry), as in Kornia.

Example:
    >>> from mvsgeom.core import checks
    >>> with checks.disabled():
    ...     checks.check_intrinsics(K=torch.zeros(1, 3, 3))  # not checked: no error
    ...     checks.enabled()
    False
    >>> checks.enabled()
    True
"""

from __future__ import annotations

import contextlib
import contextvars
import os
from collections.abc import Iterator, Mapping

import torch

from .disparity import valid_planes

__all__ = [
    "ShapeError",
    "DTypeError",
    "ENV_VAR",
    "enabled",
    "disabled",
    "check_shapes",
    "check_floating",
    "check_choice",
    "check_intrinsics",
    "check_rigid",
    "check_planes",
]

#: The environment variable that turns the value checks off: ``MVSGEOM_CHECKS=0``.
ENV_VAR = "MVSGEOM_CHECKS"
_OFF = ("0", "false", "no", "off")
# the one piece of state: None follows the environment variable, True / False override it
_override: contextvars.ContextVar[bool | None] = contextvars.ContextVar(
    "mvsgeom_checks", default=None
)


def enabled() -> bool:
    """Whether the value checks run now: a :func:`disabled` block's setting, else the environment
    variable ``MVSGEOM_CHECKS`` (off for ``0``, ``false``, ``no``, ``off``, in any case; on otherwise
    and when unset), read at each call.

    Example:
        >>> enabled()
        True
    """
    override = _override.get()
    if override is not None:
        return override
    return os.environ.get(ENV_VAR, "1").strip().lower() not in _OFF


@contextlib.contextmanager
def disabled(off: bool = True) -> Iterator[None]:
    """Context manager: the value checks off inside the block (``disabled(False)``: on inside).

    Restores the previous state on exit, also when the block raises; blocks nest. Use it where
    the inputs were validated once at a boundary (e.g. a network's ``forward``), so the inner
    calls skip their host synchronisations.

    Example:
        >>> with disabled():
        ...     with disabled(False):
        ...         inner = enabled()
        ...     outer = enabled()
        >>> inner, outer, enabled()
        (True, False, True)
    """
    token = _override.set(not off)
    try:
        yield
    finally:
        _override.reset(token)


class ShapeError(ValueError):
    """Raised when a tensor argument has the wrong shape or device (or is not a tensor)."""


class DTypeError(TypeError, ValueError):
    """Raised when a tensor argument has the wrong dtype (e.g. an integer tensor where floating
    point is needed, or two dtypes that must agree); the message names the argument.

    A ``TypeError``; also a ``ValueError``, so handlers of invalid input (a command line's one-line
    error, code written when this was a :class:`ShapeError`) still catch it.
    """


def _fmt(shape: tuple[int, ...]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def check_shapes(
    specs: Mapping[str, tuple[torch.Tensor, str]], *, dims: dict[str, int] | None = None
) -> dict[str, int]:
    """Check tensors against shape patterns; return the bound dimension sizes.

    Args:
        specs: ``{argument name: (tensor, pattern)}``. A pattern holds names, integers, or
            ``|``-separated alternatives, e.g. ``"B D"`` or ``"B D|B D H W"``.
        dims: sizes already bound (updated in place and returned).

    Returns:
        The dictionary of bound sizes.

    Raises:
        ShapeError: naming the first argument that does not fit.

    Example:
        >>> d = check_shapes({"K": (torch.eye(3)[None], "B 3 3")})
        >>> d["B"]
        1
    """
    dims = {} if dims is None else dims
    origin: dict[str, str] = {}  # which argument bound each dimension in this call
    device = None
    first = None
    for name, (x, pattern) in specs.items():
        if not isinstance(x, torch.Tensor):
            raise ShapeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
        options = [p.split() for p in pattern.split("|")]
        errors = []
        for tokens in options:
            trial = dict(dims)
            err = _match(x.shape, tokens, trial, origin)
            if err is None:
                origin.update({k: name for k in trial if k not in dims})
                dims.update(trial)
                break
            errors.append(err)
        else:
            want = " or ".join("(" + ", ".join(t) + ")" for t in options)
            bound = ", ".join(f"{k}={v}" for k, v in dims.items())
            raise ShapeError(
                f"{name}: expected {want}, got {_fmt(tuple(x.shape))}"
                + (f" (already bound: {bound})" if bound else "")
                + f"; {errors[0]}"
            )
        if device is None:
            device, first = x.device, name
        elif x.device != device:
            raise ShapeError(f"{name}: on device {x.device}, but {first} is on {device}")
    return dims


def _match(
    shape: torch.Size, tokens: list[str], dims: dict[str, int], origin: dict[str, str]
) -> str | None:
    if len(shape) != len(tokens):
        return f"expected {len(tokens)} dimensions, got {len(shape)}"
    for size, tok in zip(shape, tokens):
        if tok.isdigit():
            if size != int(tok):
                return f"dimension '{tok}' is {size}"
        elif tok in dims:
            if dims[tok] != size:
                return f"dimension {tok} is {size}, but {origin.get(tok, 'an earlier argument')} has {tok}={dims[tok]}"
        else:
            dims[tok] = size
    return None


def check_floating(**tensors: torch.Tensor) -> torch.dtype:
    """Check that every tensor is floating point with one common dtype and device; return the dtype.

    Raises:
        DTypeError: a tensor that is not floating point, or dtypes that differ.
        ShapeError: devices that differ.

    Example:
        >>> check_floating(a=torch.zeros(1), b=torch.zeros(2))
        torch.float32
    """
    dtype = None
    first = None
    for name, x in tensors.items():
        if not x.is_floating_point():
            raise DTypeError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
        if dtype is None:
            dtype, first, device = x.dtype, name, x.device
        elif x.dtype != dtype:
            raise DTypeError(f"{name}: dtype {x.dtype} differs from {first}'s dtype {dtype}")
        elif x.device != device:
            raise ShapeError(f"{name}: on device {x.device}, but {first} is on {device}")
    assert dtype is not None
    return dtype


def check_choice(name: str, value: object, choices: tuple) -> None:
    """Raise ``ValueError`` unless ``value`` is one of ``choices``.

    Example:
        >>> check_choice("mode", "nearest", ("nearest", "bilinear"))
        >>> check_choice("mode", "cubic", ("nearest", "bilinear"))
        Traceback (most recent call last):
        ...
        ValueError: mode must be one of ('nearest', 'bilinear'), got 'cubic'
    """
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def full_precision(fn):
    """Run ``fn`` with autocast off: camera and projection maths stay in the inputs' dtype.

    Under ``torch.autocast`` a ``3 x 3`` product would silently come back in float16 or
    bfloat16 (pixel coordinates then lose about a pixel on a 1000-pixel image). Geometry is
    cheap, so mvsgeom keeps it exact and leaves autocast to the network around it.
    """
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if not (torch.is_autocast_enabled("cpu") or torch.is_autocast_enabled("cuda")):
            return fn(*args, **kwargs)
        with torch.autocast("cpu", enabled=False), torch.autocast("cuda", enabled=False):
            return fn(*args, **kwargs)

    return wrapper


def _tolerance(dtype: torch.dtype, floor: float) -> float:
    return max(floor, float(torch.finfo(dtype).eps) ** 0.5)


def _matrices(tensors: Mapping[str, torch.Tensor], n: int):
    """``(name, M, m, finite)`` per non-empty ``(*, n, n)`` tensor ``M``: ``m`` detached in at least
    float32 with its non-finite matrices replaced by the identity, ``finite (*)`` bool."""
    for name, M in tensors.items():
        if M.numel() == 0:
            continue
        m = M.detach()
        m = m.to(torch.promote_types(m.dtype, torch.float32))
        finite = torch.isfinite(m).all(-1).all(-1)
        yield (
            name,
            M,
            torch.where(finite[..., None, None], m, torch.eye(n, dtype=m.dtype, device=m.device)),
            finite,
        )


def _refuse(
    found: list[tuple[str, torch.Tensor, torch.Tensor, tuple[str, ...]]], kind: str
) -> None:
    """Raise for the first failed test of the first argument that fails one, naming its first
    matrix. ``found``: ``(name, M, flags (tests, *), what)`` per argument; one host sync in all."""
    if not found:
        return
    any_bad = torch.cat([f.reshape(len(f), -1).any(1) for _, _, f, _ in found]).tolist()
    if not any(any_bad):
        return
    j = any_bad.index(True)
    for name, M, flags, what in found:
        if j >= len(what):
            j -= len(what)
            continue
        idx = tuple(int(i) for i in torch.nonzero(flags[j])[0])
        raise ValueError(f"{name}: matrix {idx} is not {kind}: {what[j]}; got {M[idx].tolist()}")


@full_precision
def check_intrinsics(**tensors: torch.Tensor) -> None:
    """Refuse intrinsics ``(*, 3, 3)`` that are not a usable pinhole camera, naming the argument.

    A pinhole ``K`` is finite, has the last row ``(0, 0, 1)`` (to ``max(1e-5, 8 eps)``), positive focal
    lengths ``K[0, 0], K[1, 1]`` and an invertible upper ``2 x 2`` block (``det`` above
    ``sqrt(eps)`` times its squared Frobenius norm): so ``K^-1`` exists and is accurate.
    One host synchronisation per call (none while :func:`enabled` is false: then nothing is
    checked); the ``ValueError`` names the argument, the first offending matrix and what is wrong.

    Example:
        >>> check_intrinsics(K=torch.eye(3)[None])
        >>> check_intrinsics(K=torch.zeros(1, 3, 3))
        Traceback (most recent call last):
        ValueError: K: matrix (0,) is not a pinhole intrinsic matrix: last row must be (0, 0, 1); ...
    """
    if not enabled():
        return
    found = []
    for name, K, k, finite in _matrices(tensors, 3):
        row_tol = max(1e-5, 8 * float(torch.finfo(K.dtype).eps))
        row = (k[..., 2, :] - k.new_tensor([0.0, 0.0, 1.0])).abs().amax(-1) > row_tol
        focal = (k[..., 0, 0] <= 0) | (k[..., 1, 1] <= 0)
        a, b, c, d = k[..., 0, 0], k[..., 0, 1], k[..., 1, 0], k[..., 1, 1]
        det = a * d - b * c
        singular = det <= _tolerance(K.dtype, 0.0) * (a * a + b * b + c * c + d * d)
        what = (
            "contains NaN or inf",
            "last row must be (0, 0, 1)",
            "focal lengths K[0, 0], K[1, 1] must be > 0",
            "is singular (det of its upper 2 x 2 block ~ 0)",
        )
        found.append((name, K, torch.stack([~finite, row, focal, singular]), what))
    _refuse(found, "a pinhole intrinsic matrix")


@full_precision
def check_rigid(**tensors: torch.Tensor) -> None:
    """Refuse poses ``(*, 4, 4)`` that are not rigid transforms, naming the argument.

    A rigid ``T = [[R, t], [0, 1]]`` is finite, has the bottom row ``(0, 0, 0, 1)`` and a
    rotation block with ``|R^T R - I| <= tol`` and ``det R > 0``; ``tol = max(1e-3,
    sqrt(eps))`` (poses stored with a few decimals pass; a scaled or sheared ``R`` does not).
    One host synchronisation per call (none while :func:`enabled` is false: then nothing is
    checked); the ``ValueError`` names the argument, the first offending matrix and what is wrong.

    Example:
        >>> check_rigid(T=torch.eye(4)[None])
        >>> check_rigid(T=2 * torch.eye(4)[None])
        Traceback (most recent call last):
        ValueError: T: matrix (0,) is not a rigid transform: bottom row must be (0, 0, 0, 1); ...
    """
    if not enabled():
        return
    found = []
    for name, T, t, finite in _matrices(tensors, 4):
        tol = _tolerance(T.dtype, 1e-3)
        bottom = (t[..., 3, :] - t.new_tensor([0.0, 0.0, 0.0, 1.0])).abs().amax(-1) > tol
        R = t[..., :3, :3]
        eye = torch.eye(3, dtype=t.dtype, device=t.device)
        ortho = (R.transpose(-1, -2) @ R - eye).abs().amax((-2, -1)) > tol
        det = (R[..., 0, :] * torch.linalg.cross(R[..., 1, :], R[..., 2, :])).sum(-1)
        what = (
            "contains NaN or inf",
            "bottom row must be (0, 0, 0, 1)",
            f"rotation block is not orthonormal (|R^T R - I| > {tol:.3g})",
            "rotation block has det <= 0 (a reflection)",
        )
        found.append((name, T, torch.stack([~finite, bottom, ortho, det <= 0]), what))
    _refuse(found, "a rigid transform")


def check_planes(**tensors: torch.Tensor) -> None:
    """Refuse plane hypotheses that are not all valid (:func:`mvsgeom.valid_planes`: finite and
    ``>= 0``), naming the argument, how many entries are not and the first of them.

    For a caller that needs every plane to be a hypothesis (a network's input); the geometry ops
    themselves take any planes and mask the invalid ones. One host synchronisation per call (none
    while :func:`enabled` is false).

    Example:
        >>> check_planes(planes=torch.tensor([[0.0, 0.5]]))
        >>> check_planes(planes=torch.tensor([[0.5, -1.0]]))
        Traceback (most recent call last):
        ValueError: planes: expected finite disparities >= 0, got 1 other entries (e.g. -1.0)
    """
    if not enabled():
        return
    bad = {name: ~valid_planes(p) for name, p in tensors.items()}
    if not bad:
        return
    counts = torch.stack([b.sum() for b in bad.values()]).tolist()
    for (name, b), n in zip(bad.items(), counts):
        if n:
            raise ValueError(
                f"{name}: expected finite disparities >= 0, got {n} other entries "
                f"(e.g. {float(tensors[name][b][0])})"
            )


def check_nonempty(**sizes: int) -> None:
    """Raise ``ShapeError`` for a dimension of size 0, naming it (``argument: dim``)."""
    for name, size in sizes.items():
        if size < 1:
            raise ShapeError(f"{name}: must be >= 1, got 0 (empty inputs are not supported here)")


def is_empty(*sizes: int) -> bool:
    """Whether any of ``sizes`` is 0 (an op then returns empty outputs of the right shape)."""
    return any(s == 0 for s in sizes)


def available_memory(device: torch.device | str | None = None) -> int | None:
    """Bytes a new allocation on ``device`` can get now: the free memory of a CUDA device, else the
    host's available memory (Linux ``MemAvailable``, else free physical pages); ``None`` if unknown.

    Example:
        >>> n = available_memory("cpu")
        >>> n is None or n > 0
        True
    """
    device = torch.device("cpu" if device is None else device)
    if device.type == "cuda" and torch.cuda.is_available():
        return int(torch.cuda.mem_get_info(device)[0])
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def format_bytes(n: float) -> str:
    """``n`` bytes for a message: ``'3.2 GiB'``.

    Example:
        >>> format_bytes(3.5 * 2**30), format_bytes(1536)
        ('3.5 GiB', '1.5 KiB')
    """
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"  # pragma: no cover


def check_memory(
    needed: float, *, what: str, flag: str, device: torch.device | str | None = None
) -> None:
    """ValueError naming ``flag`` when an estimated ``needed`` bytes exceed :func:`available_memory`.

    Example:
        >>> check_memory(1e18, what="the sweep", flag="--num-planes")
        Traceback (most recent call last):
        ValueError: --num-planes: the sweep needs about 888.2 PiB, more than the ... available ...
    """
    free = available_memory(device)
    if free is not None and needed > free:
        where = (
            "on " + str(device)
            if device is not None and torch.device(device).type != "cpu"
            else "in memory"
        )
        raise ValueError(
            f"{flag}: {what} needs about {format_bytes(needed)}, more than the {format_bytes(free)} "
            f"available {where}; lower it"
        )
