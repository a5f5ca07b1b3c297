"""The Parquet demo format (design: Demo files): schema, writer, reader, validation, collection, SGDA.

    demos = read_demos("data/demos_aug.parquet", task, augmented=True, transitions=100)
    len(demos)                      # 800: the first 100 transitions and their 7 other D4 images
    demos.state, demos.action       # [R, state_dim], [R, N, act_dim] torch tensors (read-only views)
    obs, next_obs = demos.observations(task)
    meta = read_meta(path)          # DemoMeta: task, params, N, layouts, group, producer, provenance
"""

from sgf_cli.data.augment import ReplayCheck, augment, augmented_meta, replay
from sgf_cli.data.collect import collect
from sgf_cli.data.demos import Demos, concat
from sgf_cli.data.parquet import DemoWriter, file_sha256, read_demos, read_meta, to_table, write_demos
from sgf_cli.data.schema import META_KEY, SCHEMA_VERSION, DemoMeta, check_against

__all__ = [
    "META_KEY", "SCHEMA_VERSION", "DemoMeta", "DemoWriter", "Demos", "ReplayCheck", "augment", "augmented_meta",
    "check_against", "collect", "concat", "file_sha256", "read_demos", "read_meta", "replay", "to_table",
    "write_demos",
]
