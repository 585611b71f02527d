"""warp_etaik._src.time."""
