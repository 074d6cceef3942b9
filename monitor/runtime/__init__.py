"""The monitor daemon's runtime: from samples on the bus to verdicts and proposals.

``daemon`` is the lifecycle (start, loop, stop) over its parts, each an object with
its own constructor: ``ingest`` (samples into each plant's rings), ``sealing`` (rows
sealed, model versions followed, analyses scheduled on the ``workers``),
``discovery`` (a plant's model and history, the backfill), ``results`` (verdicts,
proposals, auto-approval) and ``health``. They share ``registry`` (the served plants;
``membership`` when several monitors share them) and ``sinks`` (the Reporter: sinks
and bus); ``admission`` decides which plant ids are taken up (a live controller
token) and counts the samples of the others. Per plant: ``plant`` (what the daemon
holds), ``streams`` (rings, alignment, payload hygiene, conflicts), ``state`` (the
model's element state) and ``scheduler`` (when a window is worth analysing and how its
verdict is gated).
"""
