"""The monitor daemon's runtime: from samples on the bus to verdicts and proposals.

``daemon`` is the lifecycle (start, loop, stop) over its parts: ``ingest`` (samples
into each plant's rings), ``discovery`` (a plant's model and history), ``sealing``
(rows sealed, model versions followed, analyses scheduled) and ``results`` (verdicts,
proposals, events). Per plant: ``plant`` (what the daemon holds), ``streams`` (rings,
alignment, payload hygiene), ``state`` (the model's element state), ``scheduler``
(when a window is worth analysing and how its verdict is gated); ``workers`` runs the
analyses, ``membership`` shares plants between monitors, ``sinks`` reports.
"""
