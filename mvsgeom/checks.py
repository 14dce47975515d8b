"""Input validation shared by every public function.

One small pattern language, in the spirit of einops: a shape is written as a string of
space-separated dimension names or integers (``"B D H W"``, ``"B 3 3"``). Names are bound on
first use and must agree everywhere after; integers must match exactly. Errors name the
argument, the pattern, the shape seen and the bindings so far.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

__all__ = ["ShapeError", "check_shapes", "check_floating", "check_choice"]


class ShapeError(ValueError):
    """Raised when a tensor argument has the wrong shape, dtype or device."""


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


def _match(shape: torch.Size, tokens: list[str], dims: dict[str, int], origin: dict[str, str]) -> str | None:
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

    Example:
        >>> check_floating(a=torch.zeros(1), b=torch.zeros(2))
        torch.float32
    """
    dtype = None
    first = None
    for name, x in tensors.items():
        if not x.is_floating_point():
            raise ShapeError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
        if dtype is None:
            dtype, first, device = x.dtype, name, x.device
        elif x.dtype != dtype:
            raise ShapeError(f"{name}: dtype {x.dtype} differs from {first}'s dtype {dtype}")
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
