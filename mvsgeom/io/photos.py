"""Plain photos before structure from motion: which files are readable images, their EXIF focal
length, the physical camera that took them, and a fingerprint of their content.

* :func:`check_photo`: the header first (format, declared size against :data:`MAX_PHOTO_PIXELS`),
  then a full decode; returns why a file is not a usable photo, or None.
* :func:`scan_photos`: every file with a photo suffix in a folder, split into the readable ones
  and the rest (name -> reason), in name order.
* :func:`exif_camera`: make, model, size and the focal length in pixels from EXIF, when the tags
  give it (``FocalLength`` with ``FocalPlaneXResolution``, else ``FocalLengthIn35mmFilm``).
* :func:`file_digest`: a SHA-256 of a file's bytes (what a record of inputs holds).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import warnings
from pathlib import Path

from ._common import PathLike

__all__ = [
    "PHOTO_SUFFIXES",
    "MAX_PHOTO_PIXELS",
    "PhotoScan",
    "check_photo",
    "scan_photos",
    "exif_camera",
    "file_digest",
]

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")
#: the most pixels a photo may declare (150 MP: medium-format cameras); a larger header is refused
#: before anything decodes it (COLMAP aborts the process on a 30000 x 30000 PNG)
MAX_PHOTO_PIXELS = 150_000_000
_MM_PER_UNIT = {
    2: 25.4,
    3: 10.0,
    4: 1.0,
    5: 0.001,
}  # EXIF FocalPlaneResolutionUnit: inch, cm, mm, um
_DIAGONAL_35MM = math.hypot(36.0, 24.0)  # 43.27 mm


def check_photo(path: PathLike) -> str | None:
    """Why ``path`` is not a usable photo (one line), or None when it is.

    The header is read first (PIL ``Image.open`` reads no pixels): an unknown format, a declared
    size of 0 or over :data:`MAX_PHOTO_PIXELS` is refused there; then the pixels are decoded in
    full, so a truncated file is found too.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / "notes.jpg").write_text("not a photo")
        >>> check_photo(d / "notes.jpg").startswith("not an image")
        True
    """
    from PIL import Image, UnidentifiedImageError

    limit, Image.MAX_IMAGE_PIXELS = (
        Image.MAX_IMAGE_PIXELS,
        None,
    )  # the header is read, then checked here
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(path) as im:
                w, h = im.size
                if w < 1 or h < 1:
                    return f"declares an empty image ({w}x{h})"
                if w * h > MAX_PHOTO_PIXELS:
                    return f"declares {w}x{h} pixels, over the limit of {MAX_PHOTO_PIXELS // 1_000_000} MP"
                im.load()
    except Image.DecompressionBombError as exc:
        return f"declares too many pixels ({exc})"
    except UnidentifiedImageError:
        return "not an image PIL can identify"
    except (OSError, SyntaxError, ValueError, EOFError) as exc:
        return f"unreadable or truncated image ({exc})"
    finally:
        Image.MAX_IMAGE_PIXELS = limit
    return None


@dataclasses.dataclass(frozen=True)
class PhotoScan:
    """The photo files of a folder, as :func:`scan_photos` found them.

    Attributes:
        folder: the folder. names: the readable photos, in name order.
        bad: file name -> why it was skipped (unreadable, not an image, too large).
    """

    folder: Path
    names: list[str]
    bad: dict[str, str]

    def warning(self) -> str | None:
        """One line naming the skipped files, or None."""
        if not self.bad:
            return None
        listed = "; ".join(f"{n}: {why}" for n, why in sorted(self.bad.items()))
        return f"PHOTOS {self.folder}: skipped {len(self.bad)} file(s) that are not usable photos ({listed})"


def scan_photos(folder: PathLike, *, exclude: tuple[str, ...] = (), least: int = 2) -> PhotoScan:
    """The files with a :data:`PHOTO_SUFFIXES` suffix in ``folder`` (but ``exclude``), checked by
    :func:`check_photo`.

    Raises:
        FileNotFoundError: not a folder. ValueError: fewer than ``least`` readable photos (the
        message names the files that were skipped and why).

    Example:
        >>> import tempfile
        >>> from PIL import Image
        >>> d = Path(tempfile.mkdtemp())
        >>> for n in ("b.JPG", "a.png"):
        ...     Image.new("RGB", (4, 4)).save(d / n, format="PNG")
        >>> _ = (d / "c.jpg").write_text("text"), (d / "notes.txt").write_text("text")
        >>> s = scan_photos(d)
        >>> s.names, sorted(s.bad)
        (['a.png', 'b.JPG'], ['c.jpg'])
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"PHOTOS {folder}: not a folder")
    names, bad = [], {}
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() not in PHOTO_SUFFIXES or p.name in exclude or not p.is_file():
            continue
        why = check_photo(p)
        if why is None:
            names.append(p.name)
        else:
            bad[p.name] = why
    scan = PhotoScan(folder, names, bad)
    if len(names) < least:
        skipped = f"; {scan.warning()}" if bad else ""
        raise ValueError(
            f"PHOTOS {folder}: found {len(names)} usable photo(s) ({'/'.join(PHOTO_SUFFIXES)}); need at "
            f"least {least}{skipped}"
        )
    return scan


