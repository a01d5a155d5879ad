"""LAA Studio desktop application (PySide6 + pyvistaqt). Thin over laa_core.

pymeshlab is imported here, in the main thread, before any worker thread runs. Its first
import loads MeshLab's plugins and their bundled GnuTLS; when that first import happened in a
worker thread (the re-meshing of an ostium preview or an import), the process aborted at exit
in GnuTLS's destructor ("malloc_consolidate(): unaligned fastbin chunk detected", exit code
134) in 3 of 5 runs of the GUI bad-input + ostium tests; imported here first, 0 of 5.
It costs 0.2-0.6 s of start-up.
"""
import pymeshlab  # noqa: F401  (see above: load it in the main thread)
