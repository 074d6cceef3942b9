"""The monitor's SQLite record: proposals, evidence, decisions, verdicts, model versions.

``database`` is the :class:`~monitor.store.database.Store` (with ``history``: model
versions, verdicts, resume positions); ``schema`` its tables and the proposal record;
``opening`` refuses a file that is not a whole monitor store, by name; ``outbox``
holds the daemon's writes while the store cannot take them; ``maintenance`` is what
``mpm store check`` and ``backup`` do. Written by the daemon, read and decided on by
the gate.
"""
