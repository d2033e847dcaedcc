"""Readers and writers for holograms and fields (numpy at this boundary)."""
from holopose.io.readers import (KoalaImage, read_image, read_koala_bin, read_stack,
                                 SUPPORTED_READ)
from holopose.io.writers import write_image, write_koala_bin, SUPPORTED_WRITE

__all__ = ["read_image", "read_stack", "read_koala_bin", "KoalaImage", "write_image",
           "write_koala_bin", "SUPPORTED_READ", "SUPPORTED_WRITE"]