def _ratio(value) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return v if math.isfinite(v) and v > 0 else None


def exif_camera(path: PathLike) -> dict:
    """What the EXIF tags say about the camera of a photo.

    Returns:
        ``{"make", "model", "width", "height", "focal_px", "focal_from"}``: ``focal_px`` the focal
        length in pixels of this image (None when EXIF cannot give it), ``focal_from`` which tags
        gave it: ``"FocalLength+FocalPlaneXResolution"`` (exact: millimetres times the sensor's
        pixels per millimetre, scaled by ``width / ExifImageWidth`` when the photo was resized), or
        ``"FocalLengthIn35mmFilm"`` (the 35 mm equivalent over the 35 mm diagonal of 43.27 mm,
        times the image diagonal in pixels; a whole number of millimetres, so up to a few % off).

    Example:
        >>> import tempfile
        >>> from PIL import Image
        >>> p = Path(tempfile.mkdtemp()) / "a.jpg"
        >>> exif = Image.Exif()
        >>> exif[0x010F], exif[0x0110] = "ACME", "One"
        >>> exif.get_ifd(0x8769).update({0x920A: 4.0, 0xA20E: 250.0, 0xA210: 4})  # 4 mm, 250 px per mm
        >>> Image.new("RGB", (64, 48)).save(p, exif=exif)
        >>> c = exif_camera(p)
        >>> c["make"], c["focal_px"], c["focal_from"]
        ('ACME', 1000.0, 'FocalLength+FocalPlaneXResolution')
    """
    from PIL import Image

    with Image.open(path) as im:
        width, height = im.size
        exif = im.getexif()
    sub = exif.get_ifd(0x8769)
    info = {
        "make": str(exif.get(0x010F, "")).strip("\x00 "),
        "model": str(exif.get(0x0110, "")).strip("\x00 "),
        "width": width,
        "height": height,
        "focal_px": None,
        "focal_from": None,
    }
    f_mm, x_res = _ratio(sub.get(0x920A)), _ratio(sub.get(0xA20E))
    unit = _MM_PER_UNIT.get(int(sub.get(0xA210, 2) or 2))
    if f_mm and x_res and unit:
        native = _ratio(
            sub.get(0xA002)
        )  # ExifImageWidth: the width the sensor resolution refers to
        resized = width / native if native else 1.0
        info.update(
            focal_px=f_mm * x_res / unit * resized, focal_from="FocalLength+FocalPlaneXResolution"
        )
        return info
    f35 = _ratio(sub.get(0xA405))
    if f35:
        info.update(
            focal_px=f35 / _DIAGONAL_35MM * math.hypot(width, height),
            focal_from="FocalLengthIn35mmFilm",
        )
    return info


def file_digest(path: PathLike) -> str:
    """The SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
