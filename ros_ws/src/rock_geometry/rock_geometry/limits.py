"""Size limits of images taken from messages or files: a header can claim any size, a decoder allocates it."""

from __future__ import annotations

from rock_geometry.errors import ConversionError

__all__ = ["MAX_IMAGE_PIXELS", "MAX_IMAGE_SIDE", "check_image_size"]

#: largest image width or height taken from a message [px] (8K sensors are 7680 wide)
MAX_IMAGE_SIDE = 8192
#: largest image taken from a message [px] (40 MP: 120 MB as rgb8)
MAX_IMAGE_PIXELS = 40_000_000


def check_image_size(width: int, height: int, where: str = "", what: str = "image") -> None:
    """ConversionError when ``width`` x ``height`` [px] is beyond :data:`MAX_IMAGE_SIDE` /
    :data:`MAX_IMAGE_PIXELS` (or negative): such a size is a corrupt or hostile header, and nothing of
    that size may be allocated for it.  ``where`` (e.g. ``"camera/image_raw: "``) prefixes the message."""
    w, h = int(width), int(height)
    if w < 0 or h < 0 or w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_IMAGE_PIXELS:
        raise ConversionError(
            f"{where}{what} claims {w}x{h} px, beyond the limit of {MAX_IMAGE_SIDE} px a side and "
            f"{MAX_IMAGE_PIXELS // 1_000_000} MP: rejected (a corrupt header, or resize the camera output)"
        )
