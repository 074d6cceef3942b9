"""Rerun recordings for review: what the monitor saw, decided and proposed.

One logging layer for ``mpm study``, ``mpm compare`` and the daemon. Entities live
under one root per plant (``plants/<id>`` in the daemon, ``runs/<run>`` in a study);
the modules each own one concept:

* :mod:`~monitor.review.layout`: entity paths and units (PSE and LOAD in %);
* :mod:`~monitor.review.signals`: CVs, MVs, set-points, bounds, residuals, ``u^r``;
* :mod:`~monitor.review.quality`: every element's statistic as a 3x3 grid, excitation;
* :mod:`~monitor.review.documents`: models as markdown documents, events as text logs;
* :mod:`~monitor.review.blueprint`: the default layout shipped with the package;
* :mod:`~monitor.review.sinks`: file, loopback server, native viewer, rolling files;
* :mod:`~monitor.review.recorder`: the class the daemon calls;
* :mod:`~monitor.review.study`: a whole study as one recording.
"""
