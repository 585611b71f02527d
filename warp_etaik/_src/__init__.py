"""The library, in wings that each import only the wings below them (``tests/test_layers.py``):

``core < model < time < optim < ik < plan < sim``

Users import the public face instead: ``warp_etaik`` and its facades ``warp_etaik.time``, ``warp_etaik.plan``,
``warp_etaik.sim``, ``warp_etaik.model`` and ``warp_etaik.utils``.
"""
