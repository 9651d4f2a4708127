"""Plain image files (PNG, TIFF, JPEG, BMP) -> 2D arrays -> SliceStack.

Plain images carry no geometry: a stack of them gets the identity orientation,
``frame='RAS'``, pixel spacing 1 mm (or the user's) and the files are stacked in the
order given.
"""

from __future__ import annotations

import contextlib
import os
import threading
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..stack import SliceStack
from ._common import ReadOptions, check_decoded_size, check_slice_spacing, check_spacing
from .atomic import full_suffix

__all__ = ["SUFFIXES", "read", "read_image", "read_images", "image_format", "is_image_file"]

SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp")

_FORMAT_BY_SUFFIX = {
    ".png": "PNG",
    ".tif": "TIFF",
    ".tiff": "TIFF",
    ".jpg": "JPEG",
    ".jpeg": "JPEG",
    ".bmp": "BMP",
}

_MAGIC = (
    (b"\x89PNG\r\n\x1a\n", "PNG"),
    (b"II*\x00", "TIFF"),
    (b"MM\x00*", "TIFF"),
    (b"\xff\xd8\xff", "JPEG"),
    (b"BM", "BMP"),
)


def image_format(path: str | os.PathLike) -> str | None:
    """Name of the image format of ``path`` from its suffix, else its magic bytes.

    Returns ``None`` when the file is not recognised as one of :data:`SUFFIXES`.
    """
    name = _FORMAT_BY_SUFFIX.get(full_suffix(path))
    if name is not None:
        return name
    return _magic_format(path)


