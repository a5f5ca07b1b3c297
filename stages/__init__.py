"""Pipeline stages: read params and input artefacts, call the library, write outputs atomically.

Stages are the only code that touches paths. Each module exposes `run(cfg, ...)`.
"""
