"""Bridges from quadblf to other simulators (optional extras).

:mod:`quadblf.bridges.rotorpy`: the Parrot Mambo, every registered controller and
the references in RotorPy's terms (``pip install "quadblf[rotorpy]"``).

May import: everything up to the simulators; nothing in quadblf imports a bridge.
"""
