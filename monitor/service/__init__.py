"""The always-on service: the plant side's payloads and transport, the monitor daemon.

``payload`` fixes what travels on the bus (versioned, validated on decode);
``transport`` turns the ``[zenoh]`` configuration into sessions and key expressions.
The monitor side, one concept per module: ``streams`` (ingest, alignment and payload
hygiene), ``state`` (the controller model's element state tracked from the MV
stream), ``scheduler`` (when a window is worth analysing, and how its verdict is
gated), ``daemon`` (the Zenoh glue and the analysis worker), ``store`` (SQLite),
``gate`` (proposals, approvals, rejections) and ``status`` (``mpm status``);
deployment: ``router`` and ``router_config`` (``mpm router``, ``mpm router-config``) and
``certs`` (test certificates). The daemon runs the same
:class:`~monitor.window.Window` and :class:`~monitor.analysis.Analysis` objects as the
offline study.
"""
