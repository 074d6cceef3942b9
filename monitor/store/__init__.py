"""The monitor's SQLite record: proposals, evidence, decisions, verdicts, model versions.

``database`` is the :class:`~monitor.store.database.Store`; ``schema`` its tables and
the proposal record. Written by the daemon, read and decided on by the gate.
"""
