"""``mpm bench``: the timings of the controller, the analyses, the study and the service.

``suite`` runs the whole benchmark; ``publisher`` times ``mpm sim`` to a subscriber,
``daemon`` the monitor daemon's ingest, latency and plants per process, ``live`` the
live service end to end (``--live-only``) fed by ``live_publisher``.
"""
