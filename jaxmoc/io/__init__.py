"""File formats: BVH (:mod:`jaxmoc.io.bvh`), Acclaim ASF/AMC (:mod:`jaxmoc.io.asfamc`), and loading
and saving by suffix (:mod:`jaxmoc.io.files`)."""

from .files import SAMPLES, atomic_write, check_input, check_output, find_asf, load, read_input_bytes, sample_path, save

__all__ = ["SAMPLES", "atomic_write", "check_input", "check_output", "find_asf", "load", "read_input_bytes", "sample_path", "save"]
