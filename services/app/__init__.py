"""pbdlab's application layer: every use case once, for every edge.

One function per use case takes a typed request (a frozen dataclass) and returns a typed
result; none parses arguments or prints. Long work reports through a
:data:`~services.app.progress.Progress` callback. Every error raised on purpose is a
:class:`learning.errors.PbdlabError` whose message names the field and the value, never a
command-line flag. The CLI (``services/cli/``), the HTTP service, replay and the live view
call this layer and only turn its results into text, JSON or HTTP answers.

- :mod:`services.app.recording` — record the bus into a raw MCAP file, recover a killed one.
- :mod:`services.app.collect` — collect a dataset (a rig and a recorder process per trial).
- :mod:`services.app.align` — align one raw file or a dataset folder.
- :mod:`services.app.bottle` — the bottle skill (thesis ch. 4): train, run the robot.
- :mod:`services.app.grasp` — the grasp skill (ch. 3): generate grasps, train, plan
  (familiar or compound object), bench.
- :mod:`services.app.boxes` — the boxes skill (ch. 5): train, generate, recognize, correct
  in words, measure effects, infer a mixture, lift a box.
- :mod:`services.app.box_effects` — the effect searches the boxes skill runs on the robot.
- :mod:`services.app.demo` — the demo's steps.
- :mod:`services.app.store` — load any model folder by its kind, cached.
- :mod:`services.app.live` — watch the bus live in Rerun; the same view inside a command.
- :mod:`services.app.replay` — play a recording back onto the bus; re-record it.
- :mod:`services.app.regress` — record and check a golden run (its format and comparison in
  :mod:`services.app.golden`, its metrics in :mod:`services.app.regress_pipeline`).
"""
