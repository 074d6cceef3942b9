"""Rerun recordings for review: what the monitor saw, decided and proposed.

One logging layer for ``mpm study``, ``mpm compare`` and ``mpm monitor``. Entities
live under one root per plant (``plants/<id>`` in the daemon, ``runs/<run>`` in a
study, ``compare/<scenario>/seed<n>/<run>`` in a comparison); one concept per module:

* :mod:`~monitor.review.layout`: entity paths, timelines, units (PSE and LOAD in %);
* :mod:`~monitor.review.timing`: static or at a plant (and wall) time;
* :mod:`~monitor.review.signals`: CVs, MVs, set-points, bounds, residuals, ``u^r``;
* :mod:`~monitor.review.quality`: every element's statistic as a 3x3 grid, excitation;
* :mod:`~monitor.review.documents`: models as markdown documents, events as text logs;
* :mod:`~monitor.review.steps`: closed-loop LOAD step tests;
* :mod:`~monitor.review.blueprint`: the default layouts shipped with the package;
* :mod:`~monitor.review.sinks`: file, loopback server, native viewer;
* :mod:`~monitor.review.recorder`: per-plant recording with rolling files (the daemon's);
* :mod:`~monitor.review.daemon_sink`: the daemon's reporting sink on top of it;
* :mod:`~monitor.review.study`, :mod:`~monitor.review.compare`: a study, a comparison;
* :mod:`~monitor.review.options`: the ``--rrd`` / ``--rerun`` command-line options;
* :mod:`~monitor.review.screenshot`: headless rendering (tests, the README picture).

The package itself imports nothing, so ``mpm --help`` does not load Rerun.
"""
