"""The codec: Motion -> ``.jmoc`` bytes -> Motion, as a pipeline of named stages.

* :mod:`~jaxmoc.codec.settings`: what the encoder chooses (:class:`CodecSettings`);
* :mod:`~jaxmoc.codec.layout`: the split into model joints and tracks, and the one description of
  the file's tracks and integer order that both sides use;
* :mod:`~jaxmoc.codec.model`: the pose model as integers;
* :mod:`~jaxmoc.codec.header`: the ``META`` JSON and the ``SKEL`` text;
* :mod:`~jaxmoc.codec.encoder`: split -> model -> tracks -> entropy (DESIGN.md §1);
* :mod:`~jaxmoc.codec.bounded`: the error-bounded representation (every joint's rotation, a step
  per joint from an error budget, closed loop), and :mod:`~jaxmoc.codec.programs`, its pure-JAX
  decoding programs that do not depend on the clip (windows and batches, one program per
  skeleton structure, window length and call size);
* :mod:`~jaxmoc.codec.decoder`: codes -> pyramids -> tracks (:func:`read`) -> IK in PGA
  coordinates (:mod:`jaxmoc.ik`) -> Motion (:func:`reconstruct`).

Steps are given in centimetres and degrees and stored in file units and radians. Rate control
and the top-level :func:`jaxmoc.compress` live above this package (:mod:`jaxmoc.rate`,
:mod:`jaxmoc.api`).
"""

from .bounded import BoundedEncoded, BoundedSettings, decode_bounded, encode_bounded
from .decoder import (Decoded, Stored, decode, decompress, describe, describe_file, geodesic_bucket, read, reconstruct,
                      validate)
from .header import read_sections
from .encoder import Encoded, encode
from .settings import CodecSettings, settings_of

__all__ = ["BoundedEncoded", "BoundedSettings", "decode_bounded", "encode_bounded", "read_sections", "CodecSettings", "Encoded", "Decoded", "Stored", "encode", "decode", "decompress", "read", "reconstruct",
           "describe", "describe_file", "geodesic_bucket", "settings_of", "validate"]
