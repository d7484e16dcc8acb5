"""pbdlab dashboards: raw recordings and aligned files in the Rerun viewer.

- :mod:`dashboards.view`: ``mcap_to_rrd`` (an .rrd with the layout embedded), ``serve`` (native
  or web viewer), ``is_aligned`` (by the MCAP header's profile), ``read_recording``,
  ``ViewError``. Either kind of file opens; the header picks the layout.
- :mod:`dashboards.raw`: the raw bottle-cap layout (``blueprint``) and ``log_recording``, on
  host receive time.
- :mod:`dashboards.aligned`: the aligned layout (``blueprint``, after the thesis' Fig. 4-9:
  torque, cap angle and grip force with each turning cycle marked) and ``log_aligned``, on the
  common clock (t = 0 at the last tap).
- :mod:`dashboards.live`: the live view (``pbdlab live`` and ``--rerun``): the bus through a
  bounded ring into the same loggers, per session a recording; its families
  (:mod:`dashboards.live_families`) and its target and viewer (:mod:`dashboards.live_viewer`).
- :mod:`dashboards.screenshot`: PNGs of the web viewer showing a live run, one per layout.

Nothing is imported here, so importing one dashboard does not load Rerun for another.
"""
