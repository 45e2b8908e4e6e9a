"""EOB, the flagship codec: format.py (the file), quant.py (quantisation and the error budget),
rd.py (allocation), coder.py (one chunk's coding), encoder.py (the one pipeline, two drivers),
learn.py (K-means and the training tasks), train.py (exemplar training), blocks.py (blocks of
texels through a spatial basis, around the pipeline), codec.py (EOBCodec)."""
from .codec import EOBCodec
from .codec import encode_chunked

__all__ = ["EOBCodec", "encode_chunked"]
