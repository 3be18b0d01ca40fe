"""tacdex.data.lerobot: demonstrations to and from LeRobot datasets (docs/lerobot.md).

- `export`: `export_lerobot`, a replay buffer or MCAP episodes to a dataset (checks, then
  hands an `ExportJob` to one layout writer);
- `features`: what both layouts share: the feature layout, parquet columns, statistics;
- `v30`, `v21`: the codebase v3.0 (lerobot 0.4, the default) and v2.1 layouts;
- `video`: the MP4 camera streams of v3.0;
- `importer`: `import_lerobot`, a v3.0 dataset back into a replay buffer.

    from tacdex.data.lerobot.export import export_lerobot
    from tacdex.data.lerobot.importer import import_lerobot
"""
