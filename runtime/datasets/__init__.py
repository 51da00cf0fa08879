"""LeRobotDataset v3 export and import of episode files (torch-free; needs the `datasets` extra).

- :mod:`~vitac.runtime.datasets.lerobot_schema`: the v3.0 layout as facts from LeRobot's source, and ``check_dataset``;
- :mod:`~vitac.runtime.datasets.lerobot_features`: which episode field becomes which feature, both ways;
- :mod:`~vitac.runtime.datasets.lerobot_stats`: per-episode and dataset statistics as LeRobot stores them;
- :mod:`~vitac.runtime.datasets.video`: MP4 encode/decode (PyAV) with LeRobot's codec settings;
- :mod:`~vitac.runtime.datasets.lerobot_export` / :mod:`~vitac.runtime.datasets.lerobot_import`: the two directions;
- :mod:`~vitac.runtime.datasets.lerobot_error`: ``LeRobotFormatError`` and the lazy pyarrow import.

pyarrow and av are imported inside functions, so every module imports without them (docs/lerobot.md).
Modules of this package import each other by submodule, never through this file.
"""