def _magic_format(path: str | os.PathLike) -> str | None:
    """Name of the image format whose signature starts ``path``, else ``None``."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError:
        return None
    for magic, fmt in _MAGIC:
        if head.startswith(magic):
            return fmt
    return None


def is_image_file(path: str | os.PathLike) -> bool:
    """True when ``path`` starts with a PNG, TIFF, JPEG or BMP signature (its suffix aside)."""
    return _magic_format(path) is not None


_PILLOW_LIMIT = threading.RLock()


def decoded_size(path: str | os.PathLike) -> tuple[int, str] | None:
    """Bytes the pixels of an image file decode to, from its header alone.

    Returns ``(bytes, description)``, or ``None`` when the header cannot be read (the
    decoder then reports what is wrong). TIFF through tifffile (its first series), the
    others through Pillow, which reads the size lazily.
    """
    fmt = image_format(path)
    try:
        if fmt == "TIFF":
            import tifffile

            with tifffile.TiffFile(path) as tif:
                series = tif.series[0]
                shape, dtype = tuple(series.shape), np.dtype(series.dtype)
            return int(np.prod(shape, dtype=object)) * dtype.itemsize, _shape_text(shape, dtype)
        from PIL import Image

        # Image.open reads the header only; its decompression-bomb check is this one's
        with _pillow_bomb_check_replaced(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(path) as image:
                (width, height), mode, bands = image.size, image.mode, len(image.getbands())
    except Exception:  # a damaged header: the decoder says what is wrong
        return None
    depth = 2 if "16" in mode else 4 if mode in ("I", "F") else 1
    bands = 4 if mode.startswith("P") else bands  # a palette decodes to RGB(A)
    return width * height * bands * depth, f"{height}x{width} pixels, {mode}"


def _shape_text(shape: tuple, dtype: np.dtype) -> str:
    return f"{'x'.join(map(str, shape))} {dtype}"


@contextlib.contextmanager
def _pillow_bomb_check_replaced() -> Iterator[None]:
    """Pillow's decompression-bomb limit off for one decode: :func:`decoded_size`
    checked the size against the memory limit instead (no warning, no refusal of a
    large image the limit allows)."""
    from PIL import Image

    with _PILLOW_LIMIT:
        previous = Image.MAX_IMAGE_PIXELS
        Image.MAX_IMAGE_PIXELS = None
        try:
            yield
        finally:
            Image.MAX_IMAGE_PIXELS = previous


def read_image(path: str | os.PathLike, *, memory_limit: int | None = None) -> np.ndarray:
    """Read one image file as a 2D array of gray values.

    Parameters
    ----------
    path : str or path-like
        A PNG, TIFF, JPEG or BMP file.
    memory_limit : int, optional
        Bytes the decoded pixels may take, checked from the header before decoding;
        default the memory available now.

    Returns
    -------
    image : (Y, X) ndarray
        Gray values in the file's own scale: 8-bit and 16-bit gray images keep their
        dtype and values; RGB (and palette) images become float64 luminance
        ``0.2125 R + 0.7154 G + 0.0721 B`` (:func:`skimage.color.rgb2gray`) in the same
        scale as the channels (0..255 for 8-bit); an alpha channel is dropped; a 1-bit
        image becomes uint8 with values 0 and 1.

    Raises
    ------
    InputError
        The file is missing, unreadable, truncated, or holds more than one 2D image.
    ResourceError
        Its header says it decodes to more than ``memory_limit``.

    Notes
    -----
    Decoding goes through ``imageio.v3.imread`` (Pillow, or tifffile for TIFF), the
    backend of :func:`skimage.io.imread`, called directly so that skimage's
    channel-axis guess (which turns a gray+alpha image with 3 or 4 rows on its side)
    does not apply.
    """
    import imageio.v3 as iio
    from skimage.color import rgb2gray

    path = Path(path)
    fmt = image_format(path) or "image"
    # name the plugin: imageio's fallback search would try legacy readers (even DICOM)
    plugin = "tifffile" if fmt == "TIFF" else "pillow"
    size = decoded_size(path)
    if size is not None:
        check_decoded_size(str(path), size[0], size[1], memory_limit)
    try:
        # the size was checked: Pillow's own (smaller, fixed) bomb limit does not apply
        with _pillow_bomb_check_replaced() if size else contextlib.nullcontext():
            image = np.asarray(iio.imread(path, plugin=plugin))
    except Exception as exc:  # decoders raise OSError, ValueError, SyntaxError, ...
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if "can not handle the given uri" in reason:  # imageio's word for "not decodable"
            reason = f"not a valid {fmt} image (damaged, truncated, or another format)"
        raise InputError(f"cannot read {str(path)!r} as a {fmt} file: {reason}") from exc
    if image.ndim == 3 and image.shape[-1] in (2, 3, 4):
        channels = image.shape[-1]
        if channels in (2, 4):  # gray+alpha, RGB+alpha: drop alpha
            image = image[..., :-1]
        if channels >= 3:
            image = rgb2gray(image.astype(np.float64))
        else:
            image = image[..., 0]
    if image.ndim != 2:
        raise InputError(
            f"{str(path)!r} holds an array of shape {image.shape}, not one 2D image; "
            "give one file per slice"
        )
    if image.dtype == bool:
        image = image.astype(np.uint8)
    if not np.issubdtype(image.dtype, np.number) or np.iscomplexobj(image):
        raise InputError(f"{str(path)!r} has pixels of type {image.dtype}, not real numbers")
    return image


def read_images(
    paths: Sequence[str | os.PathLike],
    *,
    spacing: Sequence[float] | None = None,
    default_slice_spacing: float = 1.0,
    memory_limit: int | None = None,
) -> SliceStack:
    """Stack image files, in the order given, into a SliceStack.

    Parameters
    ----------
    paths : sequence of path-like
        Image files, one per slice; the ``k``-th file is slice ``k``.
    spacing : (dx, dy, dz) tuple of float, optional
        Column spacing, row spacing and slice spacing in mm.
    default_slice_spacing : float
        Slice spacing in mm when ``spacing`` is not given (pixels are then 1 mm).
    memory_limit : int, optional
        Bytes the decoded slices may take, checked from the first file's header (for
        all of them) before any is decoded; default the memory available now.

    Returns
    -------
    SliceStack
        Slice ``k`` at position ``k * dz``, identity axes, origin 0, ``frame='RAS'``,
        sources the file names.

    Raises
    ------
    InputError
        A file cannot be read, or the images do not all have the same shape.
    ResourceError
        The headers say the slices decode to more than ``memory_limit``.
    """
    user_spacing = check_spacing(spacing)
    if user_spacing is None:
        dx, dy, dz = 1.0, 1.0, check_slice_spacing(default_slice_spacing)
    else:
        dx, dy, dz = user_spacing
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError("no image files given")
    first = decoded_size(paths[0])
    if first is not None and len(paths) > 1:
        check_decoded_size(
            str(paths[0]),
            len(paths) * first[0],
            f"{len(paths)} slices of {first[1]}",
            memory_limit,
        )
    images = []
    for path in paths:
        image = read_image(path, memory_limit=memory_limit)
        if images and image.shape != images[0].shape:
            raise InputError(
                f"{path.name!r} has shape {image.shape} but {paths[0].name!r} has shape "
                f"{images[0].shape}; all slices must have the same size"
            )
        images.append(image)
    return SliceStack(
        images=np.stack(images),
        positions=np.arange(len(images), dtype=np.float64) * dz,
        spacing=(dy, dx),
        frame="RAS",
        sources=tuple(p.name for p in paths),
    )


def read(paths: list[Path], options: ReadOptions) -> SliceStack:
    """The registry's entry point: :func:`read_images` with the options' spacings.

    Parameters
    ----------
    paths : list of Path
        Image files, one per slice, stacked in the order given.
    options : ReadOptions
        ``spacing`` and ``default_slice_spacing`` set the geometry.

    Returns
    -------
    SliceStack
    """
    return read_images(
        paths,
        spacing=options.spacing,
        default_slice_spacing=options.default_slice_spacing,
        memory_limit=options.memory_limit,
    )
