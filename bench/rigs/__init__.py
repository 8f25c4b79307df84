"""Rig files shipped with the package (``sim``, ``emulated``)."""
