"""The ``mpm`` command line: one module per command group, each a thin layer.

``main`` builds the parser and maps errors to exit codes; ``study``, ``compare``,
``bench``, ``sim``, ``service`` (``monitor``, ``status``), ``gate`` (``proposals``,
``show``, ``approve``, ``reject``), ``demo``, ``deploy`` (``router``, ``router-config``,
``certs``), ``keys`` (``keys init``, ``keys show``), ``store`` (``store check``,
``store backup``) and ``plugins`` add their subcommands; ``zenoh_options`` holds the
``--connect`` / ``--listen`` flags they share. ``python -m monitor.cli`` runs ``mpm``.
"""
