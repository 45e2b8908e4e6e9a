"""EOB, the flagship codec: format.py (the file), quant.py (quantisation and the error budget),
rd.py (allocation), coder.py (one chunk's coding), encoder.py (the one pipeline, two drivers),
train.py (exemplar training), codec.py (EOBCodec)."""
from .codec import EOBCodec
from .codec import encode_chunked

__all__ = ["EOBCodec", "encode_chunked"]
