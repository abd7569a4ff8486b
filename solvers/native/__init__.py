"""Native code: C generation through CasADi, the compile cache, the calling convention of the
generated libraries (:mod:`._abi`) and standalone export (see docs/core_pipeline.md and
docs/embedding_c.md)."""
from ._codegen import CacheError, CompileError, Library, build_library, default_cache_dir, find_compiler, generate_c
from ._driver import driver_source
from ._export import export_c

__all__ = ["CacheError", "CompileError", "Library", "build_library", "default_cache_dir", "find_compiler",
           "generate_c", "driver_source", "export_c"]
