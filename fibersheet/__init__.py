"""The ``fibersheet`` command line: the top layer, which imports ``sim``, ``optim``, ``envs`` and ``hardware``
and is imported by none of them."""
