"""HDF5 artifacts: one owner of the file format.

- :mod:`~hierlt.artifacts.store`: atomic writes, orphan cleanup, versions, the
  content hash of each file and the metadata-only reads of staleness checks;
- :mod:`~hierlt.artifacts.digest`: that content hash, the same bytes from a payload
  tree and from a file;
- :mod:`~hierlt.artifacts.codec`: the registry of group encodings and the
  reader that dispatches on each group's ``encoding-type`` and checks its
  declared layout before reading data;
- :mod:`~hierlt.artifacts.layouts`: the layout of every group type of
  ``plan.h5``, ``route.h5``, ``synth.h5``, ``sim.h5`` and the checkpoints;
- :mod:`~hierlt.artifacts.kinds`: their encoders and decoders (:func:`encode`
  a stage's result, :func:`decode` an artifact read back).

``docs/artifacts.md`` documents the files.
"""

from . import kinds as _kinds  # noqa: F401  (registers the encoders and decoders)
from . import layouts as _layouts  # noqa: F401  (declares the layouts)
from .codec import decode_tree, encode, register
from .store import (
    ENCODING_VERSIONS,
    MAX_READ_BYTES,
    SCHEMA_VERSION,
    VOLATILE,
    Artifact,
    Meta,
    content_hash,
    decode,
    file_content_hash,
    is_newer,
    load,
    read,
    read_head,
    read_meta,
    summary,
    verify_content,
    write,
)

__all__ = ["SCHEMA_VERSION", "ENCODING_VERSIONS", "VOLATILE", "MAX_READ_BYTES", "Meta", "Artifact",
           "write", "read", "read_head", "read_meta", "load", "is_newer", "summary",
           "content_hash", "file_content_hash", "verify_content", "register", "encode", "decode",
           "decode_tree"]
