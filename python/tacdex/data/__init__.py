"""tacdex.data: demonstrations as data, below the learning code that reads them.

- `replay_buffer`: the zarr replay buffer (diffusion_policy's layout), its checks, and the
  fixed-length windows training samples (`PolicyDataset`);
- `logs`: MCAP episodes and simulator arrays into a buffer; `open_data`, what `--data` reads;
- `synthetic`: tiny synthetic demonstration sets for tests and benchmarks;
- `lerobot`: export to and import from LeRobot datasets (v3.0, v2.1).

Import from the module that defines a name, e.g. ``from tacdex.data.logs import open_data``.
"""
