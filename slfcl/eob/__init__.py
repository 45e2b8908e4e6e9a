"""The flagship codec: clustered exemplar orthonormal bases (CEOB)."""
from .codec import EOBCodec

__all__ = ["EOBCodec"]
