"""A plugin whose import raises: reported at stage ``import``, the others still load."""

raise RuntimeError("mpm_broken.import_error is broken on purpose")
