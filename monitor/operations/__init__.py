"""Operations tooling: the Zenoh router, its configurations, test certificates, trial site.

``router`` (``mpm router``), ``router_config`` (``mpm router-config``), ``certs``
(``mpm certs``) and ``trial_site`` (a secured site on one machine, used by the demo).
"""
