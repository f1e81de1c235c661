"""longcomp_bench.core: stage-independent kernels, standard library and numpy only.

* ``core.constants``: the facts every stage shares (time base, horizons, K, setting, split and
  difficulty-class names, the default dataset), named once.
* ``core.geometry``: angle wrapping, frame transforms, the last valid step of each row.
* ``core.hashing``: sha256 of bytes, files (streamed) and arrays; the package's one sha256 helper.
* ``core.atomic``: atomic writes (temporary file, then rename).
* ``core.shards``: resumable shards pinned to a fingerprint of their inputs (``run_shard``).

Every stage may import from here; nothing here imports a stage.
"""
