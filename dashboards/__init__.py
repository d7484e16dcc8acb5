"""pbdlab dashboards: raw recordings in the Rerun viewer.

- :mod:`dashboards.view`: ``read_recording`` (MCAP → arrays), ``mcap_to_rrd`` (an .rrd with the
  layout embedded), ``serve`` (native or web viewer), ``ViewError``.
- :mod:`dashboards.bottle`: the bottle-cap layout (``blueprint``) and ``log_recording``.

Nothing is imported here, so importing one dashboard does not load Rerun for another.
"""
