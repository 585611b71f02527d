"""Warp kernels of warp_etaik (installed as ``warp_etaik.kernels``)."""
