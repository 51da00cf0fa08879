"""Episodes and live traces logged to Rerun (needs the `viewer` extra: ``pip install vitac-tracing[viewer]``).

- :mod:`~vitac.runtime.viewer.entities`: the timelines, entity paths and layout both producers share;
- :mod:`~vitac.runtime.viewer.sdk`: the lazy rerun-sdk import and :class:`RecordingSink` (an ``.rrd``
  written atomically, or a running viewer);
- :mod:`~vitac.runtime.viewer.episode_log`: an episode file logged in bulk (``vitac episode view``);
- :mod:`~vitac.runtime.viewer.live`: the run subscriber that logs a running trace (``vitac serve --rerun``);
- :mod:`~vitac.runtime.viewer.contact_marks`: the contact ellipse and axis as 2D line strips;
- :mod:`~vitac.runtime.viewer.rrd_contents`: a saved recording read back with Rerun's own reader.

No module imports rerun-sdk at import time; nothing is re-exported here, so importing one
module does not pull in the others (the live logger needs the controller's types).
"""
