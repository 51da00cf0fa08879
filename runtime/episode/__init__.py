"""The HDF5 episode file: one demonstration or deployment run, written crash-safely, read lazily.

- :mod:`~vitac.runtime.episode.schema`: what a file holds (layout, schema version,
  :class:`EpisodeMeta`, the :class:`Labels` stored under ``/labels``);
- :mod:`~vitac.runtime.episode.codec`: image codecs (chosen by measurement) and JSON;
- :mod:`~vitac.runtime.episode.writer`: :class:`EpisodeWriter`, crash-safe recording;
- :mod:`~vitac.runtime.episode.reader`: :class:`Episode`, the reader;
- :mod:`~vitac.runtime.episode.maintenance`: atomic in-place updates, :func:`write_labels`,
  :func:`list_episodes`, :func:`recover` (quarantines what cannot be made whole), ``verify_episode``;
- :mod:`~vitac.runtime.episode.integrity`: the checksums every writer writes and every read checks;
- :mod:`~vitac.runtime.episode.index`: the directory index the episode list is served from;
- :mod:`~vitac.runtime.episode.files`: HDF5 and filesystem helpers of the above (the episodes
  directory check, the quarantine).

The labels are computed by :mod:`vitac.runtime.labeller`; a person's outcome verdict is
stored by :mod:`vitac.runtime.evaluation.outcome_label`. Modules of this package import each
other by submodule, never through this file.
"""
from vitac.runtime.episode.codec import ImageCodec
from vitac.runtime.episode.maintenance import list_episodes, recover, update_episode, write_labels
from vitac.runtime.episode.reader import Episode
from vitac.runtime.episode.schema import (
    CAMERAS,
    EPISODE_SUFFIXES,
    PARTIAL_SUFFIX,
    SCHEMA,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    SUPPORTED_VERSIONS,
    EpisodeMeta,
    Labels,
    partial_path,
)
from vitac.runtime.episode.writer import EpisodeWriter

__all__ = [
    "EpisodeMeta",
    "EpisodeWriter",
    "Episode",
    "ImageCodec",
    "Labels",
    "write_labels",
    "update_episode",
    "list_episodes",
    "recover",
    "partial_path",
    "SCHEMA",
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "SUPPORTED_VERSIONS",
    "CAMERAS",
    "PARTIAL_SUFFIX",
    "EPISODE_SUFFIXES",
]
