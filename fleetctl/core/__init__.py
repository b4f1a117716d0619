"""The pure core: no I/O, no globals, no imports of ``drivers`` or ``sim_backend``."""
